"""auvfleet: launcher, CLI and the in-process engine beside protocol/, agents/ and world/."""

__version__ = "0.1.0"
