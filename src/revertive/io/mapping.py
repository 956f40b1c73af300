"""Mapping files (TOML): which topics and message fields become which channels and skill label.

A mapping lists topics; each names its message type (optional, checked when given), its time
source (`time = "header.stamp"`, the default, or `"bag"` for the bag's receive time), its
`channels` table (channel name -> dotted field path; `position[2]` indexes an array field and
`position[name=right_s0]` picks the element whose sibling `name` array holds "right_s0") and
optionally a `skill` table (`field` plus a `labels` table from the field's raw value to a skill
name, "" = no skill). An optional `[policy]` table sets the default `ImportPolicy`.

Alignment rule for several topics: the `clock` topic (default: the first one) defines the sample
times. Every other topic contributes, at each clock time t, its latest message with stamp <= t
(zero-order hold, causal: what an online monitor would have seen at t). Clock samples before the
first message of some other topic are dropped and counted. With `resample_hz` the sample times
are instead a uniform grid over the span all topics cover, every channel is linearly
interpolated and the skill label is held (zero-order).

Anomaly labels (optional `[anomaly]` table): `topic`, `field` (default "data"), `time` (default
"bag", the receive time; or a stamp field such as "header.stamp") and `mode`: "flag" (default;
the field is 0/1 or a bool, each run of non-zero messages is one anomaly from its first message
to the next zero one) or "onset" (every message marks one anomaly onset, without an end); `kind`
names the anomaly type (default "labelled"). They become the recording's anomaly events, never
channels.

The same mapping drives CSV import of the flattened export layout, where the column of a field is
its path with a leading dot (".endpoint_state.pose.position.x").

Stale groups: the `stale` import policy (`revertive.io.report`) judges the channels of one
sub-message together; `stale_group` names a field's group and `TopicMapping.stale_groups` gives
one per channel, for the importers and the online assembly (`revertive.ros.assembly`) alike.
"""

from __future__ import annotations

import os
import tomllib
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path

from revertive.exceptions import ValidationError

_TOPIC_KEYS = {"topic", "msgtype", "time", "channels", "skill"}
_TOP_KEYS = {"name", "robot", "task", "clock", "units", "topics", "policy", "anomaly"}
_ANOMALY_KEYS = {"topic", "field", "time", "mode", "kind"}
#: How an anomaly topic's messages label anomalies (see the module docstring).
ANOMALY_MODES = ("flag", "onset")


@dataclass(frozen=True)
class SkillField:
    """Where the skill label comes from: a field and the raw value -> skill name table."""

    field: str
    labels: dict[str, str] | None = None  # None: the raw value (as text) is the skill name

    def label(self, raw: object) -> str | None:
        """The skill name of a raw value, or None if the value is not in `labels`."""
        key = _label_key(raw)
        if self.labels is None:
            return key
        return self.labels.get(key)


def stale_group(path: str) -> str:
    """Stale-detection group of a field path: its first component if nested (the sub-message,
    e.g. "endpoint_state"), else ''."""
    parts = path.strip(".").split(".")
    return parts[0] if len(parts) > 1 else ""


def _label_key(raw: object) -> str:
    # Integers may arrive as floats from CSV ("2.0"); their key is the integer's text.
    if isinstance(raw, float) and raw.is_integer():
        return str(int(raw))
    if isinstance(raw, bytes):
        return raw.decode()
    return str(raw)


@dataclass(frozen=True)
class TopicMapping:
    topic: str
    channels: dict[str, str]
    msgtype: str | None = None
    time: str = "header.stamp"
    skill: SkillField | None = None

    @property
    def stale_groups(self) -> tuple[str, ...]:
        """The stale-detection group (`stale_group`) of each channel's field, in channel order."""
        return tuple(stale_group(f) for f in self.channels.values())


@dataclass(frozen=True)
class AnomalyTopic:
    """A topic whose messages label anomalies (never channels)."""

    topic: str
    field: str = "data"
    time: str = "bag"
    mode: str = "flag"
    kind: str = "labelled"

    @classmethod
    def from_dict(cls, raw: object, source: str) -> AnomalyTopic:
        where = f"{source}: [anomaly]"
        if not isinstance(raw, dict):
            raise ValidationError(f"{where} is not a table")
        bad = set(raw) - _ANOMALY_KEYS
        if bad:
            raise ValidationError(f"{where}: unknown keys {sorted(bad)}; allowed: "
                                  f"{sorted(_ANOMALY_KEYS)}")
        if not isinstance(raw.get("topic"), str) or not raw["topic"]:
            raise ValidationError(f"{where}: 'topic' (a topic name) is required")
        out = cls(**{k: raw[k] for k in raw})
        if out.mode not in ANOMALY_MODES:
            raise ValidationError(f"{where}: mode {out.mode!r} is not one of {ANOMALY_MODES}")
        for key in ("field", "time", "kind"):
            if not isinstance(getattr(out, key), str) or not getattr(out, key):
                raise ValidationError(f"{where}: {key!r} must be a non-empty string")
        return out


