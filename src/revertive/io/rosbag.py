"""ROS bag import with `rosbags` (ROS 1 `.bag` files and ROS 2 bag directories, no ROS needed).

Message types are registered from the definitions the bag embeds (custom types such as
`birl_baxter_tasks/msg/Tag_MultiModal` included); bags without definitions fall back to the
standard ROS 1 Noetic / ROS 2 Humble types. Time comes from each message's header stamp (or the
bag's receive time with `time = "bag"` in the mapping). Cleaning and alignment rules: see
`revertive.io.report` and `revertive.io.mapping`.
"""

from __future__ import annotations

import dataclasses
import math
import os
import re
import struct
import zlib
from pathlib import Path

import numpy as np
from rosbags.highlevel import AnyReader, AnyReaderError
from rosbags.rosbag1 import ReaderError as Reader1Error
from rosbags.rosbag2 import ReaderError as Reader2Error
from rosbags.serde import SerdeError
from rosbags.typesys import Stores, get_typestore

from revertive.exceptions import FileFormatError, ValidationError
from revertive.io._assemble import (
    TopicColumns,
    assemble,
    flag_events,
    onset_events,
)
from revertive.io.mapping import AnomalyTopic, Mapping, TopicMapping, load_mapping
from revertive.io.report import ImportPolicy, ImportReport
from revertive.recording import Recording

# Errors a damaged bag can raise while being read; each is turned into a FileFormatError.
_READ_ERRORS = (
    AnyReaderError,
    Reader1Error,
    Reader2Error,
    SerdeError,
    struct.error,
    zlib.error,
    EOFError,
    OSError,
    IndexError,
    KeyError,
    ValueError,
    UnicodeDecodeError,
    AssertionError,  # rosbags checks some record sizes with `assert`
)


def norm_type(msgtype: str) -> str:
    """'pkg/Type' and 'pkg/msg/Type' name the same type."""
    parts = msgtype.split("/")
    return f"{parts[0]}/msg/{parts[-1]}" if len(parts) == 2 else msgtype


def _field_names(obj: object) -> list[str]:
    if dataclasses.is_dataclass(obj):
        return [f.name for f in dataclasses.fields(obj) if not f.name.startswith("_")]
    return [n for n in getattr(obj, "__slots__", ()) if not n.startswith("_")]


_INDEXED = re.compile(r"^(\w+)\[(\d+)\]$")
_KEYED = re.compile(r"^(\w+)\[(\w+)=([^\]]+)\]$")


def field_getter(msg: object, path: str, topic: str, source: str):
    """Check `path` on a first message and return a fast accessor for it.

    A path is dotted field names. `name[i]` takes element i of an array field
    (`joint_state.position[0]`); `name[key=value]` takes the element of `name` at the index where
    the sibling array `key` holds `value` (`joint_state.position[name=right_s0]`: the joint by its
    name). A message whose `key` array lacks `value` gives NaN, a missing value that the `nan`
    policy then handles (counted).
    """
    # steps: (field, None) | (field, int index) | (field, (key field, value))
    steps: list[tuple[str, object]] = []
    for part in path.split("."):
        if m := _INDEXED.match(part):
            steps.append((m.group(1), int(m.group(2))))
        elif m := _KEYED.match(part):
            steps.append((m.group(1), (m.group(2), m.group(3))))
        else:
            steps.append((part, None))
    obj = msg
    done: list[str] = []
    for name, sel in steps:
        if name.startswith("_") or not hasattr(obj, name):
            at = ".".join(done) or "the message"
            hint = ""
            if path == "header.stamp" and not done:
                hint = '; for a message without header use time = "bag" in the mapping'
            raise ValidationError(
                f"{source}: topic {topic}: field {path!r} not found: {at} has no "
                f"field {name!r} (it has {_field_names(obj)}){hint}"
            )
        parent, obj = obj, getattr(obj, name)
        done.append(name)
        if isinstance(sel, int):
            size = len(obj) if hasattr(obj, "__len__") else None
            if size is None or sel >= size:
                raise ValidationError(
                    f"{source}: topic {topic}: field {path!r}: {'.'.join(done)} has "
                    f"{'no elements' if size is None else f'{size} elements'}, index {sel} "
                    "is out of range"
                )
            obj = obj[sel]
        elif isinstance(sel, tuple):
            if not hasattr(parent, sel[0]):
                raise ValidationError(
                    f"{source}: topic {topic}: field {path!r}: no array {sel[0]!r} next to "
                    f"{'.'.join(done)} to select by (it has {_field_names(parent)})"
                )
            return _keyed_getter(steps)

    def get(m: object) -> object:
        for name, index in steps:
            m = getattr(m, name)
            if index is not None:
                m = m[index]
        return m

    return get


