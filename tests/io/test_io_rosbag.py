"""ROS bag import on small synthetic bags: values, labels, policies, alignment, damaged files."""

from __future__ import annotations

import numpy as np
import pytest

from helpers.bags import (
    SAMPLE_MAPPING,
    T0_NS,
    TWO_TOPIC_MAPPING,
    synthetic_samples,
    write_ros1_bag,
    write_ros2_two_topics,
)
from revertive.exceptions import FileFormatError, ValidationError
from revertive.io import ImportPolicy, Mapping, load_mapping, read_bag

LABELS = {0: "", 1: "reach", 2: "grasp"}


@pytest.fixture()
def mapping(tmp_path):
    path = tmp_path / "tagged.toml"
    path.write_text(SAMPLE_MAPPING)
    return path


def test_ros1_custom_type_values_labels_and_time(tmp_path, mapping):
    stamps, X, tags = synthetic_samples(120)
    bag = write_ros1_bag(tmp_path / "a.bag", stamps, X, tags)
    rec, report = read_bag(bag, mapping)
    np.testing.assert_array_equal(rec.X, X)
    assert rec.skill.tolist() == [LABELS[k] for k in tags]
    np.testing.assert_allclose(rec.t, (stamps - stamps[0]) * 1e-9)  # header stamps, not bag time
    assert rec.metadata["t0_unix_ns"] == T0_NS and rec.metadata["robot"] == "testbot"
    assert report.messages_read == {"/tagged": 120} and report.samples_written == 120
    assert report.accounted_for() and report.n_dropped() == 0


def test_stale_policies(tmp_path, mapping):
    stamps, X, tags = synthetic_samples(60)
    X[10, :7] = X[9, :7]  # the pose did not refresh: stale endpoint group
    X[11, :7] = X[9, :7]
    X[40] = X[39]  # nothing refreshed (and same tag): a fully stale message
    bag = write_ros1_bag(tmp_path / "s.bag", stamps, X, tags)
    rec, rep = read_bag(bag, mapping)
    assert len(rec) == 60 and rep.stale["/tagged"] == {"endpoint": 3, "wrench_stamped": 1}
    rec, rep = read_bag(bag, mapping, ImportPolicy(stale="drop"))
    assert len(rec) == 59 and rep.n_dropped() == 1 and rep.accounted_for()
    rec, rep = read_bag(bag, mapping, ImportPolicy(stale="interpolate"))
    assert rep.repaired["/tagged"] == {
        "stale endpoint interpolated": 3,
        "stale wrench_stamped interpolated": 1,
    }
    # rows 10, 11 lie at 1/3 and 2/3 between the fresh rows 9 and 12 (equal time steps)
    np.testing.assert_allclose(rec.X[10, :7], X[9, :7] + (X[12, :7] - X[9, :7]) / 3)
    np.testing.assert_allclose(rec.X[11, :7], X[9, :7] + 2 * (X[12, :7] - X[9, :7]) / 3)
    np.testing.assert_array_equal(rec.X[10, 7:], X[10, 7:])


def test_duplicate_and_backwards_stamps(tmp_path, mapping):
    stamps, X, tags = synthetic_samples(50)
    stamps[20] = stamps[19]  # same stamp, different values
    stamps[31] = stamps[30]  # same stamp, same values: an exact copy
    X[31] = X[30]
    tags[31] = tags[30]
    bag = write_ros1_bag(tmp_path / "d.bag", stamps, X, tags)
    rec, rep = read_bag(bag, mapping)
    assert len(rec) == 48 and rep.accounted_for()
    assert rep.dropped["/tagged"] == {
        "duplicate message (same stamp, same values)": 1,
        "duplicate stamp with different values (keep_last)": 1,
    }
    np.testing.assert_array_equal(rec.X[19], X[20])  # keep_last: the newer message wins
    rec, _ = read_bag(bag, mapping, ImportPolicy(duplicate_stamps="keep_first"))
    np.testing.assert_array_equal(rec.X[19], X[19])
    with pytest.raises(ValidationError, match="topic /tagged, message 20: same stamp"):
        read_bag(bag, mapping, ImportPolicy(duplicate_stamps="error"))
    stamps, X, tags = synthetic_samples(50)
    stamps[[25, 26]] = stamps[[26, 25]]
    bag = write_ros1_bag(tmp_path / "b.bag", stamps, X, tags)
    with pytest.raises(ValidationError, match="message 26: time goes backwards"):
        read_bag(bag, mapping)
    rec, rep = read_bag(bag, mapping, ImportPolicy(non_monotonic="sort"))
    np.testing.assert_array_equal(rec.X[25], X[26])
    assert rep.n_repaired() == 2


