"""Import policy (what to do with imperfect data) and the report of what was done.

Policies, applied per topic in this order, each counted in the `ImportReport`:

1. `non_monotonic` -- a stamp earlier than the previous one: "error" (default; names the row) or
   "sort" (stable sort by stamp, counted as repaired "reordered").
2. `nan` -- a NaN or infinite channel value: "error" (default; names row and channel), "drop"
   (drop the sample, counted) or "interpolate" (linear in time between the finite neighbours of
   that channel, held at the ends; counted as repaired).
3. `duplicate_stamps` -- several messages with the same stamp: exact copies (same values and
   label) are always dropped and counted as "duplicate message"; differing ones follow
   "keep_last" (default: the newest message supersedes, the others are dropped and counted),
   "keep_first" or "error".
4. `stale` -- a channel group (the fields under one sub-message, e.g. `endpoint_state`) whose
   values all equal the previous message's: the sensor did not refresh. "keep" (default: kept as
   a zero-order hold, what the robot reported, counted per group as stale), "drop" (drop
   messages whose every channel and label repeat the previous one, counted) or "interpolate"
   (replace held values by a linear interpolation in time between the fresh values around them,
   counted as repaired).
5. `unknown_label` -- a raw skill value not in the mapping's labels: "error" (default; names the
   row and the value) or "keep" (the raw text becomes the skill name, counted as repaired).

6. `quaternion_signs` -- q and -q are one orientation: "continuous" (default) picks each
   sample's sign closest to the previous one's (`revertive.hygiene.continuous_quaternions`),
   counted as repaired; applied only when qx, qy, qz, qw are all channels and every finite row
   is a unit quaternion (norm within 1 %), else noted and left alone. "keep": the signs as read.

Nothing is ever dropped silently: `ImportReport.accounted_for()` checks, per topic, that
messages read = messages used + messages dropped.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field, fields, replace

from revertive._validation import check_scalar
from revertive.exceptions import ValidationError

_CHOICES = {
    "stale": ("keep", "drop", "interpolate"),
    "duplicate_stamps": ("keep_last", "keep_first", "error"),
    "non_monotonic": ("error", "sort"),
    "nan": ("error", "drop", "interpolate"),
    "unknown_label": ("error", "keep"),
    "quaternion_signs": ("continuous", "keep"),
}


@dataclass(frozen=True)
class ImportPolicy:
    """How imperfect input is handled (see the module docstring); `resample_hz` None keeps the
    clock topic's own stamps."""

    stale: str = "keep"
    duplicate_stamps: str = "keep_last"
    non_monotonic: str = "error"
    nan: str = "error"
    unknown_label: str = "error"
    quaternion_signs: str = "continuous"
    resample_hz: float | None = None

    def __post_init__(self) -> None:
        for name, allowed in _CHOICES.items():
            value = getattr(self, name)
            if value not in allowed:
                raise ValidationError(f"import policy {name}={value!r} is not one of {allowed}")
        if self.resample_hz is not None:
            check_scalar(self.resample_hz, "resample_hz", min_val=0.0, include_min=False)

    @classmethod
    def from_dict(cls, raw: dict, source: str = "<dict>") -> ImportPolicy:
        allowed = {f.name for f in fields(cls)}
        unknown = set(raw) - allowed
        if unknown:
            raise ValidationError(
                f"{source}: unknown policy keys {sorted(unknown)}; allowed: {sorted(allowed)}"
            )
        return cls(**raw)

    def updated(self, **changes: object) -> ImportPolicy:
        """A copy with the given non-None fields changed."""
        return replace(self, **{k: v for k, v in changes.items() if v is not None})

    def as_dict(self) -> dict:
        return asdict(self)


def _add(table: dict[str, dict[str, int]], topic: str, reason: str, n: int) -> None:
    if n:
        per = table.setdefault(topic, {})
        per[reason] = per.get(reason, 0) + int(n)


@dataclass
class ImportReport:
    """What an import read, wrote, dropped and repaired (counts by topic and reason)."""

    source: str
    messages_read: dict[str, int] = field(default_factory=dict)
    messages_used: dict[str, int] = field(default_factory=dict)
    samples_written: int = 0
    dropped: dict[str, dict[str, int]] = field(default_factory=dict)
    repaired: dict[str, dict[str, int]] = field(default_factory=dict)
    stale: dict[str, dict[str, int]] = field(default_factory=dict)
    notes: list[str] = field(default_factory=list)

    def drop(self, topic: str, reason: str, n: int) -> None:
        _add(self.dropped, topic, reason, n)

    def repair(self, topic: str, reason: str, n: int) -> None:
        _add(self.repaired, topic, reason, n)

    def n_dropped(self, topic: str | None = None) -> int:
        tables = [self.dropped.get(topic, {})] if topic else list(self.dropped.values())
        return sum(sum(t.values()) for t in tables)

    def n_repaired(self, topic: str | None = None) -> int:
        tables = [self.repaired.get(topic, {})] if topic else list(self.repaired.values())
        return sum(sum(t.values()) for t in tables)

    def accounted_for(self) -> bool:
        """True if, for every topic, messages read = messages used + messages dropped."""
        return all(
            n == self.messages_used.get(topic, 0) + self.n_dropped(topic)
            for topic, n in self.messages_read.items()
        )

    def as_dict(self) -> dict:
        return asdict(self)

    def __str__(self) -> str:
        lines = [f"{self.source}: {self.samples_written} samples written"]
        for topic, n in self.messages_read.items():
            lines.append(
                f"  {topic}: {n} messages read, {self.messages_used.get(topic, 0)} used, "
                f"{self.n_dropped(topic)} dropped, {self.n_repaired(topic)} repaired"
            )
            for reason, k in self.dropped.get(topic, {}).items():
                lines.append(f"    dropped {k}: {reason}")
            for reason, k in self.repaired.get(topic, {}).items():
                lines.append(f"    repaired {k}: {reason}")
            for group, k in self.stale.get(topic, {}).items():
                lines.append(f"    stale (kept) {k}: {group or topic} repeats the previous message")
        lines += [f"  note: {n}" for n in self.notes]
        return "\n".join(lines)
