"""Typed vehicle parameters served over the MAVLink parameter protocol.

Each parameter has a MAVLink type (``MAV_PARAM_TYPE_INT32`` or ``MAV_PARAM_TYPE_REAL32``), a
default and a closed range. Values cross the wire C-cast into the float ``param_value`` (the
ArduPilot convention, announced by ``MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST``). A store
bound to a file writes every accepted change there, so a vehicle restarted within the same run
directory comes back with the values of its previous life.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path

MAV_PARAM_TYPE_INT32 = 6
MAV_PARAM_TYPE_REAL32 = 9
PARAM_ID_MAX_CHARS = 16  # the width of PARAM_VALUE.param_id


@dataclass(frozen=True, kw_only=True)
class ParamSpec:
    """One parameter: its wire name, MAVLink type, default, range and meaning."""

    name: str
    mav_type: int
    default: float
    min_value: float
    max_value: float
    doc: str

    def __post_init__(self) -> None:
        if len(self.name) > PARAM_ID_MAX_CHARS:
            raise ValueError(f"parameter name {self.name!r} is longer than {PARAM_ID_MAX_CHARS} chars")
        if not self.min_value <= self.default <= self.max_value:
            raise ValueError(f"parameter {self.name}: default outside [{self.min_value}, {self.max_value}]")


def _i(name: str, default: int, lo: int, hi: int, doc: str) -> ParamSpec:
    return ParamSpec(
        name=name, mav_type=MAV_PARAM_TYPE_INT32, default=default, min_value=lo, max_value=hi, doc=doc
    )


def _f(name: str, default: float, lo: float, hi: float, doc: str) -> ParamSpec:
    return ParamSpec(
        name=name, mav_type=MAV_PARAM_TYPE_REAL32, default=default, min_value=lo, max_value=hi, doc=doc
    )


# The parameter table; its order is the PARAM_VALUE param_index order.
VEHICLE_PARAMS: tuple[ParamSpec, ...] = (
    _i(
        "AMPE_MIS_RTRY_MS",
        1500,
        50,
        600_000,
        "mission upload: re-request an item not received within this many ms (link clock)",
    ),
    _i(
        "AMPE_MIS_TOUT_MS",
        10_000,
        100,
        3_600_000,
        "mission upload: give up (ACK OPERATION_CANCELLED) after this many ms without progress",
    ),
    _i("AMPE_MIS_MAX", 700, 1, 65_000, "mission capacity in items; a larger MISSION_COUNT gets NO_SPACE"),
    _i(
        "AMPE_MIS_HOME0",
        0,
        0,
        1,
        "1: item 0 is home (ArduPilot/MAVProxy files) and AUTO starts at item 1; 0: every item is flown",
    ),
    _f("AMPE_WP_RADIUS", 30.0, 1.0, 1000.0, "acceptance radius, m, for NAV_WAYPOINT items with param2 = 0"),
    _f("AMPE_LOIT_RAD", 80.0, 30.0, 2000.0, "loiter radius, m, for LOITER/RTL and loiter items with 0"),
    _f("AMPE_ARSPD_CRUIS", 19.0, 12.0, 30.0, "cruise airspeed, m/s (DO_CHANGE_SPEED -2 returns to it)"),
    _f("AMPE_ARSPD_MIN", 14.0, 10.0, 30.0, "lowest airspeed accepted from DO_CHANGE_SPEED, m/s"),
    _f("AMPE_ARSPD_MAX", 26.0, 12.0, 40.0, "highest airspeed accepted from DO_CHANGE_SPEED, m/s"),
    _f("AMPE_RTL_ALT", 100.0, 20.0, 1000.0, "RTL altitude above home, m"),
    _i(
        "AMPE_RTL_AUTOLND",
        0,
        0,
        1,
        "1: in RTL the vehicle is recovered once over home (on the ground, disarmed, drawing no "
        "energy; ArduPlane RTL_AUTOLAND)",
    ),
    _f(
        "AMPE_FS_OFB_TOUT",
        1.0,
        0.0,
        60.0,
        "GUIDED: offboard setpoints older than this many s (link clock) -> AUTO; 0 disables",
    ),
    _i("AMPE_FS_GCS_ACT", 1, 0, 1, "ground-station heartbeat lost: 0 continue, 1 RTL"),
    _f("AMPE_FS_GCS_TOUT", 5.0, 0.5, 600.0, "ground-station heartbeat lost after this many s (link clock)"),
    _i("AMPE_FS_BATT_ENA", 1, 0, 1, "battery below AMPE_FS_BATT_RES -> RTL"),
    _f("AMPE_FS_BATT_RES", 0.2, 0.0, 1.0, "propulsion battery reserve, fraction of capacity"),
    _i("AMPE_FS_AREA_ENA", 1, 0, 1, "leaving the scenario flight-area box -> RTL"),
    _f("AMPE_FS_AREA_MRG", 0.0, 0.0, 1000.0, "margin, m, added around the flight-area box"),
)


class ParamError(ValueError):
    """A PARAM_SET the store refuses: unknown name, wrong type, value out of range."""


class ParamStore:
    """Current values of a parameter table, optionally persisted to a JSON file.

    Parameters
    ----------
    specs:
        The table (names unique).
    path:
        JSON file holding ``{name: value}`` of the values that differ from the defaults; read
        at construction when it exists, rewritten on each accepted :meth:`set`.
    overrides:
        Start values that win over the defaults but not over the file (e.g. the scenario's
        battery reserve).
    """

    def __init__(
        self,
        specs: tuple[ParamSpec, ...] = VEHICLE_PARAMS,
        *,
        path: Path | None = None,
        overrides: dict[str, float] | None = None,
    ) -> None:
        self._specs = {s.name: s for s in specs}
        if len(self._specs) != len(specs):
            raise ValueError("duplicate parameter names")
        self._order = tuple(s.name for s in specs)
        self._path = path
        self._values = {s.name: float(s.default) for s in specs}
        for name, value in (overrides or {}).items():
            self._values[name] = self._checked(name, value)
        if path is not None and path.exists():
            try:
                stored = json.loads(path.read_text())
            except (OSError, json.JSONDecodeError) as error:
                raise ParamError(f"{path}: cannot read parameters: {error}") from error
            if not isinstance(stored, dict):
                raise ParamError(f"{path}: expected a JSON object of name -> value")
            for name, value in stored.items():
                if name in self._specs:
                    self._values[name] = self._checked(name, float(value))

    def _checked(self, name: str, value: float) -> float:
        spec = self._specs.get(name)
        if spec is None:
            raise ParamError(f"unknown parameter {name!r}")
        if not math.isfinite(value):
            raise ParamError(f"{name}: value must be finite")
        if spec.mav_type == MAV_PARAM_TYPE_INT32:
            value = float(round(value))
        if not spec.min_value <= value <= spec.max_value:
            raise ParamError(f"{name}: {value} outside [{spec.min_value}, {spec.max_value}]")
        return value

    @property
    def names(self) -> tuple[str, ...]:
        """Parameter names in index order."""
        return self._order

    def spec(self, name: str) -> ParamSpec:
        """The spec of ``name`` (KeyError if unknown)."""
        return self._specs[name]

    def index_of(self, name: str) -> int:
        """The ``param_index`` of ``name``, -1 if unknown."""
        return self._order.index(name) if name in self._specs else -1

    def get(self, name: str) -> float:
        """Current value (ints are whole floats)."""
        return self._values[name]

    def get_int(self, name: str) -> int:
        """Current value of an integer parameter."""
        return int(self._values[name])

    def set(self, name: str, value: float, *, mav_type: int | None = None) -> float:
        """Validate and store; returns the stored value. ``mav_type`` given must match the spec."""
        spec = self._specs.get(name)
        if spec is None:
            raise ParamError(f"unknown parameter {name!r}")
        if mav_type is not None and mav_type != spec.mav_type:
            raise ParamError(f"{name}: type {mav_type} sent, parameter is type {spec.mav_type}")
        stored = self._checked(name, value)
        self._values[name] = stored
        self._persist()
        return stored

    def _persist(self) -> None:
        if self._path is None:
            return
        changed = {n: v for n, v in self._values.items() if v != self._specs[n].default}
        tmp = self._path.with_suffix(".tmp")
        self._path.parent.mkdir(parents=True, exist_ok=True)
        tmp.write_text(json.dumps(changed, indent=1, sort_keys=True))
        tmp.replace(self._path)  # atomic: a crash never leaves half a file
