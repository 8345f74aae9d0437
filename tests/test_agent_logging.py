"""agent-N.log and agent-N.stderr: the log records go to the log file; stderr keeps only what the logger did not."""

from __future__ import annotations

import subprocess
import sys

from .conftest import ROOT

_SCRIPT = """
import logging, sys
from pathlib import Path
from auvfleet.agents.shell import setup_logging
setup_logging(name="agent-3", level="info", log_file=Path(sys.argv[1]))
logging.getLogger("auvfleet.agent").info("ready: listening")
print("a print of the vehicle code", file=sys.stderr)
raise RuntimeError("a crash")
"""


def test_log_records_go_to_the_log_file_and_stderr_keeps_the_rest(tmp_path):
    log = tmp_path / "agent-3.log"
    res = subprocess.run([sys.executable, "-c", _SCRIPT, str(log)], cwd=ROOT, capture_output=True, text=True,
                         timeout=60)  # stderr is a pipe, as the launcher's agent-N.stderr file
    assert res.returncode == 1
    assert "agent-3 INFO ready: listening" in log.read_text()
    assert "ready: listening" not in res.stderr
    assert "a print of the vehicle code" in res.stderr and "RuntimeError: a crash" in res.stderr


def test_without_a_log_file_records_go_to_stderr(tmp_path):
    script = _SCRIPT.replace("log_file=Path(sys.argv[1])", "log_file=None")
    res = subprocess.run([sys.executable, "-c", script], cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert "agent-3 INFO ready: listening" in res.stderr
