"""CLI: import, inspect, train, evaluate in process; monitor end to end through a pipe."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest
from typer.testing import CliRunner

from helpers.bags import SAMPLE_MAPPING, synthetic_samples, write_ros1_bag
from helpers.recordings import smooth_trial
from revertive.cli import app
from revertive.io import Dataset

runner = CliRunner()


def test_import_and_inspect(tmp_path):
    src = tmp_path / "bags"
    src.mkdir()
    for seed in (1, 2):
        write_ros1_bag(src / f"trial{seed}.bag", *synthetic_samples(80 + seed, seed=seed))
    (tmp_path / "m.toml").write_text(SAMPLE_MAPPING)
    res = runner.invoke(
        app,
        ["import", str(src), "--mapping", str(tmp_path / "m.toml"), "--out", str(tmp_path / "ds")],
    )
    assert res.exit_code == 0, res.output
    assert "[trial1]" in res.output and "2 trials, 163 samples written" in res.output
    ds = Dataset.open(tmp_path / "ds")
    assert ds.names == ["trial1", "trial2"] and len(ds["trial2"]) == 82
    res = runner.invoke(app, ["inspect", str(tmp_path / "ds")])
    assert res.exit_code == 0 and "trial2" in res.output and "grasp" in res.output
    summary = json.loads(runner.invoke(app, ["inspect", str(tmp_path / "ds"), "--json"]).output)
    assert summary["n_samples"] == 163 and summary["skills"]["reach"]["n_executions"] == 2
    # importing the same files again is refused, with the trial named
    res = runner.invoke(
        app,
        ["import", str(src), "--mapping", str(tmp_path / "m.toml"), "--out", str(tmp_path / "ds")],
    )
    assert res.exit_code == 1 and "already has a trial 'trial1'" in res.output


def test_import_errors_leave_no_dataset(tmp_path):
    bag = write_ros1_bag(tmp_path / "t.bag", *synthetic_samples(50))
    res = runner.invoke(app, ["import", str(bag), "--out", str(tmp_path / "ds")])
    assert res.exit_code == 1 and "needs a mapping file (--mapping)" in res.output
    (tmp_path / "m.toml").write_text(SAMPLE_MAPPING)
    (tmp_path / "cut.bag").write_bytes(bag.read_bytes()[:1500])
    res = runner.invoke(
        app,
        [
            "import",
            str(tmp_path / "cut.bag"),
            "--mapping",
            str(tmp_path / "m.toml"),
            "--out",
            str(tmp_path / "ds"),
        ],
    )
    assert res.exit_code == 1 and "cut.bag: cannot open as a ROS bag" in res.output
    res = runner.invoke(
        app,
        [
            "import",
            str(bag),
            "--mapping",
            str(tmp_path / "m.toml"),
            "--stale",
            "forget",
            "--out",
            str(tmp_path / "ds"),
        ],
    )
    assert res.exit_code == 1 and "stale='forget' is not one of" in res.output
    assert not (tmp_path / "ds").exists()


def test_train_evaluate_and_monitor_through_a_pipe(tmp_path):
    ds = Dataset.create(tmp_path / "ds")
    for seed in range(3):
        ds.add(smooth_trial(seed), name=f"s{seed}")
    res = runner.invoke(
        app,
        [
            "train",
            str(tmp_path / "ds"),
            "--model",
            "hmm",
            "--out",
            str(tmp_path / "lib"),
            "--model-param",
            "n_states=2",
            "--model-param",
            "n_iter=10",
        ],
    )
    assert res.exit_code == 0, res.output
    assert "trained 2 skills on 3 trials" in res.output
    res = runner.invoke(app, ["evaluate", str(tmp_path / "lib"), str(tmp_path / "ds"), "--json"])
    assert res.exit_code == 0, res.output
    result = json.loads(res.output)
    assert result["overall"]["n_nominal_executions"] == 6

    rec = smooth_trial(5)
    lines = [
        json.dumps({"t": float(rec.t[i]), "x": rec.X[i].tolist(), "skill": str(rec.skill[i])})
        for i in range(len(rec))
    ]
    lines.insert(10, "garbage")
    proc = subprocess.run(
        [
            sys.executable,
            "-c",
            "from revertive.cli import app; app()",
            "monitor",
            str(tmp_path / "lib"),
        ],
        input="\n".join(lines) + "\n",
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
    )
    assert proc.returncode == 0, proc.stderr
    out = [json.loads(v) for v in proc.stdout.splitlines()]
    assert len(out) == len(lines)
    assert out[10]["line"] == 11 and "not valid JSON" in out[10]["error"]
    verdicts = out[:10] + out[11:]
    assert [v["skill"] for v in verdicts] == rec.skill.tolist()
    assert all(v["reason"] in ("nominal", "threshold") for v in verdicts)
    assert f"{len(lines)} samples, 1 errors, latency p50" in proc.stderr
    assert "samples/s" in proc.stderr


def test_monitor_over_udp(small_library):
    import socket

    _, lib_dir, _ = small_library
    rec = smooth_trial(6)
    proc = subprocess.Popen(
        [
            sys.executable,
            "-c",
            "from revertive.cli import app; app()",
            "monitor",
            str(lib_dir),
            "--udp",
            "0",
            "--idle-timeout",
            "20",
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        line = proc.stderr.readline()  # "listening on udp 127.0.0.1:PORT"
        assert line.startswith("listening on udp 127.0.0.1:"), line
        port = int(line.rsplit(":", 1)[1])
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
            for i in range(len(rec)):
                sample = {"t": float(rec.t[i]), "x": rec.X[i].tolist(), "skill": str(rec.skill[i])}
                sock.sendto(json.dumps(sample).encode(), ("127.0.0.1", port))
            sock.sendto(b"", ("127.0.0.1", port))  # end of stream
        out, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0, err
    verdicts = [json.loads(v) for v in out.splitlines()]
    # UDP on loopback may in principle drop datagrams: every verdict still has a sample's time,
    # and the count printed on stderr is the count of verdicts written
    assert 0 < len(verdicts) <= len(rec)
    assert f"{len(verdicts)} samples, 0 errors" in err
    assert {v["skill"] for v in verdicts} <= {"reach", "grasp"}


@pytest.mark.slow  # four library fits
def test_crossval_never_trains_on_anomalous_trials(tmp_path):
    from revertive.io import anomaly_event

    ds = Dataset.create(tmp_path / "ds")
    for seed in range(3):
        ds.add(smooth_trial(seed), name=f"s{seed}")
    bumped = smooth_trial(9, events=[anomaly_event(0.9, 1.0, "bump")])
    bumped.X[90:100] += 3.0
    ds.add(bumped, name="bumped")
    res = runner.invoke(
        app,
        ["crossval", str(tmp_path / "ds"), "--model", "hmm", "--json"]
        + ["--model-param", "n_states=2", "--model-param", "n_iter=10"],
    )
    assert res.exit_code == 0, res.output
    result = json.loads(res.output)
    assert [f["test"] for f in result["folds"]] == ["s0", "s1", "s2", "bumped"]
    assert all("bumped" not in f["train"] for f in result["folds"])
    assert result["folds"][3]["train"] == ["s0", "s1", "s2"]
    assert result["overall"]["n_nominal_executions"] == 6  # the 2 skills of the 3 nominal trials
    grasp = result["folds"][3]["result"]["per_skill"]["grasp"]
    assert grasp["n_tp"] + grasp["n_fn"] == 1


def test_train_in_the_goal_frame_reads_goals_from_the_trials(tmp_path):
    bare = Dataset.create(tmp_path / "bare")
    with_goals = Dataset.create(tmp_path / "ds")
    for seed in range(3):
        rec = smooth_trial(seed)
        bare.add(rec, name=f"s{seed}")
        goals = [{"t": float(rec.t[a]), "type": "node_start", "node": s, "goal": [0.1 * seed, 0, 0, 0, 0, 0, 1]}
                 for s, a, _ in rec.segments()]
        with_goals.add(smooth_trial(seed, events=goals), name=f"s{seed}")
    args = ["--model", "hmm", "--model-param", "n_states=2", "--model-param", "n_iter=10", "--frame", "goal"]
    res = runner.invoke(app, ["train", str(tmp_path / "bare"), "--out", str(tmp_path / "lib0"), *args])
    assert res.exit_code == 1 and "give the goal pose" in res.output
    res = runner.invoke(app, ["train", str(tmp_path / "ds"), "--out", str(tmp_path / "lib"), *args])
    assert res.exit_code == 0, res.output
    res = runner.invoke(app, ["evaluate", str(tmp_path / "lib"), str(tmp_path / "ds"), "--json"])
    assert res.exit_code == 0, res.output
    assert json.loads(res.output)["overall"]["n_nominal_executions"] == 6
