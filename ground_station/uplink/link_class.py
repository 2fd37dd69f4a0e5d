"""What the ground station assumes of each link a scenario may name, and how it uses it.

A ground station is configured for the radio it has: it does not measure the modem's rate
or its message limit, it knows them. :data:`LINK_CLASSES` holds those figures per scenario
link profile (they match the profiles of ``ampe-link``, which the ground station does not
import) and what follows from them:

* **how plans go up**: an Iridium-class link (seconds of latency, a 270-byte message limit)
  cannot carry the standard mission protocol, which needs a round trip per item; the MAVLink
  high-latency guide (https://mavlink.io/en/services/high_latency.html) says ground stations
  should not use the mission protocol on such a link. There the compact transfer to the
  companion (:class:`~ground_station.uplink.compact.CompactPlanUplink`) is used, paced at the
  link's rate; elsewhere the standard protocol with RTT-scaled timers;
* **how much telemetry it carries**: the same guide asks for just the most important
  telemetry at a low rate. The vehicle streams its default rates (a position at 4 Hz,
  attitude at 10 Hz), several times what 2.4 kbit/s can carry, so on a high-latency link
  the ground station sets the rates of its own link with SET_MESSAGE_INTERVAL
  (:attr:`LinkClass.stream_intervals_s`; the vehicle keeps one schedule per link): a position
  every 2 s, mode and mission progress every 5 s, batteries every 10 s, the rest off. That is
  about a third of the downlink, leaving the rest for plan acknowledgements and the
  companion's reports. On a radio-class link the ground station asks for what it uses at the
  rates a ground station over a telemetry radio asks for: the position at the vehicle's 4 Hz
  (the planner's fixes), attitude at 2 Hz and the flight display at 1 Hz (the operator's
  view and the tlog), the local position off (the global one carries it); about half the
  vehicle's default stream, which each frame through the link emulator and the ground
  station's MAVLink parser costs CPU for in a simulated run.

Times and rates here are in mission seconds (what the link is in the scenario);
:func:`compact_settings` puts them on the protocol clock of a run faster than real time.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from types import MappingProxyType

from pymavlink.dialects.v20 import common as mavlink

from ground_station.uplink.compact import CompactUplinkSettings
from ground_station.uplink.rtt import RtoSettings

STREAM_OFF_S = -1.0
"""A stream interval that turns the stream off (SET_MESSAGE_INTERVAL's -1)."""

_HIGH_LATENCY_STREAMS_S: Mapping[int, float] = MappingProxyType(
    {
        mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: 2.0,
        mavlink.MAVLINK_MSG_ID_HEARTBEAT: 5.0,
        mavlink.MAVLINK_MSG_ID_MISSION_CURRENT: 5.0,
        mavlink.MAVLINK_MSG_ID_BATTERY_STATUS: 10.0,
        mavlink.MAVLINK_MSG_ID_SYS_STATUS: STREAM_OFF_S,
        mavlink.MAVLINK_MSG_ID_ATTITUDE: STREAM_OFF_S,
        mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED: STREAM_OFF_S,
        mavlink.MAVLINK_MSG_ID_VFR_HUD: STREAM_OFF_S,
        mavlink.MAVLINK_MSG_ID_HOME_POSITION: STREAM_OFF_S,
        mavlink.MAVLINK_MSG_ID_GPS_RAW_INT: STREAM_OFF_S,
        mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: STREAM_OFF_S,
        mavlink.MAVLINK_MSG_ID_NAV_CONTROLLER_OUTPUT: STREAM_OFF_S,
    }
)


@dataclass(frozen=True, kw_only=True)
class LinkClass:
    """The ground station's figures for one link profile (mission seconds, each direction).

    ``rate_bps`` and ``frame_overhead_bytes`` give a frame's air time; ``min_one_way_s`` is
    the shortest one-way delay (propagation, no jitter). ``high_latency`` selects the compact
    plan uplink; ``stream_intervals_s`` are the telemetry rates the ground station sets on the
    link (message id -> interval, :data:`STREAM_OFF_S` = off; a message not in it, or an empty
    mapping, keeps the vehicle's default). ``uplink_lead_s`` is how far
    ahead a mission must start to be on the vehicle before the UAV gets there: the uplink drops
    the waypoints due sooner (a compact plan reaches an Iridium companion 5-20 s after it is sent).
    """

    profile: str
    high_latency: bool
    rate_bps: float
    frame_overhead_bytes: int
    min_one_way_s: float
    uplink_lead_s: float = 5.0
    stream_intervals_s: Mapping[int, float] = field(default_factory=dict)

    def air_time_s(self, frame_bytes: int) -> float:
        """Serialisation time of one frame of ``frame_bytes``."""
        return (frame_bytes + self.frame_overhead_bytes) * 8.0 / self.rate_bps


_RADIO_STREAMS_S: Mapping[int, float] = MappingProxyType(
    {
        mavlink.MAVLINK_MSG_ID_ATTITUDE: 0.5,
        mavlink.MAVLINK_MSG_ID_VFR_HUD: 1.0,
        mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED: STREAM_OFF_S,
    }
)
"""Changes to the vehicle's default streams on a radio-class link (the rest keep their rates)."""


LINK_CLASSES: Mapping[str, LinkClass] = MappingProxyType(
    {
        "iridium_sbd": LinkClass(
            profile="iridium_sbd",
            high_latency=True,
            rate_bps=2400.0,
            frame_overhead_bytes=40,
            min_one_way_s=1.5,
            uplink_lead_s=20.0,
            stream_intervals_s=_HIGH_LATENCY_STREAMS_S,
        ),
        "rfd900": LinkClass(
            profile="rfd900",
            high_latency=False,
            rate_bps=64_000.0,
            frame_overhead_bytes=12,
            min_one_way_s=0.02,
            stream_intervals_s=_RADIO_STREAMS_S,
        ),
        "wifi": LinkClass(
            profile="wifi",
            high_latency=False,
            rate_bps=20e6,
            frame_overhead_bytes=60,
            min_one_way_s=0.001,
        ),
    }
)


def link_class(profile: str) -> LinkClass:
    """The class of a scenario link profile; ``ValueError`` naming the known ones."""
    found = LINK_CLASSES.get(profile)
    if found is None:
        raise ValueError(f"unknown link profile {profile!r}; known: {', '.join(LINK_CLASSES)}")
    return found


def compact_settings(
    link: LinkClass, *, time_scale: float = 1.0, acceptance_radius_m: float = 30.0
) -> CompactUplinkSettings:
    """The compact uplink's settings for ``link``, on a protocol clock that runs ``time_scale``
    mission seconds per second (a run at 10x real time keeps the protocol on the wall clock,
    where the link is 10 times faster): pacing at the link's rate, a first RTT guess of two
    one-way delays plus the mean jitter (12 s on Iridium SBD), timers bounded at 1..120 s and
    10 s for the companion to install the plan, all in mission seconds.

    ``acceptance_radius_m`` must be the companion's (its ``--acceptance-radius-m``, 30 m by
    default), so that both ends expand the plan into the same mission items."""
    if not time_scale > 0.0:
        raise ValueError(f"time_scale: must be > 0, got {time_scale}")
    return CompactUplinkSettings(
        rto=RtoSettings(initial_rtt_s=12.0 / time_scale, floor_s=1.0 / time_scale, max_s=120.0 / time_scale),
        link_rate_bps=link.rate_bps * time_scale,
        frame_overhead_bytes=link.frame_overhead_bytes,
        install_timeout_s=10.0 / time_scale,
        acceptance_radius_m=acceptance_radius_m,
    )