def _topic_from_dict(t: object, i: int, source: str) -> TopicMapping:
    """The `i`-th [[topics]] table, checked; errors name the file, the table and the key."""
    where = f"{source}: topics[{i}]"
    if not isinstance(t, dict):
        raise ValidationError(f"{where} is not a table")
    bad = set(t) - _TOPIC_KEYS
    if bad:
        raise ValidationError(
            f"{where}: unknown keys {sorted(bad)}; allowed: {sorted(_TOPIC_KEYS)}"
        )
    if not isinstance(t.get("topic"), str) or not t["topic"]:
        raise ValidationError(f"{where}: 'topic' (a topic name) is required")
    chans = t.get("channels", {})
    if not isinstance(chans, dict) or not all(
        isinstance(v, str) and v for v in chans.values()
    ):
        raise ValidationError(
            f"{where} ({t['topic']}): 'channels' must map channel names "
            "to dotted field paths"
        )
    skill = None
    if "skill" in t:
        s = t["skill"]
        if not isinstance(s, dict) or not isinstance(s.get("field"), str):
            raise ValidationError(f"{where} ({t['topic']}): 'skill' needs a 'field' path")
        labels = s.get("labels")
        if labels is not None and not (
            isinstance(labels, dict) and all(isinstance(v, str) for v in labels.values())
        ):
            raise ValidationError(
                f"{where} ({t['topic']}): skill.labels must map raw "
                "values to skill names (strings)"
            )
        skill = SkillField(s["field"], dict(labels) if labels is not None else None)
    time = t.get("time", "header.stamp")
    if not isinstance(time, str) or not time:
        raise ValidationError(
            f"{where} ({t['topic']}): 'time' must be a field path or 'bag'"
        )
    return TopicMapping(
        topic=t["topic"],
        channels=dict(chans),
        msgtype=t.get("msgtype"),
        time=time,
        skill=skill,
    )


@dataclass(frozen=True)
class Mapping:
    """A parsed mapping file (see the module docstring)."""

    name: str
    topics: tuple[TopicMapping, ...]
    clock: str
    robot: str = ""
    task: str = ""
    units: dict[str, str] = field(default_factory=dict)
    policy: dict = field(default_factory=dict)
    source: str = "<python>"
    anomaly: AnomalyTopic | None = None

    @property
    def channels(self) -> tuple[str, ...]:
        """All channel names, in topic order then field order."""
        return tuple(c for t in self.topics for c in t.channels)

    @property
    def skill_topic(self) -> TopicMapping | None:
        for t in self.topics:
            if t.skill is not None:
                return t
        return None

    def topic(self, name: str) -> TopicMapping:
        for t in self.topics:
            if t.topic == name:
                return t
        raise KeyError(f"mapping {self.name} has no topic {name!r}")

    @classmethod
    def from_dict(cls, raw: dict, source: str = "<dict>") -> Mapping:
        """Parse and check a mapping; errors name the file and the offending key."""
        unknown = set(raw) - _TOP_KEYS
        if unknown:
            raise ValidationError(
                f"{source}: unknown keys {sorted(unknown)}; allowed: {sorted(_TOP_KEYS)}"
            )
        topics_raw = raw.get("topics")
        if not isinstance(topics_raw, list) or not topics_raw:
            raise ValidationError(f"{source}: needs at least one [[topics]] table")
        topics = [_topic_from_dict(t, i, source) for i, t in enumerate(topics_raw)]
        names = [t.topic for t in topics]
        if len(set(names)) != len(names):
            raise ValidationError(f"{source}: a topic is listed twice in {names}")
        all_channels = [c for t in topics for c in t.channels]
        dup = sorted({c for c in all_channels if all_channels.count(c) > 1})
        if dup:
            raise ValidationError(f"{source}: channels {dup} are mapped more than once")
        if not all_channels:
            raise ValidationError(f"{source}: no channels are mapped")
        if sum(t.skill is not None for t in topics) > 1:
            raise ValidationError(f"{source}: only one topic may define the skill label")
        clock = raw.get("clock", names[0])
        if clock not in names:
            raise ValidationError(
                f"{source}: clock topic {clock!r} is not one of the topics {names}"
            )
        return cls(
            name=str(raw.get("name", Path(source).stem)),
            topics=tuple(topics),
            clock=clock,
            robot=str(raw.get("robot", "")),
            task=str(raw.get("task", "")),
            units=dict(raw.get("units", {})),
            policy=dict(raw.get("policy", {})),
            source=source,
            anomaly=None if "anomaly" not in raw else AnomalyTopic.from_dict(raw["anomaly"], source),
        )


def shipped_mappings() -> list[str]:
    """Names of the mapping files shipped with revertive."""
    folder = resources.files("revertive.io") / "mappings"
    return sorted(
        p.name.removesuffix(".toml") for p in folder.iterdir() if p.name.endswith(".toml")
    )


def load_mapping(path_or_name: str | os.PathLike | Mapping) -> Mapping:
    """Read a mapping from a TOML file, or a shipped one by name ("baxter_tag_multimodal")."""
    if isinstance(path_or_name, Mapping):
        return path_or_name
    path = Path(path_or_name)
    if path.is_file():
        text, source = path.read_text(), str(path)
    else:
        name = str(path_or_name).removesuffix(".toml")
        res = resources.files("revertive.io") / "mappings" / f"{name}.toml"
        if not res.is_file():
            raise FileNotFoundError(
                f"mapping {path_or_name!s} is neither a file nor a shipped "
                f"mapping ({shipped_mappings()})"
            )
        text, source = res.read_text(), f"{name}.toml (shipped)"
    try:
        raw = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ValidationError(f"{source}: invalid TOML: {exc}") from None
    return Mapping.from_dict(raw, source)
