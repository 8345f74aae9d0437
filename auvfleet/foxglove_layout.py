"""A Foxglove layout for a run: 3D, Map, Plot and Log panels on the channels of auvfleet/scene.py and export.py.

Built with the Foxglove SDK's layout model (``foxglove.layouts``), so the file is in the
format Foxglove reads. ``python -m auvfleet.foxglove_layout [SCENARIO] > layout.json``
writes one for a scenario's agents (default: example 3's five; docs/foxglove-layout.json
is that one): import it in Foxglove (Layouts, Import from file) and open a run's MCAP
or connect to ``auvfleet run --foxglove`` / ``auvfleet foxglove``.
"""

from __future__ import annotations

import json
import sys
from typing import Any, Iterable

__all__ = ["layout", "layout_json"]


def layout(agents: Iterable[int]) -> Any:
    """The layout (a ``foxglove.layouts.Layout``) for a fleet of ``agents``."""
    import foxglove.layouts as fl

    ids = sorted(int(a) for a in agents)
    scene_topics = {f"/agent/{a}/scene": fl.BaseRendererSceneUpdateTopicSettings(visible=True) for a in ids}
    scene_topics["/world/scene"] = fl.BaseRendererSceneUpdateTopicSettings(visible=True)
    three_d = fl.ThreeDeePanel(title="fleet (3D, metres)", config=fl.ThreeDeeConfig(
        follow_tf="world", fixed_frame="world", follow_mode="follow-none", topics=scene_topics,
        layers={"grid": fl.BaseRendererGridLayerSettings(visible=True, frame_id="world", size=1000.0, divisions=20)}))
    fixes = [f"/agent/{a}/fix" for a in ids]
    map_panel = fl.MapPanel(title="fleet (map; geo-referenced scenarios)", config=fl.MapConfig(
        layer="map", zoom_level=15, follow_topic=fixes[0] if fixes else None,
        topic_config={t: fl.MapTopicSettings(history_mode="all") for t in fixes}))
    spread = fl.PlotPanel(title="position x (m)", config=fl.PlotConfig(
        paths=[fl.PlotSeries(value=f"/agent/{a}/stop.stop.x[0]", label=f"a{a} x", timestamp_method="receiveTime")
               for a in ids], show_legend=True, x_axis_val="timestamp"))
    radio = fl.PlotPanel(title="radio (cumulative frames)", config=fl.PlotConfig(
        paths=[fl.PlotSeries(value=f"/world/totals.radio.{k}", label=k, timestamp_method="receiveTime")
               for k in ("frames_tx", "frames_rx", "dropped_range")]
        + [fl.PlotSeries(value=f"/world/estimate.estimate.mu[{i}]", label=f"estimate mu[{i}] (m/s)",
                         timestamp_method="receiveTime") for i in (0, 1)],
        show_legend=True, x_axis_val="timestamp"))
    log = fl.LogPanel(title="actions and events", config=fl.LogConfig(topic_to_render="/log", show_name=True,
                                                                     show_level=True, show_time=True))
    return fl.Layout(content=fl.SplitContainer(direction="row", items=[
        fl.SplitItem(proportion=3, content=fl.SplitContainer(direction="column", items=[
            fl.SplitItem(proportion=2, content=three_d), fl.SplitItem(proportion=1, content=log)])),
        fl.SplitItem(proportion=2, content=fl.SplitContainer(direction="column", items=[
            fl.SplitItem(proportion=1, content=map_panel), fl.SplitItem(proportion=1, content=spread),
            fl.SplitItem(proportion=1, content=radio)])),
    ]))


def layout_json(agents: Iterable[int]) -> str:
    """:func:`layout` as indented JSON text."""
    return json.dumps(json.loads(layout(agents).to_json()), indent=2) + "\n"


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if argv:
        from pathlib import Path

        from auvfleet.protocol.scenario import load_scenario

        agents = [a.id for a in load_scenario(Path(argv[0])).agents]
    else:
        agents = [1, 2, 3, 4, 5]
    sys.stdout.write(layout_json(agents))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
