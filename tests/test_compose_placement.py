"""A compose file works where it is written (issue 24, rows 9-10), checked without containers.

``auvfleet compose examples/example3.toml -o elsewhere/compose.yaml`` wrote build context
``..`` and the bind source ``../examples/example3.toml``, which compose resolves from the
file's folder: they pointed at nothing anywhere but ``docker/``. And ``--secure`` left the
keys 0600 to whoever ran it while the image runs as uid 1000. (The real containers:
tests/test_containers_elsewhere.py.)
"""

from __future__ import annotations

import os
import stat
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from .conftest import ROOT


def _generate(out: Path, scenario: str, *extra: str, cwd: Path = ROOT) -> dict:
    gen = subprocess.run([sys.executable, "-m", "auvfleet.cli", "compose", scenario, "-o", str(out), *extra], cwd=cwd,
                         capture_output=True, text=True, timeout=60)
    assert gen.returncode == 0, gen.stderr
    return yaml.safe_load(out.read_text(encoding="utf-8"))


@pytest.mark.parametrize("where", ["elsewhere", "deep/er/still"])
def test_every_path_resolves_from_the_files_folder(tmp_path, where):
    out = tmp_path / where / "compose.yaml"
    out.parent.mkdir(parents=True)
    spec = _generate(out, "examples/example3.toml")  # a relative scenario path, from the repository root
    for name, svc in spec["services"].items():
        assert (out.parent / svc["build"]["context"] / svc["build"]["dockerfile"]).resolve() == \
            ROOT / "docker" / "Dockerfile", name
        for m in svc.get("volumes", []):
            if m["type"] == "bind":
                assert (out.parent / m["source"]).resolve() == ROOT / "examples" / "example3.toml", name


def test_a_scenario_outside_the_repository_is_bound_by_its_absolute_path(tmp_path):
    scenario = tmp_path / "mine.toml"
    scenario.write_text((ROOT / "examples" / "example1.toml").read_text())
    out = tmp_path / "out" / "compose.yaml"
    out.parent.mkdir()
    spec = _generate(out, str(scenario))
    sources = {m["source"] for m in spec["services"]["world"]["volumes"] if m["type"] == "bind"}
    assert sources == {str(scenario.resolve())}


@pytest.mark.skipif(os.geteuid() != 0, reason="giving the keys to uid 1000 needs root")
def test_secure_credentials_are_the_images_user_and_no_one_elses(tmp_path):
    out = tmp_path / "fleet" / "compose.yaml"
    out.parent.mkdir()
    _generate(out, "examples/example3.toml", "--secure")
    creds = out.parent / "credentials"
    paths = [creds, *creds.rglob("*")]
    assert {p.stat().st_uid for p in paths} == {1000} and {p.stat().st_gid for p in paths} == {1000}
    for p in paths:
        mode = stat.S_IMODE(p.stat().st_mode)
        if p.is_dir():
            assert mode == 0o700, p
        elif p.name in ("key.pem", "password", "passwords.txt"):
            assert mode == 0o600, p  # the containers' user's alone
    assert any(p.name == "key.pem" for p in paths)


def test_with_no_repository_the_file_runs_the_image_and_builds_nothing():
    """From an installed package (no docker/Dockerfile to build from): no build section, the scenario by its absolute path."""
    from auvfleet.compose import ComposeError, compose_yaml
    from auvfleet.protocol.scenario import load_scenario as _load

    from .conftest import EXAMPLES as _EX

    scn = _load(_EX / "example3.toml")
    text = compose_yaml(scn, scenario_path=(_EX / "example3.toml").resolve(), context=None, file="x/compose.yaml",
                        run_from="any folder")
    doc = yaml.safe_load(text)
    assert all("build" not in s for s in doc["services"].values())
    assert doc["services"]["world"]["volumes"][0]["source"] == (_EX / "example3.toml").resolve().as_posix()
    assert "must exist" in text.split("\n\n")[0]
    with pytest.raises(ComposeError, match="must be absolute"):
        compose_yaml(scn, scenario_path=Path("examples/example3.toml"), context=None)
