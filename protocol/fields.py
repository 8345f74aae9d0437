"""The building blocks of every message (protocol/messages.py, protocol/reports.py).

Strict scalars: a wrong type is refused, never coerced ("5" is not a step number). A
strict float still takes an int (msgpack may carry 0 for 0.0). :class:`Message` is the
base of every message model: unknown fields are refused and a decoded message is frozen.
"""

from __future__ import annotations

from typing import Annotated

from pydantic import BaseModel, ConfigDict, Field, Strict

__all__ = ["AgentId", "Blob", "Count", "Finite", "Flag", "Message", "Text", "Vec2"]

Finite = Annotated[float, Strict(), Field(allow_inf_nan=False)]
Vec2 = tuple[Finite, Finite]
AgentId = Annotated[int, Strict(), Field(ge=1, le=1_000_000)]
Count = Annotated[int, Strict(), Field(ge=0, le=2**53)]
Flag = Annotated[bool, Strict()]
Text = Annotated[str, Strict()]
Blob = Annotated[bytes, Strict(), Field(max_length=1_048_576)]


class Message(BaseModel):
    """A message: extra fields refused, frozen, no inf or nan."""

    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)
