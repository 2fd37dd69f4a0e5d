"""Fixtures shared by the whole suite: free loopback ports, managed child processes, slow-test gating."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
from collections.abc import Iterator, Sequence
from pathlib import Path

import pytest

from ground_station.run import ports

REPO_ROOT = Path(__file__).resolve().parent.parent


def pytest_addoption(parser: pytest.Parser) -> None:
    parser.addoption("--run-slow", action="store_true", default=False,
                     help="run tests marked slow (soak, long fuzz)")


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    if config.getoption("--run-slow"):
        return
    skip_slow = pytest.mark.skip(reason="long run: use --run-slow")
    for item in items:
        if "slow" in item.keywords:
            item.add_marker(skip_slow)


@pytest.fixture
def free_udp_port() -> int:
    """A UDP port on 127.0.0.1 that was free a moment ago."""
    return ports.free_udp_port()


@pytest.fixture
def free_tcp_port() -> int:
    """A TCP port on 127.0.0.1 that was free a moment ago (zenoh endpoints)."""
    return ports.free_tcp_port()


class ProcessGroup:
    """Child processes started by a test, each in its own session, all killed at teardown."""

    def __init__(self) -> None:
        self._procs: list[subprocess.Popen[bytes]] = []

    def start(self, args: Sequence[str], *, env: dict[str, str] | None = None,
              cwd: Path | None = None, log_path: Path | None = None) -> subprocess.Popen[bytes]:
        """Start ``args`` (``python`` means this interpreter) with output to ``log_path`` or a pipe."""
        argv = [sys.executable if a == "python" else a for a in args]
        out = open(log_path, "wb") if log_path is not None else subprocess.PIPE  # noqa: SIM115
        proc = subprocess.Popen(argv, env={**os.environ, **(env or {})}, cwd=cwd or REPO_ROOT,
                                stdout=out, stderr=subprocess.STDOUT, start_new_session=True)
        self._procs.append(proc)
        return proc

    def stop_all(self, timeout_s: float = 5.0) -> None:
        for proc in self._procs:
            if proc.poll() is None:
                os.killpg(proc.pid, signal.SIGTERM)
        for proc in self._procs:
            try:
                proc.wait(timeout=timeout_s)
            except subprocess.TimeoutExpired:
                os.killpg(proc.pid, signal.SIGKILL)
                proc.wait(timeout=timeout_s)


@pytest.fixture
def processes() -> Iterator[ProcessGroup]:
    """Start helper processes for a test; every one is terminated (then killed) afterwards."""
    group = ProcessGroup()
    try:
        yield group
    finally:
        group.stop_all()
