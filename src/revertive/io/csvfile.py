"""CSV import and export.

Two layouts are read:

* plain: a header `t` (or `time`, seconds), one column per channel, optionally `skill`
  (the skill name, empty = none) and anomaly labels: `anomaly` (0/1 per sample; each run of 1s
  is one anomaly from its first sample to the next 0) and/or `anomaly_onset` (a cell holding an
  onset time in seconds, on the `t` clock, marks one anomaly without an end). Labels become the
  recording's anomaly events, never channels. With all 13 standard channels present, other
  columns are ignored and named in the report. `write_csv` writes this layout
  (without anomaly labels).
* flattened topic export (the original system's `*-tag_multimodal.csv`): columns are field paths
  with a leading dot (`.endpoint_state.pose.position.x`, `.tag`), as `rostopic echo -p`-style
  tools write them. A mapping says which columns are channels and which is the skill; time is
  `.header.stamp.secs` + `.header.stamp.nsecs` when present, else the `time` (or `%time`)
  column: an integer above 1e15 is read as nanoseconds, another number as seconds, anything
  else as a date-time (ISO, or the exports' "2017/09/18/20:01:51.425593"; only differences
  matter, the time zone is not known).

Empty cells and "nan" are non-finite values handled by the `nan` policy; a cell that is not a
number, or a row with the wrong number of cells, is an error naming the file, line and column.
Like bag imports, times are rounded to nanoseconds and re-origined to the first sample (its
absolute time is kept in metadata "t0_unix_ns").
"""

from __future__ import annotations

import csv
import io
import logging
import os
import re
from pathlib import Path

import numpy as np

from revertive._persist import atomic_write_text
from revertive.exceptions import ValidationError
from revertive.io._assemble import (
    TopicColumns,
    assemble,
    flag_events,
    onset_events,
)
from revertive.io.mapping import Mapping, SkillField, TopicMapping, load_mapping
from revertive.io.report import ImportPolicy, ImportReport
from revertive.recording import Recording
from revertive.robot import CHANNELS

logger = logging.getLogger(__name__)

_TIME_COLUMNS = ("t", "time", "%time")


def _read_rows(path: Path) -> tuple[list[str], list[list[str]], list[int]]:
    """Header, data rows and their 1-based line numbers; ragged rows are an error."""
    try:
        with path.open(newline="", encoding="utf-8") as f:
            text = f.read()
    except UnicodeDecodeError as exc:
        raise ValidationError(f"{path}: not a text CSV file ({exc})") from None
    reader = csv.reader(text.splitlines(keepends=True))
    try:
        header = next(reader)
    except StopIteration:
        raise ValidationError(f"{path}: empty file, expected a header line") from None
    except csv.Error as exc:
        raise ValidationError(f"{path}: line 1: {exc}") from None
    header = [h.strip() for h in header]
    if len(set(header)) != len(header):
        dup = sorted({h for h in header if header.count(h) > 1})
        raise ValidationError(f"{path}: line 1: duplicate column names {dup}")
    rows, lines = [], []
    try:
        for row in reader:
            line = reader.line_num
            if not row or (len(row) == 1 and not row[0].strip()):
                continue  # blank line
            if len(row) != len(header):
                raise ValidationError(
                    f"{path}: line {line} has {len(row)} cells, the header has {len(header)}"
                )
            rows.append(row)
            lines.append(line)
    except csv.Error as exc:
        raise ValidationError(f"{path}: line {reader.line_num}: {exc}") from None
    if not rows:
        raise ValidationError(f"{path}: no data rows after the header")
    return header, rows, lines


def _floats(path: Path, rows: list[list[str]], lines: list[int], col: int, name: str) -> np.ndarray:
    out = np.empty(len(rows), dtype=np.float64)
    for i, row in enumerate(rows):
        cell = row[col].strip()
        if cell == "":
            out[i] = np.nan
            continue
        try:
            out[i] = float(cell)
        except ValueError:
            raise ValidationError(
                f"{path}: line {lines[i]}, column {name!r}: {cell!r} is not a number"
            ) from None
    return out


def _seconds_to_ns(path: Path, values: np.ndarray, lines: list[int], name: str) -> np.ndarray:
    bad = ~np.isfinite(values)
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        raise ValidationError(
            f"{path}: line {lines[i]}, column {name!r}: time is missing or not finite"
        )
    return np.round(values * 1e9).astype(np.int64)


_SLASH_TIME = re.compile(r"^(\d{4})/(\d{2})/(\d{2})[/ T](\d{2}:\d{2}:\d{2}(?:\.\d+)?)$")


def _iso(cell: str) -> str:
    """ISO text of a date-time cell; the original exports write "2017/09/18/20:01:51.425593"."""
    m = _SLASH_TIME.match(cell)
    if m:
        return f"{m.group(1)}-{m.group(2)}-{m.group(3)}T{m.group(4)}"
    return cell.replace(" ", "T")


