"""The ROS-free core of the monitor node: online assembly (the import's rules) and stream health."""

from __future__ import annotations

import numpy as np
import pytest

from revertive.io._assemble import TopicColumns, assemble
from revertive.io.mapping import Mapping
from revertive.io.report import ImportPolicy, ImportReport
from revertive.ros.assembly import SampleAssembler, as_message
from revertive.ros.monitor import DiagnosticLevel, StreamHealth

POSE = {c: f"pose.{f}" for c, f in zip(
    ("x", "y", "z", "qx", "qy", "qz", "qw"),
    ("position.x", "position.y", "position.z", "orientation.x", "orientation.y",
     "orientation.z", "orientation.w"), strict=True)}
WRENCH = {c: f"wrench.{f}" for c, f in zip(
    ("fx", "fy", "fz", "tx", "ty", "tz"),
    ("force.x", "force.y", "force.z", "torque.x", "torque.y", "torque.z"), strict=True)}


def _mapping() -> Mapping:
    return Mapping.from_dict({
        "name": "two_topics", "clock": "/pose",
        "topics": [
            {"topic": "/pose", "channels": POSE,
             "skill": {"field": "tag", "labels": {"0": "", "1": "reach", "2": "grasp"}}},
            {"topic": "/wrench", "channels": WRENCH},
        ]})


