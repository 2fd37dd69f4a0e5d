"""The companion's onboard flight log: one JSON line per NMPC step, the states it fed back on
and the inputs it applied, with the limits and trim they are judged against.

The ground station's link carries only the telemetry a low-bandwidth link can afford (no
control-surface outputs, no solver times), so the companion records what the thesis plots
(fig. 8.2-8.8: states and controls against trim and the MPC's constraints; fig. 9.17: the
MPC's computation time per step) where it flies, and the run's report reads it afterwards.

The first line is the header: ``{"kind": "header", "uav", "formulation", "dt_s", "inputs":
[channel, ...], "states": [channel, ...]}``, a channel being ``{"name", "lo", "hi", "trim"}``
(``null`` where there is none; ``lo``/``hi`` are the formulation's hard bounds for inputs and
its soft bounds for states). Each later line is a step: ``{"t_s", "states": [...], "inputs":
[...], "feedback_ms", "prepare_ms"}`` with the values in the header's channel order.

A companion that starts again (after a crash, resuming its plan) appends to the same file,
with a header of its own: the log reads back as one, as long as the NMPC is the same.
"""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Any

import numpy as np
from numpy.typing import NDArray

from protocol.errors import InputError

FloatArray = NDArray[np.float64]


@dataclass(frozen=True, kw_only=True)
class Channel:
    """One logged quantity (its name carries its unit), its bounds and trim value if any."""

    name: str
    lo: float | None = None
    hi: float | None = None
    trim: float | None = None


@dataclass(frozen=True, kw_only=True)
class FlightLog:
    """A flight log as read back: the header's channels and one row per step."""

    uav_id: str
    formulation: str
    dt_s: float
    inputs: tuple[Channel, ...]
    states: tuple[Channel, ...]
    t_s: FloatArray  # (steps,)
    state_values: FloatArray  # (steps, len(states))
    input_values: FloatArray  # (steps, len(inputs))
    feedback_ms: FloatArray  # (steps,)
    prepare_ms: FloatArray  # (steps,); NaN before the first preparation was measured

    def state(self, name: str) -> tuple[Channel, FloatArray]:
        """The logged state ``name``'s channel and its values over the steps."""
        k = [c.name for c in self.states].index(name)
        return self.states[k], self.state_values[:, k]


class FlightLogWriter:
    """Appends steps to a flight log; each line is flushed, so a killed companion loses none."""

    def __init__(self, path: Path, *, uav_id: str, formulation: str, dt_s: float,
                 inputs: Sequence[Channel], states: Sequence[Channel]) -> None:
        path.parent.mkdir(parents=True, exist_ok=True)
        self.path = path
        self._n_inputs, self._n_states = len(inputs), len(states)
        self._file: IO[str] = path.open("a", encoding="utf-8")
        if self._file.tell() > 0:
            self._file.write("\n")  # ends a line a kill cut short (the reader skips blank lines)
        self._write({"kind": "header", "uav": uav_id, "formulation": formulation, "dt_s": dt_s,
                     "inputs": [_channel_json(c) for c in inputs],
                     "states": [_channel_json(c) for c in states]})

    def record(self, t_s: float, states: Sequence[float], inputs: Sequence[float], *,
               feedback_s: float, prepare_s: float | None) -> None:
        """One NMPC step: values in the header's channel order; times in seconds."""
        if len(states) != self._n_states or len(inputs) != self._n_inputs:
            raise ValueError(f"a step of {len(states)} states and {len(inputs)} inputs; the header "
                             f"has {self._n_states} and {self._n_inputs}")
        self._write({"t_s": t_s, "states": [_finite_or_none(v) for v in states],
                     "inputs": [_finite_or_none(v) for v in inputs], "feedback_ms": 1e3 * feedback_s,
                     "prepare_ms": None if prepare_s is None else 1e3 * prepare_s})

    def close(self) -> None:
        self._file.close()

    def _write(self, obj: dict[str, Any]) -> None:
        self._file.write(json.dumps(obj, allow_nan=False) + "\n")
        self._file.flush()


