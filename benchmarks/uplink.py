"""Mission uplink time per link profile, mission size and loss, against the protocol's lower bound.

Setup per case: MAVSDK's MissionRawServer (native ``mavsdk`` binding, acting as the
autopilot) behind the ``ampe-link`` emulator process, and the ground station's
:class:`~ground_station.uplink.MissionUplinkClient` on a ``protocol.mavlink`` endpoint.
Loss is independent (``--loss-01``) in each direction, replacing the profile's own loss.

The ``loopback`` rows (no emulator, client straight to the server) are the baseline: host
and protocol-processing time that no link model accounts for.

``uplink_s`` is the time from MISSION_COUNT to the end of the transfer (final ACK, or the
lost-ACK settlement); ``confirmed_s`` adds the verifying download. ``lower_bound_s`` is the
least expected time of the standard protocol on the emulated link: (items + 1) round trips
at the profile's mean one-way delays, plus the serialisation time of every frame (COUNT, the
requests, the items, the ACK) at the link rate. ``ratio`` = median ``uplink_s`` /
``lower_bound_s``. The emulator adds a uniform ``[0, jitter_s]`` to every frame's delay: a
transfer of 2 (items + 1) frames in strict turn adds that many independent draws, whose sum
sits at its mean, so no client's median can be below that bound by more than noise. The
``min_delay_bound_s`` (every draw zero: the floor no single transfer can beat) and
``min_delay_ratio`` are kept beside it.

The ``compact`` rows (``method`` = ``compact``, shown as ``iridium_sbd/compact``) send the
same kind of timed plan with :class:`~ground_station.uplink.CompactPlanUplink` over the
``iridium_sbd`` profile (its own delay and jitter, ``--loss-01``-style independent loss set
through the control port) to the real companion daemon, which installs it on a SITL vehicle
(the rig of ``tests/integration/compact_rig.py``). ``uplink_s`` runs to the ACK that shows
every chunk, ``confirmed_s`` to the companion's matching AMPE_PLAN_SUMMARY (its local upload
and verifying download included); ``frames`` / ``bytes`` count what the ground station put
on the link. Their ``lower_bound_s`` is the pipelined best case of the chunk transfer: every
chunk frame serialised back to back at the link rate, plus one mean one-way delay up, the
last ACK's serialisation and one mean one-way delay down (``min_delay_bound_s`` with the
minimum delays). Such a transfer is one or a few draws of the delay each way, so the median
of two uploads may fall on either side of that expected time; the floor still holds. The
standard protocol's rows for ``iridium_sbd`` are the comparison (it times out there).

A last ``relay_cpu`` row measures the emulator's own CPU share while it relays traffic
offered at the RFD900 profile's full rate.

Run: ``python benchmarks/uplink.py [--quick]``; prints a table and writes
``benchmarks/results/uplink.json``. ``--only`` (profiles, ``compact``, ``relay_cpu``) and
``--loss`` / ``--items`` run part of the plan and replace just those rows in the file, so
the full benchmark can be run in parts that each take a few minutes.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import socket
import statistics
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import psutil
from mavsdk import ComponentType, Configuration, Mavsdk
from mavsdk.plugins.mission_raw_server import MissionRawServer

from ground_station.run.ports import free_udp_port
from ground_station.uplink import MissionUplinkClient, RtoSettings, TransferReport, UplinkSettings
from protocol.mavlink import open_udp_endpoint
from protocol.mission import MissionItem
from sim_bridge.link.params import LinkProfile, profile
from sim_bridge.link.process import spawn_link_emulator

RESULTS = Path(__file__).resolve().parent / "results" / "uplink.json"
REPO = Path(__file__).resolve().parents[1]
LOOPBACK = "loopback"
COMPACT = "compact"
STANDARD = "mission_protocol"


def _mission(n: int) -> list[MissionItem]:
    return [
        MissionItem(seq=i, frame=6, command=16, param2=5.0, x_lat_e7=633_000_000 + 1_000 * i,
                    y_lon_e7=103_000_000 - 700 * i, z_m=120.0 + i)
        for i in range(n)
    ]  # fmt: skip


def _frame_sizes() -> dict[str, int]:
    """Wire sizes (bytes) of the frames one upload exchanges, packed by the real endpoint."""
    with open_udp_endpoint(connect=("127.0.0.1", 9), system_id=255, component_id=190) as ep:
        mav = ep.mav
        item = _mission(1)[0]
        msgs = {
            "count": mav.mission_count_encode(1, 1, 50, 0),
            "request": mav.mission_request_int_encode(255, 190, 17, 0),
            "item": mav.mission_item_int_encode(1, 1, 17, item.frame, item.command, 0, 1, 0.0, item.param2,
                                                0.0, 0.0, item.x_lat_e7, item.y_lon_e7, item.z_m, 0),
            "ack": mav.mission_ack_encode(255, 190, 0, 0),
        }  # fmt: skip
        return {name: len(msg.pack(mav)) for name, msg in msgs.items()}


def lower_bound_s(
    profile_name: str, items: int, sizes: dict[str, int], *, min_delay: bool = False
) -> float:
    """(items + 1) mean round trips + serialisation of every frame of the upload: what an
    ideal client needs on average over the emulated link. With ``min_delay`` the round trips
    are at the minimum delays (every jitter draw zero)."""
    link = _link(profile_name)
    round_trip_s = link.up.delay_s + link.down.delay_s
    if not min_delay:
        round_trip_s += _mean_jitter_s(link)
    up_s = link.up.serialization_s(sizes["count"]) + items * link.up.serialization_s(sizes["item"])
    down_s = items * link.down.serialization_s(sizes["request"]) + link.down.serialization_s(sizes["ack"])
    return (items + 1) * round_trip_s + up_s + down_s


def _link(profile_name: str) -> LinkProfile:
    """The emulator profile a row is measured on (the loopback rows: the ideal link)."""
    return profile("ideal" if profile_name == LOOPBACK else profile_name)


def _mean_jitter_s(link: LinkProfile) -> float:
    """The mean jitter a round trip on ``link`` adds: half of each direction's uniform range."""
    return 0.5 * (link.up.jitter_s + link.down.jitter_s)


