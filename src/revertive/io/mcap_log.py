"""Monitor sessions and executor episodes as MCAP files (JSON messages with JSON schemas), which
open in Foxglove and replay through a monitor.

Channels (topic: schema):

- ``/robot/pose``: ``foxglove.PoseInFrame`` (position and quaternion, frame "world"; Foxglove's
  3D panel draws it);
- ``/robot/wrench``: ``revertive.Wrench`` (force, torque; ``t``, the sample's time in s);
- ``/introspection/verdict``: ``revertive.Verdict`` (the monitor's verdict for the sample);
- ``/introspection/log_lik`` and ``/introspection/threshold``: ``revertive.Scalar`` (L(t) and
  the detector's threshold, for a Plot panel);
- ``/introspection/alarm``: ``revertive.Alarm`` (onsets and offsets,
  `revertive.introspection.alarms.AlarmEvent`);
- ``/task/node``: ``revertive.TaskNode`` (the running skill or task-graph node, its goal; one
  message whenever it changes, and the executor's events in an episode).

Every message carries ``t`` (s, the robot's clock as the stream or the executor gave it) and a
Foxglove ``timestamp``; its log time is ``t`` in nanoseconds. Non-finite numbers are written as
null. A session's pose, wrench and node messages are enough to replay it (`read_samples`).
"""

from __future__ import annotations

import json
import math
from collections.abc import Iterable, Iterator, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from revertive.exceptions import FileFormatError, ValidationError
from revertive.io.stream import finite_or_none
from revertive.robot import Observation
from revertive.verdict import Monitor, SupportsCoverage, SupportsSkillLookup, needs_goal

__all__ = ["CHANNELS", "McapLog", "ObservedMonitor", "SessionSink", "read_log", "read_samples",
           "replay_lines", "write_episode"]

_NUM = {"type": ["number", "null"]}
_TIME = {"type": "object", "properties": {"sec": {"type": "integer"},
                                          "nsec": {"type": "integer"}}}
_VEC3 = {"type": "object", "properties": {k: _NUM for k in "xyz"}}


def _schema(title: str, **properties: Any) -> dict:
    return {"title": title, "type": "object",
            "properties": {"timestamp": _TIME, **properties}}


#: topic -> (schema name, JSON schema)
CHANNELS: dict[str, tuple[str, dict]] = {
    "/robot/pose": ("foxglove.PoseInFrame", _schema(
        "foxglove.PoseInFrame", frame_id={"type": "string"},
        pose={"type": "object", "properties": {
            "position": _VEC3,
            "orientation": {"type": "object", "properties": {k: _NUM for k in "xyzw"}}}})),
    "/robot/wrench": ("revertive.Wrench", _schema(
        "revertive.Wrench", t={"type": "number"}, frame_id={"type": "string"},
        force=_VEC3, torque=_VEC3)),
    "/introspection/verdict": ("revertive.Verdict", _schema(
        "revertive.Verdict", t={"type": "number"}, skill={"type": "string"},
        anomalous={"type": "boolean"}, metric=_NUM, threshold=_NUM, log_lik=_NUM,
        reason={"type": "string"})),
    "/introspection/log_lik": ("revertive.Scalar", _schema(
        "revertive.Scalar", t={"type": "number"}, skill={"type": "string"}, value=_NUM)),
    "/introspection/threshold": ("revertive.Scalar", _schema(
        "revertive.Scalar", t={"type": "number"}, skill={"type": "string"}, value=_NUM)),
    "/introspection/alarm": ("revertive.Alarm", _schema(
        "revertive.Alarm", kind={"type": "string", "enum": ["onset", "offset"]},
        skill={"type": "string"}, t=_NUM, reason={"type": "string"}, peak_metric=_NUM,
        peak_threshold=_NUM, peak_t=_NUM, duration=_NUM, n_samples={"type": "integer"})),
    "/task/node": ("revertive.TaskNode", _schema(
        "revertive.TaskNode", t={"type": "number"}, node={"type": ["string", "null"]},
        skill={"type": "string"}, event={"type": "string"},
        goal={"type": ["array", "null"], "items": _NUM})),
}


