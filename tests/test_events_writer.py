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