def _keyed_getter(steps: list[tuple[str, object]]):
    def get(m: object) -> object:
        for name, sel in steps:
            parent, m = m, getattr(m, name)
            if isinstance(sel, int):
                m = m[sel]
            elif isinstance(sel, tuple):
                keys = list(getattr(parent, sel[0]))
                if sel[1] not in keys:
                    return math.nan
                m = m[keys.index(sel[1])]
        return m

    return get


def stamp_ns(value: object, topic: str, field: str, source: str) -> int:
    """Nanoseconds of a stamp: ROS 2 / rosbags (`sec`, `nanosec`), ROS 1 (`secs`, `nsecs`) or s."""
    if hasattr(value, "sec") and hasattr(value, "nanosec"):
        return int(value.sec) * 1_000_000_000 + int(value.nanosec)
    if hasattr(value, "secs") and hasattr(value, "nsecs"):
        return int(value.secs) * 1_000_000_000 + int(value.nsecs)
    if isinstance(value, (int, float, np.integer, np.floating)):
        return int(round(float(value) * 1e9))
    raise ValidationError(
        f"{source}: topic {topic}: time field {field!r} is a "
        f"{type(value).__name__}, not a stamp or a number of seconds"
    )


def _as_float(value: object, topic: str, field: str, source: str, i: int) -> float:
    try:
        return float(value)  # type: ignore[arg-type]
    except (TypeError, ValueError):
        raise ValidationError(
            f"{source}: topic {topic}, message {i}: field {field!r} is a "
            f"{type(value).__name__}, not a number"
        ) from None


def _read_topic(reader: AnyReader, conns: list, tm: TopicMapping, source: str) -> TopicColumns:
    """One topic's stamps, channel values and skill labels, read in a single pass over its
    messages (kept in one function: the per-message loop is the import's hot path and its damage
    counters are shared by every branch)."""
    n_indexed = sum(c.msgcount for c in conns)
    stamps = np.empty(n_indexed, dtype=np.int64)
    values = np.empty((n_indexed, len(tm.channels)), dtype=np.float64)
    labels = np.empty(n_indexed, dtype=object) if tm.skill else None
    fields = list(tm.channels.values())
    getters = time_get = label_get = None
    i = 0
    try:
        for conn, bag_ns, raw in reader.messages(connections=conns):
            try:
                msg = reader.deserialize(raw, conn.msgtype)
            except _READ_ERRORS as exc:
                raise FileFormatError(
                    f"{source}: topic {tm.topic}, message {i}: cannot decode "
                    f"a {conn.msgtype}: {exc}"
                ) from None
            if getters is None:
                getters = [field_getter(msg, f, tm.topic, source) for f in fields]
                if tm.time != "bag":
                    time_get = field_getter(msg, tm.time, tm.topic, source)
                if tm.skill:
                    label_get = field_getter(msg, tm.skill.field, tm.topic, source)
            if i >= n_indexed:
                raise FileFormatError(
                    f"{source}: topic {tm.topic}: more messages than the bag's "
                    f"index lists ({n_indexed}); the bag is corrupted"
                )
            path = tm.time
            try:
                for j, g in enumerate(getters):
                    path = fields[j]
                    values[i, j] = _as_float(g(msg), tm.topic, path, source, i)
                path = tm.time
                stamps[i] = (
                    bag_ns
                    if time_get is None
                    else stamp_ns(time_get(msg), tm.topic, tm.time, source)
                )
                if label_get is not None:
                    path = tm.skill.field
                    labels[i] = label_get(msg)
            except (IndexError, AttributeError, TypeError) as exc:
                # the message decoded but does not have the mapped field (e.g. a shorter array)
                raise ValidationError(
                    f"{source}: topic {tm.topic}, message {i}: field {path!r} cannot be read "
                    f"({type(exc).__name__}: {exc})"
                ) from None
            i += 1
    except FileFormatError:
        raise
    except ValidationError:
        raise
    except _READ_ERRORS as exc:
        raise FileFormatError(
            f"{source}: topic {tm.topic}: reading failed after {i} of "
            f"{n_indexed} indexed messages ({type(exc).__name__}: {exc}); the "
            "bag is truncated or corrupted"
        ) from None
    if i != n_indexed:
        raise FileFormatError(
            f"{source}: topic {tm.topic}: the bag's index lists {n_indexed} "
            f"messages but only {i} could be read; the bag is truncated"
        )
    if time_get is not None and i and np.all(stamps[:i] == 0):
        raise ValidationError(
            f"{source}: topic {tm.topic}: every {tm.time} is zero (unset); "
            'use time = "bag" in the mapping for the receive time'
        )
    return TopicColumns(
        topic=tm.topic,
        stamps_ns=stamps[:i],
        values=values[:i],
        channels=tuple(tm.channels),
        fields=tuple(fields),
        groups=tm.stale_groups,
        raw_labels=None if labels is None else labels[:i],
        skill=tm.skill,
        row_word="message",
    )


