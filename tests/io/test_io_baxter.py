"""Evidence on the real Baxter pick-and-place bags (skipped only if the shared data are absent).

1. The three bags import without loss: every message of the bag's index is read and accounted
   for (written, or dropped/repaired with a reason), and the skills come out in the task order.
2. Per-skill models trained on two trials are evaluated on the third (false alarms on real
   nominal data printed), and the trained library monitors the third trial streamed through a
   pipe into `revertive monitor`.
"""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest
from rosbags.rosbag1 import Reader
from typer.testing import CliRunner

from revertive.cli import app
from revertive.io import Dataset, ImportPolicy, import_source, read_bag

SKILL_ORDER = ["pre_pick", "pick", "pre_pick_again", "pre_place", "place"]
runner = CliRunner()


@pytest.fixture(scope="module")
def baxter_dataset(baxter_dir, tmp_path_factory):
    out = tmp_path_factory.mktemp("baxter") / "dataset"
    reports = dict(import_source(baxter_dir, out, "baxter_tag_multimodal"))
    return Dataset.open(out), reports


def test_bags_import_without_loss(baxter_dir, baxter_dataset):
    ds, reports = baxter_dataset
    assert ds.names == ["S04", "S05", "S06"]
    for name in ds.names:
        with Reader(baxter_dir / f"{name}.bag") as r:  # the bag's own index, read independently
            indexed = sum(c.msgcount for c in r.connections if c.topic == "/tag_multimodal")
        rep = reports[name]
        print(f"\n{name}: {rep}")
        assert rep.messages_read == {"/tag_multimodal": indexed}
        assert rep.accounted_for() and rep.n_dropped() == 0 and rep.n_repaired() == 0
        assert rep.samples_written == indexed == len(ds[name])
        # the stale pose/wrench repeats of the known quirk are counted, not hidden
        assert set(rep.stale["/tag_multimodal"]) <= {"endpoint_state", "wrench_stamped"}
        rec = ds[name]
        assert [s for s, _, _ in rec.segments()] == SKILL_ORDER
        assert np.all(np.isfinite(rec.X)) and np.all(np.diff(rec.t) > 0)
        assert 90 < rec.metadata["rate_hz"] < 110 and 40 < rec.t[-1] < 55
        # quaternions of the end-effector pose are unit length: the fields map where they should
        np.testing.assert_allclose(np.linalg.norm(rec.X[:, 3:7], axis=1), 1.0, atol=1e-3)
    # the alternative stale policies keep the books balanced on real data too
    for policy in (ImportPolicy(stale="drop"), ImportPolicy(stale="interpolate", resample_hz=50)):
        rec, rep = read_bag(baxter_dir / "S04.bag", "baxter_tag_multimodal", policy)
        assert rep.accounted_for() and len(rec) == rep.samples_written
        print(
            f"S04 with {policy}: {rep.samples_written} samples, {rep.n_dropped()} dropped, "
            f"{rep.n_repaired()} repaired"
        )


def test_training_on_two_executions_per_skill_is_refused(baxter_dataset, tmp_path):
    ds, _ = baxter_dataset
    res = runner.invoke(app, ["train", str(ds.path), "--out", str(tmp_path / "lib"),
                              "--trial", "S04", "--trial", "S05"])
    assert res.exit_code == 1
    assert "skill 'pre_pick' has 2 executions" in res.output
    assert "record at least 3 executions" in res.output
    assert not (tmp_path / "lib").exists()


