"""Live streaming: JSON-line parsing, skill switches, error lines, UDP input, evaluation."""

from __future__ import annotations

import io
import json
import socket
import threading

import numpy as np
import pytest

from helpers.recordings import smooth_trial
from revertive.exceptions import ValidationError
from revertive.introspection.alarms import AlarmTracker
from revertive.introspection.evaluation import evaluate_library
from revertive.io import anomaly_event
from revertive.io.stream import StreamMonitor, parse_sample, udp_lines


def _lines(rec, skill_every_line: bool = True) -> list[str]:
    out, last = [], None
    for i in range(len(rec)):
        obj = {"t": float(rec.t[i]), "x": rec.X[i].tolist()}
        if skill_every_line or rec.skill[i] != last:
            obj["skill"] = str(rec.skill[i])
        last = rec.skill[i]
        out.append(json.dumps(obj))
    return out


def test_parse_sample_forms_and_errors():
    s = parse_sample('{"t": 1.5, "pose": [0,0,0,0,0,0,1], "wrench": [1,2,3,4,5,null]}')
    assert s.t == 1.5 and s.skill is None and np.isnan(s.x[12]) and s.x[7] == 1.0
    assert parse_sample('{"x": [0,0,0,0,0,0,1,0,0,0,0,0,0], "skill": null}').skill == ""
    bad = {
        '{"x": [1, 2]}': r"'x' must be a list of 13 numbers, got 2 values",
        '{"x": [0,0,0,0,0,0,1,0,0,0,0,0,"a"]}': r"'x'\[12\] is 'a'",
        '{"pose": [0,0,0,0,0,0,1]}': r"needs 'x' \(13 numbers\) or 'pose' and 'wrench'",
        "[1, 2]": "expected a JSON object, got list",
        '{"x": ': "not valid JSON",
        '{"t": "now", "x": [0,0,0,0,0,0,1,0,0,0,0,0,0]}': "'t' must be a finite number",
        '{"skill": 3, "x": [0,0,0,0,0,0,1,0,0,0,0,0,0]}': "'skill' must be a string or null",
    }
    for line, expect in bad.items():
        with pytest.raises(ValidationError, match=expect):
            parse_sample(line)


def test_stream_matches_batch_monitoring(small_library):
    library, _, _ = small_library
    rec = smooth_trial(11)
    out = io.StringIO()
    stream = StreamMonitor(library.monitor())
    stream.run_jsonl(_lines(rec, skill_every_line=False), out)
    verdicts = [json.loads(v) for v in out.getvalue().splitlines()]
    assert len(verdicts) == len(rec)
    for skill, a, b in rec.segments():  # the same verdicts as monitoring each execution in batch
        batch = library.monitor().run(skill, rec.X[a:b])
        assert [v["skill"] for v in verdicts[a:b]] == [skill] * (b - a)
        np.testing.assert_allclose(
            [v["log_lik"] for v in verdicts[a:b]], [v.log_lik for v in batch]
        )
        assert [v["anomalous"] for v in verdicts[a:b]] == [v.anomalous for v in batch]
    summary = stream.latency_summary()
    assert summary["n_samples"] == len(rec) and summary["p50_ms"] <= summary["p99_ms"]


def test_stream_reports_bad_lines_and_unknown_skills(small_library):
    library, _, _ = small_library
    rec = smooth_trial(12)
    lines = _lines(rec)[:5]
    lines.insert(2, '{"x": [1]}')
    lines.append(json.dumps({"t": 9.0, "x": rec.X[0].tolist(), "skill": "fly"}))
    lines.append(json.dumps({"t": 9.1, "x": rec.X[0].tolist()}))  # still the unknown skill
    lines.append(json.dumps({"t": 9.2, "x": rec.X[0].tolist(), "skill": ""}))
    out = io.StringIO()
    stream = StreamMonitor(library.monitor())
    stream.run_jsonl(lines, out)
    rows = [json.loads(v) for v in out.getvalue().splitlines()]
    assert len(rows) == len(lines) and stream.n_errors == 3
    assert rows[2] == {"line": 3, "error": "'x' must be a list of 13 numbers, got 1 values"}
    assert "skill 'fly' is not monitored" in rows[6]["error"] and "known skills" in rows[6]["error"]
    assert rows[7]["line"] == 8 and "fly" in rows[7]["error"]
    assert rows[8]["reason"] == "idle"
    with pytest.raises(ValidationError, match="input line 3:"):
        StreamMonitor(library.monitor()).run_jsonl(lines, io.StringIO(), on_error="raise")