def read_flight_log(path: Path) -> FlightLog:
    """The log at ``path``; :class:`InputError` naming the line and field of anything malformed.
    A last line cut short (the companion killed while writing it) is left out."""
    try:
        lines = path.read_text(encoding="utf-8").splitlines()
    except OSError as exc:
        raise InputError(str(path), "", f"cannot read: {exc.strerror or exc}") from exc
    if not lines:
        raise InputError(str(path), "", "empty: no header line")
    header = _json_line(path, lines[0], 1)
    if header.get("kind") != "header":
        raise InputError(str(path), "line 1.kind", "the first line must be the header")
    inputs = _channels(path, header, "inputs", 1)
    states = _channels(path, header, "states", 1)
    rows = []
    for k, line in enumerate(lines[1:], start=2):
        if not line.strip():
            continue  # where a restart's header began a fresh line
        try:
            row = json.loads(line)
        except json.JSONDecodeError as exc:
            if _cut_short(lines, k):
                continue  # the companion was killed while writing it
            raise InputError(str(path), f"line {k}", f"not JSON: {exc.msg}") from exc
        if isinstance(row, dict) and row.get("kind") == "header":  # the companion started again
            if (_channels(path, row, "inputs", k), _channels(path, row, "states", k)) != (inputs, states):
                raise InputError(str(path), f"line {k}", "a restart's header with other channels")
            continue
        rows.append(_row(path, row, k, len(states), len(inputs)))
    return FlightLog(
        uav_id=str(header.get("uav", "")), formulation=str(header.get("formulation", "")),
        dt_s=_number(path, header, "dt_s", "line 1"), inputs=inputs, states=states,
        t_s=np.array([r[0] for r in rows], dtype=float),
        state_values=np.array([r[1] for r in rows], dtype=float).reshape(len(rows), len(states)),
        input_values=np.array([r[2] for r in rows], dtype=float).reshape(len(rows), len(inputs)),
        feedback_ms=np.array([r[3] for r in rows], dtype=float),
        prepare_ms=np.array([r[4] for r in rows], dtype=float),
    )


def _cut_short(lines: Sequence[str], k: int) -> bool:
    """Whether line ``k`` (1-based), not JSON, is one a kill cut short: the last line with text,
    or the last before a restart's header."""
    rest = [line for line in lines[k:] if line.strip()]
    return not rest or _is_header(rest[0])


def _is_header(line: str) -> bool:
    try:
        obj = json.loads(line)
    except json.JSONDecodeError:
        return False
    return isinstance(obj, dict) and obj.get("kind") == "header"


def _channel_json(c: Channel) -> dict[str, Any]:
    return {"name": c.name, "lo": c.lo, "hi": c.hi, "trim": c.trim}


def _finite_or_none(value: float) -> float | None:
    return float(value) if math.isfinite(value) else None


def _json_line(path: Path, line: str, k: int) -> dict[str, Any]:
    try:
        obj = json.loads(line)
    except json.JSONDecodeError as exc:
        raise InputError(str(path), f"line {k}", f"not JSON: {exc.msg}") from exc
    if not isinstance(obj, dict):
        raise InputError(str(path), f"line {k}", "expected a JSON object")
    return obj


def _number(path: Path, obj: dict[str, Any], key: str, where: str, *, optional: bool = False) -> float:
    value = obj.get(key)
    if value is None and optional:
        return math.nan
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise InputError(str(path), f"{where}.{key}", f"expected a number, got {value!r}")
    return float(value)


def _channels(path: Path, header: dict[str, Any], key: str, k: int) -> tuple[Channel, ...]:
    raw = header.get(key)
    if not isinstance(raw, list):
        raise InputError(str(path), f"line {k}.{key}", "expected a list of channels")
    out = []
    for i, c in enumerate(raw):
        where = f"line {k}.{key}[{i}]"
        if not isinstance(c, dict) or not isinstance(c.get("name"), str):
            raise InputError(str(path), where, "expected a channel with a name")
        bounds = [None if c.get(b) is None else _number(path, c, b, where) for b in ("lo", "hi", "trim")]
        out.append(Channel(name=c["name"], lo=bounds[0], hi=bounds[1], trim=bounds[2]))
    return tuple(out)


def _row(path: Path, row: Any, k: int, n_states: int,
         n_inputs: int) -> tuple[float, list[float], list[float], float, float]:
    where = f"line {k}"
    if not isinstance(row, dict):
        raise InputError(str(path), where, "expected a JSON object")
    values = []
    for key, n in (("states", n_states), ("inputs", n_inputs)):
        raw = row.get(key)
        if not isinstance(raw, list) or len(raw) != n:
            raise InputError(str(path), f"{where}.{key}", f"expected a list of {n} values (the header's)")
        if any(v is not None and (isinstance(v, bool) or not isinstance(v, int | float)) for v in raw):
            raise InputError(str(path), f"{where}.{key}", "expected numbers or null")
        values.append([math.nan if v is None else float(v) for v in raw])
    return (_number(path, row, "t_s", where), values[0], values[1], _number(path, row, "feedback_ms", where),
            _number(path, row, "prepare_ms", where, optional=True))