@pytest.mark.slow
def test_train_three_evaluate_and_stream(baxter_dataset, tmp_path):
    ds, _ = baxter_dataset
    lib_dir = tmp_path / "library"
    # A small full-covariance HMM per skill; three executions per skill are all there is
    res = runner.invoke(
        app,
        [
            "train",
            str(ds.path),
            "--model",
            "hmm",
            "--out",
            str(lib_dir),
            "--model-param",
            "n_states=3",
            "--model-param",
            "min_covar=0.01",
            "--model-param",
            "n_iter=20",
        ],
    )
    assert res.exit_code == 0, res.output
    print("\n" + res.output)
    assert "has 3 executions; it trains" in res.stderr  # fewer than recommended: warned
    res = runner.invoke(app, ["evaluate", str(lib_dir), str(ds.path), "--trial", "S06", "--json"])
    assert res.exit_code == 0, res.output
    assert "trained on trials ['S06']" in res.stderr  # in-sample, and said so
    result = json.loads(res.stdout)
    overall = result["overall"]
    print("nominal trial S06 (in-sample):")
    for skill, s in result["per_skill"].items():
        print(
            f"  {skill:<16} false alarms {s['n_false_alarms']:>3} over {s['nominal_seconds']:.1f} s"
        )
    assert list(result["per_skill"]) == SKILL_ORDER and not result["unmonitored"]
    assert overall["n_nominal_executions"] == 5
    assert overall["n_false_alarms"] == sum(r["n_flags"] for r in result["trials"])

    rec = ds["S06"]
    lines = "".join(
        json.dumps({"t": float(rec.t[i]), "x": rec.X[i].tolist(), "skill": str(rec.skill[i])})
        + "\n"
        for i in range(len(rec))
    )
    proc = subprocess.run(
        [sys.executable, "-c", "from revertive.cli import app; app()", "monitor", str(lib_dir)],
        input=lines,
        capture_output=True,
        text=True,
        timeout=300,
        check=False,
    )
    assert proc.returncode == 0, proc.stderr
    print("revertive monitor on S06 through a pipe:", proc.stderr.strip().splitlines()[-1])
    verdicts = [json.loads(v) for v in proc.stdout.splitlines()]
    assert len(verdicts) == len(rec)
    assert [v["skill"] for v in verdicts] == rec.skill.tolist()
    # the streamed verdicts flag exactly where the batch evaluation did
    streamed = sum(
        1
        for a, b in zip([False] + verdicts[:-1], verdicts, strict=True)
        if b["anomalous"] and not (a is not False and a["anomalous"] and a["skill"] == b["skill"])
    )
    assert streamed == overall["n_false_alarms"]


def test_extra_channel_from_an_array_field(baxter_dir, tmp_path):
    from importlib import resources

    from revertive.io import load_mapping

    assert "shipped" in load_mapping("baxter_tag_multimodal").source

    toml = (resources.files("revertive.io") / "mappings" / "baxter_tag_multimodal.toml").read_text()
    extra = toml.replace(
        'tz = "wrench_stamped.wrench.torque.z"\n',
        'tz = "wrench_stamped.wrench.torque.z"\njs0 = "joint_state.position[0]"\n',
    )
    (tmp_path / "extra.toml").write_text(extra)
    rec, rep = read_bag(baxter_dir / "S06.bag", tmp_path / "extra.toml")
    assert rec.channels[-1] == "js0" and rec.X.shape == (rep.samples_written, 14)
    assert np.all(np.isfinite(rec.X[:, 13]))
    (tmp_path / "bad.toml").write_text(extra.replace("position[0]", "position[3]"))
    # `joint_state` alternates between the body's 17 joints and the gripper's single joint
    # (message 3 is the first gripper one): the failing message is named
    with pytest.raises(ValueError, match=r"message 3: field 'joint_state.position\[3\]' cannot"):
        read_bag(baxter_dir / "S06.bag", tmp_path / "bad.toml")


def test_joint_selected_by_name(baxter_dir, tmp_path):
    from importlib import resources

    toml = (resources.files("revertive.io") / "mappings" / "baxter_tag_multimodal.toml").read_text()
    extra = toml.replace(
        'tz = "wrench_stamped.wrench.torque.z"\n',
        'tz = "wrench_stamped.wrench.torque.z"\nright_s0 = "joint_state.position[name=right_s0]"\n',
    )
    (tmp_path / "joint.toml").write_text(extra)
    # the gripper's JointState messages have no right_s0: missing values, an error by default...
    with pytest.raises(ValueError, match=r"message 3: channel right_s0 .* is nan"):
        read_bag(baxter_dir / "S06.bag", tmp_path / "joint.toml")
    # ...or a counted repair
    rec, rep = read_bag(
        baxter_dir / "S06.bag", tmp_path / "joint.toml", ImportPolicy(nan="interpolate")
    )
    n_missing = rep.repaired["/tag_multimodal"]["non-finite value interpolated"]
    assert 0 < n_missing < len(rec) and rep.accounted_for()
    assert np.all(np.isfinite(rec.X[:, 13])) and np.all(np.abs(rec.X[:, 13]) < np.pi)
