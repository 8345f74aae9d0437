"""The viewer's web server: the page, and a websocket that sends it the journal as it grows.

Starlette (ASGI) served by uvicorn, on 127.0.0.1 unless told otherwise. Routes:
``/`` the page, ``/static/...`` its script and style (shipped in the package),
``/ws`` the websocket, ``/journal?from=N`` the same lines as JSON (for scripts),
``/field?t=T`` a current field's grid to draw (or null): ``--field``'s, or the
scenario's own field at world time T (auvfleet/view/current.py).

Each websocket has its own cursor into :class:`~auvfleet.view.source.JournalLines`
and is sent what is new at most :data:`SEND_EVERY_S` apart: a slow browser gets
larger messages less often, and nothing it does reaches the world (the live source
only ever reads the fleet's view key).
"""

from __future__ import annotations

import asyncio
import logging
import threading
import time
from contextlib import asynccontextmanager
from pathlib import Path
from typing import Any, Callable

from starlette.applications import Starlette
from starlette.requests import Request
from starlette.responses import FileResponse, JSONResponse, Response
from starlette.routing import Mount, Route, WebSocketRoute
from starlette.staticfiles import StaticFiles
from starlette.websockets import WebSocket, WebSocketDisconnect

from .source import JournalLines

__all__ = ["SEND_EVERY_S", "check_field", "make_app", "serve"]

log = logging.getLogger("auvfleet.view")

STATIC = Path(__file__).parent / "static"
#: the websocket's pace: at most 10 messages a second to each page
SEND_EVERY_S = 0.1


def _message(journal: JournalLines, start: int, lines: list[str]) -> str:
    # the lines are JSON already: no decoding and encoding again
    import json

    head = json.dumps({"mode": journal.mode, "status": journal.status, "from": start})
    return head[:-1] + ', "entries": [' + ",".join(lines) + "]}"


def make_app(journal: JournalLines, *, on_startup: Callable[[], None] | None = None,
             on_shutdown: Callable[[], None] | None = None, field: dict[str, Any] | None = None) -> Starlette:
    """The viewer's ASGI app over ``journal``; ``field``: a current field's grid for ``/field`` (:func:`check_field`)."""

    async def index(request: Request) -> Response:
        return FileResponse(STATIC / "index.html", headers={"Cache-Control": "no-store"})

    async def lines(request: Request) -> Response:
        start = int(request.query_params.get("from", "0") or 0)
        import json

        return JSONResponse({"mode": journal.mode, "status": journal.status, "from": start, "count": len(journal),
                             "entries": [json.loads(x) for x in journal.since(start)]})

    async def ws(socket: WebSocket) -> None:
        await socket.accept()
        cursor, said = 0, None
        # the page sends nothing; receiving tells when it (or the server, shutting down) closes
        receiver = asyncio.ensure_future(socket.receive())
        try:
            while True:
                new = journal.since(cursor)
                if new or journal.status != said:
                    said = journal.status
                    await socket.send_text(_message(journal, cursor, new))
                    cursor += len(new)
                done, _ = await asyncio.wait({receiver}, timeout=SEND_EVERY_S)
                if receiver in done:
                    if receiver.result()["type"] == "websocket.disconnect":
                        return
                    receiver = asyncio.ensure_future(socket.receive())
        except WebSocketDisconnect:
            pass  # the page was closed
        except RuntimeError as exc:  # sent on a socket that closed meanwhile
            log.info("websocket closed: %s", exc)
        finally:
            receiver.cancel()

    @asynccontextmanager
    async def lifespan(app: Starlette):  # noqa: ARG001 - Starlette API
        if on_startup is not None:
            on_startup()
        try:
            yield
        finally:
            if on_shutdown is not None:
                on_shutdown()

    from starlette.concurrency import run_in_threadpool

    from .current import PageField

    page_field = PageField(journal, field)

    async def current_field(request: Request) -> Response:
        raw = request.query_params.get("t")
        try:
            t = float(raw) if raw not in (None, "") else None
            # (the first answer reads the file: in a thread, the websockets go on meanwhile)
            return JSONResponse(await run_in_threadpool(page_field.grid, t))
        except ValueError as exc:
            return JSONResponse({"error": f"t={raw}: {exc}"}, status_code=400)

    return Starlette(routes=[
        Route("/", index),
        Route("/journal", lines),
        Route("/field", current_field),
        Route("/favicon.ico", lambda request: Response(status_code=204)),
        WebSocketRoute("/ws", ws),
        Mount("/static", StaticFiles(directory=STATIC), name="static"),
    ], lifespan=lifespan)


