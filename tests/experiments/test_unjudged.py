"""Unjudged time in trial records: executions the monitor left unjudged, warmups, and the
disturbances whose onset fell in them."""

from __future__ import annotations

import pytest

from revertive.experiments.trial import _timeline, _unjudged_reason, unjudged_time


def _events():
    return [
        {"t": 0.0, "type": "node_start", "node": "pre_pick"},
        {"t": 2.0, "type": "node_done", "node": "pre_pick"},
        {"t": 2.0, "type": "node_start", "node": "pick"},
        {"t": 2.0, "type": "introspection_unavailable", "node": "pick", "skill": "pick",
         "error": "outside_coverage", "start_distance": 0.3, "goal_distance": 0.01},
        {"t": 3.0, "type": "anomaly", "node": "pick"},
        {"t": 3.5, "type": "revert_start", "node": "pick", "target": "pre_pick"},
        {"t": 3.5, "type": "introspection_unavailable", "node": "pick", "skill": "revert:pre_pick",
         "error": "monitor_reverts=False"},
        {"t": 4.5, "type": "revert_done", "node": "pick"},
        {"t": 4.5, "type": "node_start", "node": "pre_pick"},
    ]


def test_unjudged_spans_have_their_reason_and_duration():
    timeline = _timeline(_events(), 6.0)
    spans = unjudged_time(_events(), timeline, warmup_s=0.025)
    by_reason = {}
    for s in spans:
        by_reason.setdefault(s["reason"], []).append(s)
    assert [s["node"] for s in by_reason["warmup"]] == ["pre_pick", "pre_pick"]
    assert all(s["duration_s"] == pytest.approx(0.025) for s in by_reason["warmup"])
    (gated,) = by_reason["outside_coverage"]
    assert (gated["node"], gated["t_start"], gated["duration_s"]) == ("pick", 2.0, 1.0)
    assert gated["start_distance"] == 0.3 and gated["goal_distance"] == 0.01
    (revert,) = by_reason["revert_unmonitored"]
    assert revert["node"] == "revert:pre_pick" and revert["duration_s"] == pytest.approx(1.0)
    reason = lambda t: _unjudged_reason(t, spans, timeline)  # noqa: E731
    assert reason(1.0) is None  # judged
    assert reason(0.01) == "warmup" and reason(2.5) == "outside_coverage"
    assert reason(3.2) == "between_executions"  # the hold after the anomaly
    assert reason(4.0) == "revert_unmonitored"


def test_a_revert_warmup_spans_the_reverts_first_seconds():
    events = [e for e in _events() if not (e["type"] == "introspection_unavailable"
                                            and e["skill"] == "revert:pre_pick")]
    timeline = _timeline(events, 6.0)
    spans = unjudged_time(events, timeline, warmup_s=0.025, revert_warmup_s=0.3)
    warm = {s["node"]: s["duration_s"] for s in spans if s["reason"] == "warmup"}
    assert warm["revert:pre_pick"] == pytest.approx(0.3) and warm["pre_pick"] == pytest.approx(0.025)
    assert _unjudged_reason(3.7, spans, timeline) == "warmup"
    assert _unjudged_reason(3.9, spans, timeline) is None


def test_each_later_leg_of_a_revert_restarts_its_warmup():
    """The monitor restarts at a retrace leg, so the leg's first seconds are unjudged too (with a
    revert warmup; records without one keep their old spans)."""
    events = [e for e in _events() if not (e["type"] == "introspection_unavailable"
                                            and e["skill"] == "revert:pre_pick")]
    leg = {"t": 4.0, "type": "revert_leg", "node": "pick", "skill": "revert:pre_pick",
           "target": "pre_pick"}
    events.insert(events.index(next(e for e in events if e["type"] == "revert_done")), leg)
    timeline = _timeline(events, 6.0)
    spans = unjudged_time(events, timeline, warmup_s=0.025, revert_warmup_s=0.3)
    legs = [s for s in spans if s["reason"] == "warmup" and s["node"] == "revert:pre_pick"]
    assert [(s["t_start"], round(s["duration_s"], 6)) for s in legs] == [(3.5, 0.3), (4.0, 0.3)]
    assert _unjudged_reason(4.2, spans, timeline) == "warmup"
    assert _unjudged_reason(4.4, spans, timeline) is None
    before = unjudged_time(events, timeline, warmup_s=0.025)
    assert [s["t_start"] for s in before if s["reason"] == "warmup"] == [0.0, 3.5, 4.5]
