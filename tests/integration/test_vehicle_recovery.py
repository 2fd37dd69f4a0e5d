"""Recovery at home (``AMPE_RTL_AUTOLND``), over UDP MAVLink: a vehicle sent home is recovered
there (on the ground, disarmed, drawing no more energy); without the parameter it circles home."""

from __future__ import annotations

import math

import pytest
from pymavlink.dialects.v20 import common as mavlink

from protocol.mavlink.modes import PlaneMode
from tests.integration.vehicle_harness import Gcs, port_of, running_vehicles, wait_until, waypoint_grid


@pytest.mark.parametrize("autoland", [1, 0])
def test_rtl_recovers_the_vehicle_at_home_when_enabled(autoland: int) -> None:
    with running_vehicles(rtf=50.0, param_overrides={"AMPE_RTL_AUTOLND": autoland}) as (host, (v,)):
        gcs = Gcs(port_of(v))
        assert gcs.upload(waypoint_grid(4)) == mavlink.MAV_MISSION_ACCEPTED
        assert gcs.set_mode(PlaneMode.AUTO) == mavlink.MAV_RESULT_ACCEPTED
        home = v.home_ned_m
        # Out past the recovery radius (loiter radius + acceptance radius, 110 m), then home.
        wait_until(lambda: math.dist(v.state.pos_ned_m[:2], home[:2]) > 300.0, 20.0, "300 m from home")
        assert gcs.set_mode(PlaneMode.RTL) == mavlink.MAV_RESULT_ACCEPTED
        t_rtl = host.t_s
        wait_until(lambda: host.t_s > t_rtl + 60.0, 20.0, "60 s in RTL")
        if not autoland:
            assert not v.landed
            ext = gcs.recv("EXTENDED_SYS_STATE", timeout_s=5.0)
            assert ext.landed_state == mavlink.MAV_LANDED_STATE_IN_AIR
            assert gcs.recv("VFR_HUD", timeout_s=5.0).airspeed > 10.0  # circling home
            gcs.close()
            return
        assert v.landed
        gcs.drain()
        ext = gcs.recv("EXTENDED_SYS_STATE", timeout_s=5.0)
        assert ext.landed_state == mavlink.MAV_LANDED_STATE_ON_GROUND
        beat = gcs.recv("HEARTBEAT", timeout_s=5.0, cond=lambda m: m.type == mavlink.MAV_TYPE_FIXED_WING)
        assert not beat.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED
        assert beat.system_status == mavlink.MAV_STATE_STANDBY
        first = gcs.recv("GLOBAL_POSITION_INT", timeout_s=5.0)
        used_j = v.propulsion_used_j
        t_landed = host.t_s
        wait_until(lambda: host.t_s > t_landed + 30.0, 10.0, "30 s on the ground")
        later = gcs.recv("GLOBAL_POSITION_INT", timeout_s=5.0)
        assert v.propulsion_used_j == used_j  # no energy drawn on the ground
        assert (later.lat, later.lon) == (first.lat, first.lon)
        assert abs(later.relative_alt) < 1000 and later.vx == later.vy == later.vz == 0  # mm, cm/s
        assert math.dist(v.state.pos_ned_m[:2], home[:2]) <= 110.0 + 25.0  # recovered over home
        gcs.close()