def test_nan_values(tmp_path, mapping):
    stamps, X, tags = synthetic_samples(40)
    X[7, 9] = np.nan
    bag = write_ros1_bag(tmp_path / "n.bag", stamps, X, tags)
    with pytest.raises(
        ValidationError,
        match=r"message 7: channel fz \(field "
        r"wrench_stamped.wrench.force.z\) is nan",
    ):
        read_bag(bag, mapping)
    rec, rep = read_bag(bag, mapping, ImportPolicy(nan="interpolate"))
    assert rec.X[7, 9] == pytest.approx((X[6, 9] + X[8, 9]) / 2)
    rec, rep = read_bag(bag, mapping, ImportPolicy(nan="drop"))
    assert len(rec) == 39 and rep.accounted_for()


def test_mapping_errors(tmp_path, mapping):
    stamps, X, tags = synthetic_samples(20)
    bag = write_ros1_bag(tmp_path / "m.bag", stamps, X, tags)
    text = mapping.read_text()
    cases = {
        'topic = "/tagged"': (
            'topic = "/other"',
            r"topic /other .* is not in the bag; "
            r"topics present: \['/tagged'\]",
        ),
        "endpoint.pose.position.y": (
            "endpoint.pose.positon.y",
            r"field 'endpoint.pose.positon.y' not found: endpoint.pose "
            r"has no field 'positon' \(it has \['position', ",
        ),
        "test_msgs/msg/TaggedSample": (
            "geometry_msgs/msg/PoseStamped",
            "has message type test_msgs/msg/TaggedSample, the mapping "
            "test_tagged expects geometry_msgs/msg/PoseStamped",
        ),
        '2 = "grasp"': ('3 = "grasp"', r"message 10: skill field tag has value '2'"),
    }
    for old, (new, expect) in cases.items():
        bad = tmp_path / "bad.toml"
        bad.write_text(text.replace(old, new))
        with pytest.raises(ValidationError, match=expect):
            read_bag(bag, bad)


def test_declared_label_that_never_appears_is_noted(tmp_path, mapping):
    stamps, X, tags = synthetic_samples(20)
    tags[tags == 2] = 1
    bag = write_ros1_bag(tmp_path / "l.bag", stamps, X, tags)
    _, rep = read_bag(bag, mapping)
    assert any("['2 (grasp)'] of field tag never appear" in n for n in rep.notes)


