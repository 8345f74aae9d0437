"""The shipped scenarios (``*.toml`` here, package data): see :mod:`auvfleet.shipped`."""
