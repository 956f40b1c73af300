"""Drawing the task graph."""

from __future__ import annotations

import numpy as np
import pytest

from helpers.task import ScriptedMonitor, fast_pick_and_place, pick_and_place_world
from revertive.exceptions import ValidationError
from revertive.task import Executor, load_task
from revertive.task.draw import draw, render_ascii, statuses_from_episode, to_dot
from revertive.testing import FakeRobot


def test_render_ascii_marks_statuses_and_the_revert_path():
    g = load_task("pick_and_place")
    text = render_ascii(g, {"pre_pick": "done", "pick": "anomaly"}, ["pick", "pre_pick"])
    lines = text.splitlines()
    assert lines[0] == "pick_and_place"
    assert lines[1].startswith("  [x] pre_pick")
    assert lines[2].startswith("  [!] pick") and "depends on pre_pick" in lines[2]
    assert lines[3].startswith("  [ ] pre_pick_again") and "stable if object held (within 0.1 m of ee" in lines[3]
    assert lines[-1] == "  revert: pick -> pre_pick"
    assert render_ascii(g) == render_ascii(g)  # pure
    with pytest.raises(ValidationError, match="unknown node 'nope'"):
        render_ascii(g, {"nope": "done"})
    with pytest.raises(ValidationError, match="unknown status 'great'"):
        render_ascii(g, {"pick": "great"})


def test_statuses_from_an_episode():
    ep = Executor().run(fast_pick_and_place(), FakeRobot(pick_and_place_world(), place_frame="place_zone"),
                        ScriptedMonitor([("pick", 0.2)]), None, np.random.default_rng(0))
    t_anomaly = ep.anomalies[0]["t"]
    st, path = statuses_from_episode(ep, upto=t_anomaly + 0.05)
    assert st == {"pre_pick": "done", "pick": "anomaly"}  # during the hold, before the revert
    assert path == ["pick", "pre_pick"]
    st_end, path_end = statuses_from_episode(ep)
    assert set(st_end.values()) == {"done"} and path_end == []


def test_dot_source_highlights_the_revert_path():
    g = load_task("pick_and_place")
    src = to_dot(g, {"place": "running"}, ["place", "pre_place"])
    assert '"place" -> "pre_place" [style=dashed' in src and 'color="red"' in src
    assert '"pre_place" -> "place";' in src


def test_draw_png_with_matplotlib(tmp_path):
    g = load_task("drawer")
    out = draw(g, tmp_path / "g.png", {"grip": "anomaly"}, ["grip", "pre_grip"], engine="matplotlib")
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
