"""Live streaming: JSON-line parsing, skill switches, error lines, UDP input, evaluation."""

from __future__ import annotations

import io
import json
import socket
import threading

import numpy as np
import pytest
from _io_helpers import smooth_trial

from revertive.exceptions import ValidationError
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
