"""The ROS monitor node's core, free of any ROS import: messages in, verdicts, alarms and health out.

`MonitorCore.on_message(topic, msg, receive_ns, msgtype)` assembles samples with
`SampleAssembler` (the import's rules), follows the running skill from the mapping's skill field
(`StreamMonitor`, stopping and starting the `OnlineMonitor` at every change), and turns verdicts
into alarm onsets and offsets (`AlarmTracker`). It returns a `MonitorOutput` per sample for the
front end to publish; `health(now_ns)` is the diagnostics status. A front end (rospy today,
rclpy later) only converts messages and publishes.

Health (`StreamHealth`): OK while samples arrive at the expected rate; WARN when none arrived for
`stall_after` s (stalled) or the rate over the last second is below `slow_fraction` of the
expected rate (slow); ERROR when nothing arrived for `error_after` s (or ever, `error_after` s
after the start). The expected rate is `expected_hz` when given, else the median of the first
`N_RATE_SAMPLES` stamp intervals.
"""

from __future__ import annotations

import json
import math
from collections import deque
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from revertive._validation import check_scalar
from revertive.exceptions import ValidationError
from revertive.introspection.alarms import AlarmEvent, AlarmTracker
from revertive.io.mapping import Mapping
from revertive.io.report import ImportPolicy
from revertive.io.stream import StreamMonitor, StreamSample
from revertive.io.stream import verdict_dict as stream_verdict_dict
from revertive.io.stream_rate import measured_rate
from revertive.robot import N_CHANNELS
from revertive.ros.assembly import SampleAssembler
from revertive.verdict import Verdict

__all__ = ["DiagnosticLevel", "MonitorCore", "MonitorOutput", "StreamHealth", "verdict_dict"]

N_RATE_SAMPLES = 50


class DiagnosticLevel:
    """diagnostic_msgs/DiagnosticStatus levels."""

    OK, WARN, ERROR = 0, 1, 2
    NAMES = ("OK", "WARN", "ERROR")


def verdict_dict(v: Verdict, stamp_ns: int) -> dict:
    """The JSON object published on `verdict` (NaN as null; `stamp_ns`: the sample's stamp)."""
    fields = stream_verdict_dict(v)
    return {"t": fields.pop("t"), "stamp_ns": int(stamp_ns), **fields}


@dataclass
class MonitorOutput:
    """What one sample produced: its verdict, the anomaly flag if it changed, alarm events."""

    verdict: Verdict
    stamp_ns: int
    anomaly_changed: bool | None = None  # the new flag, or None if unchanged
    alarms: list[AlarmEvent] = field(default_factory=list)

    def verdict_json(self) -> str:
        return json.dumps(verdict_dict(self.verdict, self.stamp_ns))


@dataclass
class StreamHealth:
    """Is the sample stream alive? (see the module docstring)."""

    expected_hz: float | None = None
    stall_after: float | None = None
    error_after: float = 1.0
    slow_fraction: float = 0.5

    def __post_init__(self) -> None:
        if self.expected_hz is not None:
            check_scalar(self.expected_hz, "expected_hz", min_val=0.0, include_min=False)
        if self.stall_after is not None:
            check_scalar(self.stall_after, "stall_after", min_val=0.0, include_min=False)
        check_scalar(self.error_after, "error_after", min_val=0.0, include_min=False)
        check_scalar(self.slow_fraction, "slow_fraction", min_val=0.0, max_val=1.0)
        self._start_ns: int | None = None
        self._last_ns: int | None = None
        self._arrivals: deque[int] = deque()
        self._stamps: list[int] = []
        self._rate = self.expected_hz

    def start(self, now_ns: int) -> None:
        self._start_ns = now_ns

    def sample(self, now_ns: int, stamp: int) -> None:
        """Record a sample's arrival (wall clock) and stamp."""
        self._last_ns = now_ns
        self._arrivals.append(now_ns)
        while self._arrivals and now_ns - self._arrivals[0] > 1_000_000_000:
            self._arrivals.popleft()
        if self._rate is None:
            self._stamps.append(stamp)
            if len(self._stamps) > N_RATE_SAMPLES:
                rate = measured_rate((np.asarray(self._stamps) - self._stamps[0]) * 1e-9)
                self._rate = rate if math.isfinite(rate) else None
                self._stamps = [] if self._rate is None else self._stamps

    @property
    def rate_hz(self) -> float | None:
        """The expected rate (given or estimated), or None while unknown."""
        return self._rate

    def status(self, now_ns: int) -> tuple[int, str]:
        """(level, why) at wall time `now_ns`."""
        if self._last_ns is None:
            waited = 0.0 if self._start_ns is None else (now_ns - self._start_ns) * 1e-9
            if waited >= self.error_after:
                return DiagnosticLevel.ERROR, f"no sample arrived in {waited:.2f} s since start"
            return DiagnosticLevel.WARN, "waiting for the first sample"
        gap = (now_ns - self._last_ns) * 1e-9
        if gap >= self.error_after:
            return DiagnosticLevel.ERROR, f"nothing arrived for {gap:.2f} s"
        stall = self.stall_after
        if stall is None:
            stall = 5.0 / self._rate if self._rate else 0.1
        if gap >= stall:
            return DiagnosticLevel.WARN, f"stalled: no sample for {gap * 1e3:.0f} ms"
        window = (now_ns - self._start_ns) * 1e-9 if self._start_ns is not None else 1.0
        recent = sum(now_ns - a <= 1_000_000_000 for a in self._arrivals)
        if self._rate and window >= 1.0 and recent < self.slow_fraction * self._rate:
            return (DiagnosticLevel.WARN,
                    f"slow: {recent} samples in the last second, expected {self._rate:.0f} Hz")
        return DiagnosticLevel.OK, "samples arriving"


