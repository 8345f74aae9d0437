"""docs/ keeps in step with the code: the JSON Schemas are what `auvfleet schema` generates, the prose names every field."""

from __future__ import annotations

import json
import re
import subprocess
import sys

import pytest

from auvfleet.protocol import keys
from auvfleet.protocol.messages import PROTOCOL_VERSION, Ack, Step
from auvfleet.protocol.schema import MESSAGES, dumps, schemas

from .conftest import ROOT

DOCS = ROOT / "docs"
PROTOCOL_MD = DOCS / "protocol.md"


def test_docs_schema_is_exactly_what_the_models_generate():
    on_disk = {p.stem: p.read_text() for p in (DOCS / "schema").glob("*.json")}
    assert on_disk == {stem: dumps(s) for stem, s in schemas().items()}, "run: auvfleet schema --out docs/schema"


def test_auvfleet_schema_writes_them(tmp_path):
    res = subprocess.run([sys.executable, "-m", "auvfleet.cli", "schema", "--out", str(tmp_path)],
                         cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert res.returncode == 0, res.stderr
    assert sorted(p.stem for p in tmp_path.glob("*.json")) == sorted(MESSAGES)
    step = json.loads((tmp_path / "step.json").read_text())
    assert step["title"] == "Step" and set(step["required"]) == {"step", "agent", "events"}


def _models() -> dict[str, type]:
    """Every model of the protocol: the messages, every event a Step may hold, every action of an Ack.

    Read from the unions themselves, so a new event or action (``Resync``, ...) is not
    documented until docs/protocol.md has a section for it.
    """
    import typing

    from auvfleet.protocol import messages as M

    def members(union) -> list[type]:
        args = typing.get_args(union)
        inner = args[0] if args and typing.get_origin(union) is typing.Annotated else union
        return list(typing.get_args(inner))

    found = [M.Step, M.Ack, M.Progress, M.WaypointFrame, M.ReportFrame, M.ReportEntry]
    found += members(M.Event) + members(M.Action)
    return {m.__name__: m for m in found}


def _section(text: str, name: str) -> str:
    """The text of docs/protocol.md under the heading that names ``name`` (up to the next heading)."""
    m = re.search(rf"^#+ [^\n]*`{name}`[^\n]*\n(.*?)(?=^#|\Z)", text, flags=re.M | re.S)
    assert m, f"docs/protocol.md has no heading naming `{name}`"
    return m.group(1)


@pytest.mark.parametrize("name", sorted(_models()))
def test_protocol_md_documents_every_field_of_every_message(name):
    text = PROTOCOL_MD.read_text()
    section = _section(text, name)
    for field in _models()[name].model_fields:
        # a row of the section's table for it, or the field named in code font
        documented = re.search(rf"^\| {field} \|", section, flags=re.M) or f"`{field}`" in section
        assert documented, f"docs/protocol.md, section {name}: field `{field}` not documented"


def test_protocol_md_states_the_version_and_every_key():
    text = PROTOCOL_MD.read_text()
    assert f"protocol version {PROTOCOL_VERSION}" in text.lower()
    for key in (keys.step_key("<fleet>", 0), keys.ack_key("<fleet>", 0), keys.agent_token("<fleet>", 0),
                keys.world_token("<fleet>"), keys.progress_key("<fleet>")):
        assert f"`{key.replace('/0', '/<id>')}`" in text, key


def test_protocol_md_examples_are_valid_messages():
    """Each ```json block headed by a message name in docs/protocol.md validates as that message."""
    from auvfleet.protocol.codec import decode_frame
    from auvfleet.protocol.messages import Progress

    text = PROTOCOL_MD.read_text()
    blocks = re.findall(r"<!-- example (\w+) -->\n```json\n(.*?)```", text, flags=re.S)
    assert len(blocks) >= 6
    seen: set[str] = set()
    for kind, body in blocks:
        obj = json.loads(body)
        _bytes_in(obj)
        model = {"Step": Step, "Ack": Ack, "Progress": Progress}.get(kind)
        if model is not None:
            msg = model.model_validate(obj)
            seen |= {x.type for x in getattr(msg, "events", []) + getattr(msg, "actions", [])}
            seen.add(kind)
        else:
            import msgpack

            seen.add(type(decode_frame(msgpack.packb(obj, use_bin_type=True))).__name__)
    # an example of every message, event and action
    types = {m.model_fields["type"].default for name, m in _models().items() if "type" in m.model_fields}
    assert seen >= types | {"Step", "Ack", "Progress", "WaypointFrame", "ReportFrame"}, sorted(
        (types | {"Step", "Ack", "Progress", "WaypointFrame", "ReportFrame"}) - seen)


def _bytes_in(obj):
    """JSON has no bytes: the examples write a msgpack bin as {"bin": "<hex>"}; turned into bytes in place."""
    if isinstance(obj, dict):
        for k, v in obj.items():
            if isinstance(v, dict) and set(v) == {"bin"}:
                obj[k] = bytes.fromhex(v["bin"])
            else:
                _bytes_in(v)
    elif isinstance(obj, list):
        for n, v in enumerate(obj):
            if isinstance(v, dict) and set(v) == {"bin"}:
                obj[n] = bytes.fromhex(v["bin"])
            else:
                _bytes_in(v)
