"""Each failsafe, triggered for real over UDP, with its parameter switching it on or off."""

from __future__ import annotations

import math

from pymavlink.dialects.v20 import common as mavlink

from protocol.mavlink.modes import PlaneMode
from tests.integration.vehicle_harness import (
    Gcs,
    mission_item,
    port_of,
    running_vehicles,
    wait_until,
    waypoint_grid,
)

AUTO, RTL, LOITER, GUIDED = PlaneMode.AUTO, PlaneMode.RTL, PlaneMode.LOITER, PlaneMode.GUIDED


def _statustexts(gcs: Gcs, needle: str, timeout_s: float) -> str:
    return str(gcs.recv("STATUSTEXT", timeout_s=timeout_s, cond=lambda m: needle in m.text).text)


def test_offboard_setpoints_stopping_returns_to_auto() -> None:
    # Paced: a free-running host streams telemetry faster than a loaded machine reads it, and
    # the kernel's receive buffer then drops the STATUSTEXT this test waits for.
    with running_vehicles(rtf=20.0, param_overrides={"AMPE_FS_OFB_TOUT": 0.3}) as (_host, (v,)):
        gcs = Gcs(port_of(v))
        assert gcs.upload(waypoint_grid(4)) == mavlink.MAV_MISSION_ACCEPTED
        assert gcs.set_mode(GUIDED) == mavlink.MAV_RESULT_ACCEPTED
        q = [math.cos(0.1), math.sin(0.1), 0.0, 0.0]
        for _ in range(5):  # a short stream of attitude setpoints, then silence
            gcs.conn.mav.set_attitude_target_send(0, 1, 1, 0b111, q, 0, 0, 0, 0.5)
            gcs.recv("ATTITUDE")
        assert v.mode == GUIDED
        _statustexts(gcs, "offboard setpoints lost", 5.0)
        wait_until(lambda: v.mode == AUTO, 5.0, "AUTO after the setpoint timeout")
        gcs.close()


def test_guided_without_a_setpoint_stream_is_not_a_failsafe() -> None:
    with running_vehicles(rtf=20.0, param_overrides={"AMPE_FS_OFB_TOUT": 0.2}) as (host, (v,)):
        gcs = Gcs(port_of(v))
        assert gcs.set_mode(GUIDED) == mavlink.MAV_RESULT_ACCEPTED
        t0 = host.t_s
        wait_until(lambda: host.t_s > t0 + 20.0, 10.0, "20 simulated seconds (1 s of wall time)")
        assert v.mode == GUIDED
        gcs.close()


def test_ground_station_lost_triggers_rtl_when_enabled() -> None:
    params = {"AMPE_FS_GCS_TOUT": 0.5, "AMPE_FS_GCS_ACT": 1}
    with running_vehicles(param_overrides=params) as (_host, (v,)):
        gcs = Gcs(port_of(v), heartbeats=False)  # one heartbeat on connecting, then none
        assert gcs.set_mode(AUTO) == mavlink.MAV_RESULT_ACCEPTED
        _statustexts(gcs, "ground station lost", 5.0)
        wait_until(lambda: v.mode == RTL, 5.0, "RTL after the heartbeat timeout")
        gcs.close()


def test_ground_station_lost_continues_when_configured() -> None:
    params = {"AMPE_FS_GCS_TOUT": 0.5, "AMPE_FS_GCS_ACT": 0}
    with running_vehicles(param_overrides=params) as (_host, (v,)):
        gcs = Gcs(port_of(v), heartbeats=False)
        assert gcs.set_mode(LOITER) == mavlink.MAV_RESULT_ACCEPTED
        _statustexts(gcs, "ground station lost", 5.0)
        assert v.mode == LOITER
        gcs.close()


