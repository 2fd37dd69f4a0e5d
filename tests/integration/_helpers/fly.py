"""Whole-mission runs of ``ampe fly`` for the tests that check what a run leaves in its folder."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path
from typing import Any

REPO = Path(__file__).resolve().parents[3]
AMPE = str(Path(sys.executable).parent / "ampe")


def fly_summary(scenario: Path, out: Path, *, timeout_s: float) -> dict[str, Any]:
    """Fly ``scenario`` with ``ampe fly --out out --quiet`` (from the repository root) to its end
    and return the run's ``summary.json``.

    Fails the test with the end of ``ampe fly``'s stderr when it exits non-zero; raises
    ``subprocess.TimeoutExpired`` when the run takes longer than ``timeout_s``.
    """
    proc = subprocess.run(
        [AMPE, "fly", str(scenario), "--out", str(out), "--quiet"],
        capture_output=True,
        text=True,
        timeout=timeout_s,
        cwd=REPO,
    )
    assert proc.returncode == 0, proc.stderr[-2000:]
    summary: dict[str, Any] = json.loads((out / "summary.json").read_text())
    return summary
