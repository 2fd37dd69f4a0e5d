"""What the ground station must not forget across a crash, kept in the run folder.

``station/state.json`` holds the planner's and the uplinks' memory: which plans were adopted
(each one in ``plans/plan-<k>.json``) and which is current, the nodes left out of reach, who
collected which node, every replan and upload record (so counters and plan ids go on), and
per UAV the last mission the vehicle confirmed holding: the plan it came from, its length and
CRC-32. The fleet's positions, batteries and modes come fresh from telemetry after a
restart; each UAV's last fix is kept only for a vehicle that stays silent then. The data
ledger keeps itself (``ledger.jsonl``, :mod:`ground_station.ledger`).

Every write is atomic: the JSON goes to a temporary file in the same folder, is forced to
disk, and replaces the old file by ``os.replace``, whose directory entry is forced to disk
too. A crash at any moment leaves either the old state or the new one, never a torn file.
Plans are written before the state that names them.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

from pydantic import TypeAdapter, ValidationError

from ground_station.agent.common import CommonAgent
from ground_station.agent.planner import ReplanRecord
from ground_station.agent.uplink import UplinkRecord
from protocol.errors import InputError
from protocol.fleet import UavState
from protocol.mission import mission_crc32
from protocol.plan import Plan, plan_from_json, plan_to_json

STATE_FILE = Path("station") / "state.json"
PLANS_DIR = Path("plans")


class StationStateError(InputError):
    """A state or plan file of the run folder cannot be read back; names the file and why."""


@dataclass(frozen=True, kw_only=True)
class HeldMission:
    """The last mission a vehicle confirmed holding: from which plan, its CRC-32 and length."""

    plan_id: int
    crc32: int
    items: int


@dataclass(frozen=True, kw_only=True)
class StationState:
    """See the module docstring."""

    plan_ids: tuple[int, ...] = ()
    current_plan_id: int | None = None
    abandoned: tuple[str, ...] = ()
    collected_by: dict[str, str] = field(default_factory=dict)
    missions: dict[str, HeldMission] = field(default_factory=dict)
    replans: tuple[ReplanRecord, ...] = ()
    uplinks: tuple[UplinkRecord, ...] = ()
    last_fixes: dict[str, UavState] = field(default_factory=dict, compare=False)
    """Each UAV's latest fix when the state was saved: only for a vehicle that stays silent
    after a restart (the others report afresh); not a change worth a save by itself."""


_STATE_ADAPTER: TypeAdapter[StationState] = TypeAdapter(StationState)


def plan_path(run_dir: Path, plan_id: int) -> Path:
    return run_dir / PLANS_DIR / f"plan-{plan_id}.json"


def write_atomic(path: Path, data: bytes) -> None:
    """Replace ``path`` by ``data`` so that a crash leaves the old or the new content whole."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp")
    with open(tmp, "wb") as f:
        f.write(data)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)
    directory = os.open(path.parent, os.O_RDONLY)
    try:
        os.fsync(directory)
    finally:
        os.close(directory)


def capture(agent: CommonAgent) -> StationState:
    """The agent's memory as it stands (see the module docstring)."""
    planner = agent.planner
    plans = {p.plan_id: p for p in planner.plans}
    missions: dict[str, HeldMission] = {}
    for uav_id, uplink in agent.uplinks.items():
        confirmed = [
            r for r in uplink.records if r.result == "success" and r.operation not in ("retire", "unchanged")
        ]
        if not confirmed:
            continue
        last = confirmed[-1]
        items = uplink.missions.get(last.plan_id)
        if items is not None:
            missions[uav_id] = HeldMission(plan_id=last.plan_id, crc32=mission_crc32(items), items=len(items))
    return StationState(
        plan_ids=tuple(plans),
        current_plan_id=None if planner.current is None else planner.current.plan_id,
        abandoned=planner.abandoned,
        collected_by=dict(agent.fleet.collected_by),
        missions=missions,
        replans=tuple(planner.records),
        uplinks=tuple(r for u in agent.uplinks.values() for r in u.records),
        last_fixes={u: v.state for u, v in agent.fleet.uavs.items() if v.state is not None},
    )


def save(run_dir: Path, plans: Sequence[Plan], state: StationState, previous: StationState | None) -> None:
    """Write the plans that ``previous`` (the last state saved, if any) did not name, then the state."""
    saved = set() if previous is None else set(previous.plan_ids)
    for plan in plans:
        if plan.plan_id not in saved:
            write_atomic(plan_path(run_dir, plan.plan_id), plan_to_json(plan))
    write_atomic(run_dir / STATE_FILE, _STATE_ADAPTER.dump_json(state, indent=1))


def load(run_dir: Path) -> tuple[StationState, dict[int, Plan]] | None:
    """The state and its plans, or ``None`` if the station never saved any; a file that does
    not read back is a :class:`StationStateError` naming it (never a silent fresh start)."""
    path = run_dir / STATE_FILE
    if not path.exists():
        return None
    try:
        state = _STATE_ADAPTER.validate_json(path.read_bytes())
    except ValidationError as exc:
        first = exc.errors()[0]
        where = ".".join(str(p) for p in first["loc"]) or "(file)"
        raise StationStateError(str(path), where, first["msg"]) from None
    plans: dict[int, Plan] = {}
    for plan_id in state.plan_ids:
        p = plan_path(run_dir, plan_id)
        try:
            plans[plan_id] = plan_from_json(p.read_bytes())
        except OSError as exc:
            raise StationStateError(str(p), "(file)", f"plan {plan_id} named by {path}: {exc}") from None
        except ValidationError as exc:
            raise StationStateError(str(p), "(file)", f"not a plan: {exc.errors()[0]['msg']}") from None
    if state.current_plan_id is not None and state.current_plan_id not in plans:
        raise StationStateError(str(path), "current_plan_id", f"{state.current_plan_id} is not in plan_ids")
    return state, plans