def test_udp_input(small_library):
    library, _, _ = small_library
    rec = smooth_trial(13)
    lines = _lines(rec)[:40]
    bound = threading.Event()
    addr = {}

    def ready(a):
        addr["a"] = a
        bound.set()

    out = io.StringIO()
    stream = StreamMonitor(library.monitor())
    worker = threading.Thread(
        target=lambda: stream.run_jsonl(udp_lines(0, idle_timeout=5.0, ready=ready), out)
    )
    worker.start()
    assert bound.wait(10)
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        for k in range(0, 40, 4):  # several lines per datagram
            sock.sendto("\n".join(lines[k : k + 4]).encode(), addr["a"])
        sock.sendto(b"", addr["a"])  # end of stream
    worker.join(10)
    assert not worker.is_alive()
    assert len(out.getvalue().splitlines()) == 40
    with pytest.raises(ValidationError, match="localhost only"):
        next(udp_lines(0, host="0.0.0.0"))


def test_evaluate_library_counts_false_alarms_and_detections(small_library):
    library, _, ds = small_library
    nominal = evaluate_library(library, ds)
    assert nominal["overall"]["n_nominal_executions"] == 6
    assert nominal["overall"]["n_false_alarms"] == sum(r["n_flags"] for r in nominal["trials"])
    bumped = smooth_trial(21, events=[anomaly_event(0.9, 1.0, "bump")])
    bumped.X[90:100] += 3.0  # a large offset during the second skill ("grasp": t 0.6-1.19 s)
    ds.add(bumped, name="bumped", overwrite=True)
    try:
        res = evaluate_library(library, ds, ["bumped"], tolerance=0.2)
    finally:
        ds.remove("bumped")
    grasp = res["per_skill"]["grasp"]
    assert grasp["n_tp"] == 1 and grasp["n_fn"] == 0 and 0 <= grasp["median_delay"] <= 0.2
    assert res["per_skill"]["reach"]["n_nominal_executions"] == 0


def test_evaluate_library_replays_the_monitor_the_library_deploys(small_library):
    """Left unset, debounce and warmup are the library's own (a preset's), not 1 and 0."""
    from revertive.introspection import SkillLibrary

    _, _, ds = small_library
    bumped = smooth_trial(21, events=[anomaly_event(0.9, 1.0, "bump")])
    bumped.X[90:93] += 3.0  # a 3-sample excursion: flagged by debounce 1, not by debounce 5
    ds.add(bumped, name="bumped3", overwrite=True)
    try:
        library = SkillLibrary(model="hmm", detector="f2", random_state=0,
                               model_params={"n_states": 2, "n_iter": 10},
                               monitor_params={"debounce": 5, "warmup": 2}
                               ).fit(ds.samples_by_skill(ds.names[:3]))
        deployed = library.monitor()
        expected = 0
        rec = ds.load("bumped3")
        for skill, a, b in rec.segments():
            flags = [v.anomalous for v in deployed.run(skill, rec.X[a:b])]
            expected += int(np.sum(np.diff(np.concatenate([[0], np.asarray(flags, int)])) == 1))
        got = evaluate_library(library, ds, ["bumped3"])
        one = evaluate_library(library, ds, ["bumped3"], debounce=1, warmup=0)
    finally:
        ds.remove("bumped3")
    assert sum(r["n_flags"] for r in got["trials"]) == expected
    assert sum(r["n_flags"] for r in one["trials"]) > expected


