"""MCAP logs of monitor sessions and episodes: channels, schemas, verdicts, replay."""

from __future__ import annotations

import io
import json
import math

import jsonschema
import numpy as np
import pytest

from helpers.recordings import smooth_trial
from revertive.exceptions import FileFormatError
from revertive.introspection.alarms import AlarmTracker
from revertive.io.mcap_log import CHANNELS, McapLog, read_log, read_samples, replay_lines
from revertive.io.stream import StreamMonitor


def _session_lines(rec) -> list[str]:
    lines = []
    for i in range(len(rec)):
        x = rec.X[i].tolist()
        if i == 30:
            x[8] = None  # one missing value
        lines.append(json.dumps({"t": float(rec.t[i]), "x": x, "skill": str(rec.skill[i])}))
    return lines


def test_monitor_session_log_reads_back_with_channels_schemas_and_verdicts(small_library, tmp_path):
    from mcap.reader import make_reader

    library, _, _ = small_library
    rec = smooth_trial(17)
    rec.X[90:100] += 3.0  # an alarm in the second skill
    path = tmp_path / "session.mcap"
    out = io.StringIO()
    with McapLog(path, metadata={"library": "small"}) as log:
        StreamMonitor(library.monitor(), alarms=AlarmTracker(), observers=[log]).run_jsonl(_session_lines(rec), out)
    rows = [json.loads(r) for r in out.getvalue().splitlines()]
    session = [r for r in rows if "anomalous" in r]
    alarms = [r for r in rows if "alarm" in r]
    assert alarms  # the bump raised an alarm

    with open(path, "rb") as fh:  # the mcap package's own reader
        reader = make_reader(fh)
        summary = reader.get_summary()
        topics = {c.topic: summary.schemas[c.schema_id] for c in summary.channels.values()}
        assert set(topics) == set(CHANNELS)
        for topic, schema in topics.items():
            assert schema.name == CHANNELS[topic][0] and schema.encoding == "jsonschema"
            assert json.loads(schema.data)["properties"]["timestamp"]["type"] == "object"
        assert all(c.message_encoding == "json" for c in summary.channels.values())
        assert {m.name: json.loads(m.metadata["library"]) for m in reader.iter_metadata()} == {
            "revertive": "small"}

    logged = [m for t, _, m in read_log(path) if t == "/introspection/verdict"]
    assert [{k: m[k] for k in session[0]} for m in logged] == session
    assert [m["value"] for t, _, m in read_log(path, ["/introspection/log_lik"])] == [
        r["log_lik"] for r in session]
    logged_alarms = [m for _, _, m in read_log(path, ["/introspection/alarm"])]
    assert [{"alarm": m.pop("kind"), **{k: v for k, v in m.items() if k != "timestamp"}}
            for m in logged_alarms] == alarms
    nodes = [m["skill"] for _, _, m in read_log(path, ["/task/node"])]
    assert nodes == ["reach", "grasp"]

    samples = read_samples(path)
    assert len(samples) == len(rec) and np.isnan(samples[30][1][8])
    np.testing.assert_array_equal(np.delete(np.array([s[1] for s in samples]), 30, 0),
                                  np.delete(rec.X, 30, 0))
    replayed = io.StringIO()  # the replay gives the session's verdicts
    StreamMonitor(library.monitor(), alarms=AlarmTracker()).run_jsonl(replay_lines(path),
                                                             replayed)
    assert replayed.getvalue() == out.getvalue()


def test_bad_mcap_file_is_named(tmp_path):
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(b"not an mcap file at all")
    with pytest.raises(FileFormatError, match="bad.mcap"):
        list(read_log(bad))


class _ForceMonitor:
    """Flags a sample whose force exceeds 10 N (every skill known)."""

    def __contains__(self, name):
        return True

    def start(self, skill):
        self.skill = skill

    def update(self, obs):
        from revertive.verdict import Verdict

        f = float(np.linalg.norm(obs.wrench[:3]))
        return Verdict(obs.t, self.skill, f > 10.0, f, 10.0, 0.0, "threshold" if f > 10 else "nominal")

    def stop(self):
        self.skill = None


