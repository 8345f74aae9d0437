"""The scene's frequent Foxglove messages written directly (auvfleet/scene_encode.py) are the SDK's bytes, exactly."""

from __future__ import annotations

import math

import orjson
import pytest

from auvfleet.engine import run_inproc
from auvfleet.export import Messages
from auvfleet.protocol.scenario import load_scenario
from auvfleet.scene import Scene
from auvfleet.scene_encode import LEVELS, LINE_TYPES, SdkEncoder, WireEncoder

from .conftest import EXAMPLES
from .foxglove_check import Checker

RUNS = {  # scenario, run_inproc's arguments: stops, departures, links, estimates, a leader's death, a field
    "example3": ("example3.toml", {}),
    "example3, the leader and agent 4 killed": ("example3.toml", {"kill": {1: 20.0, 4: 35.0}}),
    "example5": ("example5.toml", {}),
    "grid25": ("grid25.toml", {}),
    "example3-gyre": ("example3-gyre.toml", {}),
}


@pytest.fixture(scope="module", params=sorted(RUNS))
def journal(request):
    name, kw = RUNS[request.param]
    journal: list[dict] = []
    run_inproc(load_scenario(EXAMPLES / name), journal=journal, **kw)
    return journal


def test_a_scene_written_directly_sends_the_sdks_bytes_message_for_message(journal):
    from auvfleet.current_grid import grid_for_header

    sdk, wire = Scene(sdk=True, current=grid_for_header), Scene(current=grid_for_header)
    n, long = 0, 0
    for entry in journal:
        want, got = sdk.feed(entry), wire.feed(entry)
        assert got == want, entry
        n += len(got)
        long += sum(len(o.data) >= 128 for o in got)
    assert n > len(journal) and long > 0  # (lengths of two varint bytes too: tracks, links)


def test_every_part_with_awkward_values_is_the_sdks():
    sdk, wire = SdkEncoder(), WireEncoder()
    times = [0, 1, 999_999_999, 1_000_000_000, 1_249_084_800_000_000_000, 1_249_084_800_123_456_789,
             4_102_444_800_999_999_999]  # (1970, a second, 2009 and its nanos, 2100)
    xys = [(0.0, 0.0), (-0.0, 0.0), (0, 5), (1.5, -0.0), (-1e-300, 2.5e12), (123.456, -7.0), (math.pi, 0.1)]
    for ns in times:
        for x, y in xys:
            assert wire.frame_transform(ns, "a12", x, y) == sdk.frame_transform(ns, "a12", x, y), (ns, x, y)
        for level in LEVELS:
            for text, name in [("", ""), ("a1: waypoint", "a1"), ("é" * 100, "world"), ("x" * 20_000, "a3")]:
                assert wire.log(ns, level, text, name) == sdk.log(ns, level, text, name)
        for words, ring in [(["a1", "surfaced"], True), (["a1", "diving", "leader", "lost"], False), (["a1"], False)]:
            for color in [(0.0, 0.2, 0.4, 1.0), (0.0, 0.0, 0.0, 0.0)]:
                got = wire.update([wire.vehicle(ns, 1, 3.0, color, words, ring)])
                assert got == sdk.update([sdk.vehicle(ns, 1, 3.0, color, words, ring)])
        for w in [(0, 0), (10.0, -3.5), (-0.0, 1e6)]:
            for d in (0.0, 2.0, 12.5):
                assert wire.update([wire.waypoint(ns, 7, w, d)]) == sdk.update([sdk.waypoint(ns, 7, w, d)])
        assert wire.update([wire.empty(ns, "world", "a7/waypoint")]) == sdk.update([sdk.empty(ns, "world", "a7/waypoint")])
        for kind in LINE_TYPES:
            for count in (0, 1, 2, 7, 900):  # (900 points: an entity over 16 kB, a length of three varint bytes)
                pts = [(i * 1.25 - 3.0, (i % 5) * -2.0) for i in range(count)]
                for thickness in (0.0, 1.5):
                    got = wire.lines(ns, "a2/track", kind, thickness, [wire.point(x, y) for x, y in pts], (0.5, 0.5, 0.5, 1.0))
                    want = sdk.lines(ns, "a2/track", kind, thickness, [sdk.point(x, y) for x, y in pts], (0.5, 0.5, 0.5, 1.0))
                    assert wire.update([got, got]) == sdk.update([want, want]), (kind, count)
    assert len(wire.update([got])) > 16_384


def test_what_is_written_directly_reads_as_foxgloves_schemas(journal):
    checkers: dict[str, Checker] = {}
    messages = Messages()
    for entry in journal[:400]:
        for m in messages.feed(entry):
            c = checkers.get(m.schema) or checkers.setdefault(m.schema, Checker(m.schema, m.schema_encoding,
                                                                                  m.schema_data))
            c.decode(m.data)
    assert {"foxglove.FrameTransform", "foxglove.SceneUpdate", "foxglove.Log"} <= set(checkers)


def test_the_json_channels_carry_the_journals_own_line(journal):
    from auvfleet.world.events import encode_lines

    lines = encode_lines(journal).splitlines()  # (the world's journal, as written to events.jsonl and the view feed)
    live, export = Messages(), Messages()
    for line in lines:
        entry = orjson.loads(line)  # (the live server's and the export's reading of it)
        given, made = live.feed(entry, line + b"\n")[0], export.feed(entry)[0]
        assert given.data == line == made.data
