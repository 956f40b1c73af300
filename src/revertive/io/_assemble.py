"""From raw per-topic columns to one `Recording`: cleaning policies and multi-topic alignment.

Both importers (ROS bags and CSV) read their source into `TopicColumns` and call `assemble`;
the rules live here once (documented in `revertive.io.report` and `revertive.io.mapping`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from revertive.exceptions import ValidationError
from revertive.hygiene import continuous_quaternions, quaternion_columns
from revertive.io.dataset import anomaly_event
from revertive.io.mapping import Mapping, SkillField
from revertive.io.report import ImportPolicy, ImportReport
from revertive.recording import Recording


@dataclass
class TopicColumns:
    """Raw data of one topic: stamps (ns), values (n, k), raw skill values, row numbers.

    `rows` are what error messages cite (message index in the bag, line number in a CSV file)
    under the word `row_word`. `groups[j]` is the stale-detection group of channel j
    (`revertive.io.mapping.stale_group`).
    """

    topic: str
    stamps_ns: np.ndarray
    values: np.ndarray
    channels: tuple[str, ...]
    fields: tuple[str, ...]
    groups: tuple[str, ...]
    raw_labels: np.ndarray | None = None
    skill: SkillField | None = None
    rows: np.ndarray | None = None
    row_word: str = "message"

    def __post_init__(self) -> None:
        self.stamps_ns = np.asarray(self.stamps_ns, dtype=np.int64).reshape(-1)
        n = self.stamps_ns.shape[0]
        self.values = np.asarray(self.values, dtype=np.float64).reshape(n, len(self.channels))
        if self.rows is None:
            self.rows = np.arange(n)

    def take(self, keep: np.ndarray) -> None:
        """Keep only the rows selected by an index or boolean array."""
        self.stamps_ns = self.stamps_ns[keep]
        self.values = self.values[keep]
        self.rows = self.rows[keep]
        if self.raw_labels is not None:
            self.raw_labels = self.raw_labels[keep]


def _where(source: str, cols: TopicColumns, i: int) -> str:
    return f"{source}: topic {cols.topic}, {cols.row_word} {int(cols.rows[i])}"


def _fix_order(cols: TopicColumns, policy: ImportPolicy, source: str, report: ImportReport) -> None:
    d = np.diff(cols.stamps_ns)
    back = np.flatnonzero(d < 0)
    if back.size == 0:
        return
    if policy.non_monotonic == "error":
        i = int(back[0]) + 1
        raise ValidationError(
            f"{_where(source, cols, i)}: time goes backwards ({cols.stamps_ns[i - 1]} ns -> "
            f"{cols.stamps_ns[i]} ns; {back.size} such places); use non_monotonic='sort' to reorder"
        )
    order = np.argsort(cols.stamps_ns, kind="stable")
    report.repair(
        cols.topic,
        "reordered: stamp earlier than the previous message's",
        int(np.count_nonzero(order != np.arange(order.size))),
    )
    cols.take(order)


def _fix_nonfinite(
    cols: TopicColumns, policy: ImportPolicy, source: str, report: ImportReport
) -> None:
    bad = ~np.isfinite(cols.values)
    if not bad.any():
        return
    bad_rows = bad.any(axis=1)
    if policy.nan == "error":
        i, j = (int(v) for v in np.argwhere(bad)[0])
        raise ValidationError(
            f"{_where(source, cols, i)}: channel {cols.channels[j]} (field {cols.fields[j]}) is "
            f"{cols.values[i, j]}; {int(bad_rows.sum())} samples have non-finite values "
            "(use nan='drop' or nan='interpolate')"
        )
    if policy.nan == "drop":
        report.drop(cols.topic, "non-finite channel value", int(bad_rows.sum()))
        cols.take(~bad_rows)
        return
    t = (cols.stamps_ns - cols.stamps_ns[0]).astype(np.float64)  # relative: exact in float
    for j in range(cols.values.shape[1]):
        ok = ~bad[:, j]
        if not ok.any():
            raise ValidationError(
                f"{source}: topic {cols.topic}: channel {cols.channels[j]} "
                f"(field {cols.fields[j]}) has no finite value to interpolate from"
            )
        if not ok.all():
            cols.values[~ok, j] = np.interp(t[~ok], t[ok], cols.values[ok, j])
    report.repair(cols.topic, "non-finite value interpolated", int(bad_rows.sum()))


def _same_label(cols: TopicColumns, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    if cols.raw_labels is None:
        return np.ones(a.shape, dtype=bool)
    return cols.raw_labels[a] == cols.raw_labels[b]


def _fix_duplicates(
    cols: TopicColumns, policy: ImportPolicy, source: str, report: ImportReport
) -> None:
    n = cols.stamps_ns.size
    if n < 2:
        return
    starts = np.flatnonzero(np.diff(cols.stamps_ns) == 0)  # row i+1 has the stamp of row i
    if starts.size == 0:
        return
    drop = np.zeros(n, dtype=bool)
    n_copies = n_superseded = 0
    # Walk each run of equal stamps (rare, so a Python loop over runs is cheap).
    run_starts = starts[np.concatenate([[True], np.diff(starts) > 1])]
    for a in run_starts:
        b = a + 1
        while b + 1 < n and cols.stamps_ns[b + 1] == cols.stamps_ns[a]:
            b += 1
        distinct: list[int] = []
        for i in range(a, b + 1):
            same = [
                k
                for k in distinct
                if np.array_equal(cols.values[k], cols.values[i])
                and bool(_same_label(cols, np.array([k]), np.array([i]))[0])
            ]
            if same:
                drop[i] = True
                n_copies += 1
            else:
                distinct.append(i)
        if len(distinct) > 1:
            if policy.duplicate_stamps == "error":
                i = distinct[1]
                raise ValidationError(
                    f"{_where(source, cols, i)}: same stamp ({cols.stamps_ns[i]} ns) as "
                    f"{cols.row_word} {int(cols.rows[distinct[0]])} with different values; use "
                    "duplicate_stamps='keep_last' or 'keep_first'"
                )
            losers = distinct[:-1] if policy.duplicate_stamps == "keep_last" else distinct[1:]
            drop[losers] = True
            n_superseded += len(losers)
    report.drop(cols.topic, "duplicate message (same stamp, same values)", n_copies)
    report.drop(
        cols.topic,
        f"duplicate stamp with different values ({policy.duplicate_stamps})",
        n_superseded,
    )
    cols.take(~drop)


def _fix_stale(cols: TopicColumns, policy: ImportPolicy, report: ImportReport) -> None:
    n = cols.stamps_ns.size
    if n < 2:
        return
    repeat = cols.values[1:] == cols.values[:-1]  # (n-1, k)
    groups = list(dict.fromkeys(cols.groups))
    if policy.stale == "drop":
        whole = np.concatenate(
            [[False], repeat.all(axis=1) & _same_label(cols, np.arange(1, n), np.arange(n - 1))]
        )
        report.drop(
            cols.topic,
            "stale: every channel and the label repeat the previous message",
            int(whole.sum()),
        )
        cols.take(~whole)
        return
    t = (cols.stamps_ns - cols.stamps_ns[0]).astype(np.float64)  # relative: exact in float
    for g in groups:
        idx = [j for j, gg in enumerate(cols.groups) if gg == g]
        stale = np.concatenate([[False], repeat[:, idx].all(axis=1)])
        k = int(stale.sum())
        if k == 0:
            continue
        if policy.stale == "keep":
            per = report.stale.setdefault(cols.topic, {})
            per[g] = per.get(g, 0) + k
            continue
        # interpolate: a fresh sample is the first of a run of equal values; held samples after
        # the last fresh one stay held (nothing to interpolate towards).
        fresh = np.flatnonzero(~stale)
        last_fresh = fresh[-1]
        targets = np.flatnonzero(stale & (np.arange(n) < last_fresh))
        for j in idx:
            cols.values[targets, j] = np.interp(t[targets], t[fresh], cols.values[fresh, j])
        report.repair(cols.topic, f"stale {g or cols.topic} interpolated", targets.size)
        if k - targets.size:
            per = report.stale.setdefault(cols.topic, {})
            per[g] = per.get(g, 0) + k - targets.size


def _labels(
    cols: TopicColumns, policy: ImportPolicy, source: str, report: ImportReport
) -> np.ndarray:
    n = cols.stamps_ns.size
    if cols.skill is None or cols.raw_labels is None:
        return np.full(n, "", dtype=object)
    skill = cols.skill
    raw_unique, inverse = np.unique(cols.raw_labels.astype(str), return_inverse=True)
    names = []
    for u in map(str, raw_unique):
        raw_value: object = u
        if skill.labels is not None and _is_int_text(u):
            raw_value = float(u)  # "2" and "2.0" (CSV) name the same integer tag
        name = skill.label(raw_value)
        if name is None:
            first = int(np.flatnonzero(cols.raw_labels.astype(str) == u)[0])
            if policy.unknown_label == "error":
                raise ValidationError(
                    f"{_where(source, cols, first)}: skill field {skill.field} has value {u!r}, "
                    f"which the mapping's labels {skill.labels} do not name "
                    "(add it to [topics.skill.labels] or use unknown_label='keep')"
                )
            name = str(u)
            report.repair(
                cols.topic,
                f"unknown skill value {u!r} kept as its text",
                int(np.sum(inverse == len(names))),
            )
        names.append(name)
    if skill.labels is not None:
        seen = {str(u) for u in raw_unique} | {
            str(int(float(u))) for u in raw_unique if _is_int_text(u)
        }
        never = [f"{k} ({v or 'no skill'})" for k, v in skill.labels.items() if k not in seen]
        if never:
            report.notes.append(f"{cols.topic}: labels {never} of field {skill.field} never appear")
    return np.asarray(names, dtype=object)[inverse]


def _is_int_text(u: str) -> bool:
    try:
        return float(u).is_integer()
    except ValueError:
        return False


def clean_topic(
    cols: TopicColumns, policy: ImportPolicy, source: str, report: ImportReport
) -> np.ndarray:
    """Apply the policies to one topic in place; return its skill labels (n,) (object)."""
    report.messages_read[cols.topic] = report.messages_read.get(cols.topic, 0) + cols.stamps_ns.size
    if cols.stamps_ns.size == 0:
        raise ValidationError(f"{source}: topic {cols.topic} has no messages")
    _fix_order(cols, policy, source, report)
    _fix_nonfinite(cols, policy, source, report)
    _fix_duplicates(cols, policy, source, report)
    _fix_stale(cols, policy, report)
    return _labels(cols, policy, source, report)


def _align_on_clock(topics: list[TopicColumns], clock: TopicColumns, labels: dict,
                    skill_topic: str | None, report: ImportReport):
    """(grid, channel blocks, skill labels) on the clock topic's stamps, every other topic held
    (its latest message at or before each stamp); the dropped messages counted in `report`."""
    grid = clock.stamps_ns
    keep = np.ones(grid.size, dtype=bool)
    index: dict[str, np.ndarray] = {}
    for c in topics:
        if c is clock:
            continue
        idx = np.searchsorted(c.stamps_ns, grid, side="right") - 1
        before = idx < 0
        report.drop(
            clock.topic,
            f"before the first message of {c.topic}",
            int(np.count_nonzero(before & keep)),
        )
        keep &= ~before
        index[c.topic] = idx
    grid = grid[keep]
    parts, label_out = [], None
    for c in topics:
        if c is clock:
            vals, used = c.values[keep], int(keep.sum())
            lab = labels[c.topic][keep]
        else:
            idx = index[c.topic][keep]
            vals, lab = c.values[idx], labels[c.topic][idx]
            used = int(np.unique(idx).size)
            after = int(np.count_nonzero(c.stamps_ns > grid[-1])) if grid.size else 0
            report.drop(c.topic, f"after the last {clock.topic} sample", after)
            report.drop(
                c.topic,
                f"superseded before the next {clock.topic} sample (hold rule)",
                c.stamps_ns.size - used - after,
            )
        report.messages_used[c.topic] = used
        parts.append(vals)
        if c.topic == skill_topic:
            label_out = lab
    return grid, parts, label_out


def _align_resampled(topics: list[TopicColumns], labels: dict, skill_topic: str | None,
                     policy: ImportPolicy, source: str, report: ImportReport):
    """(grid, channel blocks, skill labels) on a `policy.resample_hz` grid over the topics' common
    span: channels linear, the skill held."""
    step = int(round(1e9 / policy.resample_hz))
    start = max(int(c.stamps_ns[0]) for c in topics)
    stop = min(int(c.stamps_ns[-1]) for c in topics)
    if stop < start:
        raise ValidationError(
            f"{source}: the topics' time spans do not overlap; cannot resample"
        )
    grid = np.arange(start, stop + 1, step, dtype=np.int64)
    parts, label_out = [], None
    for c in topics:
        rel = (c.stamps_ns - start).astype(np.float64)
        g = (grid - start).astype(np.float64)
        parts.append(
            np.column_stack(
                [np.interp(g, rel, c.values[:, j]) for j in range(c.values.shape[1])]
            )
        )
        report.messages_used[c.topic] = int(c.stamps_ns.size)
        if c.topic == skill_topic:
            idx = np.searchsorted(c.stamps_ns, grid, side="right") - 1
            label_out = labels[c.topic][np.maximum(idx, 0)]
    report.notes.append(
        f"resampled to {policy.resample_hz} Hz: {grid.size} samples on "
        f"[{start}, {stop}] ns (channels linear, skill held)"
    )
    return grid, parts, label_out


def assemble(
    topics: list[TopicColumns],
    mapping: Mapping,
    policy: ImportPolicy,
    source: str,
    report: ImportReport,
    metadata: dict | None = None,
) -> Recording:
    """Clean every topic, align them on the common clock and build the `Recording`."""
    by_topic = {c.topic: c for c in topics}
    labels = {c.topic: clean_topic(c, policy, source, report) for c in topics}
    clock = by_topic[mapping.clock] if mapping.clock in by_topic else topics[0]
    skill_topic = next((c.topic for c in topics if c.skill is not None), None)
    if policy.resample_hz is None:
        grid, parts, label_out = _align_on_clock(topics, clock, labels, skill_topic, report)
    else:
        grid, parts, label_out = _align_resampled(topics, labels, skill_topic, policy, source,
                                                  report)
    if grid.size == 0:
        raise ValidationError(f"{source}: no samples left after alignment")
    X = np.concatenate(parts, axis=1)
    order = [c for t in topics for c in t.channels]
    perm = [order.index(c) for c in mapping.channels if c in order]
    X = X[:, perm]
    channels = tuple(order[i] for i in perm)
    _quaternion_signs(X, channels, policy, mapping.clock, report)
    skill = label_out if label_out is not None else np.full(grid.size, "", dtype=object)
    report.samples_written = int(grid.size)
    t0 = int(grid[0])
    dt = np.diff(grid) * 1e-9
    meta = {
        "robot": mapping.robot,
        "task": mapping.task,
        "source": source,
        "mapping": mapping.name,
        "t0_unix_ns": t0,
        "units": {c: mapping.units[c] for c in channels if c in mapping.units},
        "rate_hz": float(1.0 / np.median(dt)) if dt.size else 0.0,
        "import_policy": policy.as_dict(),
    }
    meta.update(metadata or {})
    return Recording(
        t=(grid - t0) * 1e-9,
        X=X,
        skill=np.asarray(skill, dtype=str),
        events=[],
        metadata=meta,
        channels=channels,
    )


def _quaternion_signs(X: np.ndarray, channels: tuple[str, ...], policy: ImportPolicy,
                      clock: str, report: ImportReport) -> None:
    """Apply the `quaternion_signs` policy to X in place (see `revertive.io.report`)."""
    quat = quaternion_columns(channels)
    if quat is None or policy.quaternion_signs == "keep":
        return
    Q = X[:, quat]
    finite = np.all(np.isfinite(Q), axis=1)
    if not np.all(np.abs(np.linalg.norm(Q[finite], axis=1) - 1.0) <= 0.01):
        report.notes.append("qx, qy, qz, qw are not unit quaternions: their signs are kept")
        return
    X[:, quat], n_flipped = continuous_quaternions(Q)
    report.repair(clock, "quaternion sign flipped for continuity", n_flipped)


def flag_events(stamps_ns: np.ndarray, flags: np.ndarray, t0_ns: int, kind: str = "labelled"
                ) -> list[dict]:
    """Anomaly labels from 0/1 flags at `stamps_ns` (sorted): each run of non-zero flags is one
    anomaly from its first stamp to the first zero-flag stamp after it (or its last stamp), in
    seconds since `t0_ns` (the recording's first sample)."""
    on = np.asarray(flags) != 0
    edges = np.diff(np.concatenate([[False], on, [False]]).astype(np.int8))
    starts, stops = np.flatnonzero(edges == 1), np.flatnonzero(edges == -1)
    out = []
    for a, b in zip(starts, stops, strict=True):
        end_ns = stamps_ns[b] if b < len(stamps_ns) else stamps_ns[b - 1]
        out.append(anomaly_event((int(stamps_ns[a]) - t0_ns) * 1e-9, (int(end_ns) - t0_ns) * 1e-9,
                                 kind, source_label="flag"))
    return out


def onset_events(onsets_ns: np.ndarray, t0_ns: int, kind: str = "labelled") -> list[dict]:
    """Anomaly labels (no end) at each distinct onset stamp, in seconds since `t0_ns`."""
    return [anomaly_event((int(t) - t0_ns) * 1e-9, None, kind, source_label="onset")
            for t in np.unique(np.asarray(onsets_ns, dtype=np.int64))]