def _time_column_ns(path: Path, rows, lines, col: int, name: str) -> np.ndarray:
    cells = [r[col].strip() for r in rows]
    try:
        ints = np.array([int(c) for c in cells], dtype=np.int64)
        if np.all(np.abs(ints) > 10**15):
            return ints  # nanoseconds (rostopic's %time)
    except ValueError:
        pass
    try:
        return _seconds_to_ns(path, np.array([float(c) for c in cells]), lines, name)
    except ValueError:
        pass
    out = np.empty(len(cells), dtype=np.int64)
    for i, c in enumerate(cells):
        try:
            out[i] = np.datetime64(_iso(c), "ns").astype(np.int64)
        except ValueError:
            raise ValidationError(
                f"{path}: line {lines[i]}, column {name!r}: {c!r} is neither "
                "a number of seconds nor a date-time"
            ) from None
    return out


#: Plain-layout columns that label anomalies (never channels): 0/1 per sample, or onset times.
ANOMALY_FLAG_COLUMN = "anomaly"
ANOMALY_ONSET_COLUMN = "anomaly_onset"


def _plain_channels(path: Path, header: list[str], tcol: str, report: ImportReport) -> list[str]:
    """The channel columns: every other column, or with all 13 standard channels present only
    those (the rest are ignored, named in the report and the log)."""
    reserved = (tcol, "skill", ANOMALY_FLAG_COLUMN, ANOMALY_ONSET_COLUMN)
    channels = [h for h in header if h not in reserved]
    if set(CHANNELS) <= set(channels):
        extra = [h for h in channels if h not in CHANNELS]
        if extra:
            note = (f"columns {extra} are not channels of the 13-D sample (nor t, skill, "
                    f"{ANOMALY_FLAG_COLUMN}, {ANOMALY_ONSET_COLUMN}): ignored")
            report.notes.append(note)
            logger.warning("%s: %s", path, note)
        channels = [h for h in channels if h in CHANNELS]
    if not channels:
        raise ValidationError(f"{path}: no channel columns besides {tcol!r}")
    return channels


def _plain_anomalies(path: Path, header, rows, lines, stamps: np.ndarray
                     ) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    """(flag stamps, 0/1 flags, onset stamps or None) of the anomaly label columns."""
    flags = np.zeros(len(rows))
    if ANOMALY_FLAG_COLUMN in header:
        flags = _floats(path, rows, lines, header.index(ANOMALY_FLAG_COLUMN), ANOMALY_FLAG_COLUMN)
        bad = np.flatnonzero(~np.isin(flags, (0.0, 1.0)))
        if bad.size:
            i = int(bad[0])
            raise ValidationError(
                f"{path}: line {lines[i]}, column {ANOMALY_FLAG_COLUMN!r}: {rows[i][header.index(ANOMALY_FLAG_COLUMN)]!r}"
                " is not 0 or 1 (1 marks a sample inside an anomaly)")
    onsets = None
    if ANOMALY_ONSET_COLUMN in header:
        col = header.index(ANOMALY_ONSET_COLUMN)
        filled = [i for i, r in enumerate(rows) if r[col].strip()]
        values = _floats(path, [rows[i] for i in filled], [lines[i] for i in filled], col,
                         ANOMALY_ONSET_COLUMN)
        onsets = _seconds_to_ns(path, values, [lines[i] for i in filled], ANOMALY_ONSET_COLUMN)
    order = np.argsort(stamps, kind="stable")
    return stamps[order], flags[order], onsets


def _plain_columns(path: Path, header, rows, lines, report: ImportReport
                   ) -> tuple[TopicColumns, Mapping]:
    tcol = next((h for h in ("t", "time") if h in header), None)
    if tcol is None:
        raise ValidationError(
            f"{path}: plain CSV layout needs a 't' or 'time' column; header is {header}"
        )
    channels = _plain_channels(path, header, tcol, report)
    stamps = _seconds_to_ns(path, _floats(path, rows, lines, header.index(tcol), tcol), lines, tcol)
    values = np.column_stack([_floats(path, rows, lines, header.index(c), c) for c in channels])
    has_skill = "skill" in header
    labels = (
        np.array([r[header.index("skill")].strip() for r in rows], dtype=object)
        if has_skill
        else None
    )
    topic = path.name
    skill = SkillField("skill", None) if has_skill else None
    mapping = Mapping(
        name="plain_csv",
        clock=topic,
        source=str(path),
        topics=(
            TopicMapping(topic=topic, channels={c: c for c in channels}, time=tcol, skill=skill),
        ),
    )
    cols = TopicColumns(
        topic=topic,
        stamps_ns=stamps,
        values=values,
        channels=tuple(channels),
        fields=tuple(channels),
        groups=("",) * len(channels),
        raw_labels=labels,
        skill=skill,
        rows=np.asarray(lines),
        row_word="line",
    )
    return cols, mapping


def _flat_topic(path: Path, mapping: Mapping) -> TopicMapping:
    if len(mapping.topics) == 1:
        return mapping.topics[0]
    for tm in mapping.topics:
        if path.stem.endswith(tm.topic.strip("/").replace("/", "-")):
            return tm
    raise ValidationError(
        f"{path}: mapping {mapping.name} has topics "
        f"{[t.topic for t in mapping.topics]}; name the file <name>-<topic>.csv "
        "to say which one this file holds"
    )