def _read_anomaly_topic(reader: AnyReader, present: dict, mapping: Mapping, source: str
                        ) -> TopicColumns | None:
    """The mapping's anomaly topic as one column (its field), or None without one; a bag without
    that topic has no anomaly (an empty column), never an error: nominal trials publish none."""
    spec = mapping.anomaly
    if spec is None:
        return None
    if spec.topic not in present:
        return TopicColumns(spec.topic, np.zeros(0, np.int64), np.zeros((0, 1)), ("anomaly",),
                            (spec.field,), ("",))
    tm = TopicMapping(topic=spec.topic, channels={"anomaly": spec.field}, time=spec.time)
    return _read_topic(reader, present[spec.topic], tm, source)


def _anomaly_events(labels: TopicColumns, spec: AnomalyTopic, t0_ns: int) -> list[dict]:
    order = np.argsort(labels.stamps_ns, kind="stable")
    stamps = labels.stamps_ns[order]
    if spec.mode == "onset":
        return onset_events(stamps, t0_ns, spec.kind)
    return flag_events(stamps, labels.values[order, 0], t0_ns, spec.kind)


def _topic_connections(present: dict[str, list], tm: TopicMapping, mapping: Mapping,
                       source: str) -> list:
    """The bag's connections of mapped topic `tm`; an error when it is absent or of another type."""
    if tm.topic not in present:
        raise ValidationError(
            f"{source}: topic {tm.topic} (mapping {mapping.name}) is not in the bag; "
            f"topics present: {sorted(present)}"
        )
    conns = present[tm.topic]
    if tm.msgtype is not None:
        wrong = [c.msgtype for c in conns if norm_type(c.msgtype) != norm_type(tm.msgtype)]
        if wrong:
            raise ValidationError(
                f"{source}: topic {tm.topic} has message type {wrong[0]}, "
                f"the mapping {mapping.name} expects {tm.msgtype}"
            )
    return conns


def read_bag(
    path: str | os.PathLike,
    mapping: Mapping | str | os.PathLike,
    policy: ImportPolicy | None = None,
) -> tuple[Recording, ImportReport]:
    """Import one ROS 1 bag file or ROS 2 bag directory as a `Recording`.

    Parameters
    ----------
    path : path
        A ROS 1 `.bag` file or a ROS 2 bag directory.
    mapping : Mapping, path or shipped mapping name
        Which topics/fields become channels and the skill label.
    policy : ImportPolicy, optional
        Cleaning policy; default: the mapping's `[policy]` table over `ImportPolicy()`.

    Returns
    -------
    recording : Recording
        Times relative to the first sample (absolute start in metadata "t0_unix_ns").
    report : ImportReport
        Messages read, samples written, dropped and repaired counts by topic and reason.
    """
    path = Path(path)
    mapping = load_mapping(mapping)
    if policy is None:
        policy = ImportPolicy.from_dict(mapping.policy, mapping.source)
    source = str(path)
    if not path.exists():
        raise FileNotFoundError(f"{source}: no such bag file or directory")
    report = ImportReport(source=source)
    is_ros2 = path.is_dir() or path.suffix in (".mcap", ".db3")
    if is_ros2 and path.is_file():
        raise ValidationError(
            f"{source}: a ROS 2 bag is read from its directory (with "
            "metadata.yaml), not from one storage file"
        )
    store = get_typestore(Stores.ROS2_HUMBLE if is_ros2 else Stores.ROS1_NOETIC)
    try:
        reader = AnyReader([path], default_typestore=store)
        reader.open()
    except _READ_ERRORS as exc:
        raise FileFormatError(
            f"{source}: cannot open as a ROS bag ({type(exc).__name__}: {exc}); "
            "the file is truncated, corrupted or not a bag"
        ) from None
    try:
        present: dict[str, list] = {}
        for c in reader.connections:
            present.setdefault(c.topic, []).append(c)
        columns = []
        for tm in mapping.topics:
            conns = _topic_connections(present, tm, mapping, source)
            columns.append(_read_topic(reader, conns, tm, source))
        labels = _read_anomaly_topic(reader, present, mapping, source)
    finally:
        reader.close()
    rec = assemble(
        columns,
        mapping,
        policy,
        source,
        report,
        metadata={"format": "ros2 bag" if is_ros2 else "ros1 bag"},
    )
    if labels is not None:
        events = _anomaly_events(labels, mapping.anomaly, int(rec.metadata["t0_unix_ns"]))
        rec.events += events
        report.notes.append(f"{len(events)} anomaly labels from {mapping.anomaly.topic}")
    rec.metadata["import_report"] = report.as_dict()
    return rec, report
