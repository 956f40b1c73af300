"""CLI: import, inspect, train, evaluate in process; monitor end to end through a pipe."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest
from typer.testing import CliRunner

from helpers.bags import SAMPLE_MAPPING, synthetic_samples, write_ros1_bag
from helpers.recordings import smooth_trial
from revertive.cli import app
from revertive.introspection import SkillLibrary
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
    assert res.exit_code == 1 and "already has trials ['trial1', 'trial2']" in res.output
    assert "--overwrite" in res.output and "--skip-existing" in res.output
    # a new file in the folder: --skip-existing imports it alone, --overwrite replaces all
    write_ros1_bag(src / "trial3.bag", *synthetic_samples(83, seed=3))
    base = ["import", str(src), "--mapping", str(tmp_path / "m.toml"), "--out", str(tmp_path / "ds")]
    res = runner.invoke(app, [*base, "--skip-existing"])
    assert res.exit_code == 0 and "1 trials, 83 samples written" in res.output, res.output
    res = runner.invoke(app, [*base, "--overwrite"])
    assert res.exit_code == 0 and "3 trials" in res.output, res.output
    assert Dataset.open(tmp_path / "ds").names == ["trial1", "trial2", "trial3"]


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
    # a choice outside the enum is a usage error listing the allowed values
    assert res.exit_code == 2 and "'forget' is not one of" in res.output and "keep" in res.output
    assert not (tmp_path / "ds").exists()


def _train(tmp_path, skills, *options):
    ds_path = tmp_path / "ds"
    if not ds_path.exists():
        ds = Dataset.create(ds_path)
        for seed in range(3):
            ds.add(smooth_trial(seed, skills=skills), name=f"s{seed}")
    return runner.invoke(app, ["train", str(ds_path), "--model", "hmm", "--out",
                               str(tmp_path / "lib"), "--model-param", "n_states=2",
                               "--model-param", "n_iter=5", *options])


def test_train_records_the_validated_revert_monitoring_when_the_trials_have_revert_motions(
        tmp_path):
    """0.7 s at the trials' 100 Hz is 70 samples, with the factor 10; the monitors the library
    makes use them (a revert's warmup differs from a node's); options override; 0 turns off."""
    res = _train(tmp_path, ("reach", "revert:reach"))
    assert res.exit_code == 0, res.output
    assert ("revert motions: warmup 70 samples (0.70 s at 100 Hz), flagging 10 x the threshold "
            "in it; position noise floor 2 mm") in res.output
    lib = SkillLibrary.load(tmp_path / "lib")
    assert lib.models_["revert:reach"].noise_floor[:3] == pytest.approx([0.002] * 3)
    assert lib.models_["reach"].noise_floor[:3] == pytest.approx([0.0] * 3)  # the preset's
    assert lib.monitor_params == {"debounce": 10, "warmup": 5,
                                  "skill_warmup": {"revert:": 70}, "warmup_factor": 10.0}
    monitor = lib.monitor()
    assert (monitor.warmup_of("revert:reach"), monitor.warmup_of("reach")) == (70, 5)
    assert monitor.warmup_factor == 10.0
    res = _train(tmp_path, ("reach", "revert:reach"), "--revert-warmup", "30",
                 "--revert-warmup-factor", "4")
    assert res.exit_code == 0, res.output
    assert SkillLibrary.load(tmp_path / "lib").monitor_params["skill_warmup"] == {"revert:": 30}
    assert SkillLibrary.load(tmp_path / "lib").monitor_params["warmup_factor"] == 4.0
    res = _train(tmp_path, ("reach", "revert:reach"), "--revert-warmup", "0")
    assert res.exit_code == 0, res.output
    assert SkillLibrary.load(tmp_path / "lib").monitor_params == {"debounce": 10, "warmup": 5}
    assert "revert motions: position noise floor 2 mm" in res.output
    res = _train(tmp_path, ("reach", "revert:reach"), "--revert-warmup", "0",
                 "--revert-position-floor", "0.005")
    assert "revert motions: position noise floor 5 mm" in res.output
    assert SkillLibrary.load(tmp_path / "lib").skill_noise_floor["revert:"][:4] == pytest.approx(
        [0.005] * 3 + [0.0])
    res = _train(tmp_path, ("reach", "revert:reach"), "--revert-warmup", "0",
                 "--revert-position-floor", "0")
    assert res.exit_code == 0, res.output
    assert SkillLibrary.load(tmp_path / "lib").skill_noise_floor is None
    assert "revert motions" not in res.output


def test_train_records_a_start_wrench_allowance_for_the_revert_motions(tmp_path):
    res = _train(tmp_path, ("reach", "revert:reach"), "--revert-allowance", "5")
    assert res.exit_code == 0, res.output
    lib = SkillLibrary.load(tmp_path / "lib")
    assert lib.allowance_of("revert:reach") == 5 and lib.allowance_of("reach") is None
    assert lib.wrench_reference("revert:reach").shape == (6,)
    res = _train(tmp_path, ("reach", "revert:reach"), "--revert-allowance", "-1")
    assert res.exit_code == 1 and "--revert-allowance must be >= 0 (0: none), got -1" in res.output


@pytest.mark.parametrize("skills, options, message", [
    (("reach", "grasp"), ["--revert-warmup", "30"],
     "--revert-warmup applies to revert motions (skills named "
     "revert:...), and the trials have none; their skills: ['reach', 'grasp']"),
    (("reach", "grasp"), ["--revert-allowance", "10", "--revert-tare", "5"],
     "--revert-tare, --revert-allowance apply to revert motions"),
    (("reach", "grasp"), ["--revert-position-floor", "0.002"],
     "--revert-position-floor applies to revert motions"),
    (("reach", "revert:reach"), ["--revert-position-floor", "-0.001"],
     "--revert-position-floor must be a finite number >= 0 (0: none), got -0.001"),
    (("reach", "revert:reach"), ["--revert-position-floor", "inf"],
     "--revert-position-floor must be a finite number >= 0 (0: none), got inf"),
    (("reach", "revert:reach"), ["--revert-warmup", "0", "--revert-warmup-factor", "5"],
     "--revert-warmup-factor needs a revert warmup (--revert-warmup > 0)"),
    (("reach", "revert:reach"), ["--revert-warmup-factor", "1"],
     "--revert-warmup-factor must be > 1 (0: none), got 1"),
    (("reach", "revert:reach"), ["--revert-warmup-factor", "nan"],
     "--revert-warmup-factor must be > 1 (0: none), got nan"),
    (("reach", "revert:reach"), ["--revert-warmup", "-3"],
     "--revert-warmup must be >= 0 (0: the nodes' warmup), got -3"),
])
def test_train_refuses_revert_monitoring_it_cannot_apply(tmp_path, skills, options, message):
    res = _train(tmp_path, skills, *options)
    assert res.exit_code == 1 and message in res.output, res.output
    assert not (tmp_path / "lib").exists()


def test_train_names_the_trials_it_skipped_when_revert_options_find_no_revert_motions(tmp_path):
    """A trial with anomaly labels (a disturbed run, whose reverts follow real collisions) is
    skipped by --nominal-only, the default, and the error says so; turning the options off (0)
    is accepted whatever the trials hold."""
    from revertive.io.dataset import anomaly_event

    ds = Dataset.create(tmp_path / "ds")
    for seed in range(3):
        ds.add(smooth_trial(seed), name=f"s{seed}")
    flagged = smooth_trial(9, skills=("reach", "revert:reach"),
                           events=[anomaly_event(0.3, 0.4, kind="collision")])
    ds.add(flagged, name="flagged")
    assert ds.info("flagged").has_anomalies
    res = _train(tmp_path, (), "--revert-warmup", "30")
    assert res.exit_code == 1, res.output
    assert "1 trials with anomaly labels were skipped (--no-nominal-only keeps them)" in res.output
    res = _train(tmp_path, (), "--revert-warmup", "0", "--revert-warmup-factor", "0")
    assert res.exit_code == 0, res.output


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
    result = json.loads(res.stdout)
    assert result["overall"]["n_nominal_executions"] == 6
    assert "trained on trials ['s0', 's1', 's2']" in res.stderr  # in-sample, and said so
    manifest = json.loads((tmp_path / "lib" / "manifest.json").read_text())
    assert manifest["params"]["preset"] == "real-robot"
    assert manifest["params"]["monitor_params"] == {"debounce": 10, "warmup": 5}
    assert manifest["params"]["tare_samples"] == 10 and manifest["params"]["sign_continuity"]
    training = manifest["training"]
    assert [t["name"] for t in training["trials"]] == ["s0", "s1", "s2"]
    assert training["trials"][0]["sha256"] == ds.load("s0").content_hash()
    assert training["channels"][0] == "x" and training["sample_rate_hz"] > 0
    assert "numpy" in training["package_versions"]
    cal = manifest["skills"][0]["calibration"]
    assert cal["n_folds"] == 3 and len(cal["heldout_peaks"]) == 3
    assert any("zero by construction" in w for w in cal["warnings"])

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
    assert all(v["reason"] in ("nominal", "warmup", "threshold") for v in verdicts)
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


@pytest.mark.slow  # five library fits
def test_crossval_never_trains_on_anomalous_trials(tmp_path):
    from revertive.io import anomaly_event

    ds = Dataset.create(tmp_path / "ds")
    for seed in range(4):  # folds train on 3 nominal trials, the library's minimum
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
    result = json.loads(res.stdout)
    assert [f["test"] for f in result["folds"]] == ["s0", "s1", "s2", "s3", "bumped"]
    assert all("bumped" not in f["train"] for f in result["folds"])
    assert result["folds"][4]["train"] == ["s0", "s1", "s2", "s3"]
    assert result["overall"]["n_nominal_executions"] == 8  # the 2 skills of the 4 nominal trials
    grasp = result["folds"][4]["result"]["per_skill"]["grasp"]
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
    assert json.loads(res.stdout)["overall"]["n_nominal_executions"] == 6
    # the revert options need revert motions in the trials (here there are none)
    res = runner.invoke(app, ["train", str(tmp_path / "ds"), "--out", str(tmp_path / "lib2"), *args,
                              "--revert-frame", "path"])
    assert res.exit_code == 1 and "--revert-frame applies to revert motions" in res.output
    reverts = Dataset.create(tmp_path / "reverts")
    for seed in range(3):
        rec = smooth_trial(seed, skills=("reach", "revert:reach"))
        goals = [{"t": float(rec.t[a]), "type": "node_start", "node": "reach",
                  "goal": [0.1 * seed, 0, 0, 0, 0, 0, 1]} if s == "reach" else
                 {"t": float(rec.t[a]), "type": "revert_start", "node": "reach", "skill": s,
                  "revert_pose": [0.1 * seed, 0, 0, 0, 0, 0, 1]} for s, a, _ in rec.segments()]
        reverts.add(smooth_trial(seed, skills=("reach", "revert:reach"), events=goals),
                    name=f"s{seed}")
    res = runner.invoke(app, ["train", str(tmp_path / "reverts"), "--out", str(tmp_path / "lib2"),
                              *args, "--revert-frame", "path"])
    assert res.exit_code == 0, res.output
    assert SkillLibrary.load(tmp_path / "lib2").skill_frames == {"revert:": "path"}
    res = runner.invoke(app, ["train", str(tmp_path / "reverts"), "--out", str(tmp_path / "lib3"),
                              *args, "--revert-frame", "path", "--revert-tare", "10"])
    assert res.exit_code == 0, res.output
    assert SkillLibrary.load(tmp_path / "lib3").skill_tare_samples == {"revert:": 10}
    res = runner.invoke(app, ["train", str(tmp_path / "reverts"), "--out", str(tmp_path / "lib4"),
                              *args, "--revert-tare", "-1"])
    assert res.exit_code == 1 and "--revert-tare must be >= 0" in res.output


def test_bad_model_parameter_is_one_clear_error(tmp_path, caplog):
    ds = Dataset.create(tmp_path / "ds")
    for seed in range(3):
        ds.add(smooth_trial(seed), name=f"s{seed}")
    res = runner.invoke(app, ["train", str(tmp_path / "ds"), "--out", str(tmp_path / "lib"),
                              "--model", "hmm", "--model-param", "n_states=foo"])
    assert res.exit_code == 1
    assert "n_states must be int, got 'foo' (str)" in res.output
    assert "retrying" not in res.output and "retrying" not in caplog.text


def test_presets_command_lists_the_presets():
    res = runner.invoke(app, ["presets", "--json"])
    assert res.exit_code == 0
    presets = json.loads(res.stdout)
    assert set(presets) == {"campaign", "real-robot", "paper"}
    assert presets["campaign"]["monitor_params"] == {"debounce": 10, "warmup": 5}
    res = runner.invoke(app, ["train", "--help"])
    assert "real-robot" in res.output and "campaign" in res.output and "paper" in res.output


def test_csv_anomaly_labels_are_scored_per_skill(tmp_path):
    """import (plain CSV with an anomaly column) -> train (defaults) -> evaluate: the labelled
    bump counts as a detection or a miss of its skill, never as a false alarm."""
    from revertive.io import write_csv

    src = tmp_path / "csv"
    src.mkdir()
    for seed in range(3):
        write_csv(smooth_trial(seed), src / f"s{seed}.csv")
    bumped = smooth_trial(9)
    bumped.X[90:100] += 3.0  # inside "grasp" (samples 60-119)
    write_csv(bumped, src / "bumped.csv")
    lines = (src / "bumped.csv").read_text().splitlines()
    lines = [lines[0] + ",anomaly"] + [
        line + ("," + ("1" if 90 <= i < 100 else "0")) for i, line in enumerate(lines[1:])]
    (src / "bumped.csv").write_text("\n".join(lines) + "\n")
    res = runner.invoke(app, ["import", str(src), "--out", str(tmp_path / "ds")])
    assert res.exit_code == 0, res.output
    ds = Dataset.open(tmp_path / "ds")
    assert ds.info("bumped").n_anomalies == 1 and len(ds["bumped"].channels) == 13
    res = runner.invoke(app, ["train", str(tmp_path / "ds"), "--out", str(tmp_path / "lib"),
                              "--model", "hmm", "--model-param", "n_states=2",
                              "--model-param", "n_iter=10"])
    assert res.exit_code == 0 and "skipping 1 trials with anomaly labels" in res.output
    res = runner.invoke(app, ["evaluate", str(tmp_path / "lib"), str(tmp_path / "ds"),
                              "--trial", "bumped", "--json"])
    assert res.exit_code == 0, res.output
    per_skill = json.loads(res.stdout)["per_skill"]
    assert per_skill["grasp"]["n_tp"] + per_skill["grasp"]["n_fn"] == 1
    assert per_skill["reach"]["n_tp"] + per_skill["reach"]["n_fn"] == 0
    assert per_skill["grasp"]["n_nominal_executions"] == 0  # a labelled trial: no false alarms


def test_train_on_two_executions_per_skill_is_refused(tmp_path):
    ds = Dataset.create(tmp_path / "ds")
    for seed in range(2):
        ds.add(smooth_trial(seed), name=f"s{seed}")
    res = runner.invoke(app, ["train", str(tmp_path / "ds"), "--out", str(tmp_path / "lib")])
    assert res.exit_code == 1
    assert "skill 'reach' has 2 executions; skill 'grasp' has 2 executions" in res.output
    assert "record at least 3 executions of each skill" in res.output
    assert not (tmp_path / "lib").exists()


@pytest.mark.slow  # a subprocess that starts, idles and is stopped (about 20 s on 2 busy cores)
def test_monitor_runs_until_stopped_with_heartbeats_an_mcap_log_and_a_live_view(small_library,
                                                                               tmp_path):
    import contextlib
    import signal
    import socket

    from helpers.ws_client import WebSocketClient
    from helpers.ws_client import foxglove_message as _message
    from helpers.ws_client import foxglove_subscribe as _subscribe
    from revertive.io.mcap_log import read_log

    _, lib_dir, _ = small_library
    rec = smooth_trial(7)
    log = tmp_path / "session.mcap"
    proc = subprocess.Popen(
        [sys.executable, "-c", "from revertive.cli import app; app()", "monitor", str(lib_dir),
         "--udp", "0", "--idle-timeout", "0", "--heartbeat", "0.05", "--mcap", str(log),
         "--foxglove", "0"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )
    rows, live = [], []
    try:
        line = proc.stderr.readline()
        assert line.startswith("live view on ws://127.0.0.1:"), line
        view_port = int(line.rsplit(":", 1)[1])
        line = proc.stderr.readline()
        assert line.startswith("listening on udp 127.0.0.1:"), line
        port = int(line.rsplit(":", 1)[1])
        client = WebSocketClient("127.0.0.1", view_port, "foxglove.sdk.v1")
        subs = _subscribe(client, ["/introspection/verdict"])
        client.sock.settimeout(0.05)
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
            for i in range(len(rec)):
                sample = {"t": float(rec.t[i]), "x": rec.X[i].tolist(), "skill": str(rec.skill[i])}
                sock.sendto(json.dumps(sample).encode(), ("127.0.0.1", port))
                with contextlib.suppress(TimeoutError):
                    live.append(_message(client))
            # idle now: the monitor keeps running and says so, three times
            while sum("heartbeat" in r for r in rows) < 3:
                rows.append(json.loads(proc.stdout.readline()))
            assert proc.poll() is None
        client.sock.settimeout(5)
        with contextlib.suppress(TimeoutError):
            last = [r for r in rows if "anomalous" in r][-1]["t"]
            while live[-1:] == [] or live[-1][2]["t"] != last:
                live.append(_message(client))
        client.close()
        proc.send_signal(signal.SIGTERM)
        out, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0, err
    assert "stopped" in err
    rows += [json.loads(v) for v in out.splitlines()]
    verdicts = [r for r in rows if "anomalous" in r]
    beats = [r for r in rows if "heartbeat" in r]
    assert 0 < len(verdicts) <= len(rec) and beats[-1]["n_samples"] == len(verdicts)
    logged = [m for topic, _, m in read_log(log) if topic == "/introspection/verdict"]
    assert [{k: m[k] for k in verdicts[0]} for m in logged] == verdicts

    assert live and all(subs[sub] == "/introspection/verdict" for sub, _, _ in live)
    assert [{k: m[k] for k in verdicts[0]} for _, _, m in live] == verdicts[-len(live):]

    replay = runner.invoke(app, ["monitor", str(lib_dir), "--replay", str(log)])
    assert replay.exit_code == 0, replay.output
    assert [json.loads(v) for v in replay.stdout.splitlines()] == [
        r for r in rows if "heartbeat" not in r]


def test_monitor_refuses_a_stream_at_twice_the_library_rate_unless_resampling(tmp_path):
    from revertive.introspection import SkillLibrary

    library = SkillLibrary(model="hmm", detector="f2", random_state=0,
                           model_params={"n_states": 2, "n_iter": 10})
    library.fit([smooth_trial(seed) for seed in range(3)]).save(tmp_path / "lib")  # 100 Hz
    assert library.sample_rate_hz == pytest.approx(100.0)
    rec = smooth_trial(8)
    fast = [json.dumps({"t": float(rec.t[i]) / 2, "x": rec.X[i].tolist(), "skill": str(rec.skill[i])})
            for i in range(len(rec))]
    cmd = ["monitor", str(tmp_path / "lib"), "--heartbeat", "0"]
    refused = runner.invoke(app, cmd, input="\n".join(fast) + "\n")
    assert refused.exit_code == 1 and refused.stdout == ""
    assert "stream runs at 200 Hz" in refused.stderr and "trained at 100 Hz" in refused.stderr
    assert "--resample" in refused.stderr
    resampled = runner.invoke(app, [*cmd, "--resample"], input="\n".join(fast) + "\n")
    assert resampled.exit_code == 0, resampled.output
    verdicts = [json.loads(v) for v in resampled.stdout.splitlines() if '"anomalous"' in v]
    times = [v["t"] for v in verdicts]
    assert len(verdicts) == len(rec) // 2 and times == pytest.approx(np.arange(len(verdicts)) * 0.01)
