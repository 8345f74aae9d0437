"""Shared fixtures: examples path, a clean-process check for multi-process tests."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
EXAMPLES = ROOT / "examples"


def pytest_configure(config: pytest.Config) -> None:
    """Ctrl-C works in the tests however pytest was started: a background job of a
    non-interactive shell starts with SIGINT ignored, and every process it starts would
    inherit that (the tests of Ctrl-C would then test nothing)."""
    import signal

    signal.signal(signal.SIGINT, signal.default_int_handler)


@pytest.fixture
def examples() -> Path:
    return EXAMPLES


def threads_of(pid: int) -> list[str]:
    """Each thread of a live process: its name, state and the kernel function it waits in (from /proc)."""
    out = []
    for task in sorted(Path(f"/proc/{pid}/task").glob("*")):
        try:
            name = (task / "comm").read_text().strip()
            state = (task / "stat").read_text().rsplit(")", 1)[1].split()[0]
            wchan = (task / "wchan").read_text().strip()
        except OSError:
            continue
        out.append(f"{name} {state} {wchan}")
    return out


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


def pytest_collection_modifyitems(config, items) -> None:
    """The container tests last (.ci/run prepares their images beside the rest of the suite);
    those marked ``containers_more`` (CI's time) only when a ``-m`` expression selects them."""
    if not config.option.markexpr:
        opt_in = ("containers_more",)
        more = [item for item in items if any(item.get_closest_marker(m) is not None for m in opt_in)]
        if more:
            config.hook.pytest_deselected(items=more)
            items[:] = [item for item in items if all(item.get_closest_marker(m) is None for m in opt_in)]
    items.sort(key=lambda item: item.get_closest_marker("containers") is not None)  # stable sort


def pytest_terminal_summary(terminalreporter, exitstatus, config) -> None:  # noqa: ARG001
    """The container tests' measurements (tests/podman_env.py TIMINGS), when they ran."""
    from . import podman_env

    if not podman_env.TIMINGS:
        return
    terminalreporter.write_sep("-", "real containers (podman)")
    shown = {**podman_env.TIMINGS}
    last = podman_env.last_build()
    if last is not None and not any(k in shown for k in ("base_build_s", "wheels_s", "project_build_s")):
        shown["last_build"] = {k: round(v, 1) if isinstance(v, float) else v for k, v in last.items()}
    for key, value in shown.items():
        terminalreporter.write_line(f"{key}: {value:.1f}" if isinstance(value, float) else f"{key}: {value}")