# ----------------------------------------------------------------- alarms, goals, rates, idling
def _rows(out: io.StringIO) -> list[dict]:
    return [json.loads(v) for v in out.getvalue().splitlines()]


def test_stream_writes_alarm_onsets_and_offsets(small_library):
    library, _, _ = small_library
    rec = smooth_trial(14)
    rec.X[90:100] += 3.0  # a bump in the second skill
    out = io.StringIO()
    StreamMonitor(library.monitor(), alarms=AlarmTracker()).run_jsonl(_lines(rec), out)
    rows = _rows(out)
    verdicts = [r for r in rows if "anomalous" in r]
    alarms = [r for r in rows if "alarm" in r]
    assert len(verdicts) == len(rec)
    flags = np.array([v["anomalous"] for v in verdicts], dtype=int)
    n_rises = int(np.sum(np.diff(np.r_[0, flags]) == 1))
    assert n_rises >= 1
    assert [a["alarm"] for a in alarms] == ["onset", "offset"] * n_rises
    first = next(i for i, r in enumerate(rows) if r.get("alarm") == "onset")
    assert rows[first - 1]["anomalous"] and rows[first]["t"] == rows[first - 1]["t"]
    quiet = io.StringIO()  # alarms only
    StreamMonitor(library.monitor(), alarms=AlarmTracker()).run_jsonl(_lines(rec), quiet,
                                                                      verdicts=False)
    assert _rows(quiet) == alarms


def test_goal_frame_library_is_monitored_from_the_goal_field(tmp_path):
    from revertive.introspection import SkillLibrary

    def with_goals(rec, shift):
        rec.X[:, :3] += shift
        goals = {s: (rec.X[b - 1, :7]).tolist() for s, a, b in rec.segments()}
        rec.events = [{"t": float(rec.t[a]), "type": "node_start", "node": s, "goal": goals[s]}
                      for s, a, _ in rec.segments()]
        return rec, goals

    trials = [with_goals(smooth_trial(s), 0.05 * s) for s in range(4)]
    library = SkillLibrary(model="hmm", detector="f2", random_state=0, frame="goal",
                           model_params={"n_states": 2, "n_iter": 10}).fit([r for r, _ in trials[:3]])
    rec, goals = trials[3]
    lines = []
    for i in range(len(rec)):
        obj = {"t": float(rec.t[i]), "x": rec.X[i].tolist(), "skill": str(rec.skill[i])}
        if i == 0 or rec.skill[i] != rec.skill[i - 1]:
            obj["goal"] = goals[str(rec.skill[i])]
        lines.append(json.dumps(obj))
    out = io.StringIO()
    StreamMonitor(library.monitor()).run_jsonl(lines, out)
    verdicts = [r for r in _rows(out) if "anomalous" in r]
    for skill, a, b in rec.segments():
        batch = library.monitor().run(skill, rec.X[a:b], goal=goals[skill])
        np.testing.assert_allclose([v["log_lik"] for v in verdicts[a:b]], [v.log_lik for v in batch])
    no_goal = io.StringIO()  # without the goal: every sample of the skill is an error line
    StreamMonitor(library.monitor()).run_jsonl([json.dumps({**json.loads(x), "goal": None})
                                                for x in lines[:3]], no_goal)
    assert all("frame='goal'" in r["error"] for r in _rows(no_goal))
    with pytest.raises(ValidationError, match="'goal' must be a list of 3 or 7 numbers"):
        parse_sample('{"x": [0,0,0,0,0,0,1,0,0,0,0,0,0], "goal": [1, 2]}')


