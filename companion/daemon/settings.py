"""The daemon's one settings model, from a TOML file, ``AMPE_*`` environment variables and flags.

Sources, highest priority first: command-line flags, environment variables
(``AMPE_UAV=uav2``, ``AMPE_STATE_DIR=...``), the ``--config`` TOML file (keys as the field
names, e.g. ``setpoint_rate_hz = 40.0``), the defaults below. Bad values raise
:class:`~protocol.errors.InputError` naming where the value came from, the field and why.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Literal

from pydantic import Field, field_validator
from pydantic_settings import BaseSettings, PydanticBaseSettingsSource, SettingsConfigDict

from companion.daemon.link import EndpointAddress
from protocol.settings import ZenohAccessSettings, load_layered_settings

ENV_PREFIX = "AMPE_"


class CompanionSettings(ZenohAccessSettings, BaseSettings):
    """Everything ``ampe-companion run`` needs; see ``ampe-companion run --help`` for each field.

    The ``zenoh_tls_*`` / ``zenoh_user`` fields (:class:`~protocol.settings.ZenohAccessSettings`)
    secure the zenoh session when its router is on another host."""

    model_config = SettingsConfigDict(env_prefix=ENV_PREFIX, extra="forbid", frozen=True)

    scenario: Path = Field(description="scenario TOML file (frame, UAV, nodes, NMPC choice)")
    uav: str = Field(description="this UAV's id in the scenario")
    autopilot: str = Field("udp:127.0.0.1:14560",
                           description="autopilot link: udp:HOST:PORT or udpin:HOST:PORT")
    ground: str | None = Field(None, description="own ground-station link (udpin:HOST:PORT or "
                                                 "udp:HOST:PORT); default: through the autopilot's routing")
    ground_signing_key: Path | None = Field(None, description="MAVLink 2 signing key file (mode 0600) of "
                                                              "the ground link; unsigned frames are refused")
    ground_signing_link_id: int = Field(3, ge=0, le=255, description="signing link id of the ground link")
    zenoh: str | None = Field(None, description="zenoh endpoint to connect to (tcp/127.0.0.1:7447): "
                                                "the radio (data reactor) and the lock-step clock")
    state_dir: Path | None = Field(None, description="directory for the plan and custody state (resume)")
    status_file: Path | None = Field(None, description="JSON file rewritten every second with counters")
    flight_log: Path | None = Field(None, description="JSON-lines file of every NMPC step: states, inputs, "
                                                      "their limits and trim, solve times")
    clock: Literal["wall", "lockstep"] = Field(
        "wall", description="wall: align with the autopilot's time; lockstep: simulation clock on zenoh")
    time_scale: float = Field(1.0, gt=0.0, le=100.0, description="mission seconds per wall second of "
                                                               "the autopilot (a faster-than-real-time sim)")
    system_id: int = Field(1, ge=1, le=255, description="MAVLink system id of the vehicle")
    setpoint_rate_hz: float = Field(40.0, ge=20.0, le=200.0, description="agent tick and setpoint rate")
    nmpc_max_failures: int = Field(5, ge=1, description="failed NMPC steps in a row before AUTO")
    nmpc_recover_steps: int = Field(10, ge=1, description="good NMPC steps in a row before GUIDED again")
    acceptance_radius_m: float = Field(30.0, gt=0.0, description="waypoint radius of expanded compact plans")
    codegen_cache_dir: Path | None = Field(None, description="where compiled NMPC code is cached")
    duration_s: float | None = Field(None, gt=0.0, description="stop after this many seconds (default never)")
    telemetry_timeout_s: float = Field(15.0, gt=0.0, description="wait this long for the autopilot at start")
    log_level: Literal["DEBUG", "INFO", "WARNING", "ERROR"] = Field("INFO", description="log level")

    @field_validator("autopilot", "ground")
    @classmethod
    def _endpoint(cls, value: str | None) -> str | None:
        if value is not None:
            EndpointAddress.parse(value)
        return value

    @classmethod
    def settings_customise_sources(cls, settings_cls: type[BaseSettings],
                                   init_settings: PydanticBaseSettingsSource,
                                   env_settings: PydanticBaseSettingsSource,
                                   dotenv_settings: PydanticBaseSettingsSource,
                                   file_secret_settings: PydanticBaseSettingsSource,
                                   ) -> tuple[PydanticBaseSettingsSource, ...]:
        return (init_settings, env_settings)


def load_settings(flags: dict[str, Any], config: Path | None = None) -> CompanionSettings:
    """Merge the sources (see the module docstring); :class:`InputError` on any bad value."""
    return load_layered_settings(CompanionSettings, flags, config, env_prefix=ENV_PREFIX)
