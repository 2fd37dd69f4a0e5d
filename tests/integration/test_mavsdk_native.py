"""MAVSDK 4.1 (the native binding, no mavsdk_server) as the ground station of a bridge vehicle:
MissionRaw upload of 20 items, download equal, start, every item reached; and the same upload
through a relay dropping 10 % of the datagrams each way with 300 ms of delay."""

from __future__ import annotations

import ctypes
import threading
from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any

from mavsdk import ComponentType, Configuration, Mavsdk
from mavsdk.plugins.mission_raw.mission_raw import MissionItem, MissionRaw

from tests.integration.vehicle_harness import (
    Gcs,
    LossyRelay,
    item_fields,
    mission_raw_fields,
    port_of,
    running_vehicles,
    waypoint_grid,
)


def _mavsdk_items(n: int) -> list[MissionItem]:
    return [
        MissionItem(
            seq=m.seq,
            frame=m.frame,
            command=m.command,
            current=m.current,
            autocontinue=m.autocontinue,
            param1=m.param1,
            param2=m.param2,
            param3=m.param3,
            param4=0.0,
            x=m.x,
            y=m.y,
            z=m.z,
            mission_type=0,
        )
        for m in waypoint_grid(n)
    ]


@contextmanager
def mavsdk_ground_station(port: int, timeout_s: float | None = None) -> Iterator[Any]:
    """A MAVSDK ground-station instance connected (udpout) to ``port``; its first autopilot.

    ``timeout_s`` sets MAVSDK's message timeout (C API ``mavsdk_set_timeout_s``, which the
    Python binding does not wrap): its 0.5 s default is shorter than a 600 ms round trip.
    """
    sdk = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
    if timeout_s is not None:
        set_timeout = sdk._lib.mavsdk_set_timeout_s
        set_timeout.argtypes = [ctypes.c_void_p, ctypes.c_double]
        set_timeout.restype = None
        set_timeout(sdk._handle, timeout_s)
    try:
        assert int(sdk.add_any_connection(f"udpout://127.0.0.1:{port}")) == 0  # ConnectionResult.SUCCESS
        system = sdk.first_autopilot(10.0)
        assert system is not None, "MAVSDK found no autopilot"
        yield system
    finally:
        sdk.destroy()


def test_mission_raw_upload_download_start_and_every_item_reached() -> None:
    with running_vehicles() as (_host, (v,)), mavsdk_ground_station(port_of(v)) as system:
        mission = MissionRaw(system)
        items = _mavsdk_items(20)
        mission.upload_mission(items)
        downloaded = mission.download_mission()
        assert [mission_raw_fields(i) for i in downloaded] == [mission_raw_fields(i) for i in items]
        progress: list[tuple[int, int]] = []
        done = threading.Event()

        def on_progress(p: Any, _user: Any) -> None:
            progress.append((p.current, p.total))
            if p.current == p.total == 20:
                done.set()

        mission.subscribe_mission_progress(on_progress)
        mission.start_mission()
        assert done.wait(60.0), f"mission never completed; progress {progress[-3:]}"
        assert [seq for seq, _t in v.reached_log] == list(range(20))
        currents = [c for c, _ in progress]
        assert currents == sorted(currents) and set(range(1, 21)) <= set(currents) | {20}


def test_mission_upload_through_a_lossy_slow_relay_ends_equal() -> None:
    """10 % loss each way, 300 ms each way; MAVSDK's timeout set to 2 s (three round trips, so a
    busy host does not make it give up on items that are merely late), the vehicle's retry to 1.5 s."""
    params = {"AMPE_MIS_RTRY_MS": 1500.0, "AMPE_MIS_TOUT_MS": 30_000.0}
    with running_vehicles(rtf=5.0, param_overrides=params) as (_host, (v,)):
        relay = LossyRelay(port_of(v), loss_01=0.10, delay_s=0.300, seed=3)
        items = _mavsdk_items(20)
        try:
            with mavsdk_ground_station(relay.port, timeout_s=2.0) as system:
                mission = MissionRaw(system)
                mission.upload_mission(items)
        finally:
            relay.close()
        assert relay.dropped[0] > 0 and relay.dropped[1] > 0  # the loss really happened both ways
        gcs = Gcs(port_of(v))  # read it back on a clean link
        assert [item_fields(i) for i in gcs.download()] == [
            (i.seq, i.frame, i.command, i.autocontinue, i.param1, i.param2, i.param3, i.param4, i.x, i.y, i.z)
            for i in items
        ]
        gcs.close()
