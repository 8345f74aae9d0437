"""No run loses another run's data; outputs, ports and folders are checked before anything starts (issue 24).

Rows 1-2 and 6-8 of the issue: two runs started in the same second shared one
``runs/<name>-<second>/`` (8 unparsable lines in events.jsonl, a lost record); ``--out``
on an old run's directory mixed both runs' files; a bad or busy ``--view-port`` was only
in view.log (exit 0); ``view --port 99999`` and ``compose -o /missing-dir/x.yaml`` were
tracebacks; ``export --mcap /nonexistent/dir/x.mcap`` created ``/nonexistent``.
"""

from __future__ import annotations

import json
import re
import socket
import subprocess
import sys
from pathlib import Path

import pytest
from typer.testing import CliRunner

from auvfleet.cli import app
from auvfleet.outputs import OutputError, claim_dir, default_dir
from auvfleet.world.events import rebuild_run
from auvfleet.world.record import comparable

from .conftest import EXAMPLES, ROOT, pid_alive

runner = CliRunner()

EX1 = str(EXAMPLES / "example1.toml")


def test_eight_runs_started_at_once_without_out_get_eight_complete_records(tmp_path):
    """Six in process and two over Zenoh (processes), all started together in one folder, seeds 1-8."""
    procs = []
    for seed in range(1, 9):
        transport = "zenoh" if seed <= 2 else "inproc"
        procs.append(subprocess.Popen(
            [sys.executable, "-m", "auvfleet.cli", "run", str(EXAMPLES / "example3.toml"), "--seed", str(seed),
             "--transport", transport, "--no-plots"], cwd=tmp_path, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
            text=True))
    outputs = []
    try:
        for p in procs:
            outputs.append(p.communicate(timeout=300)[0])
    finally:
        for p in procs:
            if p.poll() is None:
                p.kill()
                p.wait(timeout=10)
    dirs = []
    for seed, (p, text) in enumerate(zip(procs, outputs), start=1):
        assert p.returncode == 0, text[-3000:]
        said = re.search(r"record: (\S+summary\.json)", text)
        assert said, text[-2000:]
        dirs.append((tmp_path / said[1]).parent)
        rec = json.loads((dirs[-1] / "summary.json").read_text())
        assert rec["seed"] == seed and rec["outcome"] == "complete"
        rebuilt, notes = rebuild_run(dirs[-1])  # every line of events.jsonl parses, and it is this run's
        assert not notes and comparable(rebuilt) == comparable(rec)
        if seed <= 2:
            assert (dirs[-1] / "world.log").read_text().count("mission starts") == 1
            for pid in json.loads((dirs[-1] / "run.json").read_text())["pids"].values():
                assert not pid_alive(pid)
    assert len({d.resolve() for d in dirs}) == 8, dirs
    assert all(d.parent == tmp_path / "runs" for d in dirs)


def test_default_names_never_collide(tmp_path):
    made = [default_dir("x", base=tmp_path / "runs", now=1_700_000_000) for _ in range(5)]
    assert len(set(made)) == 5 and all(p.is_dir() for p in made)
    assert [p.name[-2:] for p in made[1:]] == ["-2", "-3", "-4", "-5"]


def test_out_on_a_non_empty_directory_is_refused_unless_overwrite(tmp_path):
    out = tmp_path / "run"
    res = runner.invoke(app, ["run", EX1, "--transport", "inproc", "--no-plots", "--out", str(out)])
    assert res.exit_code == 0, res.output
    (out / "agent-9.log").write_text("an old run's log\n")
    before = (out / "summary.json").read_bytes()
    res = runner.invoke(app, ["run", EX1, "--transport", "inproc", "--no-plots", "--out", str(out), "--seed", "2"])
    assert res.exit_code == 2 and f"--out {out}: the directory is not empty" in " ".join(res.output.split())
    assert (out / "summary.json").read_bytes() == before and (out / "agent-9.log").exists()
    res = runner.invoke(app, ["run", EX1, "--transport", "inproc", "--no-plots", "--out", str(out), "--seed", "2",
                              "--overwrite"])
    assert res.exit_code == 0, res.output
    assert not (out / "agent-9.log").exists()  # emptied first: nothing of the old run is mixed in
    assert json.loads((out / "summary.json").read_text())["seed"] == 2
    # an empty directory, or a new one, is taken as it is
    (tmp_path / "empty").mkdir()
    assert claim_dir(tmp_path / "empty") == tmp_path / "empty"


