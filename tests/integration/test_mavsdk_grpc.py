"""mavsdk_server (the binary shipped in the mavsdk-grpc wheel) driven through the mavsdk_grpc
asyncio API: MissionRaw upload of 20 items, download equal, start, every item reached; typed
parameters read and written through MAVSDK's param plugin."""

from __future__ import annotations

import asyncio
from pathlib import Path

import mavsdk_grpc
from mavsdk_grpc.mission_raw import MissionItem
from mavsdk_grpc.system import System

from tests.conftest import ProcessGroup
from tests.integration.vehicle_harness import mission_raw_fields, port_of, running_vehicles, waypoint_grid

MAVSDK_SERVER = Path(mavsdk_grpc.__file__).parent / "bin" / "mavsdk_server"


def _items(n: int) -> list[MissionItem]:
    return [
        MissionItem(
            m.seq,
            m.frame,
            m.command,
            m.current,
            m.autocontinue,
            m.param1,
            m.param2,
            m.param3,
            0.0,
            m.x,
            m.y,
            m.z,
            0,
        )
        for m in waypoint_grid(n)
    ]


async def _session(
    grpc_port: int,
) -> tuple[list[tuple[object, ...]], list[tuple[object, ...]], list[int], float, int]:
    drone = System(mavsdk_server_address="127.0.0.1", port=grpc_port)
    await drone.connect()
    async for state in drone.core.connection_state():
        if state.is_connected:
            break
    items = _items(20)
    await drone.mission_raw.upload_mission(items)
    downloaded = await drone.mission_raw.download_mission()
    await drone.param.set_param_float("AMPE_WP_RADIUS", 35.0)
    radius = await drone.param.get_param_float("AMPE_WP_RADIUS")
    capacity = await drone.param.get_param_int("AMPE_MIS_MAX")
    await drone.mission_raw.start_mission()
    currents = []
    async for progress in drone.mission_raw.mission_progress():
        currents.append(progress.current)
        if progress.current == progress.total == 20:
            break
    uploaded = [mission_raw_fields(i) for i in items]
    return uploaded, [mission_raw_fields(i) for i in downloaded], currents, radius, capacity


def test_mavsdk_server_mission_round_trip_flight_and_params(
    processes: ProcessGroup, free_tcp_port: int
) -> None:
    with running_vehicles() as (_host, (v,)):
        processes.start([str(MAVSDK_SERVER), "-p", str(free_tcp_port), f"udpout://127.0.0.1:{port_of(v)}"])
        uploaded, downloaded, currents, radius, capacity = asyncio.run(
            asyncio.wait_for(_session(free_tcp_port), timeout=90.0)
        )
        assert downloaded == uploaded
        assert currents[-1] == 20 and currents == sorted(currents)
        assert [seq for seq, _t in v.reached_log] == list(range(20))
        assert radius == 35.0 and v.params.get("AMPE_WP_RADIUS") == 35.0
        assert capacity == 700
