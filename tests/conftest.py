"""Shared fixtures: examples path, a clean-process check for multi-process tests."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
EXAMPLES = ROOT / "examples"


@pytest.fixture
def examples() -> Path:
    return EXAMPLES


def pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # pragma: no cover
        return True
    # a zombie still answers kill(0): look at its state
    try:
        with open(f"/proc/{pid}/stat") as fh:
            return fh.read().split(")")[-1].split()[0] != "Z"
    except FileNotFoundError:
        return False


def pytest_terminal_summary(terminalreporter, exitstatus, config) -> None:  # noqa: ARG001
    """The container tests' measurements (tests/podman_env.py TIMINGS), when they ran."""
    from . import podman_env

    if podman_env.TIMINGS:
        terminalreporter.write_sep("-", "real containers (podman)")
        for key, value in podman_env.TIMINGS.items():
            shown = f"{value:.1f}" if isinstance(value, float) else value
            terminalreporter.write_line(f"{key}: {shown}")
