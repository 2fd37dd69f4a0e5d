"""The link-delay experiment: whole missions flown over a sweep of link conditions.

A sweep point is a link profile with optional overrides, written ``PROFILE`` or
``PROFILE:key=value,key=value`` with keys ``delay_s``, ``jitter_s``, ``rate_bps`` and ``loss_01``
(both directions, mission seconds and bits per mission second), e.g. ``rfd900:delay_s=0.5``.
Each point flies the scenario end to end with ``ampe fly`` in its own process: every UAV's
``link`` is set to the profile (a copy of the scenario, ``scenario.toml`` in the point's
folder) and the overrides reach each ``ampe-link`` through its ``AMPE_LINK_*`` variables, which
``ampe fly`` passes on to its children (and puts on mission time with the rest of the link).

From each run's ``summary.json`` the point's row holds: mission success (complete, data
delivered), the mission's completion time, and per upload to a vehicle:

* ``transfer_s``: the transfer in mission seconds (standard protocol: MISSION_COUNT to the
  final ACK; compact: first chunk to the ACK that shows every chunk);
* ``lower_bound_s``: what that transfer needs at best on the link in force. Standard protocol:
  (items + 1) round trips at the minimum one-way delays, plus the air time of MISSION_COUNT,
  every item up and of every request and the final ACK down (frame sizes as packed,
  :data:`FRAME_BYTES`). Compact: the chunks' air time back to back, one minimum
  one-way delay up, the last ACK's air time and one minimum one-way delay down (the pipelined
  best case, as in ``benchmarks/uplink.py``);
* ``uplink_s``: the whole upload as the agent saw it (verification, the companion's install
  and summary, the mode command included);
* ``plan_age_s``: how old the plan is when the vehicle is confirmed to hold it, from the
  planner starting on the observed state to the end of the upload.

:func:`run_sweep` writes ``link_sweep.json`` (rows and every upload), ``link_sweep.csv``
(one row per point) and ``link_sweep.png`` (the four panels) into the output folder.
"""

from __future__ import annotations

import csv
import json
import math
import os
import statistics
import subprocess
import sys
import time
import tomllib
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import tomli_w

from protocol.errors import InputError
from protocol.mavlink import ampe_dialect
from protocol.scenario import load_scenario

OVERRIDE_KEYS = ("delay_s", "jitter_s", "rate_bps", "loss_01")
QUICK_POINTS = ("rfd900", "iridium_sbd")
FULL_POINTS = (
    "wifi",
    "rfd900",
    "rfd900:delay_s=0.25",
    "rfd900:delay_s=1.0",
    "rfd900:loss_01=0.1",
    "rfd900:rate_bps=9600",
    "iridium_sbd",
    "iridium_sbd:loss_01=0.1",
)
QUICK_UNTIL_S = 100.0  # quick mode: mission seconds flown per point (past the first uploads)
_STANDARD_OPERATIONS = frozenset({"upload"})
_COMPACT_OPERATIONS = frozenset({"compact_upload"})
_SIGNATURE_BYTES = 13  # MAVLink 2 signing (the long-range link is signed)


def _frame_sizes() -> dict[str, int]:
    """Signed MAVLink 2 wire sizes of the frames the bounds count, packed as the links send them
    (a waypoint item of the thesis area, a one-chunk ACK bitmap)."""
    d = ampe_dialect()
    mav = d.MAVLink(None, srcSystem=255, srcComponent=190)
    msgs = {
        "count": mav.mission_count_encode(1, 1, 8, 0),
        "item": mav.mission_item_int_encode(1, 1, 3, 6, 16, 0, 1, 0.0, 30.0, 0.0, 0.0,
                                            634_305_000, 103_951_000, 100.0, 0),
        "request": mav.mission_request_int_encode(255, 190, 3, 0),
        "ack": mav.mission_ack_encode(255, 190, 0, 0),
        "chunk_ack": mav.ampe_plan_chunk_ack_encode(255, 190, 9, 1, [1] + [0] * 31),
    }
    return {name: len(msg.pack(mav)) + _SIGNATURE_BYTES for name, msg in msgs.items()}


FRAME_BYTES = _frame_sizes()


