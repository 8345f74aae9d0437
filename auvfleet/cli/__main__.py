"""``python -m auvfleet.cli``: the ``auvfleet`` command."""

from . import main

main()