def test_observed_monitor_answers_each_capability_as_the_wrapped_monitor(small_library):
    from revertive.io.mcap_log import ObservedMonitor
    from revertive.verdict import SupportsCoverage, SupportsGoalFrame, SupportsSkillLookup

    library = small_library[0]
    capabilities = (SupportsSkillLookup, SupportsGoalFrame, SupportsCoverage)
    inner = library.monitor()
    assert all(isinstance(inner, c) for c in capabilities)  # before any start, too
    observed = ObservedMonitor(inner)
    assert all(isinstance(observed, c) for c in capabilities)
    assert library.skills[0] in observed and "no such skill" not in observed
    assert observed.uses_goal is inner.uses_goal is False
    inner.start_distance, inner.goal_distance = 0.25, 0.5
    assert (observed.start_distance, observed.goal_distance) == (0.25, 0.5)

    class Bare:  # the Monitor protocol and nothing else
        def start(self, skill): ...

        def update(self, obs): ...

        def stop(self): ...

    assert not any(isinstance(Bare(), c) for c in capabilities)
    bare = ObservedMonitor(Bare())  # answers as the executor treats a monitor without them
    assert "any skill" in bare and not bare.uses_goal
    assert math.isnan(bare.start_distance) and math.isnan(bare.goal_distance)


def test_episode_log_holds_samples_verdicts_alarms_and_nodes(tmp_path):
    from dataclasses import replace

    from revertive.introspection.alarms import AlarmTracker
    from revertive.io.mcap_log import ObservedMonitor, write_episode
    from revertive.task import Executor, TaskGraph, load_task
    from revertive.testing import FakeRobot, WrenchBurst

    base = load_task("pick_and_place")
    task = TaskGraph(base.name, [replace(n, motion="interpolated", duration=n.duration * 0.5)
                                 for n in base], base.start, base.source)
    robot = FakeRobot({"object": np.array([0.5, 0.1, 0.02, 0, 0, 0, 1.0]),
                       "place_zone": np.array([0.5, -0.2, 0.0, 0, 0, 0, 1.0])},
                      place_frame="place_zone",
                      bursts=[WrenchBurst(node="pick", after=0.3, duration=0.05)])
    monitor = ObservedMonitor(_ForceMonitor())
    episode = Executor().run(task, robot, monitor, None, np.random.default_rng(0))
    assert episode.n_anomalies == 1 and monitor.verdicts
    tracker = AlarmTracker()
    alarms = [e for v in monitor.verdicts for e in tracker.update(v)] + tracker.close()
    path = write_episode(tmp_path / "episode.mcap", episode.recording, monitor.verdicts, alarms,
                         metadata=episode.summary())
    by_topic: dict[str, list] = {}
    for topic, _, msg in read_log(path):
        by_topic.setdefault(topic, []).append(msg)
    assert len(by_topic["/robot/pose"]) == len(by_topic["/robot/wrench"]) == len(episode.t)
    assert [m["t"] for m in by_topic["/robot/wrench"]] == episode.t
    assert [(m["t"], m["anomalous"]) for m in by_topic["/introspection/verdict"]] == [
        (v.t, v.anomalous) for v in monitor.verdicts]
    assert [m["kind"] for m in by_topic["/introspection/alarm"]] == ["onset", "offset"]
    nodes = by_topic["/task/node"]
    assert [m["node"] for m in nodes if m["event"] == "node_start"][:2] == ["pre_pick", "pick"]
    assert any(m["event"] == "revert_start" for m in nodes)
    events = [(m["t"], m["event"]) for m in nodes if m["event"] != "label"]
    assert events == [(e["t"], e["type"]) for e in episode.events]  # in the executor's order
    stamps = [m["timestamp"]["sec"] * 10**9 + m["timestamp"]["nsec"] for _, _, m in read_log(path)]
    assert stamps == sorted(stamps)  # written in time order
    for topic, _, msg in read_log(path):
        jsonschema.validate(msg, CHANNELS[topic][1])


def test_every_logged_message_matches_its_channel_schema(small_library, tmp_path):
    library, _, _ = small_library
    rec = smooth_trial(19)
    rec.X[90:100] += 3.0
    path = tmp_path / "s.mcap"
    with McapLog(path) as log:
        StreamMonitor(library.monitor(), alarms=AlarmTracker(), observers=[log]).run_jsonl(
            _session_lines(rec), io.StringIO())
    seen = set()
    for topic, schema_name, msg in read_log(path):
        name, schema = CHANNELS[topic]
        assert schema_name == name
        jsonschema.validate(msg, schema)
        assert set(msg) == set(schema["properties"])  # every field present, none unknown
        seen.add(topic)
    assert seen == set(CHANNELS)