def test_ground_station_heartbeats_keep_the_failsafe_away() -> None:
    params = {"AMPE_FS_GCS_TOUT": 0.5, "AMPE_FS_GCS_ACT": 1}
    with running_vehicles(rtf=50.0, param_overrides=params) as (host, (v,)):
        gcs = Gcs(port_of(v), heartbeats=False)
        assert gcs.set_mode(LOITER) == mavlink.MAV_RESULT_ACCEPTED
        t0 = host.t_s
        while host.t_s < t0 + 60.0:  # 1.2 s of wall time, a heartbeat every ~0.1 s
            gcs.heartbeat()
            gcs.recv("ATTITUDE")
            gcs.recv("ATTITUDE")
        assert v.mode == LOITER
        gcs.close()


def test_battery_below_reserve_triggers_rtl() -> None:
    # 6 kJ at ~95 W: the 20 % reserve is reached after ~50 simulated seconds; at 20x real time
    # that is ~2.5 s after start, well after the LOITER command below is acknowledged.
    with running_vehicles(battery_propulsion_j=6000.0, rtf=20.0) as (_host, (v,)):
        gcs = Gcs(port_of(v))
        assert gcs.set_mode(LOITER) == mavlink.MAV_RESULT_ACCEPTED
        # set_mode skips other messages while it waits for its ACK, so wait on the vehicle and
        # read its event log (what the STATUSTEXT carries).
        wait_until(lambda: v.mode == RTL, 20.0, "RTL on the battery reserve")
        assert any("battery reserve" in text for _t_s, text in v.events), list(v.events)
        assert v.propulsion_remaining_01 < 0.2
        # Older reports may still be queued on the socket: wait for the telemetry to show it.
        status = gcs.recv("BATTERY_STATUS", timeout_s=10.0,
                          cond=lambda m: m.id == 0 and m.battery_remaining <= 20)
        assert status.battery_remaining <= 20
        gcs.close()


def test_battery_failsafe_disabled_by_parameter() -> None:
    with running_vehicles(battery_propulsion_j=3000.0, param_overrides={"AMPE_FS_BATT_ENA": 0}) as (
        _host,
        (v,),
    ):
        gcs = Gcs(port_of(v))
        assert gcs.set_mode(LOITER) == mavlink.MAV_RESULT_ACCEPTED
        wait_until(lambda: v.propulsion_remaining_01 < 0.1, 10.0, "the battery running low")
        assert v.mode == LOITER
        gcs.close()


def test_leaving_the_flight_area_triggers_rtl() -> None:
    outside = [mission_item(0, mavlink.MAV_CMD_NAV_WAYPOINT, north_m=1900.0, east_m=0.0)]
    with running_vehicles() as (_host, (v,)):
        gcs = Gcs(port_of(v))
        assert gcs.upload(outside) == mavlink.MAV_MISSION_ACCEPTED
        assert gcs.set_mode(AUTO) == mavlink.MAV_RESULT_ACCEPTED
        _statustexts(gcs, "left flight area", 10.0)
        wait_until(lambda: v.mode == RTL, 5.0, "RTL at the area boundary")
        north = v.state.pos_ned_m[0]
        assert 1490.0 < north < 1600.0  # caught at the boundary, not at the waypoint
        wait_until(lambda: v.state.pos_ned_m[0] < 1400.0, 10.0, "the way back inside")
        gcs.close()


def test_area_failsafe_disabled_by_parameter() -> None:
    outside = [mission_item(0, mavlink.MAV_CMD_NAV_WAYPOINT, north_m=1900.0, east_m=0.0)]
    with running_vehicles(param_overrides={"AMPE_FS_AREA_ENA": 0}) as (_host, (v,)):
        gcs = Gcs(port_of(v))
        assert gcs.upload(outside) == mavlink.MAV_MISSION_ACCEPTED
        assert gcs.set_mode(AUTO) == mavlink.MAV_RESULT_ACCEPTED
        wait_until(lambda: len(v.reached_log) == 1, 10.0, "the waypoint outside the area")
        assert v.mode == AUTO
        gcs.close()
