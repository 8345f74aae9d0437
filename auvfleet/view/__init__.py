"""Watch a fleet in the browser: live (over Zenoh, an observer) or a finished run replayed.

- :mod:`auvfleet.view.source`: the journal lines the page is drawn from, merged in
  order from the world's view key and its journal queryable (live), or read from a
  run directory's events.jsonl (replay).
- :mod:`auvfleet.view.server`: a Starlette app (served by uvicorn, 127.0.0.1 by
  default) with the page and a websocket that sends it the journal as it grows.
- ``static/``: the page (plain HTML, SVG and JavaScript shipped in the package:
  nothing is fetched at run time). Its one reducer of journal entries draws live and
  replay alike.
"""
