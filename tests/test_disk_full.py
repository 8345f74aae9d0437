"""A full disk is an aborted run said in one line, and the journal rebuilds the record (issue 24, row 3).

Each run writes onto a small tmpfs (64 KB: events.jsonl fills it mid-mission; 200 KB:
the journal fits, summary.json does not) mounted in a mount namespace of the test's own
(``unshare -m``), so nothing is left mounted whatever happens; the run directory is
copied out of it before the namespace ends, and rebuilt with ``auvfleet record`` where
there is space. Before issue 24: a 58-line traceback ending ``OSError: [Errno 28]``,
exit 1, a partial summary.json.tmp, and at 64 KB the world died mid-mission.
"""

from __future__ import annotations

import json
import os
import shlex
import shutil
import subprocess
import sys

import pytest

from auvfleet.engine import run_inproc
from auvfleet.protocol.scenario import load_scenario
from auvfleet.world.record import EXIT_CODES, comparable

from .conftest import EXAMPLES, ROOT


def _can_mount() -> str | None:
    """None if this test can mount a tmpfs in its own mount namespace, else why not."""
    if shutil.which("unshare") is None or shutil.which("mount") is None:
        return "unshare or mount is not installed"
    if os.geteuid() != 0:
        return "mounting a tmpfs in a mount namespace needs root here"
    probe = subprocess.run(["unshare", "-m", "sh", "-c", "mount -t tmpfs -o size=64k tmpfs /mnt && umount /mnt"],
                           capture_output=True, text=True)
    return None if probe.returncode == 0 else f"unshare -m / mount -t tmpfs refused: {probe.stderr.strip()}"


pytestmark = pytest.mark.skipif(_can_mount() is not None, reason=str(_can_mount()))


def _run_on_tmpfs(tmp_path, size: str, *args: str) -> tuple[subprocess.CompletedProcess, object]:
    """``auvfleet run example3 --out MNT/run ARGS`` on a tmpfs of ``size``; the run dir copied to tmp_path/copy."""
    mnt, copy = tmp_path / "mnt", tmp_path / "copy"
    mnt.mkdir()
    run = shlex.join([sys.executable, "-m", "auvfleet.cli", "run", str(EXAMPLES / "example3.toml"),
                      "--out", str(mnt / "run"), *args])
    script = (f"mount -t tmpfs -o size={size} tmpfs {shlex.quote(str(mnt))} || exit 99; {run}; rc=$?; "
              f"cp -a {shlex.quote(str(mnt / 'run'))} {shlex.quote(str(copy))}; exit $rc")
    proc = subprocess.run(["unshare", "-m", "sh", "-c", script], cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert proc.returncode != 99, proc.stderr
    assert not any(mnt.iterdir()), "the tmpfs leaked out of its namespace"
    return proc, copy


def _one_line(proc: subprocess.CompletedProcess) -> str:
    text = proc.stdout + proc.stderr
    assert "Traceback" not in text and "OSError" not in text, text[-3000:]
    said = " ".join(text.split())  # (rich wraps long lines)
    assert "aborted: " in said, text[-2000:]
    return said.split("aborted: ", 1)[1]


def _rebuild(copy) -> dict:
    rebuilt = subprocess.run([sys.executable, "-m", "auvfleet.cli", "record", str(copy)], cwd=ROOT,
                             capture_output=True, text=True, timeout=120)
    assert rebuilt.returncode == 0, rebuilt.stderr
    return json.loads((copy / "summary.json").read_text())


def test_64k_the_journal_fills_the_disk_mid_mission(tmp_path):
    proc, copy = _run_on_tmpfs(tmp_path, "64k", "--no-plots")
    assert proc.returncode == EXIT_CODES["aborted"] == 4, proc.stdout[-2000:] + proc.stderr[-2000:]
    said = _one_line(proc)
    assert said.startswith(f"disk full writing {copy.parent / 'mnt' / 'run' / 'events.jsonl'} at t = "), said
    assert "events.jsonl is whole up to stop" in said and "`auvfleet record" in said and "once there is space" in said
    assert "Traceback" not in (copy / "world.log").read_text()
    assert not list(copy.glob("*.tmp")) and not (copy / "summary.json").exists()
    # where there is space the journal rebuilds the run up to the stop it names: the same as in process
    rec = _rebuild(copy)
    assert rec["outcome"] == "aborted"
    ref = run_inproc(load_scenario(EXAMPLES / "example3.toml"))
    k = int(said.split("whole up to stop ")[1].split()[0])
    for i, a in rec["agents"].items():
        assert a["stops"], i
        assert max(s["k"] for s in a["stops"]) >= k - 1
        for s, s_ref in zip(a["stops"][:-1], ref["agents"][i]["stops"]):
            assert s == s_ref


def test_200k_the_record_does_not_fit_the_journal_does(tmp_path):
    proc, copy = _run_on_tmpfs(tmp_path, "200k")  # (with figures: they fail too, and say so in a line)
    assert proc.returncode == 4, proc.stdout[-2000:] + proc.stderr[-2000:]
    said = _one_line(proc)
    assert said.startswith(f"disk full writing {copy.parent / 'mnt' / 'run' / 'summary.json'}"), said
    assert "events.jsonl is whole;" in said and "`auvfleet record" in said
    assert not list(copy.glob("*.tmp")) and not (copy / "summary.json").exists()
    rec = _rebuild(copy)
    ref = run_inproc(load_scenario(EXAMPLES / "example3.toml"))
    assert comparable(rec) == comparable(ref)  # the whole run, rebuilt


def test_in_process_on_a_full_disk_is_aborted_too(tmp_path):
    proc, copy = _run_on_tmpfs(tmp_path, "64k", "--transport", "inproc", "--no-plots")
    assert proc.returncode == 4, proc.stdout[-2000:] + proc.stderr[-2000:]
    said = _one_line(proc)
    assert said.startswith("disk full writing") and "events.jsonl is whole up to stop" in said, said
    assert not list(copy.glob("*.tmp"))
    assert _rebuild(copy)["outcome"] == "aborted"  # what fitted rebuilds the run so far