def _plain(v: Any) -> Any:
    if isinstance(v, np.ndarray):
        v = v.tolist()
    if isinstance(v, (list, tuple)):
        return [_plain(x) for x in v]
    if isinstance(v, dict):
        return {str(k): _plain(x) for k, x in v.items()}
    if isinstance(v, (float, np.floating)):
        return finite_or_none(float(v))
    if isinstance(v, (np.integer, np.bool_)):
        return v.item()
    return v


def _stamp(t: float) -> int:
    """Log time (ns) of a sample time t (s); times before 0 log at 0."""
    return max(0, round(t * 1e9)) if math.isfinite(t) else 0


class SessionSink:
    """Where a session's messages go (the MCAP file, the live view): builds the messages of the
    channels above from samples, verdicts, alarms and node changes; subclasses `_emit` them.

    Also a `StreamObserver` (`on_sample`, `on_alarm`), so `StreamMonitor(observers=[sink])`
    sends a monitor session to it. Use as a context manager, or call `close()`.
    """

    def __init__(self) -> None:
        self._node: tuple | None = None
        self.closed = False

    def _emit(self, topic: str, ns: int, data: bytes) -> None:
        raise NotImplementedError

    def _send(self, topic: str, t: float, message: dict) -> None:
        ns = _stamp(t)
        body = {"timestamp": {"sec": ns // 1_000_000_000, "nsec": ns % 1_000_000_000}, **message}
        self._emit(topic, ns, json.dumps(_plain(body), allow_nan=False).encode())

    # ----------------------------------------------------------------------------- messages
    def sample(self, t: float, x: np.ndarray) -> None:
        """One 13-D sample (pose + wrench) at time t."""
        x = np.asarray(x, dtype=float)
        if x.shape != (13,):
            raise ValidationError(f"sample has shape {x.shape}, expected (13,)")
        self._send("/robot/pose", t, {"frame_id": "world", "pose": {
            "position": dict(zip("xyz", x[:3], strict=True)),
            "orientation": dict(zip("xyzw", x[3:7], strict=True))}})
        self._send("/robot/wrench", t, {"t": t, "frame_id": "world",
                                        "force": dict(zip("xyz", x[7:10], strict=True)),
                                        "torque": dict(zip("xyz", x[10:13], strict=True))})

    def verdict(self, v: Any) -> None:
        """One `Verdict` (also sent as the L(t) and threshold scalars)."""
        self._send("/introspection/verdict", v.t, {
            "t": v.t, "skill": v.skill, "anomalous": bool(v.anomalous), "metric": v.metric,
            "threshold": v.threshold, "log_lik": v.log_lik, "reason": v.reason})
        self._send("/introspection/log_lik", v.t, {"t": v.t, "skill": v.skill, "value": v.log_lik})
        self._send("/introspection/threshold", v.t,
                   {"t": v.t, "skill": v.skill, "value": v.threshold})

    def alarm(self, event: Any) -> None:
        """One `AlarmEvent`."""
        d = event.to_dict()
        self._send("/introspection/alarm", d["t"] if d["t"] is not None else math.nan, d)

    def node(self, t: float, node: str | None, skill: str, event: str = "switch",
             goal: Any = None) -> None:
        """The running node / skill changed (or an executor event happened) at time t."""
        self._node = (node, skill, None if goal is None else tuple(np.ravel(goal)))
        self._send("/task/node", t, {"t": t, "node": node, "skill": skill, "event": event,
                                     "goal": None if goal is None else np.ravel(goal)})

    def monitored(self, t: float, x: np.ndarray, verdict: Any, goal: Any = None) -> None:
        """A monitored sample and its verdict, with a node message first if the skill (or its
        goal) changed."""
        goal_key = None if goal is None else tuple(np.ravel(goal))
        if self._node is None or self._node[1] != verdict.skill or (
                goal_key is not None and goal_key != self._node[2]):
            self.node(t, verdict.skill or None, verdict.skill, "switch", goal)
        self.sample(t, x)
        self.verdict(verdict)

    # ------------------------------------------------------------------ StreamObserver hooks
    def on_sample(self, sample: Any, verdict: Any) -> None:
        self.monitored(verdict.t, sample.x, verdict, sample.goal)

    def on_alarm(self, event: Any) -> None:
        self.alarm(event)

    # ----------------------------------------------------------------------------- closing
    def close(self) -> None:
        self.closed = True

    def __enter__(self):
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class McapLog(SessionSink):
    """Writes one MCAP file: samples, verdicts, alarms and task-node changes as they come
    (a `SessionSink`). The file is complete (summary and index written) only after `close()`.

    Parameters
    ----------
    path : path of the .mcap file (replaced if it exists)
    metadata : dict, optional
        Written as the MCAP metadata record "revertive" (values as JSON text).
    """

    def __init__(self, path: str | Path, *, metadata: dict | None = None) -> None:
        from mcap.writer import Writer

        super().__init__()
        self.path = Path(path)
        self._file = open(self.path, "wb")  # noqa: SIM115 (closed in close())
        self._writer = Writer(self._file)
        self._writer.start(profile="", library="revertive")
        schema_ids: dict[str, int] = {}
        self._channels: dict[str, int] = {}
        for topic, (name, schema) in CHANNELS.items():
            if name not in schema_ids:
                schema_ids[name] = self._writer.register_schema(
                    name, "jsonschema", json.dumps(schema).encode())
            self._channels[topic] = self._writer.register_channel(topic, "json", schema_ids[name])
        if metadata:
            self._writer.add_metadata("revertive", {str(k): json.dumps(_plain(v))
                                                    for k, v in metadata.items()})
        self._sequence = 0

    def _emit(self, topic: str, ns: int, data: bytes) -> None:
        self._sequence += 1
        self._writer.add_message(self._channels[topic], log_time=ns, publish_time=ns,
                                 sequence=self._sequence, data=data)

    def close(self) -> None:
        if not self.closed:
            self.closed = True
            self._writer.finish()
            self._file.close()


class ObservedMonitor:
    """A `Monitor` that passes everything to `monitor` and keeps every verdict it returned, in
    order (`verdicts`): executor episodes are logged through it, without a hook in the executor.
    Each monitored sample and its verdict also go to `sinks` as they happen (e.g. a live view).

    It declares every optional monitor capability (`revertive.verdict`) and answers each as the
    wrapped monitor does, or, where that one lacks it, as the executor treats a monitor without
    it: every skill known, no goal, NaN coverage distances."""

    def __init__(self, monitor: Monitor, sinks: Sequence[SessionSink] = ()) -> None:
        self.monitor = monitor
        self.sinks = list(sinks)
        self.verdicts: list = []
        self._goal = None

    def __contains__(self, skill: object) -> bool:
        return skill in self.monitor if isinstance(self.monitor, SupportsSkillLookup) else True

    @property
    def uses_goal(self) -> bool:
        return needs_goal(self.monitor)

    @property
    def start_distance(self) -> float:
        return self.monitor.start_distance if isinstance(self.monitor, SupportsCoverage) else math.nan

    @property
    def goal_distance(self) -> float:
        return self.monitor.goal_distance if isinstance(self.monitor, SupportsCoverage) else math.nan

    def start(self, skill: str, goal: Any = None) -> None:
        if goal is None:
            self.monitor.start(skill)
        else:
            self.monitor.start(skill, goal=goal)
        self._goal = goal

    def update(self, obs: Any) -> Any:
        v = self.monitor.update(obs)
        self.verdicts.append(v)
        for sink in self.sinks:
            x = obs.as_array() if isinstance(obs, Observation) else np.asarray(obs, dtype=float)
            sink.monitored(v.t, x, v, self._goal)
        return v

    def stop(self) -> None:
        self.monitor.stop()


def write_episode(path: str | Path, recording: Any, verdicts: Iterable[Any],
                  alarms: Iterable[Any] = (), *, metadata: dict | None = None) -> Path:
    """Write an executor episode as MCAP: every sample of `recording` (a `Recording`, e.g.
    `Episode.recording`), its events as /task/node messages (plus one at each label change),
    the monitor's `verdicts` (their times are sample times) and the `alarms` (`AlarmEvent`s), all
    in time order (at equal times: node, sample, verdict, alarm)."""
    items: list[tuple[float, int, int, str, Any]] = []
    last = None
    for i, (t, label) in enumerate(zip(recording.t, recording.skill, strict=True)):
        if label != last:
            items.append((float(t), 0, i, "label", str(label)))
            last = label
        items.append((float(t), 1, i, "sample", recording.X[i]))
    n_events = len(recording.events)
    for k, e in enumerate(recording.events):  # before the label change at the same time, in order
        items.append((float(e["t"]), 0, k - n_events, "event", e))
    for k, v in enumerate(verdicts):
        items.append((float(v.t), 2, k, "verdict", v))
    for k, a in enumerate(alarms):
        t = a.t if math.isfinite(a.t) else math.inf
        items.append((t, 3, k, "alarm", a))
    items.sort(key=lambda it: it[:3])
    label = ""
    with McapLog(path, metadata=metadata) as log:
        for t, _, _, kind, item in items:
            if kind == "label":
                label = item
                log.node(t, item or None, item, "label")
            elif kind == "event":
                extra = item.get("goal", item.get("revert_pose"))
                log.node(t, item.get("node"), label, item["type"], extra)
            elif kind == "sample":
                log.sample(t, item)
            elif kind == "verdict":
                log.verdict(item)
            else:
                log.alarm(item)
    return Path(path)


# --------------------------------------------------------------------------------- reading
def read_log(path: str | Path, topics: Iterable[str] | None = None
             ) -> Iterator[tuple[str, str, dict]]:
    """(topic, schema name, decoded message) of every message, in the order written."""
    from mcap.exceptions import McapError
    from mcap.reader import make_reader

    path = Path(path)
    try:
        with open(path, "rb") as fh:
            reader = make_reader(fh)
            for schema, channel, message in reader.iter_messages(
                    topics=list(topics) if topics is not None else None, log_time_order=False):
                yield channel.topic, schema.name if schema else "", json.loads(message.data)
    except (McapError, json.JSONDecodeError, EOFError) as exc:
        raise FileFormatError(f"{path}: not a readable revertive MCAP log ({exc})") from None


def read_samples(path: str | Path) -> list[tuple[float, np.ndarray, str, np.ndarray | None]]:
    """The samples of a logged session, in order, to replay it: (t, x (13,), skill, goal)."""
    out: list = []
    skill, goal, pose = "", None, None
    for topic, _, msg in read_log(path, ["/robot/pose", "/robot/wrench", "/task/node"]):
        if topic == "/task/node":
            skill = msg.get("skill") or ""
            goal = None if msg.get("goal") is None else np.array(msg["goal"], dtype=float)
        elif topic == "/robot/pose":
            p = msg["pose"]
            pose = [p["position"][k] for k in "xyz"] + [p["orientation"][k] for k in "xyzw"]
        elif pose is not None:
            wrench = [msg["force"][k] for k in "xyz"] + [msg["torque"][k] for k in "xyz"]
            x = np.array([np.nan if v is None else v for v in pose + wrench], dtype=float)
            out.append((float(msg["t"]), x, skill, goal))
            pose = None
    return out


def replay_lines(path: str | Path) -> Iterator[str]:
    """A logged session's samples as stream input lines (`revertive.io.stream`), to replay it
    through a monitor: `revertive monitor LIBRARY --replay FILE`."""
    for t, x, skill, goal in read_samples(path):
        obj: dict[str, Any] = {"t": t, "x": _plain(x), "skill": skill}
        if goal is not None:
            obj["goal"] = _plain(goal)
        yield json.dumps(obj)