@dataclass(frozen=True, kw_only=True)
class SweepPoint:
    """One link condition: a scenario link profile and overrides of its figures (both ways)."""

    profile: str
    overrides: dict[str, float] = field(default_factory=dict)

    @property
    def label(self) -> str:
        if not self.overrides:
            return self.profile
        return self.profile + ":" + ",".join(f"{k}={v:g}" for k, v in self.overrides.items())

    @property
    def slug(self) -> str:
        """The label as a folder name."""
        return "".join(c if c.isalnum() or c in "._-" else "_" for c in self.label)

    def environment(self) -> dict[str, str]:
        """The ``AMPE_LINK_*`` variables that carry the overrides to ``ampe-link``."""
        return {f"AMPE_LINK_{k.upper()}": repr(float(v)) for k, v in self.overrides.items()}


def parse_point(text: str, *, known_profiles: Sequence[str]) -> SweepPoint:
    """``PROFILE[:key=value,...]`` -> :class:`SweepPoint`; :class:`InputError` naming what is wrong."""
    profile, _, rest = text.partition(":")
    if profile not in known_profiles:
        known = ", ".join(known_profiles)
        raise InputError("--profiles", text, f"unknown link profile {profile!r}; known: {known}")
    overrides: dict[str, float] = {}
    for part in filter(None, rest.split(",")):
        key, sep, value = part.partition("=")
        if not sep or key not in OVERRIDE_KEYS:
            keys = ", ".join(OVERRIDE_KEYS)
            raise InputError("--profiles", text, f"{part!r} is not key=value with a key in {keys}")
        try:
            number = float(value)
        except ValueError:
            raise InputError("--profiles", text, f"{key}: {value!r} is not a number") from None
        if not math.isfinite(number) or number < 0.0 or (key == "loss_01" and number > 1.0) or (
            key == "rate_bps" and number == 0.0
        ):
            raise InputError("--profiles", text, f"{key}: {value!r} is out of range")
        overrides[key] = number
    return SweepPoint(profile=profile, overrides=overrides)


@dataclass(frozen=True, kw_only=True)
class SweepSettings:
    """How to fly the points: ``until_s`` cuts every mission (``None``: the scenario's duration)."""

    out_dir: Path
    points: tuple[SweepPoint, ...]
    real_time_factor: float = 10.0
    until_s: float | None = None
    timeout_s: float = 900.0


def scenario_with_link(scenario_path: Path, profile: str, out_path: Path) -> Path:
    """A copy of the scenario with every UAV's ``link`` set to ``profile``, validated."""
    data = tomllib.loads(scenario_path.read_text())
    for uav in data.get("uavs", []):
        uav["link"] = profile
    out_path.parent.mkdir(parents=True, exist_ok=True)
    out_path.write_text(tomli_w.dumps(data))
    load_scenario(out_path)
    return out_path


def fly_point(scenario_path: Path, point: SweepPoint, settings: SweepSettings) -> dict[str, Any]:
    """Fly one point with ``ampe fly`` in a child process; its run folder's ``summary.json``."""
    folder = settings.out_dir / point.slug
    scenario = scenario_with_link(scenario_path, point.profile, folder / "scenario.toml")
    argv = [str(Path(sys.executable).parent / "ampe"), "fly", str(scenario), "--out", str(folder / "run"),
            "--quiet", "--real-time-factor", f"{settings.real_time_factor:g}"]
    if settings.until_s is not None:
        argv += ["--until-s", f"{settings.until_s:g}"]
    env = {k: v for k, v in os.environ.items() if not k.startswith("AMPE_LINK_")} | point.environment()
    wall0 = time.monotonic()
    done = subprocess.run(argv, capture_output=True, text=True, timeout=settings.timeout_s, env=env,
                          check=False)
    wall_s = time.monotonic() - wall0
    (folder / "fly.log").write_text(done.stdout + done.stderr)
    summary_path = folder / "run" / "summary.json"
    if done.returncode != 0 or not summary_path.exists():
        tail = (done.stderr or done.stdout).strip().splitlines()[-1:] or ["no output"]
        return {"error": f"ampe fly exited {done.returncode}: {tail[0]}", "wall_s": wall_s}
    summary: dict[str, Any] = json.loads(summary_path.read_text())
    summary["sweep_wall_s"] = wall_s
    return summary


def _mission_link(summary: dict[str, Any], uav_id: str) -> dict[str, dict[str, float]]:
    """The link in force for ``uav_id`` in mission time: per direction the minimum one-way delay,
    the rate and the per-frame overhead (the emulator's parameters, scaled back)."""
    scale = float(summary["link_time_scale"])  # mission seconds per emulator second
    params = summary["link_params_in_force"][uav_id]
    out: dict[str, dict[str, float]] = {}
    for direction in ("up", "down"):
        p = params[direction]
        rate = p.get("rate_bps")
        out[direction] = {
            "delay_s": float(p["delay_s"]) * scale,
            "rate_bps": math.inf if rate is None else float(rate) / scale,
            "overhead_bytes": float(p.get("overhead_bytes", 0)),
        }
    return out