def _flat_columns(path: Path, header, rows, lines, mapping: Mapping) -> tuple[TopicColumns, str]:
    tm = _flat_topic(path, mapping)

    def column(fieldpath: str, what: str) -> int:
        name = "." + fieldpath
        if name not in header:
            shown = header if len(header) <= 12 else header[:12] + ["..."]
            raise ValidationError(
                f"{path}: column {name!r} ({what}, topic {tm.topic}) is missing; columns: {shown}"
            )
        return header.index(name)

    fields = list(tm.channels.values())
    values = np.column_stack(
        [
            _floats(path, rows, lines, column(f, f"channel {c}"), "." + f)
            for c, f in tm.channels.items()
        ]
    )
    secs, nsecs = f".{tm.time}.secs", f".{tm.time}.nsecs"
    if tm.time != "bag" and secs in header and nsecs in header:
        s = _floats(path, rows, lines, header.index(secs), secs)
        ns = _floats(path, rows, lines, header.index(nsecs), nsecs)
        bad = ~(np.isfinite(s) & np.isfinite(ns))
        if bad.any():
            i = int(np.flatnonzero(bad)[0])
            raise ValidationError(
                f"{path}: line {lines[i]}: stamp column {secs!r}/{nsecs!r} is missing or not finite"
            )
        stamps = s.astype(np.int64) * 1_000_000_000 + ns.astype(np.int64)
        time_note = f"time from {secs} + {nsecs}"
    else:
        tcol = next((h for h in _TIME_COLUMNS if h in header), None)
        if tcol is None:
            raise ValidationError(
                f"{path}: no time: neither {secs!r}/{nsecs!r} nor a {list(_TIME_COLUMNS)} column"
            )
        stamps = _time_column_ns(path, rows, lines, header.index(tcol), tcol)
        time_note = f"time from column {tcol!r} (no header stamp columns)"
    labels = None
    if tm.skill is not None:
        k = column(tm.skill.field, "skill")
        labels = np.array([r[k].strip() for r in rows], dtype=object)
    cols = TopicColumns(
        topic=tm.topic,
        stamps_ns=stamps,
        values=values,
        channels=tuple(tm.channels),
        fields=tuple(fields),
        groups=tm.stale_groups,
        raw_labels=labels,
        skill=tm.skill,
        rows=np.asarray(lines),
        row_word="line",
    )
    return cols, time_note


def read_csv(
    path: str | os.PathLike,
    mapping: Mapping | str | os.PathLike | None = None,
    policy: ImportPolicy | None = None,
) -> tuple[Recording, ImportReport]:
    """Import one CSV file (plain or flattened layout, detected from the header).

    Parameters
    ----------
    path : path
        The CSV file.
    mapping : Mapping, path or shipped name, optional
        Needed for the flattened layout (default "baxter_tag_multimodal"); ignored for the plain
        layout, whose columns are the channels.
    policy : ImportPolicy, optional
        Cleaning policy (see `revertive.io.report`).
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such CSV file")
    header, rows, lines = _read_rows(path)
    source = str(path)
    report = ImportReport(source=source)
    if any(h.startswith(".") for h in header):
        mapping = load_mapping(mapping if mapping is not None else "baxter_tag_multimodal")
        if policy is None:
            policy = ImportPolicy.from_dict(mapping.policy, mapping.source)
        if len(mapping.topics) > 1:
            mapping = Mapping(
                name=mapping.name,
                topics=(_flat_topic(path, mapping),),
                clock=_flat_topic(path, mapping).topic,
                robot=mapping.robot,
                task=mapping.task,
                units=mapping.units,
                source=mapping.source,
            )
        cols, note = _flat_columns(path, header, rows, lines, mapping)
        report.notes.append(note)
        layout = "flattened csv"
    else:
        cols, mapping = _plain_columns(path, header, rows, lines, report)
        flag_stamps, flags, onsets = _plain_anomalies(path, header, rows, lines, cols.stamps_ns)
        policy = policy or ImportPolicy()
        layout = "plain csv"
    rec = assemble([cols], mapping, policy, source, report, metadata={"format": layout})
    if layout == "plain csv":
        t0 = int(rec.metadata["t0_unix_ns"])
        rec.events += flag_events(flag_stamps, flags, t0)
        rec.events += [] if onsets is None else onset_events(onsets, t0)
        rec.events.sort(key=lambda e: e["t"])
    rec.metadata["import_report"] = report.as_dict()
    return rec, report


def write_csv(recording: Recording, path: str | os.PathLike) -> None:
    """Write the plain layout (t, channels, skill) with exact (round-trip) float text."""
    text = io.StringIO(newline="")
    w = csv.writer(text)
    w.writerow(["t", *recording.channels, "skill"])
    for i in range(len(recording)):
        w.writerow(
            [
                repr(float(recording.t[i])),
                *(repr(float(v)) for v in recording.X[i]),
                str(recording.skill[i]),
            ]
        )
    atomic_write_text(path, text.getvalue())
