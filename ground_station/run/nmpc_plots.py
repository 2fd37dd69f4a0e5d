"""Plots of the companions' flight logs: each UAV's states and NMPC inputs against trim and the
NMPC's limits (thesis fig. 8.2-8.8), and the NMPC's computation time per step (fig. 9.17).

The logs are the companions' (:mod:`protocol.flight_log`); a UAV whose log is missing or
unreadable gets no figure, and :func:`read_flight_logs` says why.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from pathlib import Path

import matplotlib
import numpy as np

matplotlib.use("Agg")
import matplotlib.pyplot as plt
from matplotlib.axes import Axes

from protocol.errors import InputError
from protocol.flight_log import Channel, FlightLog, read_flight_log

_COLORS = ("tab:blue", "tab:orange", "tab:green", "tab:red", "tab:purple", "tab:brown")


def read_flight_logs(paths: Mapping[str, Path]) -> tuple[dict[str, FlightLog], dict[str, str]]:
    """Per UAV (``paths``: its flight log's path), the log if it has one, else why not."""
    logs: dict[str, FlightLog] = {}
    missing: dict[str, str] = {}
    for uav_id, path in paths.items():
        if not path.exists():
            missing[uav_id] = f"{path}: no flight log (the companion never ran an NMPC step)"
            continue
        try:
            logs[uav_id] = read_flight_log(path)
        except InputError as exc:
            missing[uav_id] = str(exc)
    return logs, missing


def write_nmpc_plots(logs: Mapping[str, FlightLog], out: Path) -> list[Path]:
    """``nmpc_<uav>.png`` per log and ``nmpc_times.png`` for them all, into ``out``."""
    if not logs:
        return []
    out.mkdir(parents=True, exist_ok=True)
    paths = [_states_and_inputs(log, out / f"nmpc_{uav_id}.png") for uav_id, log in logs.items()]
    paths.append(_times(logs, out / "nmpc_times.png"))
    return paths


def _states_and_inputs(log: FlightLog, path: Path) -> Path:
    panels = [*((c, log.state_values[:, k]) for k, c in enumerate(log.states)),
              *((c, log.input_values[:, k]) for k, c in enumerate(log.inputs))]
    fig, axes = plt.subplots(len(panels), 1, figsize=(8, 1.6 * len(panels)), sharex=True, squeeze=False)
    for ax, (channel, values) in zip(axes[:, 0], panels, strict=True):
        _channel_panel(ax, channel, log.t_s, values)
    axes[-1, 0].set_xlabel("mission time [s]")
    fig.suptitle(f"{log.uav_id}: {log.formulation} NMPC, states (top) and inputs; trim dotted red, "
                 "limits black", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path


def _channel_panel(ax: Axes, channel: Channel, t_s: np.ndarray, values: np.ndarray) -> None:
    """One quantity over time, angles in degrees, with its trim and bounds."""
    scale, label = _display(channel.name)
    ax.plot(t_s, values * scale, lw=0.8)
    if channel.trim is not None:
        ax.axhline(channel.trim * scale, color="red", ls=":", lw=1.0)
    for bound in (channel.lo, channel.hi):
        if bound is not None:
            ax.axhline(bound * scale, color="black", lw=0.8)
    ax.set_ylabel(label, fontsize=8)
    ax.tick_params(labelsize=7)


_UNITS = (("_rad", 180.0 / math.pi, "deg"), ("_m_s", 1.0, "m/s"), ("_01", 1.0, "0-1"), ("_m", 1.0, "m"))
"""Channel name suffix -> (display scale, unit): radians are shown in degrees."""


def _display(name: str) -> tuple[float, str]:
    """Scale and axis label of a channel named ``<quantity><unit suffix>``."""
    for suffix, scale, unit in _UNITS:
        if name.endswith(suffix):
            return scale, f"{name.removesuffix(suffix)} [{unit}]"
    return 1.0, name


def _times(logs: Mapping[str, FlightLog], path: Path) -> Path:
    fig, ax = plt.subplots(figsize=(8, 4))
    for j, (uav_id, log) in enumerate(logs.items()):
        color = _COLORS[j % len(_COLORS)]
        ax.semilogy(log.t_s, log.feedback_ms, ".", ms=2, color=color, label=f"{uav_id} feedback")
        ax.semilogy(log.t_s, log.prepare_ms, "x", ms=2, color=color, alpha=0.5, label=f"{uav_id} preparation")
        ax.axhline(1e3 * log.dt_s, color=color, lw=0.6, ls="--")
    ax.set_xlabel("mission time [s]")
    ax.set_ylabel("wall time per NMPC step [ms]")
    ax.set_title("NMPC computation time per step (dashed: the step, the real-time limit)", fontsize=9)
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path