def _air_s(link: dict[str, float], frame_bytes: float) -> float:
    return (frame_bytes + link["overhead_bytes"]) * 8.0 / link["rate_bps"]


def lower_bound_s(record: dict[str, Any], link: dict[str, dict[str, float]]) -> float | None:
    """The protocol's best case for one upload record on ``link`` (see the module docstring);
    ``None`` for an operation without one here (partial writes, retirements)."""
    up, down = link["up"], link["down"]
    f = FRAME_BYTES
    if record["operation"] in _STANDARD_OPERATIONS:
        n = int(record["items"])
        return ((n + 1) * (up["delay_s"] + down["delay_s"])
                + n * (_air_s(up, f["item"]) + _air_s(down, f["request"]))
                + _air_s(up, f["count"]) + _air_s(down, f["ack"]))
    if record["operation"] in _COMPACT_OPERATIONS and record.get("chunks"):
        chunks = int(record["chunks"])
        frames = max(1, int(record["frames_sent"]))
        chunk_bytes = float(record["bytes_sent"]) / frames  # each frame is a chunk or a query
        return (chunks * _air_s(up, chunk_bytes) + up["delay_s"] + _air_s(down, f["chunk_ack"])
                + down["delay_s"])
    return None


def point_rows(point: SweepPoint, summary: dict[str, Any]) -> tuple[dict[str, Any], list[dict[str, Any]]]:
    """The point's table row and its uploads (one dict each) from its run's summary."""
    row: dict[str, Any] = {"point": point.label, "profile": point.profile, **point.overrides}
    if "error" in summary:
        return row | {"mission_complete": False, "error": summary["error"]}, []
    nodes = summary.get("nodes", {})
    total = sum(n["data_bits"] for n in nodes.values())
    delivered = sum(n["delivered_bits"] for n in nodes.values())
    started = {
        r["plan_id"]: r["started_s"] for r in summary.get("replans", []) if r.get("plan_id") is not None
    }
    uploads: list[dict[str, Any]] = []
    for rec in summary.get("uplinks", []):
        if rec["operation"] in ("retire", "unchanged"):
            continue
        ok = rec["result"] == "success"
        bound = lower_bound_s(rec, _mission_link(summary, rec["uav_id"])) if ok else None
        plan_started = started.get(rec["plan_id"])
        uploads.append({
            "point": point.label,
            "uav_id": rec["uav_id"],
            "plan_id": rec["plan_id"],
            "operation": rec["operation"],
            "result": rec["result"],
            "items": rec["items"],
            "chunks": rec.get("chunks", 0),
            "frames_sent": rec["frames_sent"],
            "bytes_sent": rec.get("bytes_sent", 0),
            "retransmissions": rec["retransmissions"],
            "uplink_s": rec["finished_s"] - rec["started_s"],
            "transfer_s": rec.get("transfer_s"),
            "lower_bound_s": bound,
            "plan_age_s": None if plan_started is None or not ok else rec["finished_s"] - plan_started,
        })
    good = [u for u in uploads if u["result"] == "success"]
    ratios = [u["transfer_s"] / u["lower_bound_s"] for u in good
              if u["transfer_s"] is not None and u["lower_bound_s"]]
    ages = [u["plan_age_s"] for u in good if u["plan_age_s"] is not None]
    row.update({
        "mission_complete": bool(summary.get("mission_complete")),
        "end_reason": summary.get("end_reason", ""),
        "mission_time_s": summary.get("mission_time_s"),
        "data_delivered_fraction": round(delivered / total, 3) if total else None,
        "uploads": len(good),
        "uploads_failed": len(uploads) - len(good),
        "paths": ",".join(sorted({u["operation"] for u in good})),
        "frames_sent": sum(u["frames_sent"] for u in good),
        "bytes_sent": sum(u["bytes_sent"] for u in good),
        "transfer_median_s": _median([u["transfer_s"] for u in good]),
        "lower_bound_median_s": _median([u["lower_bound_s"] for u in good]),
        "transfer_over_bound_median": _median(ratios),
        "uplink_median_s": _median([u["uplink_s"] for u in good]),
        "plan_age_median_s": _median(ages),
        "plan_age_max_s": max(ages) if ages else None,
        "wall_s": round(float(summary.get("sweep_wall_s", summary.get("wall_s", 0.0))), 1),
    })
    return row, uploads