class MonitorCore:
    """Messages of the mapping's topics in, one `MonitorOutput` per assembled sample out.

    Parameters
    ----------
    library : fitted SkillLibrary
        Its `monitor(debounce=, warmup=, max_dropouts=)` judges the samples (None: the
        library's `monitor_params`, else the monitor's defaults); a library whose
        frames need each skill's goal (frame "goal" or "path", or such `skill_frames`) is refused
        (no goal reaches the node).
    mapping : Mapping
        Topics, fields and skill field (as for `revertive import`); its 13 channels in the order
        of `revertive.robot.CHANNELS`.
    policy : ImportPolicy, optional
        Default: the mapping's `[policy]` table.
    health : StreamHealth, optional
    """

    def __init__(self, library: Any, mapping: Mapping, policy: ImportPolicy | None = None, *,
                 debounce: int | None = None, warmup: int | None = None,
                 max_dropouts: int | None = None,
                 health: StreamHealth | None = None) -> None:
        if library.needs_goal:
            raise ValidationError(
                f"the library models positions relative to each skill's goal (frame="
                f"{library.frame!r}, skill_frames={library.skill_frames!r}); the ROS monitor has "
                "no goal input: train a frame='world' library without goal-relative skill_frames")
        if len(mapping.channels) != N_CHANNELS:
            raise ValidationError(
                f"mapping {mapping.name} maps {len(mapping.channels)} channels "
                f"{list(mapping.channels)}; the monitor needs {N_CHANNELS} (pose 7 + wrench 6)")
        if mapping.skill_topic is None:
            raise ValidationError(
                f"mapping {mapping.name} has no skill field: the ROS monitor follows the running "
                "skill from it (add a [topics.skill] table)")
        if policy is None:
            policy = ImportPolicy.from_dict(mapping.policy, mapping.source)
        self.library = library
        self.assembler = SampleAssembler(mapping, policy)
        self.stream = StreamMonitor(library.monitor(debounce=debounce, warmup=warmup,
                                                    max_dropouts=max_dropouts))
        self.stream.warm_up(library.skills, library.monitor())
        self.alarms = AlarmTracker()
        self.health = health if health is not None else StreamHealth()
        self.anomalous = False
        self.n_samples = 0
        self.n_verdicts = 0
        self.n_not_monitored = 0
        self._reported: dict[tuple[str, str], int] = {}

    @property
    def topics(self) -> tuple[str, ...]:
        return self.assembler.topics

    def start(self, now_ns: int) -> None:
        self.health.start(now_ns)

    def on_message(self, topic: str, msg: Any, receive_ns: int, msgtype: str | None = None
                   ) -> MonitorOutput | None:
        """One message in; the sample's output when it completes one, else None."""
        sample = self.assembler.add(topic, msg, receive_ns, msgtype)
        if sample is None:
            return None
        self.n_samples += 1
        self.health.sample(receive_ns, sample.stamp_ns)
        t = sample.stamp_ns * 1e-9
        try:
            verdict = self.stream.feed(StreamSample(t, sample.x, sample.skill))
        except ValidationError as exc:  # a skill the library does not know
            self.n_not_monitored += 1
            self.assembler.count(topic, f"skill {sample.skill!r} not in the library", str(exc))
            return None
        self.n_verdicts += 1
        out = MonitorOutput(verdict, sample.stamp_ns, alarms=self.alarms.update(verdict))
        if bool(verdict.anomalous) != self.anomalous:
            self.anomalous = bool(verdict.anomalous)
            out.anomaly_changed = self.anomalous
        return out

    def close(self) -> list[AlarmEvent]:
        """End of input: the open alarm's offset, if any."""
        self.stream.close()
        return self.alarms.close()

    def diagnostics(self, now_ns: int) -> tuple[int, str, dict[str, str]]:
        """(level, why, key -> value) for /diagnostics: health, counts, and every counted cause.

        Messages dropped since the previous call raise the level to at least WARN and are named
        in `why` (stale groups kept as a hold are counted but are not a fault)."""
        level, why = self.health.status(now_ns)
        bad = {k: n for k, n in self.assembler.counts.items() if not benign(k[1])}
        new = {k: n - self._reported.get(k, 0) for k, n in bad.items()
               if n > self._reported.get(k, 0)}
        self._reported = bad
        if new:
            level = max(level, DiagnosticLevel.WARN)
            why += "; dropped since last report: " + ", ".join(
                f"{n} {topic} ({cause})" for (topic, cause), n in sorted(new.items()))
        values = {
            "samples": str(self.n_samples),
            "verdicts": str(self.n_verdicts),
            "alarms": str(self.alarms.n_alarms),
            "anomalous": str(self.anomalous).lower(),
            "skill": self.stream.skill,
            "expected_rate_hz": "" if self.health.rate_hz is None else f"{self.health.rate_hz:.1f}",
        }
        for t in self.topics:
            values[f"{t}: received"] = str(self.assembler.received(t))
        for (t, cause), n in sorted(self.assembler.counts.items()):
            values[f"{t}: {cause}"] = str(n)
        return level, why, values


def benign(cause: str) -> bool:
    """Counted causes that are not dropped or bad messages (held stale values, kept labels)."""
    return cause.startswith("stale ") and cause.endswith("(kept)") or "kept as its text" in cause
