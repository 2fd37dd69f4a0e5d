"""Child processes of a run: each in its own process group, announced by a JSON line, reaped on stop.

The simulator and the link emulators print one JSON line ``{"event": "ready", ...}`` once
their sockets are bound, and a last ``{"event": "stopped", ...}`` when they end. A child
runs in its own session (``start_new_session``), so a Ctrl-C in the terminal reaches only
the ground station, which then stops its children itself: SIGTERM to each group, a wait,
SIGKILL to what is left, and a wait again; nothing is left behind.
"""

from __future__ import annotations

import contextlib
import json
import logging
import os
import selectors
import signal
import subprocess
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any, TextIO

_log = logging.getLogger(__name__)


class ChildError(RuntimeError):
    """A child did not start (exited, or said nothing in time); the message carries its stderr."""


class Child:
    """One started program with its stdout JSON events; stderr goes to ``log_path``."""

    def __init__(
        self, name: str, argv: Sequence[str], *, log_path: Path, ready_timeout_s: float, stop_timeout_s: float
    ) -> None:
        self.name = name
        self.argv = tuple(argv)
        self.log_path = log_path
        self.stop_timeout_s = stop_timeout_s  # SIGTERM to SIGKILL: time to print its last events
        log_path.parent.mkdir(parents=True, exist_ok=True)
        self._log: TextIO = open(log_path, "w")  # noqa: SIM115 - the child's stderr for its lifetime
        self.proc = subprocess.Popen(
            list(argv), stdout=subprocess.PIPE, stderr=self._log, text=True, start_new_session=True
        )
        self.events: list[dict[str, Any]] = []
        self._reaped = False
        self.ready = self._wait_ready(ready_timeout_s)

    def _wait_ready(self, timeout_s: float) -> dict[str, Any]:
        stdout = self.proc.stdout
        if stdout is None:
            raise ChildError(f"{self.name}: no stdout pipe")
        deadline = time.monotonic() + timeout_s
        with selectors.DefaultSelector() as sel:
            sel.register(stdout, selectors.EVENT_READ)
            while True:
                remaining = deadline - time.monotonic()
                if remaining <= 0 or not sel.select(remaining):
                    self.stop()
                    raise ChildError(f"{self.name}: not ready after {timeout_s:.0f} s: {self._stderr_tail()}")
                line = stdout.readline()
                if not line:
                    self.proc.wait(timeout=5)
                    raise ChildError(
                        f"{self.name} exited with code {self.proc.returncode}: {self._stderr_tail()}"
                    )
                event = _event(line)
                if event is not None:
                    self.events.append(event)
                    if event.get("event") == "ready":
                        return event

    def _stderr_tail(self) -> str:
        self._log.flush()
        text = self.log_path.read_text(errors="replace").strip().splitlines()
        return " | ".join(text[-3:]) if text else "(no error output)"

    @property
    def running(self) -> bool:
        return self.proc.poll() is None

    def stop(self) -> list[dict[str, Any]]:
        """SIGTERM the group, wait, SIGKILL if needed; returns the JSON events printed after ready."""
        if self.proc.poll() is None:
            _signal_group(self.proc.pid, signal.SIGTERM)
        return self._reap(self.stop_timeout_s)

    def kill(self, timeout_s: float = 5.0) -> list[dict[str, Any]]:
        """SIGKILL the group at once (a crash: nothing is shut down in order) and reap it."""
        _signal_group(self.proc.pid, signal.SIGKILL)
        return self._reap(timeout_s)

    def _reap(self, timeout_s: float) -> list[dict[str, Any]]:
        if self._reaped:
            return self.events
        self._reaped = True
        try:
            out, _ = self.proc.communicate(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            _log.warning("%s: still running %.0f s after SIGTERM: killed", self.name, timeout_s)
            _signal_group(self.proc.pid, signal.SIGKILL)
            out, _ = self.proc.communicate(timeout=timeout_s)
        # The group may hold grandchildren; the leader's exit does not end them.
        _signal_group(self.proc.pid, signal.SIGKILL)
        self._log.close()
        for line in (out or "").splitlines():
            event = _event(line)
            if event is not None:
                self.events.append(event)
        return self.events


def _signal_group(pgid: int, sig: signal.Signals) -> None:
    with contextlib.suppress(ProcessLookupError, PermissionError):
        os.killpg(pgid, sig)


def _event(line: str) -> dict[str, Any] | None:
    try:
        value = json.loads(line)
    except json.JSONDecodeError:
        return None
    return value if isinstance(value, dict) else None


class ChildGroup:
    """The children of one run; :meth:`stop_all` stops them in reverse start order."""

    def __init__(self) -> None:
        self.children: list[Child] = []

    def start(
        self,
        name: str,
        argv: Sequence[str],
        *,
        log_path: Path,
        ready_timeout_s: float = 30.0,
        stop_timeout_s: float = 5.0,
    ) -> Child:
        child = Child(
            name, argv, log_path=log_path, ready_timeout_s=ready_timeout_s, stop_timeout_s=stop_timeout_s
        )
        self.children.append(child)
        return child

    def stop_all(self) -> None:
        for child in reversed(self.children):
            child.stop()
