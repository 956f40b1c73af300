"""AlarmTracker: onset and offset events from verdicts, with the alarm's peak."""

from __future__ import annotations

import math

import numpy as np

from revertive.introspection.alarms import AlarmKind, AlarmTracker
from revertive.verdict import Verdict


def _v(t, skill, anomalous, metric=0.0, threshold=1.0, reason=None):
    reason = reason or ("threshold" if anomalous else "nominal")
    return Verdict(float(t), skill, anomalous, metric, threshold, 0.0, reason)


def _run(verdicts):
    tracker = AlarmTracker()
    events = [e for v in verdicts for e in tracker.update(v)]
    return events + tracker.close(), tracker


def test_one_alarm_onset_offset_and_peak_above_threshold():
    metrics = [0.1, 0.2, 1.5, 3.0, 2.0, 0.5, 0.3]
    events, tracker = _run([_v(t, "pick", m > 1.0, m) for t, m in enumerate(metrics)])
    assert [e.kind for e in events] == [AlarmKind.ONSET, AlarmKind.OFFSET]
    onset, offset = events
    assert (onset.t, onset.peak_metric, onset.n_samples, onset.duration) == (2.0, 1.5, 1, 0.0)
    assert (offset.t, offset.peak_metric, offset.peak_t) == (5.0, 3.0, 3.0)
    assert (offset.duration, offset.n_samples, offset.skill) == (3.0, 3, "pick")
    assert tracker.n_alarms == 1 and not tracker.active


def test_peak_below_threshold_for_falling_metrics():
    # F1: the metric (L) falls below its threshold; the peak is the lowest L relative to it
    vs = [_v(0, "s", False, -1, -5), _v(1, "s", True, -6, -5), _v(2, "s", True, -9, -6),
          _v(3, "s", True, -8, -7), _v(4, "s", False, -4, -7)]
    events, _ = _run(vs)
    assert events[-1].peak_metric == -9 and events[-1].peak_threshold == -6


def test_missing_samples_neither_end_nor_extend_an_alarm():
    vs = [_v(0, "s", True, 2.0), _v(1, "s", False, math.nan, reason="missing"),
          _v(2, "s", True, 2.5), _v(3, "s", False, 0.2)]
    events, _ = _run(vs)
    assert [e.kind for e in events] == [AlarmKind.ONSET, AlarmKind.OFFSET]
    assert events[1].n_samples == 2 and events[1].t == 3.0


def test_dropout_verdicts_do_not_set_the_peak():
    vs = [_v(0, "s", True, 5.0), _v(1, "s", True, 99.0, reason="dropout"), _v(2, "s", False)]
    events, _ = _run(vs)
    assert events[1].peak_metric == 5.0 and events[1].reason == "threshold"


def test_skill_switch_and_close_end_alarms():
    vs = [_v(0, "a", True, 2.0), _v(1, "a", True, 3.0), _v(2, "b", True, 4.0), _v(3, "b", True, 5.0)]
    events, tracker = _run(vs)
    kinds = [(e.kind.value, e.skill, e.t) for e in events]
    assert kinds == [("onset", "a", 0.0), ("offset", "a", 1.0), ("onset", "b", 2.0),
                     ("offset", "b", 3.0)]
    assert tracker.n_alarms == 2
    assert AlarmTracker().close() == []


def test_idle_verdict_ends_the_alarm_and_to_dict_is_json_ready():
    vs = [_v(0, "a", True, math.nan, math.nan), _v(1, "", False, math.nan, math.nan, "idle")]
    events, _ = _run(vs)
    d = events[1].to_dict()
    assert d["kind"] == "offset" and d["peak_metric"] is None and d["t"] == 0.0


def test_tracker_on_a_real_monitor_matches_the_flag_edges(library, generator):
    rng = np.random.default_rng(5)
    skill = generator.skills[0]
    X = generator.disturbed(skill, 1, rng, strength=3.0)[0][0]
    verdicts = library.monitor().run(skill, X)
    flags = np.array([v.anomalous for v in verdicts])
    events, _ = _run(verdicts)
    rises = np.flatnonzero(np.diff(np.r_[0, flags.astype(int)]) == 1)
    onsets = [e for e in events if e.kind is AlarmKind.ONSET]
    assert len(onsets) == len(rises) >= 1
    assert [e.t for e in onsets] == [verdicts[i].t for i in rises]