def test_stream_at_twice_the_rate_is_refused_or_resampled(small_library):
    from revertive.io.stream import StreamRateError

    library, _, _ = small_library
    rec = smooth_trial(15)  # 100 Hz
    fast = [json.dumps({**json.loads(x), "t": json.loads(x)["t"] / 2}) for x in _lines(rec)]
    out = io.StringIO()
    with pytest.raises(StreamRateError, match=r"stream runs at 200 Hz .* trained at 100 Hz"):
        StreamMonitor(library.monitor(), sample_rate_hz=100.0).run_jsonl(fast, out)
    assert out.getvalue() == ""  # refused before any verdict
    same = io.StringIO()  # at the library's rate: passes, verdicts as without the check
    StreamMonitor(library.monitor(), sample_rate_hz=100.0).run_jsonl(_lines(rec), same)
    plain = io.StringIO()
    StreamMonitor(library.monitor()).run_jsonl(_lines(rec), plain)
    assert same.getvalue() == plain.getvalue()
    # 200 Hz made by inserting midpoints, resampled back to 100 Hz: the original samples
    doubled = []
    for i in range(len(rec) - 1):
        for u in (0.0, 0.5):
            x = (1 - u) * rec.X[i] + u * rec.X[i + 1]
            doubled.append(json.dumps({"t": float(rec.t[i]) + u * 0.01, "x": x.tolist(),
                                       "skill": str(rec.skill[i + 1] if u else rec.skill[i])}))
    resampled = io.StringIO()
    stream = StreamMonitor(library.monitor(), sample_rate_hz=100.0, resample=True)
    stream.run_jsonl(doubled, resampled)
    got = [r for r in _rows(resampled) if "anomalous" in r]
    assert stream.rate.stream_rate_hz == pytest.approx(200.0) and stream.rate.resampling
    assert len(got) == len(rec) - 1
    np.testing.assert_allclose([r["t"] for r in got], rec.t[:-1], atol=1e-9)
    want = [r for r in _rows(plain) if "anomalous" in r][: len(rec) - 1]
    same_skill = [i for i in range(len(got)) if got[i]["skill"] == want[i]["skill"]]
    assert len(same_skill) >= len(got) - 2  # the switch moves by at most one sample
    lik = [(got[i]["log_lik"], want[i]["log_lik"]) for i in same_skill[:50]]
    np.testing.assert_allclose(*zip(*lik, strict=True), rtol=1e-6, atol=1e-6)


def test_udp_idle_timeout_zero_waits_and_sends_heartbeats(small_library):
    library, _, _ = small_library
    lines = _lines(smooth_trial(16))[:5]
    addr, bound = {}, threading.Event()

    def ready(a):
        addr["a"] = a
        bound.set()

    source = udp_lines(0, idle_timeout=0, heartbeat=0.05, ready=ready)
    got: list = []
    worker = threading.Thread(target=lambda: got.extend(source))
    worker.start()
    assert bound.wait(10)
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        sock.sendto(lines[0].encode(), addr["a"])
        while worker.is_alive() and got.count(None) < 3:  # idle for three heartbeats, still on
            threading.Event().wait(0.02)
        sock.sendto("\n".join(lines[1:]).encode(), addr["a"])
        sock.sendto(b"", addr["a"])
    worker.join(10)
    assert not worker.is_alive()
    assert [x for x in got if x is not None] == lines and got.count(None) >= 3
    out = io.StringIO()
    StreamMonitor(library.monitor()).run_jsonl([lines[0], None, lines[1]], out)
    rows = _rows(out)
    assert rows[1]["heartbeat"] > 0 and rows[1]["n_samples"] == 1 and rows[1]["skill"] == "reach"
    with pytest.raises(ValidationError, match="idle_timeout must be a non-negative"):
        next(udp_lines(0, idle_timeout=-1.0))


def test_fd_lines_reads_a_pipe_with_heartbeats():
    import os

    from revertive.io.stream import fd_lines

    r, w = os.pipe()
    try:
        os.write(w, b'{"a": 1}\n{"b"')
        source = fd_lines(r, heartbeat=0.01)
        assert next(source) == '{"a": 1}'
        assert next(source) is None  # a partial line, then silence: a heartbeat
        os.write(w, b': 2}\n')
        os.close(w)
        w = None
        assert [x for x in source if x is not None] == ['{"b": 2}']
    finally:
        os.close(r)
        if w is not None:
            os.close(w)