def _median(values: Sequence[float | None]) -> float | None:
    present = [float(v) for v in values if v is not None]
    return round(statistics.median(present), 3) if present else None


def run_sweep(scenario_path: Path, settings: SweepSettings,
              on_point: Callable[[dict[str, Any]], None] | None = None) -> list[dict[str, Any]]:
    """Fly every point in turn and write the table, the uploads and the plots (module docstring)."""
    load_scenario(scenario_path)
    settings.out_dir.mkdir(parents=True, exist_ok=True)
    rows: list[dict[str, Any]] = []
    uploads: list[dict[str, Any]] = []
    for point in settings.points:
        row, ups = point_rows(point, fly_point(scenario_path, point, settings))
        rows.append(row)
        uploads.extend(ups)
        write_results(settings, scenario_path, rows, uploads)
        if on_point is not None:
            on_point(row)
    plot_sweep(rows, uploads, settings.out_dir / "link_sweep.png")
    return rows


def write_results(settings: SweepSettings, scenario_path: Path, rows: list[dict[str, Any]],
                  uploads: list[dict[str, Any]]) -> None:
    out = settings.out_dir
    meta = {"scenario": str(scenario_path), "real_time_factor": settings.real_time_factor,
            "until_s": settings.until_s, "points": [asdict(p) | {"label": p.label} for p in settings.points]}
    (out / "link_sweep.json").write_text(json.dumps({"sweep": meta, "rows": rows, "uploads": uploads},
                                                    indent=2) + "\n")
    keys: list[str] = []
    for row in rows:
        keys += [k for k in row if k not in keys]
    with (out / "link_sweep.csv").open("w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=keys)
        writer.writeheader()
        writer.writerows(rows)


def plot_sweep(rows: list[dict[str, Any]], uploads: list[dict[str, Any]], path: Path) -> None:
    """Four panels per point: data delivered (mission success hatched), completion time, plan
    age at the vehicle, and each transfer against its lower bound (log-log, y = x drawn)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    labels = [r["point"] for r in rows]
    x = list(range(len(rows)))
    fig, axes = plt.subplots(2, 2, figsize=(12, 8))
    ax = axes[0][0]
    delivered = [r.get("data_delivered_fraction") or 0.0 for r in rows]
    bars = ax.bar(x, delivered, color=["tab:green" if r.get("mission_complete") else "tab:red" for r in rows])
    for bar, r in zip(bars, rows, strict=True):
        ax.text(bar.get_x() + bar.get_width() / 2, bar.get_height() + 0.02,
                "complete" if r.get("mission_complete") else "not complete", ha="center", fontsize=7)
    ax.set(ylabel="data delivered (fraction)", ylim=(0, 1.15), title="mission success")
    ax = axes[0][1]
    ax.bar(x, [r.get("mission_time_s") or 0.0 for r in rows], color="tab:blue")
    ax.set(ylabel="mission time (s)", title="completion time (end of run if not complete)")
    ax = axes[1][0]
    for k, label in enumerate(labels):
        ages = [u["plan_age_s"] for u in uploads if u["point"] == label and u["plan_age_s"] is not None]
        ax.scatter([k] * len(ages), ages, color="tab:purple", alpha=0.7)
    ax.set(ylabel="plan age at the vehicle (s)", title="from planning start to confirmed upload")
    for a in (axes[0][0], axes[0][1], axes[1][0]):
        a.set_xticks(x, labels, rotation=30, ha="right", fontsize=8)
    ax = axes[1][1]
    pairs = [(u["lower_bound_s"], u["transfer_s"], u["point"]) for u in uploads
             if u["lower_bound_s"] and u["transfer_s"]]
    for label in labels:
        pts = [(b, t) for b, t, p in pairs if p == label]
        if pts:
            ax.scatter([b for b, _ in pts], [t for _, t in pts], label=label, alpha=0.8)
    if pairs:
        lo = min(min(b, t) for b, t, _ in pairs) * 0.8
        hi = max(max(b, t) for b, t, _ in pairs) * 1.25
        ax.plot([lo, hi], [lo, hi], color="black", linewidth=0.8, label="= bound")
        ax.set(xscale="log", yscale="log")
        ax.legend(fontsize=7)
    ax.set(xlabel="protocol lower bound (s)", ylabel="transfer time (s)", title="uplink transfer vs bound")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
