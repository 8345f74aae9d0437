"""The hardware file (HW.toml): which devices a vehicle's agent talks to, validated by pydantic.

Every field, its unit and its default are in docs/at-sea.md. :func:`load_hardware` reads
the file; :class:`HardwareError` (a ValueError) names the file and the field that is wrong.
"""

from __future__ import annotations

import re
import sys
from pathlib import Path
from typing import Annotated, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

__all__ = ["Hardware", "HardwareError", "load_hardware", "parse_endpoint"]

Pos = Annotated[float, Field(gt=0, allow_inf_nan=False)]
NonNeg = Annotated[float, Field(ge=0, allow_inf_nan=False)]


class HardwareError(ValueError):
    """The hardware file is missing, not TOML, or a field is wrong (the message says which)."""


class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class DatumSpec(_Model):
    """The scenario's origin (x = y = 0) in WGS84 degrees; x is east, y north (mission.geo)."""

    lat: Annotated[float, Field(ge=-89, le=89, allow_inf_nan=False)]
    lon: Annotated[float, Field(ge=-180, le=180, allow_inf_nan=False)]


class GpsSpec(_Model):
    """gpsd and the fix rule (agents.hardware.gpsd.FixRule)."""

    host: str = "127.0.0.1"
    port: Annotated[int, Field(ge=1, le=65535)] = 2947
    modes: list[Literal[2, 3]] = Field(default_factory=lambda: [2, 3], min_length=1)
    max_error: Pos | None = 20.0  # m, 95 % (eph, else max(epx, epy)); None: no bound
    no_fix_warn: Pos = 30.0  # s surfaced without an accepted fix between two warnings
    no_fix_give_up: NonNeg = 0.0  # s surfaced without a fix before ending the mission (0: never)
    clock_jump: Pos = 1.0  # s: a change of the GPS - vehicle clock offset above this is a clock jump


class AutopilotSpec(_Model):
    """The autopilot's MAVLink link and the dive's parameters (agents.hardware.mavlink.Autopilot)."""

    endpoint: str = "udpin:127.0.0.1:14550"
    flavour: Literal["ardusub", "ardurover"] = "ardusub"
    system: Annotated[int, Field(ge=1, le=255)] = 1
    component: Annotated[int, Field(ge=0, le=255)] = 1
    own_system: Annotated[int, Field(ge=1, le=255)] = 255
    dive_depth: Pos = 5.0  # m
    descent_rate: Pos = 0.5  # m/s
    ascent_rate: Pos = 0.5  # m/s
    surface_depth: NonNeg = 0.5  # m: at or above this depth the vehicle is surfaced
    ack_timeout: Pos = 1.0  # s before a COMMAND_LONG is re-sent
    retries: Annotated[int, Field(ge=1, le=20)] = 3
    dive_retries: Annotated[int, Field(ge=0, le=20)] = 1  # a failed dive commanded again this many times
    heartbeat_timeout: Pos = 3.0  # s without a HEARTBEAT: the link is lost
    setpoint_period: Pos = 1.0  # s between re-sent velocity targets (ArduPilot drops them after 3 s)

    @field_validator("endpoint")
    @classmethod
    def _endpoint(cls, v: str) -> str:
        parse_endpoint(v)
        return v


class RadioSpec(_Model):
    """The serial radio modem (protocol.framing)."""

    device: str
    baud: Annotated[int, Field(ge=50, le=4_000_000)] = 57600
    max_frame_bytes: Annotated[int, Field(ge=0, le=65535)] = 0  # 0: the scenario's radio.max_frame_bytes, else 65535
    quiet: Pos = 0.3  # s of radio silence that ends an instant (end-of-instant timers, gathering)
    partial_timeout: Pos = 2.0  # s a partial frame may wait for its end before it is dropped


class MissionSpec(_Model):
    """When the mission starts on this vehicle."""

    #: the scenario's t0 as a UTC time (ISO 8601, e.g. 2026-12-24T09:00:00Z): every vehicle of a fleet
    #: starts its stop 0 then, by GPS time; none: at the vehicle's first accepted fix (a lone vehicle)
    start_utc: str | None = None
    max_fix_age: Pos = 2.0  # s: the fix of stop 0 is at most this old

    @field_validator("start_utc")
    @classmethod
    def _utc(cls, v: str | None) -> str | None:
        if v is not None:
            from .gpsd import parse_time

            parse_time(v)
        return v


class RecordSpec(_Model):
    """Where the vehicle keeps its own record, and how it ends."""

    dir: Path = Path("vehicle-run")
    linger: NonNeg = 5.0  # s the agent keeps relaying after it finished, before it stops
    start_timeout: NonNeg = 120.0  # s to wait for a first fix and the autopilot (0: forever)


class Hardware(_Model):
    """The whole hardware file."""

    datum: DatumSpec
    gps: GpsSpec = GpsSpec()
    autopilot: AutopilotSpec = AutopilotSpec()
    radio: RadioSpec
    mission: MissionSpec = MissionSpec()
    record: RecordSpec = RecordSpec()


_UDP = re.compile(r"^(udpin|udpout):([0-9A-Za-z.\-]+):(\d{1,5})$")
_SERIAL = re.compile(r"^serial:([^:]+)(?::(\d+))?$")


def parse_endpoint(text: str) -> tuple[str, str, int]:
    """``udpin:HOST:PORT`` (listen; answer whoever speaks), ``udpout:HOST:PORT`` (send there) or
    ``serial:DEVICE[:BAUD]`` -> (kind, host or device, port or baud)."""
    m = _UDP.match(text)
    if m and 1 <= int(m.group(3)) <= 65535:
        return m.group(1), m.group(2), int(m.group(3))
    m = _SERIAL.match(text)
    if m:
        return "serial", m.group(1), int(m.group(2) or 57600)
    raise ValueError(f"autopilot endpoint {text!r} is not udpin:HOST:PORT, udpout:HOST:PORT or serial:DEVICE[:BAUD]")


def load_hardware(path: Path) -> Hardware:
    """Read and validate a hardware file; relative record.dir is taken from the file's folder."""
    try:
        data = tomllib.loads(Path(path).read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise HardwareError(f"{path}: no such hardware file") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise HardwareError(f"{path}: cannot read: {exc}") from None
    except tomllib.TOMLDecodeError as exc:
        raise HardwareError(f"{path}: not TOML: {exc}") from None
    try:
        hw = Hardware.model_validate(data)
    except ValidationError as exc:
        err = exc.errors()[0]
        where = ".".join(str(p) for p in err["loc"]) or "(top level)"
        more = f" (and {exc.error_count() - 1} more)" if exc.error_count() > 1 else ""
        raise HardwareError(f"{path}: {where}: {err['msg']}{more}") from None
    if not hw.record.dir.is_absolute():
        hw = hw.model_copy(update={"record": hw.record.model_copy(update={"dir": Path(path).parent / hw.record.dir})})
    return hw
