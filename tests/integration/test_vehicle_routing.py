"""The emulated autopilot routes MAVLink between its links, over real UDP on 127.0.0.1.

One vehicle (scenario ``thesis_static``, uav1, system 1) with the two links ``ampe-sim`` gives
it, stepped in real time by a host thread. A ground-station endpoint (255/190) talks to the
ground link, a companion endpoint (1/191) to the companion link, both AMPE-dialect
:class:`protocol.mavlink.MavEndpoint` s. Asserted: the plan messages the ground station
addresses to the companion (AMPE_WAYPOINT_TIME, AMPE_PLAN_SUMMARY, AMPE_PLAN_CHUNK) arrive at
the companion under the ground station's ids, and never come back to the ground station; the
companion's AMPE_CUSTODY_REPORT, STATUSTEXT and AMPE_PLAN_SUMMARY arrive at the ground
station under the companion's ids; what the companion sends the autopilot itself
(COMMAND_LONG) is answered on the companion's link only and not forwarded, and a stream rate
it sets holds on its link only; with a signed ground link the forwarded
reports arrive signed and are accepted.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import pytest

from protocol.mavlink import MavEndpoint, SigningConfig, generate_key_file, open_udp_endpoint
from protocol.mavlink.messages import CustodyEvent, custody_report_message
from protocol.scenario import load_scenario
from sim_bridge.vehicle.factory import vehicle_config, vehicle_model
from sim_bridge.vehicle.host import SimHost
from sim_bridge.vehicle.links import LinkGroup, SignedLink
from sim_bridge.vehicle.udp import HOST, MavUdpEndpoint
from sim_bridge.vehicle.vehicle import Vehicle
from sim_bridge.vehicle.x8 import X8Design
from tests.conftest import REPO_ROOT

SCENARIO = REPO_ROOT / "scenarios" / "thesis_static.toml"
GCS_IDS, COMPANION_IDS = (255, 190), (1, 191)


def collect_until(ep: MavEndpoint, got: list[Any], cond: Callable[[], bool], timeout_s: float,
                  reason: str) -> None:
    """Receive on ``ep`` into ``got`` until ``cond()``; fail naming ``reason`` after ``timeout_s``."""
    deadline = time.monotonic() + timeout_s
    while not cond():
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout_s} s waiting for {reason}")
        msg = ep.recv(0.05)
        if msg is not None:
            got.append(msg)


def of(got: list[Any], kind: str, src: tuple[int, int]) -> list[Any]:
    return [m for m in got if m.get_type() == kind and (m.get_srcSystem(), m.get_srcComponent()) == src]


@contextmanager
def routed_vehicle(gcs_link: MavUdpEndpoint | SignedLink) -> Iterator[MavUdpEndpoint]:
    """A vehicle on ``gcs_link`` and a companion link, stepped in real time; yields the latter."""
    scenario = load_scenario(SCENARIO)
    config = vehicle_config(scenario, "uav1", sysid=1)
    companion_link = MavUdpEndpoint(sysid=1, compid=1)
    vehicle = Vehicle(config, ltp=scenario.ltp, link=LinkGroup([gcs_link, companion_link]),
                      link_now_s=time.monotonic, model=vehicle_model(config, X8Design.build()))
    host = SimHost([vehicle], dt_s=0.02, real_time_factor=1.0)
    host.start()
    try:
        yield companion_link
    finally:
        host.stop()
        gcs_link.close()
        companion_link.close()


def endpoints(gcs_port: int, companion_port: int,
              signing: SigningConfig | None = None) -> tuple[MavEndpoint, MavEndpoint]:
    ground = open_udp_endpoint(connect=(HOST, gcs_port), system_id=GCS_IDS[0], component_id=GCS_IDS[1],
                               signing=signing)
    companion = open_udp_endpoint(connect=(HOST, companion_port), system_id=COMPANION_IDS[0],
                                  component_id=COMPANION_IDS[1])
    return ground, companion


def introduce(ground: MavEndpoint, companion: MavEndpoint, ground_got: list[Any]) -> None:
    """Both peers speak (the vehicle learns their routes) until the ground hears the companion."""
    def beat() -> bool:
        companion.send(companion.mav.heartbeat_encode(18, 8, 0, 0, 4))
        ground.send(ground.mav.heartbeat_encode(6, 8, 0, 0, 4))
        return bool(of(ground_got, "HEARTBEAT", COMPANION_IDS))

    collect_until(ground, ground_got, beat, 10.0, "the companion's heartbeat forwarded to the ground")


def custody_report(companion: MavEndpoint) -> Any:
    return custody_report_message(companion.dialect, message_id="msg-n1", node_index=0, holder_system_id=1,
                                  event=CustodyEvent.COLLECTED, bits=10e6, time_s=12.5)


@pytest.mark.timeout(60)
def test_plan_reaches_the_companion_and_reports_reach_the_ground() -> None:
    gcs_link = MavUdpEndpoint(sysid=1, compid=1)
    with routed_vehicle(gcs_link) as companion_link:
        ground, companion = endpoints(gcs_link.port, companion_link.port)
        ground_got: list[Any] = []
        companion_got: list[Any] = []
        try:
            introduce(ground, companion, ground_got)
            d = ground.dialect
            ground.send(d.MAVLink_ampe_waypoint_time_message(1, 191, 7, 1, 15_000, 2_000))
            ground.send(d.MAVLink_ampe_plan_summary_message(1, 191, 7, 3, 0xDEADBEEF, 90_000, 3))
            ground.send(d.MAVLink_ampe_plan_chunk_message(1, 191, 7, 0, 1, 3, b"abc" + bytes(233)))
            kinds = ("AMPE_WAYPOINT_TIME", "AMPE_PLAN_SUMMARY", "AMPE_PLAN_CHUNK")
            collect_until(companion, companion_got, lambda: all(of(companion_got, k, GCS_IDS) for k in kinds),
                          10.0, "the ground's plan messages at the companion")
            (timing,) = of(companion_got, "AMPE_WAYPOINT_TIME", GCS_IDS)
            assert (timing.plan_id, timing.seq, timing.arrival_time_ms) == (7, 1, 15_000)
            (summary,) = of(companion_got, "AMPE_PLAN_SUMMARY", GCS_IDS)
            assert summary.mission_crc32 == 0xDEADBEEF
            (chunk,) = of(companion_got, "AMPE_PLAN_CHUNK", GCS_IDS)
            assert bytes(chunk.payload[: chunk.len]) == b"abc"

            companion.send(custody_report(companion))
            companion.send(companion.mav.statustext_encode(6, b"companion: plan 7 verified"))
            companion.send(d.MAVLink_ampe_plan_summary_message(255, 190, 7, 3, 0xDEADBEEF, 90_000, 3))
            companion.send(companion.mav.command_long_encode(1, 1, 512, 0, 1, 0, 0, 0, 0, 0, 0))
            collect_until(
                ground, ground_got,
                lambda: all(of(ground_got, k, COMPANION_IDS)
                            for k in ("AMPE_CUSTODY_REPORT", "STATUSTEXT", "AMPE_PLAN_SUMMARY")),
                10.0, "the companion's reports at the ground")
            (report,) = of(ground_got, "AMPE_CUSTODY_REPORT", COMPANION_IDS)
            assert (report.event, report.bits, report.time_ms) == (
                int(CustodyEvent.COLLECTED), 10_000_000, 12_500)
            (text,) = of(ground_got, "STATUSTEXT", COMPANION_IDS)
            assert text.text == "companion: plan 7 verified"
            # The autopilot answers the companion's commands on the companion's link only, and a
            # stream rate is set for the link the request came in on (ATTITUDE at 50 Hz there).
            companion.send(companion.mav.command_long_encode(1, 1, 511, 0, 30, 20_000, 0, 0, 0, 0, 0))
            collect_until(companion, companion_got,
                          lambda: len(of(companion_got, "COMMAND_ACK", (1, 1))) >= 2,
                          5.0, "the autopilot's two COMMAND_ACKs at the companion")
            acked = len(companion_got)
            collect_until(companion, companion_got,
                          lambda: bool(of(companion_got[acked:], "ATTITUDE", (1, 1))), 5.0,
                          "an ATTITUDE at the companion after the rate change")
            t0_ms = of(companion_got[acked:], "ATTITUDE", (1, 1))[0].time_boot_ms

            def attitudes(got: list[Any]) -> list[Any]:
                return [m for m in of(got, "ATTITUDE", (1, 1)) if m.time_boot_ms > t0_ms + 100]

            def spans_one_s(got: list[Any]) -> bool:
                stamps = [m.time_boot_ms for m in attitudes(got)]
                return bool(stamps) and max(stamps) - min(stamps) >= 1000

            collect_until(companion, companion_got, lambda: spans_one_s(companion_got), 10.0,
                          "one second of ATTITUDE at the companion")
            collect_until(ground, ground_got, lambda: spans_one_s(ground_got), 10.0,
                          "one second of ATTITUDE at the ground")
            assert not of(ground_got, "COMMAND_ACK", (1, 1))  # the companion's answers stay on its link
            assert len(attitudes(companion_got)) >= 40  # 50 Hz asked for on the companion's link
            assert len(attitudes(ground_got)) <= 15  # the ground link keeps its default 10 Hz
            assert not of(ground_got, "COMMAND_LONG", COMPANION_IDS)  # for the autopilot: not forwarded
            assert not [m for m in ground_got if m.get_type() in kinds and m.get_srcSystem() == 255]
            assert not [m for m in companion_got if m.get_srcComponent() == 191]  # nothing echoed back
        finally:
            ground.close()
            companion.close()


@pytest.mark.timeout(60)
def test_forwarded_reports_are_signed_on_a_signed_ground_link(tmp_path: Path) -> None:
    key = tmp_path / "link.key"
    generate_key_file(key)
    vehicle_signing = SigningConfig(key_path=key, link_id=1, timestamp_path=tmp_path / "vehicle.ts")
    gcs_link = SignedLink(open_udp_endpoint(listen=(HOST, 0), system_id=1, component_id=1,
                                            signing=vehicle_signing))
    with routed_vehicle(gcs_link) as companion_link:
        ground_signing = SigningConfig(key_path=key, link_id=2, timestamp_path=tmp_path / "ground.ts")
        ground, companion = endpoints(gcs_link.port, companion_link.port, ground_signing)
        ground_got: list[Any] = []
        try:
            introduce(ground, companion, ground_got)
            companion.send(custody_report(companion))
            collect_until(ground, ground_got,
                          lambda: bool(of(ground_got, "AMPE_CUSTODY_REPORT", COMPANION_IDS)),
                          10.0, "the companion's custody report at the signed ground endpoint")
            stats = ground.stats()
            assert stats.accepted_unsigned == 0  # every accepted frame carried a valid signature
            assert stats.rejected_total == 0
        finally:
            ground.close()
            companion.close()
