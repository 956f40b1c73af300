"""Anomaly labels in (plain CSV columns, a bag's anomaly topic) and quaternion signs on import."""

from __future__ import annotations

import numpy as np
import pytest
from _io_bags import (
    SAMPLE_MAPPING,
    SAMPLE_TYPE,
    T0_NS,
    make_sample_msg,
    ros1_store,
    synthetic_samples,
)

from revertive.exceptions import ValidationError
from revertive.io import ImportPolicy, anomaly_labels, read_bag, read_csv
from revertive.robot import CHANNELS


def _unit_quaternions(n: int, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    q = np.array([0.0, 1.0, 0.0, 0.0]) + 0.05 * rng.normal(size=(n, 4))
    return q / np.linalg.norm(q, axis=1, keepdims=True)


def _plain_csv(path, n=50, extra: dict[str, list[str]] | None = None):
    rng = np.random.default_rng(1)
    X = rng.normal(size=(n, 13))
    X[:, 3:7] = _unit_quaternions(n)
    cols = {"t": [repr(0.01 * i) for i in range(n)]}
    cols.update({c: [repr(float(v)) for v in X[:, j]] for j, c in enumerate(CHANNELS)})
    cols["skill"] = ["reach"] * n
    cols.update(extra or {})
    lines = [",".join(cols)] + [",".join(v[i] for v in cols.values()) for i in range(n)]
    path.write_text("\n".join(lines) + "\n")
    return X


def test_plain_csv_anomaly_column_becomes_labels_not_a_channel(tmp_path):
    flags = ["0"] * 50
    flags[10:15] = ["1"] * 5
    flags[30:33] = ["1"] * 3
    onset = [""] * 50
    onset[0] = "0.4"
    _plain_csv(tmp_path / "a.csv", extra={"anomaly": flags, "anomaly_onset": onset})
    rec, report = read_csv(tmp_path / "a.csv")
    assert rec.channels == CHANNELS  # 13 channels: the label columns are not channels
    labels = anomaly_labels(rec)
    assert [(round(e["onset"], 9), e["end"] and round(e["end"], 9)) for e in labels] == [
        (0.1, 0.15), (0.3, 0.33), (0.4, None)]
    assert report.accounted_for()


def test_plain_csv_extra_column_is_ignored_and_named(tmp_path, caplog):
    X = _plain_csv(tmp_path / "a.csv", extra={"battery": ["12.0"] * 50})
    with caplog.at_level("WARNING"):
        rec, report = read_csv(tmp_path / "a.csv")
    assert rec.channels == CHANNELS
    np.testing.assert_array_equal(rec.X[:, :3], X[:, :3])
    assert any("battery" in n and "ignored" in n for n in report.notes)
    assert "battery" in caplog.text


def test_plain_csv_anomaly_column_must_be_zero_or_one(tmp_path):
    flags = ["0"] * 50
    flags[7] = "0.5"
    _plain_csv(tmp_path / "a.csv", extra={"anomaly": flags})
    with pytest.raises(ValidationError, match=r"line 9, column 'anomaly': '0.5' is not 0 or 1"):
        read_csv(tmp_path / "a.csv")


def test_quaternion_signs_made_continuous_on_import(tmp_path):
    n = 50
    X = _plain_csv(tmp_path / "a.csv")
    text = (tmp_path / "a.csv").read_text().splitlines()
    flipped = []
    for i in range(20, 30):  # a driver flips q to -q for ten samples
        cells = text[i + 1].split(",")
        cells[4:8] = [repr(-float(c)) for c in cells[4:8]]
        text[i + 1] = ",".join(cells)
        flipped.append(i)
    (tmp_path / "a.csv").write_text("\n".join(text) + "\n")
    rec, report = read_csv(tmp_path / "a.csv")
    np.testing.assert_array_equal(rec.X[:, 3:7], X[:, 3:7])
    assert report.repaired[tmp_path.joinpath("a.csv").name] == {
        "quaternion sign flipped for continuity": len(flipped)}
    kept, _ = read_csv(tmp_path / "a.csv", policy=ImportPolicy(quaternion_signs="keep"))
    np.testing.assert_array_equal(kept.X[20:30, 3:7], -X[20:30, 3:7])
    assert n == len(rec)


def _bag_with_anomaly_topic(path, flags_at: list[tuple[int, bool]]):
    from rosbags.rosbag1 import Writer

    store = ros1_store()
    stamps, X, tags = synthetic_samples(60, seed=3)
    with Writer(path) as writer:
        conn = writer.add_connection("/tagged", SAMPLE_TYPE, typestore=store)
        flag = writer.add_connection("/anomaly", "std_msgs/msg/Bool", typestore=store)
        for i, (ns, x, tag) in enumerate(zip(stamps, X, tags, strict=True)):
            msg = make_sample_msg(store, int(ns), x, int(tag), seq=i)
            writer.write(conn, int(ns), store.serialize_ros1(msg, SAMPLE_TYPE))
        for ns, value in flags_at:
            Bool = store.types["std_msgs/msg/Bool"]
            writer.write(flag, ns, store.serialize_ros1(Bool(data=value), "std_msgs/msg/Bool"))
    return path


def test_bag_anomaly_topic_becomes_labels(tmp_path):
    mapping = tmp_path / "m.toml"
    mapping.write_text(SAMPLE_MAPPING.replace(
        'robot = "testbot"', 'robot = "testbot"\n[anomaly]\ntopic = "/anomaly"\nkind = "collision"'))
    bag = _bag_with_anomaly_topic(tmp_path / "a.bag", [
        (T0_NS + 200_000_000, True), (T0_NS + 250_000_000, False), (T0_NS + 400_000_000, True)])
    rec, report = read_bag(bag, mapping)
    assert rec.channels == CHANNELS
    labels = anomaly_labels(rec)
    assert [(round(e["onset"], 9), round(e["end"], 9), e["kind"]) for e in labels] == [
        (0.2, 0.25, "collision"), (0.4, 0.4, "collision")]
    assert any("2 anomaly labels from /anomaly" in n for n in report.notes)
    # a nominal bag publishes no anomaly messages: no labels, no error
    rec, _ = read_bag(_bag_with_anomaly_topic(tmp_path / "b.bag", []), mapping)
    assert anomaly_labels(rec) == []
    mapping.write_text(SAMPLE_MAPPING + '\n[anomaly]\ntopic = "/anomaly"\nmode = "edge"\n')
    with pytest.raises(ValidationError, match=r"mode 'edge' is not one of \('flag', 'onset'\)"):
        read_bag(bag, mapping)