def test_an_out_whose_folder_is_missing_is_refused_and_not_created(tmp_path):
    out = tmp_path / "missing" / "run"
    res = runner.invoke(app, ["run", EX1, "--transport", "inproc", "--no-plots", "--out", str(out)])
    assert res.exit_code == 2 and "does not exist" in res.output
    assert not (tmp_path / "missing").exists()
    (tmp_path / "a-file").write_text("x")
    with pytest.raises(OutputError, match="not a directory"):
        claim_dir(tmp_path / "a-file")


def test_sweep_compose_export_and_credentials_refuse_to_replace(tmp_path):
    sweep = tmp_path / "sweep"
    sweep.mkdir()
    (sweep / "sweep.csv").write_text("old\n")
    res = runner.invoke(app, ["sweep", EX1, "--set", "epsilon=10", "--seeds", "1", "--workers", "1", "--out", str(sweep)])
    assert res.exit_code == 2 and "not empty" in res.output and (sweep / "sweep.csv").read_text() == "old\n"

    compose = tmp_path / "compose.yaml"
    compose.write_text("mine\n")
    res = runner.invoke(app, ["compose", EX1, "-o", str(compose)])
    assert res.exit_code == 2 and "the file exists" in res.output and compose.read_text() == "mine\n"
    res = runner.invoke(app, ["compose", EX1, "-o", str(compose), "--overwrite"])
    assert res.exit_code == 0 and "services:" in compose.read_text()

    run = tmp_path / "run"
    assert runner.invoke(app, ["run", EX1, "--transport", "inproc", "--no-plots", "--out", str(run)]).exit_code == 0
    mcap = tmp_path / "x.mcap"
    mcap.write_bytes(b"mine")
    res = runner.invoke(app, ["export", str(run), "--mcap", str(mcap)])
    assert res.exit_code == 2 and "the file exists" in res.output and mcap.read_bytes() == b"mine"
    assert runner.invoke(app, ["export", str(run), "--mcap", str(mcap), "--overwrite"]).exit_code == 0

    creds = tmp_path / "creds"
    creds.mkdir()
    (creds / "notes.txt").write_text("mine")
    res = runner.invoke(app, ["credentials", str(creds), "--scenario", EX1])
    assert res.exit_code == 2 and "not empty" in res.output and (creds / "notes.txt").exists()


def test_missing_folders_bad_ports_one_line_exit_2_nothing_created(tmp_path):
    run = tmp_path / "run"
    assert runner.invoke(app, ["run", EX1, "--transport", "inproc", "--no-plots", "--out", str(run)]).exit_code == 0
    cases = {
        "view --port": (["view", str(run), "--port", "99999"], "--port 99999: not a port"),
        "compose -o": (["compose", EX1, "-o", str(tmp_path / "missing-dir" / "x.yaml")], "does not exist"),
        "export --mcap": (["export", str(run), "--mcap", str(tmp_path / "nonexistent" / "dir" / "x.mcap")],
                          "does not exist"),
        "run --view-port": (["run", EX1, "--view", "--view-port", "99999", "--out", str(tmp_path / "v")],
                            "--view-port 99999: not a port"),
    }
    for what, (args, said) in cases.items():
        p = subprocess.run([sys.executable, "-m", "auvfleet.cli", *args], cwd=ROOT, capture_output=True, text=True,
                           timeout=120)
        assert p.returncode == 2, (what, p.stdout, p.stderr)
        assert said in " ".join(p.stderr.split()) and "Traceback" not in p.stderr, (what, p.stderr)
        assert len(p.stderr.strip().splitlines()) == 1, (what, p.stderr)
    assert not (tmp_path / "missing-dir").exists() and not (tmp_path / "nonexistent").exists()
    assert not (tmp_path / "v").exists()  # refused before the run directory, the world or any agent


def test_a_busy_view_port_is_refused_before_anything_starts(tmp_path):
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        port = s.getsockname()[1]
        p = subprocess.run([sys.executable, "-m", "auvfleet.cli", "run", EX1, "--view", "--view-port", str(port),
                            "--out", str(tmp_path / "v")], cwd=ROOT, capture_output=True, text=True, timeout=120)
        p2 = subprocess.run([sys.executable, "-m", "auvfleet.cli", "view", str(EXAMPLES), "--port", str(port)],
                            cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert p.returncode == 2 and f"--view-port {port}: cannot serve on 127.0.0.1:{port}" in p.stderr, p.stderr
    assert not (tmp_path / "v").exists()
    assert p2.returncode == 2 and f"--port {port}: cannot serve" in p2.stderr, p2.stderr


def test_nothing_is_created_in_a_folder_not_asked_for(tmp_path):
    assert not Path(tmp_path / "runs").exists()
    res = runner.invoke(app, ["compose", EX1, "-o", str(tmp_path / "a" / "b.yaml"), "--secure"])
    assert res.exit_code == 2 and not (tmp_path / "a").exists()
