"""A compose file generated outside the repository flies in real containers (issue 24, rows 9-10; marker ``containers``).

``auvfleet compose examples/example3.toml --secure -o TMP/fleet/compose.yaml``, run from
the repository root with a relative scenario path, into a folder outside the
repository: its build context and scenario bind source resolve from that folder, and
its credentials are the image's user's (uid 1000) without the manual ``chown`` that
tests/test_containers.py's secure test does. Slow (seven containers): run it alone,
``pytest -m containers tests/test_containers_elsewhere.py``.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from .podman_env import Fleet
from .test_containers import EXAMPLE3, ROOT, _fly, _inproc, _one_container_each, image  # noqa: F401 - the fixture

pytestmark = pytest.mark.containers


def test_a_secure_compose_file_written_elsewhere_flies_as_written(image: str, tmp_path: Path) -> None:  # noqa: F811
    compose_file = tmp_path / "fleet" / "compose.yaml"
    compose_file.parent.mkdir()
    gen = subprocess.run([sys.executable, "-m", "auvfleet.cli", "compose", "examples/example3.toml", "--secure",
                          "-o", str(compose_file)], cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert gen.returncode == 0, gen.stdout + gen.stderr
    assert (compose_file.parent / "credentials" / "world" / "key.pem").stat().st_uid == 1000
    fleet = Fleet(compose_file, image)
    record = _fly(fleet, tmp_path / "example3")
    world = _one_container_each(record, fleet, compose_file)
    mounts = {m["Destination"]: m for m in world["Mounts"]}
    assert Path(mounts["/scenarios/example3.toml"]["Source"]).resolve() == EXAMPLE3.resolve()
    assert record["outcome"] == "complete"
    from auvfleet.world.record import comparable

    assert comparable(record) == _inproc(EXAMPLE3)
