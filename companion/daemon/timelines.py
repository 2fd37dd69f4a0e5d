"""Timeline names and predicates of the UAV agent, and the State token <-> telemetry mapping.

One agent per UAV, so timeline names need no UAV prefix (the agent name carries it on the bus).
"""

from __future__ import annotations

from dataclasses import dataclass

from protocol.trex import Interval, ParamValue, Token

STATE = "state"  # owner: navigator; obs State
CONTROL = "control"  # owner: navigator; goals Control / Release; obs Offboard / Autopilot
PLAN = "plan"  # owner: plan reactor; obs Plan / NoPlan
NAV = "nav"  # owner: MPC reactor; goals At / Going (the plan); obs At / Going (progress)
RESOURCES = "resources"  # owner: resource reactor; obs Resources
DATA = "data"  # owner: data reactor; obs HasData

P_STATE = "State"
P_CONTROL = "Control"
P_RELEASE = "Release"
P_OFFBOARD = "Offboard"
P_AUTOPILOT = "Autopilot"
P_PLAN = "Plan"
P_NO_PLAN = "NoPlan"
P_RESOURCES = "Resources"
P_HAS_DATA = "HasData"

Vec3 = tuple[float, float, float]


def observation(timeline: str, predicate: str, t_s: float, **params: ParamValue) -> Token:
    """A token that starts at ``t_s`` and lasts until replaced."""
    return Token(
        timeline=timeline,
        predicate=predicate,
        start=Interval.singleton(t_s),
        end=Interval.from_s(t_s),
        params=params,
    )


@dataclass(frozen=True, kw_only=True)
class VehicleState:
    """What the navigator knows of the vehicle at ``t_s`` (mission time of the latest telemetry).

    ``pos_ned_m`` / ``vel_ned_m_s`` are ground-referenced in the scenario's tangent plane;
    ``propulsion_used_j`` / ``transceiver_used_j`` are the batteries' consumed energy.
    ``mode`` is the autopilot's custom mode (ArduPlane numbering), ``None`` before a heartbeat;
    ``armed`` its heartbeat's armed flag (a disarmed vehicle has been recovered: it flies no more).
    """

    t_s: float
    pos_ned_m: Vec3
    vel_ned_m_s: Vec3
    roll_rad: float
    pitch_rad: float
    yaw_rad: float
    rates_frd_rad_s: Vec3
    airspeed_m_s: float
    propulsion_used_j: float | None
    transceiver_used_j: float | None
    mode: int | None
    mission_seq: int
    mission_total: int
    armed: bool = True

    def to_token(self) -> Token:
        return observation(
            STATE,
            P_STATE,
            self.t_s,
            pos_ned_m=self.pos_ned_m,
            vel_ned_m_s=self.vel_ned_m_s,
            roll_rad=self.roll_rad,
            pitch_rad=self.pitch_rad,
            yaw_rad=self.yaw_rad,
            rates_frd_rad_s=self.rates_frd_rad_s,
            airspeed_m_s=self.airspeed_m_s,
            propulsion_used_j=self.propulsion_used_j,
            transceiver_used_j=self.transceiver_used_j,
            mode=self.mode,
            mission_seq=self.mission_seq,
            mission_total=self.mission_total,
            armed=self.armed,
        )

    @classmethod
    def from_token(cls, token: Token) -> VehicleState:
        p = token.params
        mode = p.get("mode")
        return cls(
            t_s=token.start.earliest_s,
            pos_ned_m=vec3(p["pos_ned_m"]),
            vel_ned_m_s=vec3(p["vel_ned_m_s"]),
            roll_rad=num(p["roll_rad"]),
            pitch_rad=num(p["pitch_rad"]),
            yaw_rad=num(p["yaw_rad"]),
            rates_frd_rad_s=vec3(p["rates_frd_rad_s"]),
            airspeed_m_s=num(p["airspeed_m_s"]),
            propulsion_used_j=opt_num(p.get("propulsion_used_j")),
            transceiver_used_j=opt_num(p.get("transceiver_used_j")),
            mode=None if mode is None else int(num(mode)),
            mission_seq=int(num(p["mission_seq"])),
            mission_total=int(num(p["mission_total"])),
            armed=p.get("armed") is not False,
        )

    def pos_at(self, t_s: float) -> Vec3:
        """Position extrapolated with the ground velocity to ``t_s`` (telemetry is older than a tick)."""
        dt = max(0.0, t_s - self.t_s)
        return (
            self.pos_ned_m[0] + self.vel_ned_m_s[0] * dt,
            self.pos_ned_m[1] + self.vel_ned_m_s[1] * dt,
            self.pos_ned_m[2] + self.vel_ned_m_s[2] * dt,
        )



def num(value: ParamValue) -> float:
    """A numeric token parameter as float (TypeError names the value otherwise)."""
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise TypeError(f"expected a number, got {value!r}")
    return float(value)


def opt_num(value: ParamValue) -> float | None:
    return None if value is None else num(value)


def vec3(value: ParamValue) -> Vec3:
    """A 3-vector token parameter."""
    if not (isinstance(value, tuple) and len(value) == 3):
        raise TypeError(f"expected a 3-vector, got {value!r}")
    return (num(value[0]), num(value[1]), num(value[2]))