def _ratio(time_s: float | None, bound_s: float | None) -> float | None:
    """``time_s / bound_s``, or ``None`` without a time or a (non-zero) bound."""
    return None if time_s is None or not bound_s else time_s / bound_s


def _settings(profile_name: str) -> UplinkSettings:
    # The link's nominal round trip seeds the estimator; the client measures from there.
    link = _link(profile_name)
    nominal_rtt_s = link.up.delay_s + link.down.delay_s + link.up.jitter_s + link.down.jitter_s
    if profile_name == "iridium_sbd":  # one honest attempt: it is here to show what happens
        return UplinkSettings(rto=RtoSettings(initial_rtt_s=nominal_rtt_s), max_retries=2, max_restarts=0)
    return UplinkSettings(rto=RtoSettings(initial_rtt_s=max(0.05, nominal_rtt_s)))


def run_case(profile_name: str, loss_01: float, item_counts: list[int], repeats: int) -> list[dict[str, Any]]:
    """Every item count for one (profile, loss), ``repeats`` uploads each, on one emulator."""
    port = free_udp_port()
    sdk = Mavsdk(Configuration.create_with_component_type(ComponentType.AUTOPILOT))
    sdk.add_any_connection(f"udpin://127.0.0.1:{port}")
    server = MissionRawServer(sdk.server_component())
    sizes = _frame_sizes()
    rows: list[dict[str, Any]] = []
    # "loopback" is the baseline: no emulator, so the time is all host and protocol overhead.
    emu = None if profile_name == LOOPBACK else spawn_link_emulator(
        vehicle=("127.0.0.1", port), profile=profile_name, seed=1, extra_args=["--loss-01", str(loss_01)]
    )  # fmt: skip
    target_port = port if emu is None else emu.ground_port
    try:
        with open_udp_endpoint(connect=("127.0.0.1", target_port), system_id=255, component_id=190) as ep:
            client = MissionUplinkClient(ep, settings=_settings(profile_name))
            for items in item_counts:
                reports: list[TransferReport] = [client.upload(_mission(items)) for _ in range(repeats)]
                ok = [r for r in reports if r.ok]
                bound_s = lower_bound_s(profile_name, items, sizes)
                min_bound_s = lower_bound_s(profile_name, items, sizes, min_delay=True)
                uplink = statistics.median(r.transfer_s or r.duration_s for r in ok) if ok else None
                rows.append(
                    {
                        "case": "upload",
                        "profile": profile_name,
                        "method": STANDARD,
                        "items": items,
                        "loss": loss_01,
                        "uplink_s": uplink,
                        "confirmed_s": statistics.median(r.duration_s for r in ok) if ok else None,
                        "lower_bound_s": bound_s,
                        "min_delay_bound_s": min_bound_s,
                        "ratio": _ratio(uplink, bound_s),
                        "min_delay_ratio": _ratio(uplink, min_bound_s),
                        "successes": len(ok),
                        "repeats": repeats,
                        "results": sorted({r.result.value for r in reports}),
                        "frames": statistics.median(r.frames_sent for r in reports),
                        "bytes": None,
                        "retransmissions": statistics.median(r.retransmissions for r in reports),
                        "restarts": statistics.median(r.restarts for r in reports),
                        "srtt_s": client.rtt.srtt_s if client.rtt.samples else None,
                        "failed_after_s": max((r.duration_s for r in reports if not r.ok), default=None),
                        "detail": next((r.detail for r in reports if not r.ok), ""),
                    }
                )
                print(_format_row(rows[-1]), flush=True)
    finally:
        if emu is not None:
            emu.stop()
        sdk.destroy()
        del server
    return rows


