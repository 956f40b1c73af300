"""Alarm events from per-sample verdicts: one onset when a skill's verdicts turn anomalous, one
offset when they stop, with the alarm's peak.

`AlarmTracker` is the one place this logic lives; the JSON-lines stream, the MCAP logs and a ROS
node all feed it verdicts in order and publish the events it returns.

Rules:
- an alarm starts (ONSET) at the first anomalous verdict of a skill;
- it ends (OFFSET) at the first later verdict of the same skill that is neither anomalous nor
  "missing" (a missing sample says nothing about the skill, so it neither ends nor extends the
  alarm), when the skill changes (a verdict of another skill, or an "idle" one), or at `close()`;
- the peak is the verdict of the alarm whose metric lies farthest beyond its threshold, on the
  side the metric crossed at the alarm's first finite verdict (the metric of F1 and of the
  gradient rule falls below its threshold, that of F2 and of the envelope rises above it);
  "dropout" verdicts repeat the last valid sample's metric and do not count.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from enum import StrEnum

from revertive.verdict import Verdict

__all__ = ["AlarmEvent", "AlarmKind", "AlarmTracker"]

_NAN = float("nan")
_MISSING = "missing"
_DROPOUT = "dropout"  # its metric is the last valid sample's, not its own


class AlarmKind(StrEnum):
    """Which edge of an alarm an `AlarmEvent` marks."""

    ONSET = "onset"
    OFFSET = "offset"


@dataclass(frozen=True)
class AlarmEvent:
    """One edge of an alarm of `skill`.

    `t` is the time of the edge: the onset's first anomalous verdict; for an offset, the first
    verdict that ends the alarm (or the last anomalous one, when the stream closed or the skill
    changed). `reason` is the onset verdict's reason ("threshold" or "dropout"). `peak_metric`,
    `peak_threshold` and `peak_t` describe the alarm's most extreme verdict so far (at an onset:
    the onset verdict itself; NaN when no verdict of the alarm had a finite metric).
    `duration` (s) and `n_samples` (anomalous verdicts) are those of the whole alarm at an offset,
    and 0 and 1 at an onset.
    """

    kind: AlarmKind
    skill: str
    t: float
    reason: str
    peak_metric: float
    peak_threshold: float
    peak_t: float
    duration: float
    n_samples: int

    def to_dict(self) -> dict:
        """JSON-able fields (kind as its string value, non-finite numbers as None)."""
        out = asdict(self)
        out["kind"] = self.kind.value
        for key in ("t", "peak_metric", "peak_threshold", "peak_t", "duration"):
            if not math.isfinite(out[key]):
                out[key] = None
        return out


class _Alarm:
    """The open alarm's state (tracker internals)."""

    __slots__ = ("skill", "t0", "t_last", "reason", "sign", "peak", "n")

    def __init__(self, v: Verdict) -> None:
        self.skill, self.t0, self.t_last, self.reason = v.skill, v.t, v.t, v.reason
        self.sign = 0.0  # +1: the metric rose above its threshold, -1: it fell below
        self.peak: tuple[float, float, float] = (_NAN, _NAN, _NAN)  # metric, threshold, t
        self.n = 0
        self.add(v)

    def add(self, v: Verdict) -> None:
        self.n += 1
        self.t_last = v.t
        if v.reason == _DROPOUT or not (math.isfinite(v.metric) and math.isfinite(v.threshold)):
            return
        if self.sign == 0.0 and v.metric != v.threshold:
            self.sign = 1.0 if v.metric > v.threshold else -1.0
        best_metric, best_threshold, _ = self.peak
        beyond = self.sign * (v.metric - v.threshold)
        if math.isnan(best_metric) or beyond > self.sign * (best_metric - best_threshold):
            self.peak = (v.metric, v.threshold, v.t)

    def event(self, kind: AlarmKind, t: float) -> AlarmEvent:
        duration = 0.0 if kind is AlarmKind.ONSET else t - self.t0
        return AlarmEvent(kind, self.skill, t, self.reason, *self.peak, duration, self.n)


class AlarmTracker:
    """Turns a stream of verdicts into alarm onset and offset events (see the module docstring).

    Feed every verdict in order with `update`; each call returns the events it caused (none, an
    offset, an onset, or an offset then an onset when an alarm of another skill starts at once).
    Call `close()` at the end of the stream to end an open alarm.

    Attributes
    ----------
    active : bool
        Whether an alarm is open.
    n_alarms : int
        Onsets emitted so far.
    """

    def __init__(self) -> None:
        self._alarm: _Alarm | None = None
        self.n_alarms = 0

    @property
    def active(self) -> bool:
        return self._alarm is not None

    def update(self, verdict: Verdict) -> list[AlarmEvent]:
        """Consume one verdict; return the alarm events it caused, in order."""
        events: list[AlarmEvent] = []
        alarm = self._alarm
        if alarm is not None:
            if verdict.skill != alarm.skill:
                events.append(alarm.event(AlarmKind.OFFSET, alarm.t_last))
                self._alarm = alarm = None
            elif verdict.anomalous:
                alarm.add(verdict)
                return events
            elif verdict.reason != _MISSING:
                events.append(alarm.event(AlarmKind.OFFSET, verdict.t))
                self._alarm = alarm = None
        if alarm is None and verdict.anomalous:
            self._alarm = _Alarm(verdict)
            self.n_alarms += 1
            events.append(self._alarm.event(AlarmKind.ONSET, verdict.t))
        return events

    def close(self) -> list[AlarmEvent]:
        """End the stream: the open alarm's offset (at its last anomalous verdict), if any."""
        alarm, self._alarm = self._alarm, None
        return [] if alarm is None else [alarm.event(AlarmKind.OFFSET, alarm.t_last)]
