"""Scoring against ground truth and the report (Markdown, Parquet, HTML opened in a real browser)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from helpers.browser import chromium, render, screenshot_ink
from revertive.experiments.campaign import TrialSpec, record_path, write_json_atomic
from revertive.experiments.report import write_report
from revertive.experiments.scoring import score_campaign


def _record(trial_id, model, condition, disturbances, flags, success, duration=20.0,
            policy="revert", index=0, unjudged=()):
    task, dist = "pick_and_place", "human" if disturbances else "none"
    spec = TrialSpec(trial_id, task, model, dist, condition, index, 0, (0, 0, 0, index),
                     policy=policy)
    timeline = [
        {"node": "pre_pick", "t_start": 0.0, "t_end": 5.0, "kind": "skill"},
        {"node": "pick", "t_start": 5.0, "t_end": 8.0, "kind": "skill"},
        {"node": "revert:pre_pick", "t_start": 8.0, "t_end": 9.0, "kind": "revert"},
        {"node": "pre_pick", "t_start": 9.0, "t_end": duration, "kind": "skill"},
    ]
    return {
        "spec": spec.to_dict(), "status": "ok", "error": None, "runtime": {"wall_s": 1.0},
        "result": {
            "success": success, "disturbances": disturbances, "flags": flags,
            "reverts": [{"t": f["t"], "from": f["node"], "to": "pre_pick"} for f in flags],
            "duration_s": duration, "timeline": timeline,
            "detections": [0.05] * len(flags), "unjudged": list(unjudged),
        },
    }


def _records():
    d = lambda t, node: {"t": t, "node": node, "kind": "human", "magnitude": 80.0}  # noqa: E731
    f = lambda t, node: {"t": t, "node": node}  # noqa: E731
    return [
        # trial a: two disturbances, both detected (one flag arrives in the next node: still its TP)
        _record("a", "shdp", "one_per_node", [d(2.0, "pre_pick"), d(7.9, "pick")],
                [f(2.05, "pre_pick"), f(8.2, "revert:pre_pick")], True),
        # trial b: one detected, one missed, one false alarm in pick
        _record("b", "shdp", "one_per_node", [d(2.0, "pre_pick"), d(6.0, "pick")],
                [f(2.1, "pre_pick"), f(4.0, "pre_pick")], False),
        # nominal trial with one false alarm over 20 s
        _record("c", "shdp", "nominal", [], [f(3.0, "pick")], True),
        _record("d", "shdp", "nominal", [], [], True),
    ]


def test_scores_follow_the_matching_rule():
    cells = {c.condition: c for c in score_campaign(_records())}
    c = cells["one_per_node"]
    assert (c.n_tp, c.n_fp, c.n_fn) == (3, 1, 1)
    assert c.micro_recall == pytest.approx(3 / 4) and c.micro_precision == pytest.approx(3 / 4)
    assert c.recovery_rate == pytest.approx(0.5)
    assert c.per_node_recall == {"pre_pick": 1.0, "pick": 0.5}
    assert c.macro_recall == pytest.approx(0.75)
    assert c.median_delay_s == pytest.approx(0.1)
    n = cells["nominal"]
    assert n.trials_without_false_alarm == pytest.approx(0.5)
    assert n.false_alarms_per_minute == pytest.approx(1 / (40 / 60))


def _paired_records():
    """Four specs under policies none and revert: none fails 1, 2; revert rescues 1, harms 3."""
    d = {"t": 2.0, "node": "pre_pick", "kind": "human", "magnitude": 80.0}
    none_ok = [True, False, False, True]
    revert_ok = [True, True, False, False]
    span = {"node": "pick", "reason": "outside_coverage", "t_start": 1.9, "t_end": 4.9,
            "duration_s": 3.0}
    out = []
    for i in range(4):
        out.append(_record(f"n{i}", "shdp", "one_per_node", [dict(d)], [], none_ok[i],
                           policy="none", index=i))
        dist = dict(d, unjudged="outside_coverage") if i == 0 else dict(d)
        out.append(_record(f"r{i}", "shdp", "one_per_node", [dist], [{"t": 2.05, "node": "pre_pick"}],
                           revert_ok[i], policy="revert", index=i,
                           unjudged=[span] if i == 0 else ()))
    return out


def test_rescue_and_harm_are_measured_against_the_counterfactual_twin():
    cells = {c.policy: c for c in score_campaign(_paired_records())}
    revert, blind = cells["revert"], cells["none"]
    assert (revert.n_would_fail, revert.n_would_succeed) == (2, 2)
    assert revert.rescue_rate == pytest.approx(0.5) and revert.harm_rate == pytest.approx(0.5)
    assert blind.rescue_rate == 0.0 and blind.harm_rate == 0.0
    lo, hi = revert.rescue_ci  # Wilson 1/2: 9.5 % - 90.5 %
    assert lo == pytest.approx(0.0945, abs=1e-3) and hi == pytest.approx(0.9055, abs=1e-3)
    assert revert.recovery_ci[0] < revert.recovery_rate < revert.recovery_ci[1]
    assert revert.reverts_per_trial == pytest.approx(1.0)
    assert revert.n_unjudged_executions == 1 and revert.unjudged_s == pytest.approx(3.0)
    assert revert.disturbances_unjudged == {"outside_coverage": 1}


def test_wilson_interval_edges():
    from revertive.experiments.scoring import wilson_interval

    lo, hi = wilson_interval(27, 27)
    assert hi == pytest.approx(1.0) and lo == pytest.approx(0.8754, abs=1e-3)
    assert all(np.isnan(wilson_interval(0, 0)))


def test_report_has_table_two_and_the_policy_figure(tmp_path):
    for r in _paired_records():
        write_json_atomic(record_path(tmp_path, r["spec"]["trial_id"]), r)
    write_report(tmp_path)
    md = (tmp_path / "report.md").read_text()
    assert "Table II" in md and "| none |" in md and "1/2 50.0% [9-91]" in md
    assert (tmp_path / "figures" / "success_per_policy.png").is_file()
    scores = json.loads((tmp_path / "scores.json").read_text())
    cell = next(c for c in scores["cells"] if c["policy"] == "revert")
    for key in ("recovery_rate", "rescue_rate", "harm_rate", "n_trials", "n_would_fail",
                "rescue_ci", "harm_ci", "recovery_ci"):
        assert key in cell
    assert cell["n_would_fail"] == 2 and len(cell["rescue_ci"]) == 2


def test_report_files(tmp_path):
    for r in _records():
        write_json_atomic(record_path(tmp_path, r["spec"]["trial_id"]), r)
    summary = write_report(tmp_path, provenance={"command": "test"})
    assert summary["n_records"] == 4
    md = (tmp_path / "report.md").read_text()
    assert "Table I" in md and "(82.0%)" in md  # the paper's sHDP value beside ours
    import pyarrow.parquet as pq

    table = pq.read_table(tmp_path / "trials.parquet")
    assert table.num_rows == 4 and set(table.column("trial_id").to_pylist()) == {"a", "b", "c", "d"}
    scores = json.loads((tmp_path / "scores.json").read_text())
    assert {c["condition"] for c in scores["cells"]} == {"one_per_node", "nominal"}


def test_html_report_renders_in_headless_browser(tmp_path):
    chromium()
    for r in _records() + _paired_records():
        write_json_atomic(record_path(tmp_path, r["spec"]["trial_id"]), r)
    write_report(tmp_path)
    page = (tmp_path / "report.html").read_text()
    counts, dom = render(page, tmp_path)
    assert int(counts["images"]) >= 3 and counts["broken"] == "0" and counts["errors"] == "0"
    assert "<table>" in dom and "Table I" in dom and "Table II" in dom
    assert dom.count("<table>") >= 3 and "Success per policy" in dom
    ink = screenshot_ink(tmp_path / "report.html", tmp_path)
    assert 0.01 < ink < 0.9, f"screenshot looks blank or black (ink fraction {ink:.3f})"