def compact_lower_bound_s(
    chunk_frame_bytes: list[int], ack_frame_bytes: int, *, min_delay: bool = False
) -> float:
    """Chunk frames back to back at the link rate, the mean one-way delay up, the last ACK, the
    mean one-way delay down (with ``min_delay``, the minimum delays)."""
    link = profile("iridium_sbd")
    up_s = sum(link.up.serialization_s(size) for size in chunk_frame_bytes)
    delays_s = link.up.delay_s + link.down.delay_s + (0.0 if min_delay else _mean_jitter_s(link))
    return up_s + link.down.serialization_s(ack_frame_bytes) + delays_s


def _compact_frame_sizes(log: list[tuple[str, float, Any]]) -> tuple[list[int], int]:
    """Wire sizes of each chunk's first frame, and of the largest ACK, from a recording port's log."""
    chunk_bytes: dict[int, int] = {}
    ack_bytes = 0
    for kind, _t_s, item in log:
        if kind == "out" and item[0].get_type() == "AMPE_PLAN_CHUNK":
            chunk_bytes.setdefault(int(item[0].chunk_index), item[1])
        elif kind == "in" and item.get_type() == "AMPE_PLAN_CHUNK_ACK":
            ack_bytes = max(ack_bytes, len(item.get_msgbuf()))
    return list(chunk_bytes.values()), ack_bytes