def _pose_msg(stamp_ns: int, v: np.ndarray, tag: int):
    return as_message({
        "header": {"stamp": {"sec": stamp_ns // 10**9, "nanosec": stamp_ns % 10**9}},
        "pose": {"position": dict(zip("xyz", v[:3], strict=True)),
                 "orientation": dict(zip("xyzw", v[3:7], strict=True))},
        "tag": tag})


def _wrench_msg(stamp_ns: int, v: np.ndarray):
    return as_message({
        "header": {"stamp": {"sec": stamp_ns // 10**9, "nanosec": stamp_ns % 10**9}},
        "wrench": {"force": dict(zip("xyz", v[:3], strict=True)),
                   "torque": dict(zip("xyz", v[3:], strict=True))}})


def _stream(seed: int = 0):
    """Interleaved messages: poses at 100 Hz, wrenches at ~130 Hz starting a little later, some
    repeated (stale) values."""
    rng = np.random.default_rng(seed)
    t0 = 1_700_000_000_000_000_000
    poses = [(t0 + i * 10_000_000, rng.normal(size=7), 1 if i < 60 else 2) for i in range(120)]
    for i in range(5, 120, 17):
        poses[i] = (poses[i][0], poses[i - 1][1], poses[i][2])  # stale pose
    wrenches = [(t0 + 25_000_000 + i * 7_700_000, rng.normal(size=6)) for i in range(150)]
    # at equal stamps the held topic's message arrives first (the import holds stamp <= t)
    events = [(s, 1, "/pose", v, tag) for s, v, tag in poses]
    events += [(s, 0, "/wrench", v, None) for s, v in wrenches]
    return sorted(events, key=lambda e: (e[0], e[1])), poses, wrenches


def test_online_assembly_equals_the_import_on_the_same_messages():
    events, poses, wrenches = _stream()
    mapping = _mapping()
    online = SampleAssembler(mapping)
    samples = []
    for stamp, _, topic, v, tag in events:
        msg = _pose_msg(stamp, v, tag) if topic == "/pose" else _wrench_msg(stamp, v)
        s = online.add(topic, msg, receive_ns=stamp)
        if s is not None:
            samples.append(s)
    cols = [
        TopicColumns("/pose", [p[0] for p in poses], np.array([p[1] for p in poses]),
                     tuple(POSE), tuple(POSE.values()),
                     mapping.topics[0].stale_groups,
                     raw_labels=np.array([p[2] for p in poses], dtype=object),
                     skill=mapping.topics[0].skill),
        TopicColumns("/wrench", [w[0] for w in wrenches], np.array([w[1] for w in wrenches]),
                     tuple(WRENCH), tuple(WRENCH.values()),
                     mapping.topics[1].stale_groups),
    ]
    report = ImportReport("offline")
    rec = assemble(cols, mapping, ImportPolicy(), "offline", report)
    t0 = rec.metadata["t0_unix_ns"]
    assert [s.stamp_ns for s in samples] == list(t0 + np.round(rec.t * 1e9).astype(np.int64))
    np.testing.assert_array_equal(np.array([s.x for s in samples]), rec.X)
    assert [s.skill for s in samples] == list(rec.skill)
    dropped = report.dropped["/pose"]["before the first message of /wrench"]
    assert online.counts[("/pose", "before the first message of /wrench")] == dropped == 3
    assert online.counts[("/pose", "stale pose (kept)")] == report.stale["/pose"]["pose"]


@pytest.mark.parametrize(
    ("change", "cause"),
    [
        ("nan", "non-finite channel value"),
        ("backwards", "stamp earlier than the previous message's"),
        ("duplicate", "duplicate message (same stamp, same values)"),
        ("differs", "duplicate stamp with different values (online: keep_first)"),
        ("label", "unknown skill value"),
        ("field", "mapped field unreadable"),
    ],
)
def test_a_bad_message_is_counted_under_its_cause_and_the_stream_goes_on(change, cause):
    mapping = Mapping.from_dict({"name": "one", "topics": [
        {"topic": "/pose", "channels": {**POSE, **{c: f"pose.{f.split('.', 1)[1]}"
                                                   for c, f in WRENCH.items()}},
         "skill": {"field": "tag", "labels": {"1": "reach"}}}]})
    rng = np.random.default_rng(1)

    def msg(stamp: int, v: np.ndarray, tag: int = 1):
        m = _pose_msg(stamp, v[:7], tag)
        m.pose.force = as_message(dict(zip("xyz", v[7:10], strict=True)))
        m.pose.torque = as_message(dict(zip("xyz", v[10:], strict=True)))
        return m

    asm = SampleAssembler(mapping)
    good = [msg(1000 * i, rng.normal(size=13)) for i in range(1, 4)]
    bad_v = rng.normal(size=13)
    bad = {
        "nan": msg(3500, np.where(np.arange(13) == 8, np.nan, bad_v)),
        "backwards": msg(500, bad_v),
        "duplicate": good[-1],
        "differs": msg(3000, bad_v),
        "label": msg(3500, bad_v, tag=7),
        "field": msg(3500, bad_v),
    }[change]
    if change == "field":
        del bad.pose.torque
    out = [asm.add("/pose", m, 0) for m in [*good, bad, msg(4000, rng.normal(size=13))]]
    assert [o is not None for o in out] == [True, True, True, False, True]
    assert asm.counts == {("/pose", cause): 1}
    assert asm.received("/pose") == 5


def test_a_missing_field_on_the_first_message_names_the_field():
    asm = SampleAssembler(_mapping())
    assert asm.add("/wrench", as_message({"header": {"stamp": 1.0}, "wrench": {}}), 0) is None
    (key, n), = asm.counts.items()
    assert key == ("/wrench", "mapped field missing") and n == 1
    assert "force" in asm.first_detail[key]


def test_resampling_is_refused_with_a_clear_error():
    from revertive.exceptions import ValidationError

    with pytest.raises(ValidationError, match="resample_hz"):
        SampleAssembler(_mapping(), ImportPolicy(resample_hz=100.0))


def test_health_ok_while_samples_arrive_warn_on_a_stall_error_when_nothing_arrives():
    ms = 1_000_000
    h = StreamHealth(error_after=1.0)
    h.start(0)
    assert h.status(100 * ms)[0] == DiagnosticLevel.WARN  # waiting for the first sample
    assert h.status(1000 * ms) == (DiagnosticLevel.ERROR, "no sample arrived in 1.00 s since start")
    for i in range(200):
        h.sample(1000 * ms + i * 10 * ms, i * 10 * ms)
    assert h.rate_hz == pytest.approx(100.0)
    last = 1000 * ms + 199 * 10 * ms
    assert h.status(last + 5 * ms)[0] == DiagnosticLevel.OK
    level, why = h.status(last + 80 * ms)
    assert level == DiagnosticLevel.WARN and "stalled" in why
    level, why = h.status(last + 1200 * ms)
    assert level == DiagnosticLevel.ERROR and "nothing arrived" in why
    # a slow stream: 20 Hz where 100 Hz is expected
    for i in range(40):
        h.sample(last + 2000 * ms + i * 50 * ms, 0)
    level, why = h.status(last + 2000 * ms + 39 * 50 * ms + ms)
    assert level == DiagnosticLevel.WARN and "slow" in why


def test_without_rospy_the_error_names_the_debian_packages(monkeypatch, tmp_path):
    import sys

    from revertive.ros import rospy_env

    monkeypatch.setitem(sys.modules, "rospy", None)  # makes `import rospy` fail
    monkeypatch.setattr(sys, "path", list(sys.path))
    monkeypatch.setattr(rospy_env, "DEBIAN_DIST_PACKAGES", str(tmp_path))
    with pytest.raises(rospy_env.RosUnavailableError, match="python3-rospy") as info:
        rospy_env.import_rospy()
    assert "apt-get install ros-core" in str(info.value)
    assert str(tmp_path) in sys.path  # it looked in the Debian folder


def test_robot_halves_without_their_pair_are_dropped_counted_and_never_pile_up():
    """A pose whose wrench never comes (or the reverse) is dropped once a later sample completes,
    and counted; the pending pairs stay bounded."""
    import queue
    import threading
    from types import SimpleNamespace as NS

    from revertive.ros.rospy_robot import RosRobot

    robot = RosRobot.__new__(RosRobot)  # the pairing only: no ROS graph needed
    robot._halves, robot._lock, robot._samples = {}, threading.Lock(), queue.Queue()
    robot.n_unmatched_halves = 0

    def msg(stamp_ns, kind):
        header = NS(stamp=NS(to_nsec=lambda: stamp_ns))
        if kind == "pose":
            return NS(header=header, pose=NS(position=NS(x=0.1, y=0.2, z=0.3),
                                             orientation=NS(x=0.0, y=0.0, z=0.0, w=1.0)))
        vec = NS(x=1.0, y=2.0, z=3.0)
        return NS(header=header, wrench=NS(force=vec, torque=vec))

    for i in range(100):
        robot._half(msg(i, "pose"), "pose")
        if i % 10 != 3:  # every tenth wrench is lost
            robot._half(msg(i, "wrench"), "wrench")
    assert robot._samples.qsize() == 90
    assert robot.n_unmatched_halves == 10
    assert robot._halves == {}


@pytest.mark.parametrize("params", [{"frame": "goal"}, {"frame": "path"},
                                    {"frame": "world", "skill_frames": {"revert:": "path"}}])
def test_libraries_whose_frames_need_goals_are_refused(params):
    from revertive.exceptions import ValidationError
    from revertive.introspection import SkillLibrary
    from revertive.ros.monitor import MonitorCore

    with pytest.raises(ValidationError, match="no goal input"):
        MonitorCore(SkillLibrary(**params), mapping=None)


def test_the_monitor_node_takes_the_librarys_monitor_settings_unless_told_otherwise():
    """Options left unset (-1, the defaults) are the library's `monitor_params`; set ones win."""
    from helpers.recordings import smooth_trial
    from revertive.introspection import SkillLibrary
    from revertive.ros.monitor import MonitorCore
    from revertive.ros.rospy_node import MonitorOptions

    library = SkillLibrary(model="hmm", model_params={"n_states": 2, "n_iter": 5},
                           monitor_params={"debounce": 7, "warmup": 3}).fit(
        [smooth_trial(s) for s in range(3)])
    unset = MonitorOptions.resolve({}, lambda name, default: default)
    core = MonitorCore(library, _mapping(), **unset.monitor_settings())
    assert (core.stream.monitor.debounce, core.stream.monitor.warmup) == (7, 3)
    assert core.stream.monitor.max_dropouts == 5  # not in the library: the monitor's default
    given = MonitorOptions.resolve({"debounce": 2}, lambda name, default: default)
    core = MonitorCore(library, _mapping(), **given.monitor_settings())
    assert (core.stream.monitor.debounce, core.stream.monitor.warmup) == (2, 3)
    bad = MonitorOptions.resolve({"warmup": -4}, lambda name, default: default)
    with pytest.raises(ValueError, match=r"warmup \(--warmup or ~warmup\) must be >= 0"):
        bad.monitor_settings()
