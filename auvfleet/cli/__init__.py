"""The ``auvfleet`` command line (docs/guide.md: run, plan, world, agent, router, ...).

Argument parsing only; every command calls a typed function elsewhere. One module a
group of commands, registered on one typer app (:mod:`auvfleet.cli.common`) in the
order ``auvfleet --help`` lists them: :mod:`~auvfleet.cli.run`, :mod:`~auvfleet.cli.plan`,
:mod:`~auvfleet.cli.processes` (world, agent, agents, merge-hosts, router, credentials,
observe) and :mod:`~auvfleet.cli.tools` (plot, record, view, export, sweep, compose,
schema), :mod:`~auvfleet.cli.package` (examples, --version). ``python -m auvfleet.cli`` and the ``auvfleet`` script run :func:`main`.
"""

from __future__ import annotations

import sys

from .common import SecureScheme, app

# each registers its commands on the app as it is imported: this order is --help's
from . import run  # isort: skip
from . import plan  # isort: skip
from . import processes  # isort: skip
from . import tools  # isort: skip
from . import package  # isort: skip
from . import currents  # isort: skip

#: the modules of the commands, in the order they are registered
COMMANDS = (run, plan, processes, tools, package, currents)

__all__ = ["app", "main"]


def _secure_default(argv: list[str]) -> list[str]:
    """``run``/``compose``: a bare ``--secure`` means ``--secure tls`` (typer options take a value)."""
    if len(argv) < 2 or argv[1] not in ("run", "compose"):
        return argv
    fixed = list(argv)
    for i in range(len(fixed) - 1, 0, -1):
        if fixed[i] == "--secure" and (i + 1 == len(fixed) or fixed[i + 1] not in {s.value for s in SecureScheme}):
            fixed.insert(i + 1, SecureScheme.tls.value)
    return fixed


def _foxglove_default(argv: list[str]) -> list[str]:
    """``run``: a bare ``--foxglove`` means ``--foxglove 8765``, the port Foxglove's app tries first."""
    if len(argv) < 2 or argv[1] != "run":
        return argv
    fixed = list(argv)
    for i in range(len(fixed) - 1, 0, -1):
        if fixed[i] == "--foxglove" and (i + 1 == len(fixed) or not fixed[i + 1].isdigit()):
            fixed.insert(i + 1, "8765")
    return fixed


def main() -> None:
    # Ctrl-C stops a run even when this process was started with SIGINT ignored (a
    # background job of a non-interactive shell: Python then keeps it ignored)
    import signal

    signal.signal(signal.SIGINT, signal.default_int_handler)
    sys.argv = _foxglove_default(_secure_default(sys.argv))
    app()
