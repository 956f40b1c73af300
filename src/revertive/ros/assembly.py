"""Online sample assembly: messages in one at a time, 13-D samples out, as `revertive import` does.

The rules are the import's (`revertive.io.mapping`, `revertive.io.report`), applied per message
as it arrives, with the same field paths (`revertive.io.rosbag` getters), stale groups
(`TopicMapping.stale_groups`) and skill labels (`SkillField.label`). The clock topic's
messages define the samples; every other topic contributes its latest message with stamp <= the
clock stamp (zero-order hold) that has arrived before the clock message (messages arriving in
stamp order give the import's samples). What an online node cannot do without waiting for the future is
said and counted, never done silently:

- `non_monotonic`: a stamp earlier than the topic's previous one is dropped and counted under
  both "error" and "sort" (sorting needs the messages that come later).
- `nan`: "error" and "drop" drop the message (counted); "interpolate" passes the sample on with
  its missing values, which the monitor treats as a dropout (`OnlineMonitor`), also counted.
- `duplicate_stamps`: a message with its topic's previous stamp is dropped: an exact copy
  counted as such; a differing one counted as superseded. Online that is "keep_first" whatever
  the policy says (keep_last would hold every sample back by one message); the Baxter bags have
  no duplicate stamps, so their samples equal the import's.
- `stale`: "keep" counts held groups; "drop" drops a message whose every channel and label
  repeat the previous one; "interpolate" keeps it (counted as kept: interpolation needs the next
  fresh value).
- `unknown_label`: "error" drops the message (counted); "keep" uses the raw text as skill name.
- `resample_hz` is refused (a clear error): the node runs on the clock topic's stamps.

Nothing here imports ROS: messages are any objects with attribute access (rospy/genpy messages,
`rosbags` dataclasses) or nested dicts (`as_message`).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from types import SimpleNamespace
from typing import Any

import numpy as np

from revertive.exceptions import ValidationError
from revertive.io.mapping import Mapping, TopicMapping
from revertive.io.report import ImportPolicy
from revertive.io.rosbag import field_getter, norm_type, stamp_ns

__all__ = ["Sample", "SampleAssembler", "as_message"]


def as_message(value: Any) -> Any:
    """A nested dict (or list of dicts) as an attribute-access message, for ROS-free callers."""
    if isinstance(value, dict):
        return SimpleNamespace(**{k: as_message(v) for k, v in value.items()})
    if isinstance(value, list):
        return [as_message(v) for v in value]
    return value


@dataclass(frozen=True)
class Sample:
    """One assembled sample: clock stamp (ns), the channels (n_channels,) in mapping order and the
    skill name ("" = none)."""

    stamp_ns: int
    x: np.ndarray
    skill: str


@dataclass
class _TopicState:
    mapping: TopicMapping
    groups: tuple[str, ...]
    getters: list | None = None
    msgtype: str | None = None
    last_stamp: int | None = None
    last_values: np.ndarray | None = None
    last_label: str | None = None
    n_received: int = 0
    n_used: int = 0


@dataclass
class SampleAssembler:
    """Assemble samples from messages of the mapping's topics as they arrive (module docstring).

    `add(topic, msg, receive_ns, msgtype)` returns the new `Sample` when `msg` completes one (a
    clock-topic message with every other topic already heard), else None. `counts` holds, per
    (topic, cause), the messages dropped or repaired; `first_detail` the first message of each
    cause, for logging once.
    """

    mapping: Mapping
    policy: ImportPolicy = field(default_factory=ImportPolicy)
    counts: dict[tuple[str, str], int] = field(default_factory=dict)
    first_detail: dict[tuple[str, str], str] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if self.policy.resample_hz is not None:
            raise ValidationError(
                f"resample_hz={self.policy.resample_hz} is not supported online: the ROS monitor "
                "samples on the clock topic's stamps (drop resample_hz from the mapping's policy)"
            )
        self._topics = {
            tm.topic: _TopicState(tm, tm.stale_groups)
            for tm in self.mapping.topics
        }
        self._held: dict[str, tuple[int, np.ndarray, str]] = {}

    @property
    def topics(self) -> tuple[str, ...]:
        return tuple(self._topics)

    def received(self, topic: str) -> int:
        return self._topics[topic].n_received

    def count(self, topic: str, cause: str, detail: str = "", n: int = 1) -> None:
        """Count `n` messages of `topic` under `cause` (the first one's `detail` is kept)."""
        key = (topic, cause)
        self.counts[key] = self.counts.get(key, 0) + n
        self.first_detail.setdefault(key, detail or cause)

    def add(self, topic: str, msg: Any, receive_ns: int, msgtype: str | None = None
            ) -> Sample | None:
        """One message in; the completed sample, or None (see the class docstring)."""
        st = self._topics.get(topic)
        if st is None:
            raise ValidationError(f"topic {topic!r} is not in mapping {self.mapping.name}")
        st.n_received += 1
        row = self._read(st, msg, receive_ns, msgtype)
        if row is None:
            return None
        stamp, values, label = row
        if not self._accept(st, stamp, values, label):
            return None
        if topic != self.mapping.clock:
            self._held[topic] = (stamp, values, label)
            st.n_used += 1
            return None
        parts, skill = [], label
        for name, other in self._topics.items():
            if name == topic:
                parts.append(values)
                continue
            held = self._held.get(name)
            if held is None:
                self.count(topic, f"before the first message of {name}")
                return None
            parts.append(held[1])
            if other.mapping.skill is not None:
                skill = held[2]
        st.n_used += 1
        return Sample(stamp, np.concatenate(parts), skill)

    def _read(self, st: _TopicState, msg: Any, receive_ns: int, msgtype: str | None
              ) -> tuple[int, np.ndarray, str] | None:
        tm = st.mapping
        if msgtype is not None and tm.msgtype is not None and (
                norm_type(msgtype) != norm_type(tm.msgtype)):
            self.count(tm.topic, "wrong message type",
                       f"message type {msgtype}, the mapping expects {tm.msgtype}")
            return None
        if st.getters is None or msgtype != st.msgtype:
            try:
                paths = list(tm.channels.values())
                st.getters = [field_getter(msg, p, tm.topic, "live") for p in paths]
                st.getters.append(None if tm.time == "bag" else field_getter(msg, tm.time, tm.topic,
                                                                         "live"))
                st.getters.append(field_getter(msg, tm.skill.field, tm.topic, "live")
                                  if tm.skill else None)
                st.msgtype = msgtype
            except ValidationError as exc:
                st.getters = None
                self.count(tm.topic, "mapped field missing", str(exc))
                return None
        *value_get, time_get, label_get = st.getters
        try:
            values = np.array([float(g(msg)) for g in value_get])
            stamp = receive_ns if time_get is None else stamp_ns(time_get(msg), tm.topic, tm.time,
                                                                    "live")
            raw = label_get(msg) if label_get is not None else None
        except (AttributeError, IndexError, TypeError, ValueError, ValidationError) as exc:
            self.count(tm.topic, "mapped field unreadable", f"{type(exc).__name__}: {exc}")
            return None
        label = ""
        if tm.skill is not None:
            name = tm.skill.label(raw)
            if name is None:
                if self.policy.unknown_label == "error":
                    self.count(tm.topic, "unknown skill value",
                               f"skill field {tm.skill.field} has value {raw!r}, which the "
                               f"mapping's labels {tm.skill.labels} do not name")
                    return None
                name = str(raw)
                self.count(tm.topic, f"unknown skill value {raw!r} kept as its text")
            label = name
        return stamp, values, label

    def _accept(self, st: _TopicState, stamp: int, values: np.ndarray, label: str) -> bool:
        topic, policy = st.mapping.topic, self.policy
        if st.last_stamp is not None and stamp < st.last_stamp:
            self.count(topic, "stamp earlier than the previous message's",
                       f"time goes backwards ({st.last_stamp} ns -> {stamp} ns)")
            return False
        if not np.all(np.isfinite(values)):
            if policy.nan != "interpolate":
                self.count(topic, "non-finite channel value", f"values {values.tolist()}")
                return False
            self.count(topic, "non-finite value passed on as missing (monitor dropout)")
        if st.last_stamp is not None and stamp == st.last_stamp:
            same = np.array_equal(values, st.last_values) and label == st.last_label
            self.count(topic, "duplicate message (same stamp, same values)" if same else
                       "duplicate stamp with different values (online: keep_first)")
            return False
        if st.last_values is not None:
            repeat = values == st.last_values
            if policy.stale == "drop":
                if repeat.all() and label == st.last_label:
                    self.count(topic, "stale: every channel and the label repeat the previous "
                               "message")
                    return False
            else:
                for g in dict.fromkeys(st.groups):
                    if all(repeat[j] for j, gg in enumerate(st.groups) if gg == g):
                        self.count(topic, f"stale {g or topic} (kept)")
        st.last_stamp, st.last_values, st.last_label = stamp, values, label
        return True
