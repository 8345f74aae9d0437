"""events.jsonl as written: whole batches, the same on the loop or from a thread, cut back on a refused write (issue 24)."""

from __future__ import annotations

import errno
import os

from bench.bench_journal import journal_batches
from auvfleet.world import events as events_mod
from auvfleet.world.events import EventsWriter, read_events

from .conftest import EXAMPLES


def _write_all(folder, batches, **kw):
    seen: list[tuple[int, str]] = []
    with EventsWriter(folder, on_written=lambda first, text: seen.append((first, text)), **kw) as w:
        for b in batches:
            w.write(b)
        assert w.sync()
    return w, seen


def test_the_thread_writes_what_the_loop_writes(tmp_path):
    batches, _ = journal_batches(EXAMPLES / "example3.toml")
    loop, seen_loop = _write_all(tmp_path / "a", batches)
    thread, seen_thread = _write_all(tmp_path / "b", batches, background=True)
    text = (tmp_path / "a" / "events.jsonl").read_bytes()
    assert text == (tmp_path / "b" / "events.jsonl").read_bytes()
    assert loop.count == loop.written == thread.written == sum(map(len, batches))
    assert loop.writes == len(batches) and 1 <= thread.writes <= len(batches)  # (gathered batches: fewer writes)
    for seen in (seen_loop, seen_thread):  # the view's lines: contiguous, in order, the file's
        at = 0
        for first, chunk in seen:
            assert first == at
            at += chunk.count("\n")
        assert "".join(c for _, c in seen).encode() == text


def test_a_refused_write_is_cut_back_and_stops_the_writing(tmp_path, monkeypatch):
    batches, _ = journal_batches(EXAMPLES / "example3.toml")
    real, calls = os.write, {"n": 0}

    def write(fd, data):
        calls["n"] += 1
        if calls["n"] == 40:  # half of this batch reaches the disk, then it is full
            real(fd, bytes(data[: len(data) // 2]))
            raise OSError(errno.ENOSPC, "No space left on device")
        return real(fd, data)

    monkeypatch.setattr(events_mod.os, "write", write)
    with EventsWriter(tmp_path) as w:
        for b in batches:
            w.write(b)
    assert w.failed is not None and w.failed.startswith(f"disk full writing {tmp_path / 'events.jsonl'} at t = ")
    assert "events.jsonl is whole up to stop" in w.failed and f"`auvfleet record {tmp_path}`" in w.failed
    entries, cut = read_events(tmp_path / "events.jsonl")
    assert cut is None  # the half batch was cut back out: every line whole
    assert len(entries) == w.written == sum(map(len, batches[:39]))
    assert calls["n"] == 40  # nothing written after the refusal


def _stdlib(entries):
    import json

    return [json.loads(json.dumps(e, default=events_mod.json_default)) for e in entries]


def test_the_lines_parse_to_what_the_stdlib_json_made_of_every_example(tmp_path):
    """orjson writes the journal (issue 24, item 7): each line reads back as the stdlib's encoding of its entry did."""
    import json

    for name in ("example1.toml", "example2.toml", "example3.toml", "example4.toml", "example5.toml"):
        batches, _ = journal_batches(EXAMPLES / name)
        scenario = EXAMPLES / name
        entries = [e for b in batches for e in b]
        lines = events_mod.encode_lines(entries).decode("utf-8").splitlines()
        assert [json.loads(x) for x in lines] == _stdlib(entries), scenario.name
        assert lines[1].startswith('{"kind":'), lines[1][:40]  # compact: no space after ',' or ':'


def test_values_beyond_plain_json_read_back_as_before(tmp_path):
    import numpy as np

    entries = [
        {"kind": "x", "a": np.float64(0.1), "b": np.arange(3), "c": b"\x01\xff", 7: "int key", "d": (1.5, -0.0)},
        {"kind": "y", "text": "caf\u00e9 \u2014 \u00b0", "tiny": 1e-05, "big": 1e22, "nested": {"k": [None, True]}},
        {"kind": "z", "huge": 2 ** 70},  # beyond orjson's 64 bits: the stdlib writes that batch
        {"kind": "w", "key": "bad \udcff surrogate"},  # (orjson refuses lone surrogates too)
    ]
    for batch in ([entries[0], entries[1]], [entries[2]], [entries[3]], entries):
        lines = events_mod.encode_lines(batch).decode("utf-8").splitlines()
        import json

        assert [json.loads(x) for x in lines] == _stdlib(batch)
    with EventsWriter(tmp_path) as w:
        w.write(entries[:2])
        w.write(entries[2:])
    got, cut = read_events(tmp_path / "events.jsonl")
    assert cut is None and got == _stdlib(entries)