def run_compact(item_counts: list[int], losses: list[float], repeats: int) -> list[dict[str, Any]]:
    """Compact uplinks of ``item_counts``-waypoint plans at each loss, on one rig."""
    if str(REPO) not in sys.path:
        sys.path.insert(0, str(REPO))  # the rig lives with the integration tests
    from tests.integration.compact_rig import HOME_NED_M, compact_rig, loop_waypoints

    rows: list[dict[str, Any]] = []
    plan_id = 1
    with tempfile.TemporaryDirectory(prefix="ampe-compact-bench-") as tmp, \
            compact_rig(Path(tmp), propagation_s=None, loss_01=0.0) as rig:
        for loss_01 in losses:
            rig.link.control.degrade(loss_01=loss_01)
            for items in item_counts:
                reports, sent = [], []
                for _ in range(repeats):
                    uplink = rig.uplink()
                    log_start = len(rig.port.log)
                    reports.append(uplink.send(loop_waypoints(items, laps=max(1, items // 20)), plan_id,
                                               ltp=rig.ltp, home_ned_m=HOME_NED_M))
                    plan_id += 1
                    if uplink.last_stats is not None:
                        sent.append((uplink.last_stats, rig.port.log[log_start:]))
                ok = [r for r in reports if r.ok]
                chunks = sent[-1][0].chunks if sent else 0
                frame_sizes = _compact_frame_sizes(sent[-1][1]) if sent else None
                bound_s, min_bound_s = (None, None) if frame_sizes is None else (
                    compact_lower_bound_s(*frame_sizes), compact_lower_bound_s(*frame_sizes, min_delay=True))
                uplink_s = statistics.median(r.transfer_s or r.duration_s for r in ok) if ok else None
                rows.append(
                    {
                        "case": "compact_upload",
                        "profile": "iridium_sbd",
                        "method": COMPACT,
                        "items": items,
                        "waypoints": items,
                        "mission_items": len(ok[0].items) if ok else None,
                        "chunks": chunks,
                        "loss": loss_01,
                        "uplink_s": uplink_s,
                        "confirmed_s": statistics.median(r.duration_s for r in ok) if ok else None,
                        "lower_bound_s": bound_s,
                        "min_delay_bound_s": min_bound_s,
                        "ratio": _ratio(uplink_s, bound_s),
                        "min_delay_ratio": _ratio(uplink_s, min_bound_s),
                        "successes": len(ok),
                        "repeats": repeats,
                        "results": sorted({r.result.value for r in reports}),
                        "frames": statistics.median(st.frames for st, _log in sent) if sent else None,
                        "bytes": statistics.median(st.bytes for st, _log in sent) if sent else None,
                        "retransmissions": statistics.median(r.retransmissions for r in reports),
                        "restarts": 0,
                        "srtt_s": next((r.srtt_s for r in reversed(reports) if r.srtt_s is not None), None),
                        "failed_after_s": max((r.duration_s for r in reports if not r.ok), default=None),
                        "detail": next((r.detail for r in reports if not r.ok), ""),
                    }
                )
                print(_format_row(rows[-1]), flush=True)
    return rows


def relay_cpu(profile_name: str, duration_s: float, payload_bytes: int = 50) -> dict[str, Any]:
    """CPU share of one ``ampe-link`` process relaying traffic offered at the link's full rate."""
    link = profile(profile_name)
    if link.up.rate_bps is None:
        raise ValueError(f"profile {profile_name} has no rate to saturate")
    packets_per_s = link.up.rate_bps / ((payload_bytes + link.up.overhead_bytes) * 8.0)
    with (
        socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sink,
        socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as source,
    ):
        sink.bind(("127.0.0.1", 0))
        sink.setblocking(False)
        emu = spawn_link_emulator(
            vehicle=sink.getsockname(), profile=profile_name, extra_args=["--loss-01", "0"]
        )
        try:
            proc = psutil.Process(emu.proc.pid)
            cpu0 = proc.cpu_times()
            t0_s = time.monotonic()
            sent = received = 0
            while (elapsed_s := time.monotonic() - t0_s) < duration_s:
                while sent < elapsed_s * packets_per_s:
                    source.sendto(bytes(payload_bytes), ("127.0.0.1", emu.ground_port))
                    sent += 1
                with contextlib.suppress(BlockingIOError):
                    while True:
                        sink.recv(2048)
                        received += 1
                time.sleep(0.002)  # pacing the offered load, not waiting for a result
            cpu1 = proc.cpu_times()
            wall_s = time.monotonic() - t0_s
        finally:
            emu.stop()
    cpu_s = (cpu1.user + cpu1.system) - (cpu0.user + cpu0.system)
    row = {
        "case": "relay_cpu",
        "profile": profile_name,
        "offered_bps": sent * (payload_bytes + link.up.overhead_bytes) * 8.0 / wall_s,
        "packets": sent,
        "delivered": received,
        "cpu_01": cpu_s / wall_s,
    }
    print(
        f"relay {profile_name}: {row['offered_bps']:.0f} bit/s offered, {sent} packets, "
        f"{received} delivered, CPU {100 * row['cpu_01']:.1f} % of one core",
        flush=True,
    )
    return row


def _fmt(value: Any, spec: str) -> str:
    return "-" if value is None else format(value, spec)


def _format_row(row: dict[str, Any]) -> str:
    name = row["profile"] + ("/compact" if row.get("method") == COMPACT else "")
    return (
        f"{name:<19} {row['items']:>5} {row['loss']:>5.2f} {_fmt(row['uplink_s'], '9.3f')} "
        f"{_fmt(row['confirmed_s'], '11.3f')} {_fmt(row['lower_bound_s'], '9.3f')} "
        f"{_fmt(row['ratio'], '6.2f')} {_fmt(row.get('min_delay_ratio'), '8.2f')} "
        f"{row['successes']:>3}/{row['repeats']:<3} {row['retransmissions']:>6} {row['restarts']:>5} "
        f"{_fmt(row.get('frames'), '6.0f')} {_fmt(row.get('bytes'), '6.0f')}  {','.join(row['results'])}"
    )


HEADER = (
    f"{'profile':<19} {'items':>5} {'loss':>5} {'uplink_s':>9} {'confirmed_s':>11} {'bound_s':>9} "
    f"{'ratio':>6} {'md_ratio':>8} {'ok':>7} {'retx':>6} {'rstrt':>5} {'frames':>6} {'bytes':>6}  results"
)


PARTS = (LOOPBACK, "wifi", "rfd900", "iridium_sbd", COMPACT, "relay_cpu")


def _row_key(row: dict[str, Any]) -> tuple[Any, ...]:
    return (row["case"], row["profile"], row.get("method"), row.get("items"), row.get("loss"))


def merge_rows(old: list[dict[str, Any]], new: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """``old`` with each row that ``new`` measured again replaced in place; new cases appended."""
    fresh = {_row_key(row): row for row in new}
    merged = [fresh.pop(_row_key(row), row) for row in old]
    return merged + [row for row in new if _row_key(row) in fresh]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="fewer cases, one upload each (< 2 min)")
    parser.add_argument(
        "--only", type=lambda text: text.split(","), default=None,
        help=f"comma-separated parts to run ({', '.join(PARTS)}); their rows replace those in the file",
    )  # fmt: skip
    parser.add_argument(
        "--loss", type=float, action="append", default=None,
        help="run only this loss (repeatable); its rows replace those in the file",
    )  # fmt: skip
    parser.add_argument(
        "--items", type=int, action="append", default=None,
        help="run only this mission size (repeatable); its rows replace those in the file",
    )  # fmt: skip
    args = parser.parse_args(argv)
    unknown = sorted(set(args.only or ()) - set(PARTS))
    if unknown:
        parser.error(f"--only: unknown part(s) {', '.join(unknown)}; known: {', '.join(PARTS)}")
    parts = set(args.only or PARTS)
    if args.quick:
        plan = [
            (LOOPBACK, [10, 50], [0.0], 3),
            ("wifi", [10, 50], [0.0, 0.1], 1),
            ("rfd900", [10, 20, 50], [0.0, 0.05, 0.1], 1),
        ]
        compact = ([20], [0.0], 1)
    else:
        plan = [
            (LOOPBACK, [10, 20, 50], [0.0], 5),
            ("wifi", [10, 20, 50], [0.0, 0.05, 0.1], 3),
            ("rfd900", [10, 20, 50], [0.0, 0.05, 0.1], 3),
            ("iridium_sbd", [10], [0.0], 1),
        ]
        compact = ([10, 20, 60], [0.0, 0.1, 0.2], 2)

    def wanted(losses: list[float]) -> list[float]:
        return [loss for loss in losses if args.loss is None or loss in args.loss]

    def sizes(item_counts: list[int]) -> list[int]:
        return [n for n in item_counts if args.items is None or n in args.items]

    t0_s = time.monotonic()
    print(HEADER, flush=True)
    rows: list[dict[str, Any]] = []
    for profile_name, item_counts, losses, repeats in plan:
        for loss_01 in wanted(losses) if profile_name in parts and sizes(item_counts) else []:
            rows.extend(run_case(profile_name, loss_01, sizes(item_counts), repeats))
    if COMPACT in parts and wanted(compact[1]) and sizes(compact[0]):
        rows.extend(run_compact(sizes(compact[0]), wanted(compact[1]), compact[2]))
    if "relay_cpu" in parts and args.loss is None and args.items is None:
        rows.append(relay_cpu("rfd900", 5.0 if args.quick else 20.0))
    partial = args.only is not None or args.loss is not None or args.items is not None
    if partial and RESULTS.exists():
        rows = merge_rows(json.loads(RESULTS.read_text()), rows)
    RESULTS.parent.mkdir(parents=True, exist_ok=True)
    RESULTS.write_text(json.dumps(rows, indent=2) + "\n")
    print(f"wrote {RESULTS} ({len(rows)} rows) in {time.monotonic() - t0_s:.1f} s", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
