"""`revertive ros monitor` on a live ROS 1 core, fed by `rosbag play` of the real Baxter bags."""

from __future__ import annotations

import json
import math
import subprocess

import numpy as np
import pytest
from _ros_helpers import (
    Collector,
    kill_player,
    launch_monitor,
    offline_verdicts,
    play,
    start_monitor,
    stop,
    subscribed,
    wait_for,
    write_pulse_bag,
)

MAPPING = "baxter_tag_multimodal"
TOPIC = "/tag_multimodal"


def _same(a: float | None, b: float) -> bool:
    return (a is None and not math.isfinite(b)) or (a is not None and a == b)


@pytest.fixture
def monitor_node(test_node, baxter_library, tmp_path, request):
    """Factory: start `revertive ros monitor` under a namespace; stopped after the test."""
    procs = []

    def start(namespace: str, *options: str, launch: dict | None = None):
        name = f"revertive_monitor_{namespace.strip('/')}"
        if launch is not None:  # through the shipped launch file: options as private params
            name = "revertive_monitor"
            proc = launch_monitor(baxter_library[1], namespace, tmp_path / "launch.log", **launch)
        else:
            proc = start_monitor(baxter_library[1], MAPPING, namespace, *options, name=name,
                                 log=tmp_path / f"{name}.log")
        procs.append(proc)
        wait_for(lambda: subscribed(TOPIC, f"/{name}"), 120, f"{name} to subscribe", proc)
        return proc

    yield start
    for p in procs:
        stop(p)


@pytest.mark.slow
def test_bag_play_gives_the_offline_verdicts_sample_for_sample(
        test_node, monitor_node, baxter_library, baxter_dir, tmp_path):
    from std_msgs.msg import String

    from revertive.introspection.evaluation import evaluate_library
    from revertive.io import Dataset

    library = baxter_library[0]
    bag = baxter_dir / "S06.bag"
    expected, _ = offline_verdicts(library, bag)
    verdicts = Collector(test_node, "/equal/verdict", String)
    alarms = Collector(test_node, "/equal/alarm", String)
    monitor_node("/equal")
    player = play(bag, "-r", "5")
    assert player.wait(120) == 0
    n_all = 4635  # messages in S06, every one a sample (the import drops none)
    wait_for(lambda: len(verdicts.items) >= n_all, 60, "every verdict")
    got = {v["stamp_ns"]: v for v in verdicts.json() if v["reason"] != "idle"}
    assert len(verdicts.items) == n_all
    assert sorted(got) == [s for s, _ in expected]
    for stamp, v in expected:
        g = got[stamp]
        assert (g["skill"], g["anomalous"], g["reason"]) == (v.skill, bool(v.anomalous), v.reason)
        assert _same(g["metric"], v.metric) and _same(g["threshold"], v.threshold)
        assert _same(g["log_lik"], v.log_lik)
    # `revertive evaluate` of the same bag: the node's alarm onsets are its flags, no more
    from revertive.io import import_source

    import_source(bag, tmp_path / "dataset", MAPPING)
    result = evaluate_library(library, Dataset.open(tmp_path / "dataset"))
    flags = sorted(f for r in result["trials"] for f in r["flags"])
    t0 = min(v["stamp_ns"] for v in verdicts.json()) * 1e-9  # the recording's first sample
    onsets = sorted(a["t"] - t0 for a in alarms.json() if a["kind"] == "onset")
    assert len(onsets) == len(flags) == result["overall"]["n_false_alarms"]
    assert np.allclose(onsets, flags, atol=1e-6)