def check_field(field: Any) -> dict[str, Any]:
    """A current field's grid as the page draws it: ``{"x": [nx], "y": [ny], "u": [ny][nx], "v": [ny][nx]}``.

    x, y in metres (the scenario's frame, increasing), u, v the east and north current in
    m/s at (x[i], y[j]) as ``u[j][i]`` (null where there is none). ValueError naming what is wrong.
    """
    import math

    if not isinstance(field, dict):
        raise ValueError("a current field: not an object with x, y, u, v")
    for k in ("x", "y", "u", "v"):
        if k not in field:
            raise ValueError(f"a current field: no {k!r}")
    x, y = field["x"], field["y"]
    for name, axis in (("x", x), ("y", y)):
        if not (isinstance(axis, list) and len(axis) >= 2 and all(isinstance(a, (int, float)) and math.isfinite(a)
                                                                   for a in axis)
                and all(b > a for a, b in zip(axis, axis[1:]))):
            raise ValueError(f"a current field: {name} is not at least 2 increasing finite numbers")
    for name in ("u", "v"):
        rows = field[name]
        if not (isinstance(rows, list) and len(rows) == len(y) and all(isinstance(r, list) and len(r) == len(x)
                                                                       for r in rows)):
            raise ValueError(f"a current field: {name} is not {len(y)} rows of {len(x)}")
        for r in rows:
            for w in r:
                if w is not None and not (isinstance(w, (int, float)) and math.isfinite(w)):
                    raise ValueError(f"a current field: {name} has {w!r}")
    return {k: field[k] for k in ("x", "y", "u", "v")}


def serve(journal: JournalLines, *, host: str = "127.0.0.1", port: int = 0, say: Callable[[str], None] = print,
          live: dict[str, Any] | None = None, field: dict[str, Any] | None = None) -> None:
    """Serve the page until SIGINT/SIGTERM; says its URL once it answers. ``live``: run_live's arguments (a live fleet)."""
    import socket

    import uvicorn

    stop = threading.Event()
    thread: threading.Thread | None = None
    failure: list[BaseException] = []

    def follow() -> None:
        from .source import run_live

        try:
            run_live(journal, stop=stop, **(live or {}))
        except Exception as exc:  # said on the page and the console: the page still serves what it has
            failure.append(exc)
            journal.status = f"live source stopped: {exc}"
            log.error("live source stopped: %s", exc)

    def start() -> None:
        nonlocal thread
        if live is not None:
            thread = threading.Thread(target=follow, name="auvfleet-view-live", daemon=True)
            thread.start()

    def shutdown() -> None:
        stop.set()
        if thread is not None:
            thread.join(timeout=5)

    sock = socket.socket(socket.AF_INET6 if ":" in host else socket.AF_INET, socket.SOCK_STREAM)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    sock.bind((host, port))
    sock.listen(128)  # (a browser that comes before uvicorn's loop waits in the backlog, not refused)
    shown = f"[{host}]" if ":" in host else host
    config = uvicorn.Config(make_app(journal, on_startup=start, on_shutdown=shutdown, field=field), log_level="warning",
                            ws="websockets-sansio", lifespan="on", timeout_graceful_shutdown=1)
    server = uvicorn.Server(config)

    def announce() -> None:
        """The URL once the page answers: uvicorn accepts, and the page and its script were served once (the
        first request of a process pays its imports and thread pool: 0.2-0.5 s here, more on a loaded machine)."""
        import urllib.request

        while not server.started and not server.should_exit:
            time.sleep(0.02)
        if not server.started:
            return
        url = f"http://{shown}:{sock.getsockname()[1]}/"
        for path in ("", "static/view.js", "static/view.css"):
            try:
                with urllib.request.urlopen(url + path, timeout=10) as r:  # noqa: S310 - our own address
                    r.read()
            except OSError as exc:  # (said anyway: the page may still answer)
                log.warning("view: %s%s: %s", url, path, exc)
        say(f"view: {url}")

    threading.Thread(target=announce, name="auvfleet-view-announce", daemon=True).start()
    server.run(sockets=[sock])
