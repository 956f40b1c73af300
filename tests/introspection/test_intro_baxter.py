"""The real Baxter benchmark runs end to end and reports (imperfect results are allowed)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from helpers.benchmarks import load_benchmark


def _load():
    return load_benchmark("baxter")


@pytest.fixture(scope="module")
def baxter():
    module = _load()
    try:
        module.data_dir()
    except FileNotFoundError as exc:
        pytest.skip(str(exc))
    return module


def test_trials_import_five_skills_each(baxter):
    trials = baxter.load_trials(baxter.data_dir(), step=4)
    assert len(trials) == 3
    for t in trials:
        assert list(t) == ["pre_pick", "pick", "pre_pick_again", "pre_place", "place"]
        assert all(X.shape[1] == 13 and len(X) > 50 for X in t.values())


@pytest.mark.slow
def test_benchmark_runs_and_reports(baxter, capsys):
    out = baxter.run(["hmm"], step=4, detectors=("f2", "envelope"))
    for key in (("hmm", "f2"), ("hmm", "envelope")):
        r = out["detection"][key]
        assert r["n_exec"] == 15
        # every execution that is not clean raised at least one false alarm, and the rate is
        # those alarms over the executions' duration
        assert r["false_alarms"] >= round((1.0 - r["clean"]) * r["n_exec"])
        assert (r["false_alarms"] == 0) == (r["clean"] == 1.0) == (r["fa_per_min"] == 0.0)
    ident = out["identification"]["hmm"]
    # five distinct skills of one task: identification well above chance (0.2) is expected
    assert ident["accuracy"] > 0.4
    assert math.isnan(ident["mean_time"]) or ident["mean_time"] >= 0


@pytest.mark.slow
def test_a_force_burst_in_a_held_out_real_execution_is_flagged_during_the_burst(baxter):
    """Trained on two real trials, the HMM + F2 monitor of the third flags a 0.4 s wrench burst
    added to its "pick" execution while the burst lasts, and until the burst its verdicts are
    those of the untouched execution (an online monitor cannot see the future)."""
    from revertive.introspection import SkillLibrary
    from revertive.introspection.metrics import flag_times

    trials = baxter.load_trials(baxter.data_dir(), step=4)  # about 25 Hz
    train = {s: [trials[0][s], trials[1][s]] for s in trials[0]}
    # two executions per skill are below the library's safe minimum: allowed here on purpose
    lib = SkillLibrary(model="hmm", detector="f2", random_state=0, min_executions=2,
                       model_params=baxter.MODEL_PARAMS["hmm"]).fit(train)
    X = trials[2]["pick"]
    onset, n_burst = len(X) // 2, 10
    hit = X.copy()
    spread = np.maximum(X[:, 7:10].std(axis=0), 1.0)  # N
    hit[onset:onset + n_burst, 7:10] += 10.0 * spread
    clean = lib.monitor().run("pick", X)
    struck = lib.monitor().run("pick", hit)
    assert [v.anomalous for v in struck[:onset]] == [v.anomalous for v in clean[:onset]]
    window = slice(onset, onset + n_burst)
    n_struck = sum(v.anomalous for v in struck[window])
    n_clean = sum(v.anomalous for v in clean[window])
    assert n_struck > n_clean, (
        f"{n_struck} flagged samples during the burst at {onset}..{onset + n_burst}, "
        f"{n_clean} without it; flags at {flag_times([v.anomalous for v in struck]).tolist()}")


def test_session_mode_trains_on_the_first_bags_and_tests_the_last(baxter, tmp_path):
    """`--data` on a folder of one session's bags: train on the first N (by name, or descending
    with `--reverse`), test on the last ones, or on every bag of `--test-data`; bad sizes and
    folders are refused with the reason."""
    folder = baxter.data_dir()
    out = baxter.run_session(folder, ["hmm"], ("f2",), (2,), n_held_out=1, step=4)
    assert out["train_names"] == ["S04", "S05"] and out["held_out_names"] == ["S06"]
    (row,) = out["rows"]
    assert row["n_held_out"] == 1 and row["n_exec"] == 5
    assert sum(row["executions_with_fa"].values()) <= 5
    rev = baxter.run_session(folder, ["hmm"], ("f2",), (2,), n_held_out=1, step=4, reverse=True)
    assert rev["train_names"] == ["S06", "S05"] and rev["held_out_names"] == ["S04"]
    train_dir, test_dir = tmp_path / "train", tmp_path / "test"
    train_dir.mkdir()
    test_dir.mkdir()
    for name in ("S04", "S06"):
        (train_dir / f"{name}.bag").symlink_to(folder / f"{name}.bag")
    (test_dir / "S05.bag").symlink_to(folder / "S05.bag")
    other = baxter.run_session(train_dir, ["hmm"], ("f2",), (2,), step=4, test_folder=test_dir)
    assert other["train_names"] == ["S04", "S06"] and other["held_out_names"] == ["S05"]
    assert other["rows"][0]["n_held_out"] == 1
    with pytest.raises(ValueError, match="3 bags, need 1 held out \\+ 3"):
        baxter.run_session(folder, ["hmm"], ("f2",), (3,), n_held_out=1, step=4)
    with pytest.raises(ValueError, match="--held-out >= 1"):
        baxter.run_session(folder, ["hmm"], ("f2",), (2,), n_held_out=0, step=4)
    with pytest.raises(ValueError, match="no .bag files"):
        baxter.run_session(folder, ["hmm"], ("f2",), (2,), step=4, test_folder=tmp_path)


def test_labelled_collisions_are_read_from_stamps_and_matched_to_flags(baxter, tmp_path):
    """The lab's `*-anomaly_timestamp.csv` (header stamps) gives onsets on the recording's clock;
    strong pushes injected at those onsets into a held-out real recording are each matched to a
    flag within the tolerance, and every other flag is counted as unmatched or early."""
    from revertive.io import read_bag

    folder = baxter.data_dir()
    trials = baxter.load_trials(folder, step=4)
    lib = baxter._session_library("real-robot", "hmm", "f2", 0, 2, None).fit(
        {s: [trials[0][s], trials[1][s]] for s in trials[0]})
    rec, _ = read_bag(folder / "S06.bag", "baxter_tag_multimodal")
    onsets = []
    for skill, a, b in rec.segments():
        if skill in ("pick", "pre_place", "place"):
            i = a + (b - a) // 2
            rec.X[i:i + 40, 7] += 40.0  # 0.4 s, 40 N along x
            onsets.append(float(rec.t[i]))
    t0 = int(rec.metadata["t0_unix_ns"])
    stamps = [t0 + round(t * 1e9) for t in onsets]
    csv = tmp_path / "A-anomaly_timestamp.csv"
    csv.write_text("time,.seq,.stamp.secs,.stamp.nsecs,.frame_id\n" + "".join(
        f"x,0,{s // 10**9},{s % 10**9},\n" for s in stamps))
    read = baxter.read_onsets(csv, t0)
    assert np.allclose(read, onsets, atol=1e-6)
    scores = baxter._collision_scores(lib, rec, read, step=4, tolerance_s=1.0)
    assert scores["n_collisions"] == 3 and scores["collisions_detected"] == 3
    assert all(0 <= d <= 1.0 for d in scores["delays_s"]) and len(scores["delays_s"]) == 3
    assert scores["unmonitored_s"] == 0.0  # every segment is one of the five known skills
    bad = tmp_path / "bad.csv"
    bad.write_text("time,secs\n1,2\n")
    with pytest.raises(ValueError, match="'.stamp.secs'"):
        baxter.read_onsets(bad, t0)
    bad.write_text(".stamp.secs,.stamp.nsecs\n12,x\n")
    with pytest.raises(ValueError, match="line 2: .stamp.secs '12' and .stamp.nsecs 'x'"):
        baxter.read_onsets(bad, t0)