@pytest.mark.slow
def test_force_pulse_written_into_the_bag_raises_an_alarm_within_100_ms(
        test_node, monitor_node, baxter_library, baxter_dir, tmp_path):
    from diagnostic_msgs.msg import DiagnosticArray
    from std_msgs.msg import Bool, String

    library = baxter_library[0]
    bag = baxter_dir / "S06.bag"
    expected, segments = offline_verdicts(library, bag)
    flagged = {v.skill for _, v in expected if v.anomalous}
    stamps = np.array([s for s, _ in expected])
    # the longest skill execution the unchanged bag raises no alarm in
    quiet = [(b - a, skill, a, b) for skill, a, b in segments if skill not in flagged]
    assert quiet, f"every skill has an offline alarm on S06: {flagged}"
    _, skill, a, b = max(quiet)
    first = next(i for i, (s, v) in enumerate(expected) if v.skill == skill)
    seg_stamps = stamps[first:first + (b - a)]
    onset = int(seg_stamps[len(seg_stamps) // 2])
    pulse = tmp_path / "pulse.bag"
    n = write_pulse_bag(bag, pulse, int(seg_stamps[0]) - 200_000_000, onset + 1_000_000_000,
                        onset, 300_000_000, (0.0, 0.0, 100.0), skip=range(5, 8))
    assert n > 20
    verdicts = Collector(test_node, "/pulse/verdict", String)
    alarms = Collector(test_node, "/pulse/alarm", String)
    anomaly = Collector(test_node, "/pulse/anomaly", Bool)
    diags = Collector(test_node, "/diagnostics", DiagnosticArray)
    monitor_node("/pulse")
    assert play(pulse, "-r", "2").wait(120) == 0
    wait_for(lambda: any(a["kind"] == "onset" for a in alarms.json()), 10, "an alarm onset")
    onsets = [a for a in alarms.json() if a["kind"] == "onset"]
    assert onsets[0]["skill"] == skill
    delay = onsets[0]["t"] - onset * 1e-9
    assert 0.0 <= delay <= 0.1, f"alarm {delay * 1e3:.1f} ms after the pulse's onset"
    assert onsets[0]["peak_metric"] is not None
    assert [m.data for m in anomaly.snapshot()][:2] == [False, True]
    before = [v for v in verdicts.json() if v["stamp_ns"] < onset]
    assert before and not any(v["anomalous"] for v in before)
    # the three messages left out of the bag (before the skill starts) are counted as lost
    wait_for(lambda: any(
        kv.key == f"{TOPIC}: lost before the node (gaps in header.seq)" and kv.value == "3"
        for arr in diags.snapshot() for s in arr.status for kv in s.values), 5, "the lost count")


def _levels(diags: Collector, namespace: str) -> list[tuple[int, str, dict]]:
    out = []
    for arr in diags.snapshot():
        for s in arr.status:
            if s.name == f"revertive monitor {namespace}":
                out.append((s.level, s.message, {kv.key: kv.value for kv in s.values}))
    return out


@pytest.mark.slow
def test_killing_the_player_warns_then_errors_and_the_node_recovers(
        test_node, monitor_node, baxter_dir):
    from diagnostic_msgs.msg import DiagnosticArray

    diags = Collector(test_node, "/diagnostics", DiagnosticArray)
    monitor_node("/health", "--stall-after", "0.1", "--error-after", "1.0",
                 "--diagnostics-hz", "20")
    bag = baxter_dir / "S04.bag"
    player = play(bag)
    wait_for(lambda: any(lv == 0 for lv, _, _ in _levels(diags, "/health")), 20, "OK")
    kill_player(player)
    n_before = len(_levels(diags, "/health"))
    wait_for(lambda: any(lv == 2 for lv, _, _ in _levels(diags, "/health")[n_before:]), 10,
             "ERROR")
    after = [lv for lv, _, _ in _levels(diags, "/health")[n_before:]]
    first_error = after.index(2)
    assert 1 in after[:first_error], f"no WARN before ERROR: {after}"
    why = [m for lv, m, _ in _levels(diags, "/health")[n_before:] if lv in (1, 2)]
    assert "stalled" in why[0] and "nothing arrived" in why[-1], why
    n_error = len(_levels(diags, "/health"))
    player = play(bag)
    wait_for(lambda: any(lv == 0 for lv, _, _ in _levels(diags, "/health")[n_error:]), 20,
             "OK again")
    kill_player(player)


@pytest.mark.slow
def test_bad_inputs_are_counted_in_diagnostics_and_the_node_keeps_running(
        test_node, monitor_node, baxter_dir):
    import rosbag
    from diagnostic_msgs.msg import DiagnosticArray
    from std_msgs.msg import String

    diags = Collector(test_node, "/diagnostics", DiagnosticArray)
    verdicts = Collector(test_node, "/bad/verdict", String)
    monitor_node("/bad", launch={"diagnostics_hz": "20"})  # the launch file's parameters
    with rosbag.Bag(str(baxter_dir / "S05.bag")) as b:
        msgs = [m for _, m, _ in b.read_messages(topics=[TOPIC])][1000:1100]
    pub = test_node.Publisher(TOPIC, type(msgs[0]), queue_size=1000)
    wait_for(lambda: pub.get_num_connections() > 0, 10, "the publisher to connect")
    for m in msgs[:50]:
        pub.publish(m)
    nan = msgs[50]
    nan.wrench_stamped.wrench.force.x = float("nan")
    pub.publish(nan)
    pub.publish(msgs[10])  # stamp earlier than the previous one's
    # another node publishes a std_msgs/String on the mapped topic (one node has one type a topic)
    subprocess.run(["rostopic", "pub", "-1", TOPIC, "std_msgs/String", "data: not a Tag"],
                   check=True, timeout=60, stdout=subprocess.DEVNULL)
    for m in msgs[51:]:
        pub.publish(m)
    wait_for(lambda: len(verdicts.items) >= 99, 20, "the good messages' verdicts")

    def counts() -> dict:
        levels = _levels(diags, "/bad")
        return levels[-1][2] if levels else {}

    # 99 good, one with a NaN, one repeated (stamp backwards), one String: 102 read, 99 samples
    wanted = {
        f"{TOPIC}: non-finite channel value": "1",
        f"{TOPIC}: stamp earlier than the previous message's": "1",
        f"{TOPIC}: wrong message type": "1",
        f"{TOPIC}: received": "102",
        "samples": "99",
    }
    try:  # the diagnostics of a loaded machine may lag behind the verdicts
        wait_for(lambda: all(counts().get(k) == v for k, v in wanted.items()), 20, "the counts")
    except AssertionError as exc:
        raise AssertionError(f"{exc}: {wanted} not in {counts()}") from None
    assert any(lv == 1 and "dropped since last report" in m for lv, m, _ in _levels(diags, "/bad"))
    assert len(verdicts.items) == 99
    assert json.loads(verdicts.items[-1].data)["stamp_ns"] == (
        msgs[-1].header.stamp.to_nsec())
