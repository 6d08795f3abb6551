"""The viewer layout is a pure function of the flights' entity paths."""

from __future__ import annotations

import rerun.blueprint as rrb

from windscope.replay import EntityPaths, replay_blueprint


def _views(item: object) -> list[rrb.View]:
    """The views of a container, depth first."""
    if isinstance(item, rrb.Container):
        return [view for child in item.contents for view in _views(child)]
    assert isinstance(item, rrb.View)
    return [item]


def test_the_3d_scene_is_large_with_the_time_series_beside_it_and_map_and_histogram_in_tabs() -> None:
    blueprint = replay_blueprint([EntityPaths()], 600.0, map_zoom=17.0)
    root = blueprint.root_container
    assert isinstance(root, rrb.Horizontal) and list(root.column_shares) == [3, 2]
    scene, series = root.contents
    assert isinstance(scene.contents[0], rrb.Spatial3DView) and scene.contents[0].origin == "world"
    tabs = scene.contents[1]
    assert isinstance(tabs, rrb.Tabs) and tabs.active_tab == 0
    assert [type(v).__name__ for v in tabs.contents] == ["MapView", "TensorView", "TextDocumentView"]
    assert [v.origin for v in tabs.contents] == ["map", "histogram/drag_body", "notes"]
    plots = [v.origin for v in _views(series)]
    assert plots == [
        "plots/wind/east",
        "plots/wind/north",
        "plots/wind/speed",
        "plots/wind/direction",
        "plots/drag/global",
        "plots/drag/body",
        "plots/rotors",
        "plots/attitude",
        "plots/ground_speed",
    ]
    assert all(isinstance(v, rrb.TimeSeriesView) for v in _views(series))
    assert blueprint.time_panel.timeline == "utc"


def test_overlaid_flights_get_their_own_histogram_and_notes_and_the_flight_time_axis() -> None:
    blueprint = replay_blueprint([EntityPaths("a"), EntityPaths("b")], 60.0, notes_first=True)
    tabs = blueprint.root_container.contents[0].contents[1]
    assert [v.origin for v in tabs.contents] == [
        "map",
        "histogram/drag_body/a",
        "histogram/drag_body/b",
        "notes/a",
        "notes/b",
    ]
    assert tabs.active_tab == "notes a"
    assert blueprint.time_panel.timeline == "flight_time"
    # The same input gives the same layout: nothing else goes in.
    again = replay_blueprint([EntityPaths("a"), EntityPaths("b")], 60.0, notes_first=True)
    assert [v.origin for v in _views(again.root_container)] == [v.origin for v in _views(blueprint.root_container)]