def test_truncated_and_corrupted_bags(tmp_path, mapping):
    stamps, X, tags = synthetic_samples(300)
    bag = write_ros1_bag(tmp_path / "ok.bag", stamps, X, tags, chunk_threshold=2000)
    data = bag.read_bytes()
    for cut in (20, 3000, len(data) // 2, len(data) - 10):
        (tmp_path / "cut.bag").write_bytes(data[:cut])
        with pytest.raises(FileFormatError, match=r"cut.bag: cannot open as a ROS bag .*truncated"):
            read_bag(tmp_path / "cut.bag", mapping)
    damaged = bytearray(data)
    damaged[len(data) // 2 : len(data) // 2 + 64] = b"\xff" * 64  # inside a chunk of messages
    (tmp_path / "bad.bag").write_bytes(bytes(damaged))
    with pytest.raises(
        FileFormatError,
        match=r"bad.bag: topic /tagged: reading failed after "
        r"\d+ of 300 indexed messages",
    ):
        read_bag(tmp_path / "bad.bag", mapping)
    (tmp_path / "text.bag").write_text("not a bag at all\n" * 10)
    with pytest.raises(FileFormatError, match="text.bag: cannot open"):
        read_bag(tmp_path / "text.bag", mapping)


def test_ros2_two_topics_hold_alignment_and_resampling(tmp_path):
    mapping = Mapping.from_dict(__import__("tomllib").loads(TWO_TOPIC_MAPPING), "two.toml")
    rng = np.random.default_rng(3)
    pose_ns = T0_NS + np.arange(100, dtype=np.int64) * 10_000_000  # 100 Hz clock topic
    wrench_ns = T0_NS + 15_000_000 + np.arange(60, dtype=np.int64) * 16_666_667  # 60 Hz
    P, W = rng.normal(size=(100, 7)), rng.normal(size=(60, 6))
    bag = write_ros2_two_topics(tmp_path / "r2", pose_ns, P, wrench_ns, W)
    rec, rep = read_bag(bag, mapping)
    # pose samples at 0 and 10 ms come before the first wrench (15 ms): dropped and counted
    assert rep.dropped["/pose"] == {"before the first message of /wrench": 2}
    assert len(rec) == 98 and rep.accounted_for()
    np.testing.assert_array_equal(rec.X[:, :7], P[2:])
    for k in (0, 17, 97):  # each wrench value is the latest one stamped at or before the pose
        t = pose_ns[2 + k]
        latest = np.flatnonzero(wrench_ns <= t)[-1]
        np.testing.assert_array_equal(rec.X[k, 7:], W[latest])
    assert rep.messages_used["/wrench"] + rep.n_dropped("/wrench") == 60
    rec, rep = read_bag(bag, mapping, ImportPolicy(resample_hz=20.0))
    grid = np.arange(wrench_ns[0], pose_ns[-1] + 1, 50_000_000)
    assert len(rec) == grid.size
    np.testing.assert_allclose(rec.X[:, 0], np.interp(grid - T0_NS, pose_ns - T0_NS, P[:, 0]))
    np.testing.assert_allclose(rec.X[:, 8], np.interp(grid - T0_NS, wrench_ns - T0_NS, W[:, 1]))
    assert rec.metadata["rate_hz"] == pytest.approx(20.0)


def test_shipped_mapping():
    m = load_mapping("baxter_tag_multimodal")
    assert m.channels == ("x", "y", "z", "qx", "qy", "qz", "qw", "fx", "fy", "fz", "tx", "ty", "tz")
    assert m.skill_topic.skill.labels == {
        "0": "",
        "1": "pre_pick",
        "2": "pick",
        "5": "pre_pick_again",
        "3": "pre_place",
        "4": "place",
    }
    with pytest.raises(FileNotFoundError, match="neither a file nor a shipped mapping"):
        load_mapping("no_such_mapping")
    with pytest.raises(ValidationError, match="clock topic '/x' is not one of the topics"):
        Mapping.from_dict({"clock": "/x", "topics": [{"topic": "/a", "channels": {"x": "a"}}]})
    with pytest.raises(ValidationError, match=r"channels \['x'\] are mapped more than once"):
        Mapping.from_dict(
            {
                "topics": [
                    {"topic": "/a", "channels": {"x": "a"}},
                    {"topic": "/b", "channels": {"x": "b"}},
                ]
            }
        )
    with pytest.raises(ValidationError, match=r"unknown keys \['chanels'\]"):
        Mapping.from_dict({"topics": [{"topic": "/a", "chanels": {"x": "a"}}]})


def test_mapping_policy_table_is_the_default_policy(tmp_path, mapping):
    stamps, X, tags = synthetic_samples(40)
    X[7, 9] = np.nan
    bag = write_ros1_bag(tmp_path / "p.bag", stamps, X, tags)
    text = mapping.read_text().replace(
        'robot = "testbot"\n', 'robot = "testbot"\n[policy]\nnan = "drop"\n'
    )
    (tmp_path / "policy.toml").write_text(text)
    rec, rep = read_bag(bag, tmp_path / "policy.toml")
    assert len(rec) == 39 and rep.dropped["/tagged"] == {"non-finite channel value": 1}
    assert rec.metadata["import_policy"]["nan"] == "drop"
    (tmp_path / "bad.toml").write_text(text.replace('nan = "drop"', 'nan = "ignore"'))
    with pytest.raises(ValidationError, match="nan='ignore' is not one of"):
        read_bag(bag, tmp_path / "bad.toml")


def test_stale_groups_are_the_sub_messages_of_the_fields():
    from revertive.io.mapping import TopicMapping, stale_group

    tm = TopicMapping("/robot/state", {"x": "endpoint_state.pose.position.x",
                                       "fx": ".endpoint_state.wrench.force.x",  # CSV column form
                                       "grip": "gripper_width", "y": "pose.position.y"})
    assert tm.stale_groups == ("endpoint_state", "endpoint_state", "", "pose")
    assert stale_group("position[2]") == "" and stale_group("joint.position[name=s0]") == "joint"
