"""`Recording`: one executed trial, the same type whether it comes from the simulator or a robot."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from revertive.events import SEGMENT_STARTS, Event
from revertive.exceptions import ValidationError
from revertive.robot import CHANNELS


@dataclass
class Recording:
    """Samples of one trial.

    `t` (T,) seconds, strictly increasing; `X` (T, n_channels) with `channels` naming the columns
    (the 13-D pose + wrench layout by default); `skill` (T,) the node name running at each sample
    ("" where none runs). `events` lists dicts with at least "t" and "type" (disturbances with their
    ground truth: onset, node, kind, magnitude, link; reverts; verdicts). `metadata`: robot, task,
    units, source, rate.
    """

    t: np.ndarray
    X: np.ndarray
    skill: np.ndarray
    events: list[dict] = field(default_factory=list)
    metadata: dict = field(default_factory=dict)
    channels: tuple[str, ...] = CHANNELS

    def __post_init__(self) -> None:
        self.t = np.asarray(self.t, dtype=float).reshape(-1)
        self.X = np.asarray(self.X, dtype=float)
        self.skill = np.asarray(self.skill, dtype=str).reshape(-1)
        self.channels = tuple(self.channels)
        n = self.t.shape[0]
        if self.X.ndim != 2 or self.X.shape != (n, len(self.channels)):
            raise ValidationError(
                f"Recording.X has shape {self.X.shape}, expected ({n}, {len(self.channels)}) "
                f"for {n} timestamps and channels {self.channels}"
            )
        if self.skill.shape != (n,):
            raise ValidationError(f"Recording.skill has shape {self.skill.shape}, expected ({n},)")
        if n > 1 and not np.all(np.diff(self.t) > 0):
            i = int(np.argmax(~(np.diff(self.t) > 0)))
            raise ValidationError(
                f"Recording.t is not strictly increasing at row {i + 1} ({self.t[i]} -> {self.t[i + 1]})"
            )

    def __len__(self) -> int:
        return int(self.t.shape[0])

    @property
    def skills(self) -> list[str]:
        """Skill names in order of first appearance (the empty label excluded)."""
        seen: dict[str, None] = {}
        for s in self.skill:
            if s and s not in seen:
                seen[s] = None
        return list(seen)

    def segments(self) -> list[tuple[str, int, int]]:
        """Contiguous runs of one skill label as (skill, start, stop) with stop exclusive."""
        out = []
        if len(self) == 0:
            return out
        change = np.flatnonzero(self.skill[1:] != self.skill[:-1]) + 1
        bounds = np.concatenate([[0], change, [len(self)]])
        for a, b in zip(bounds[:-1], bounds[1:], strict=True):
            if self.skill[a]:
                out.append((str(self.skill[a]), int(a), int(b)))
        return out

    def segment_goals(self) -> list[np.ndarray | None]:
        """The goal pose (7,) each of `segments()` was started with, or None where unknown.

        Read from the executor's events: the last "node_start" (its "goal"), "revert_start" or
        "revert_leg" (their "revert_pose") of that segment's label at or before the segment's
        first sample.
        """
        starts = []
        for e in self.events:
            if not isinstance(e, dict) or e.get("type") not in SEGMENT_STARTS:
                continue
            label = e.get("node") if e["type"] == Event.NODE_START else e.get("skill")
            pose = e.get("goal") if e["type"] == Event.NODE_START else e.get("revert_pose")
            if label is not None and pose is not None:
                starts.append((float(e["t"]), str(label), pose))
        out: list[np.ndarray | None] = []
        for name, a, _ in self.segments():
            found = [p for t, lab, p in starts if lab == name and t <= self.t[a] + 1e-9]
            out.append(np.asarray(found[-1], dtype=float).reshape(-1) if found else None)
        return out

    def executions(self) -> list[tuple[str, np.ndarray, np.ndarray | None]]:
        """(skill, X, goal) for each of `segments()`, the goal from `segment_goals()`."""
        return [(name, self.X[a:b], goal)
                for (name, a, b), goal in zip(self.segments(), self.segment_goals(), strict=True)]

    def by_skill(self) -> dict[str, list[np.ndarray]]:
        """Samples grouped by skill: each contiguous execution of a skill is one sequence."""
        groups: dict[str, list[np.ndarray]] = {}
        for name, a, b in self.segments():
            groups.setdefault(name, []).append(self.X[a:b])
        return groups

    def content_hash(self) -> str:
        """SHA-256 (hex) of the samples: times, values, skill labels and channel names (not the
        events or metadata), so a trial imported twice, or renamed, hashes the same."""
        import hashlib

        h = hashlib.sha256()
        h.update("\0".join(self.channels).encode())
        h.update(np.ascontiguousarray(self.t, dtype="<f8").tobytes())
        h.update(np.ascontiguousarray(self.X, dtype="<f8").tobytes())
        h.update("\0".join(self.skill.tolist()).encode())
        return h.hexdigest()

    def sample_rate(self) -> float | None:
        """The median sample rate (Hz), or None with fewer than 2 samples."""
        if len(self) < 2:
            return None
        return float(1.0 / np.median(np.diff(self.t)))


def median_sample_rate(recordings) -> float | None:
    """The median of the recordings' sample rates (Hz); None when none has one."""
    rates = [r for r in (rec.sample_rate() for rec in recordings) if r is not None]
    return float(np.median(rates)) if rates else None
