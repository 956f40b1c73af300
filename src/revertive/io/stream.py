"""Live streaming into a monitor: samples in as JSON lines (a pipe, a file or UDP), verdicts and
alarm events out.

Input: one JSON object per line (or per UDP datagram line)::

    {"t": 12.34, "x": [13 numbers], "skill": "pick", "goal": [7 numbers]}
    {"t": 12.35, "pose": [7 numbers], "wrench": [6 numbers]}

`x` (the 13-D pose + wrench sample) or `pose` and `wrench` are required; `t` (seconds) is
optional (default: the sample's index in the stream); `skill` switches the running skill (the
monitor is stopped and started on the new one) and may be left out while the skill is unchanged;
`"skill": ""` or null means no skill runs (the sample gets the verdict reason "idle").
`goal` (a pose of 7 numbers, or a position of 3) is the running skill's goal: a library trained
with frame="goal" needs it on the line that starts a skill; a different goal on a later line
starts the skill anew (a new execution). `null` entries in a sample are missing values (the
monitor's dropout policy applies).

Output, one JSON object per line:
- per input line, in order, the verdict fields (`t`, `skill`, `anomalous`, `metric`,
  `threshold`, `log_lik`, `reason`; NaN written as null), or `{"line": n, "error": "..."}` for a
  line that could not be used (counted in `n_errors`; with `on_error="raise"` it stops the
  stream instead); `verdicts=False` leaves the verdict lines out;
- `{"alarm": "onset" | "offset", "skill", "t", "reason", "peak_metric", ...}` after the verdict
  that started or ended an alarm, when the stream is given an alarm tracker
  (`revertive.introspection.alarms.AlarmTracker`; `revertive monitor` always is);
- `{"heartbeat": unix time, "n_samples", "skill", "alarm_active"}` whenever the input source
  reports that it has been idle for its heartbeat interval (`udp_lines`, `fd_lines`).

Sample rate: given the library's rate, the first samples are held until the stream's own rate is
measured (`revertive.io.stream_rate.RateGuard`); a stream at another rate is refused with an
error naming both rates, or resampled onto the library's rate when asked.

Python API: wrap any `Monitor` (e.g. `SkillLibrary.monitor()`) in `StreamMonitor` and call
`feed(sample)` per sample from any source, or `run_jsonl(lines, out)` over an iterable of lines.
Latency is measured per input line, from its arrival to its verdicts being written (a line held
for the rate check waits for the check).
"""

from __future__ import annotations

import json
import math
import os
import selectors
import socket
import time
from collections.abc import Iterable, Iterator, Sequence
from dataclasses import dataclass
from typing import Any, Protocol, TextIO

import numpy as np

from revertive.exceptions import ValidationError
from revertive.io.stream_rate import RateGuard, StreamRateError
from revertive.robot import N_CHANNELS, Observation
from revertive.verdict import Monitor, Verdict, needs_goal

__all__ = ["IDLE_TICK", "AlarmEvents", "StreamMonitor", "StreamObserver", "StreamRateError", "StreamSample",
           "alarm_json", "fd_lines", "parse_sample", "udp_lines", "verdict_dict", "verdict_json"]

_IDLE = "idle"
#: What a line source yields instead of a line when it has been idle for its heartbeat interval.
IDLE_TICK = None


@dataclass(frozen=True)
class StreamSample:
    """One parsed input sample: time, the 13-D vector (NaN = missing), the skill (None: keep
    the running one, "": no skill) and the skill's goal (None: not given)."""

    t: float | None
    x: np.ndarray
    skill: str | None
    goal: np.ndarray | None = None


def _vector(value: Any, n: int | tuple[int, ...], key: str) -> np.ndarray:
    sizes = (n,) if isinstance(n, int) else n
    if not isinstance(value, list) or len(value) not in sizes:
        got = f"{len(value)} values" if isinstance(value, list) else type(value).__name__
        want = " or ".join(str(k) for k in sizes)
        raise ValidationError(f"'{key}' must be a list of {want} numbers, got {got}")
    out = np.empty(len(value))
    for i, v in enumerate(value):
        if v is None:
            out[i] = np.nan
        elif isinstance(v, (int, float)) and not isinstance(v, bool):
            out[i] = v
        else:
            raise ValidationError(f"'{key}'[{i}] is {v!r}, not a number or null")
    return out


def parse_sample(line: str) -> StreamSample:
    """Parse one JSON line (see the module docstring); `ValidationError` says what is wrong."""
    try:
        obj = json.loads(line)
    except json.JSONDecodeError as exc:
        raise ValidationError(f"not valid JSON: {exc.msg} at column {exc.colno}") from None
    if not isinstance(obj, dict):
        raise ValidationError(f"expected a JSON object, got {type(obj).__name__}")
    if "x" in obj:
        x = _vector(obj["x"], N_CHANNELS, "x")
    elif "pose" in obj and "wrench" in obj:
        x = np.concatenate([_vector(obj["pose"], 7, "pose"), _vector(obj["wrench"], 6, "wrench")])
    else:
        raise ValidationError(
            f"a sample needs 'x' ({N_CHANNELS} numbers) or 'pose' and 'wrench'; "
            f"keys are {sorted(obj)}"
        )
    t = obj.get("t")
    if t is not None and (
        isinstance(t, bool) or not isinstance(t, (int, float)) or not math.isfinite(t)
    ):
        raise ValidationError(f"'t' must be a finite number of seconds, got {t!r}")
    skill = None
    if "skill" in obj:
        skill = "" if obj["skill"] is None else obj["skill"]
        if not isinstance(skill, str):
            raise ValidationError(f"'skill' must be a string or null, got {skill!r}")
    goal = None
    if obj.get("goal") is not None:
        goal = _vector(obj["goal"], (3, 7), "goal")
        if not np.all(np.isfinite(goal[:3])):
            raise ValidationError(f"'goal' needs a finite position, got {obj['goal']!r}")
    return StreamSample(None if t is None else float(t), x, skill, goal)


def finite_or_none(v: float | None) -> float | None:
    """JSON-ready number: NaN and infinities (and None) as None."""
    return None if v is None or not math.isfinite(v) else float(v)


def verdict_dict(v: Verdict) -> dict:
    """One verdict's fields, JSON-ready (NaN and infinities as None)."""
    return {
        "t": v.t,
        "skill": v.skill,
        "anomalous": bool(v.anomalous),
        "metric": finite_or_none(v.metric),
        "threshold": finite_or_none(v.threshold),
        "log_lik": finite_or_none(v.log_lik),
        "reason": v.reason,
    }


def verdict_json(v: Verdict) -> str:
    """One verdict as a JSON line (NaN and infinities written as null)."""
    return json.dumps(verdict_dict(v))


class AlarmEvents(Protocol):
    """What the stream needs of an alarm tracker (`revertive.introspection.alarms.AlarmTracker`,
    passed in because io sits below introspection): events are objects with `to_dict()`."""

    active: bool

    def update(self, verdict: Verdict) -> list[Any]: ...

    def close(self) -> list[Any]: ...


class _NoAlarms:
    active = False

    def update(self, verdict: Verdict) -> list[Any]:
        return []

    def close(self) -> list[Any]:
        return []


def alarm_json(e: Any) -> str:
    """One alarm event as a JSON line: {"alarm": "onset" | "offset", ...its fields}."""
    d = e.to_dict()
    return json.dumps({"alarm": d.pop("kind"), **d})


class StreamObserver(Protocol):
    """What `StreamMonitor` tells an observer (an MCAP log, a live view): every monitored
    sample with its verdict, and every alarm event, in order."""

    def on_sample(self, sample: StreamSample, verdict: Verdict) -> None: ...

    def on_alarm(self, event: Any) -> None: ...


class StreamMonitor:
    """Feeds samples from any source into a `Monitor`, following skill switches.

    Parameters
    ----------
    monitor : Monitor
        Anything with `start(skill)`, `update(obs) -> Verdict`, `stop()` (e.g.
        `SkillLibrary.monitor()`); one whose `uses_goal` is true (`SupportsGoalFrame`) is
        started with the sample's goal.
    sample_rate_hz : float or None
        The library's sample rate: a stream at another rate is refused (`StreamRateError`)
        unless `resample`. None: no check.
    resample : bool
        Resample a stream at another rate onto `sample_rate_hz`.
    alarms : AlarmEvents, optional
        Turns verdicts into alarm onsets and offsets (an
        `revertive.introspection.alarms.AlarmTracker`); None: no alarm events.
    observers : sequence of StreamObserver, optional
        Told every monitored sample, its verdict and every alarm event (e.g. an MCAP log,
        `revertive.io.mcap_log.McapLog`).
    """

    def __init__(self, monitor: Monitor, *, sample_rate_hz: float | None = None,
                 resample: bool = False, alarms: AlarmEvents | None = None,
                 observers: Sequence[StreamObserver] = ()) -> None:
        self.monitor = monitor
        self.rate = RateGuard(sample_rate_hz, resample=resample)
        self.observers = list(observers)
        self.alarms = _NoAlarms() if alarms is None else alarms
        self.skill = ""
        self.goal: np.ndarray | None = None
        self.n_samples = 0
        self.n_errors = 0
        self._start_error: str | None = None
        self._first_ns = self._last_ns = 0
        self._latency_ns: list[int] = []

    def _switch(self, sample: StreamSample) -> None:
        if self.skill and self._start_error is None:
            self.monitor.stop()
        self.skill = self.skill if sample.skill is None else sample.skill
        self.goal, self._start_error = sample.goal, None
        if not self.skill:
            return
        try:
            if self.goal is not None and needs_goal(self.monitor):
                self.monitor.start(self.skill, goal=self.goal)
            else:
                self.monitor.start(self.skill)
        except ValidationError as exc:  # e.g. a skill the library does not know, a missing goal
            self._start_error = str(exc)

    def feed(self, sample: StreamSample) -> Verdict:
        """One sample in, its verdict out (reason "idle" while no skill runs)."""
        t = float(self.n_samples) if sample.t is None else sample.t
        self.n_samples += 1
        new_goal = sample.goal is not None and (
            self.goal is None or not np.array_equal(sample.goal, self.goal))
        if (sample.skill is not None and sample.skill != self.skill) or (self.skill and new_goal):
            self._switch(sample)
        if not self.skill:
            return Verdict(t, "", False, math.nan, math.nan, math.nan, _IDLE)
        if self._start_error is not None:
            # every sample of a skill that could not be started is reported, none is skipped
            raise ValidationError(f"skill {self.skill!r} is not monitored: {self._start_error}")
        return self.monitor.update(Observation(t, sample.x[:7], sample.x[7:]))

    def push(self, sample: StreamSample) -> list[tuple[StreamSample, Verdict, list[Any]]]:
        """One input sample through the rate check (and resampling) and the monitor: every
        sample monitored now, with its verdict and the alarm events it caused."""
        return self._monitored(self.rate.push(sample))

    def _monitored(self, samples: list[StreamSample]) -> list:
        out = []
        for s in samples:
            v = self.feed(s)
            events = self.alarms.update(v)
            for observer in self.observers:
                observer.on_sample(s, v)
                for e in events:
                    observer.on_alarm(e)
            out.append((s, v, events))
        return out

    def close(self) -> list[Any]:
        """Stop the running skill, if any; returns the offset of an alarm still open."""
        if self.skill and self._start_error is None:
            self.monitor.stop()
        self.skill, self.goal, self._start_error = "", None, None
        return self.alarms.close()

    def heartbeat(self) -> dict:
        """What a heartbeat line says: wall time, samples so far, the skill, an open alarm."""
        return {"heartbeat": time.time(), "n_samples": self.n_samples, "skill": self.skill,
                "alarm_active": self.alarms.active}

    def run_jsonl(
        self, lines: Iterable[str | None], out: TextIO, *, on_error: str = "report",
        flush: bool = True, verdicts: bool = True,
    ) -> None:
        """Read JSON lines, write verdict (or error), alarm and heartbeat lines (module
        docstring). An `IDLE_TICK` (None) from `lines` writes a heartbeat line."""
        if on_error not in ("report", "raise"):
            raise ValidationError(f"on_error must be 'report' or 'raise', got {on_error!r}")
        clock = time.perf_counter_ns
        self._first_ns = self._first_ns or clock()

        pending: list[int] = []  # arrival times of lines whose verdicts are not out yet

        def write(texts: list[str]) -> None:
            if texts:
                out.write("\n".join(texts) + "\n")
                if flush:
                    out.flush()

        def settle() -> None:  # the pending lines' verdicts are out: their latency ends now
            if pending:
                self._last_ns = clock()
                self._latency_ns.extend(self._last_ns - a for a in pending)
                pending.clear()

        try:
            for lineno, line in enumerate(lines, start=1):
                arrived = clock()
                if line is IDLE_TICK:
                    write([json.dumps(self.heartbeat())])
                    continue
                if not line.strip():
                    continue
                pending.append(arrived)
                try:
                    done = self.push(parse_sample(line))
                except StreamRateError:
                    raise
                except ValidationError as exc:
                    if on_error == "raise":
                        raise ValidationError(f"input line {lineno}: {exc}") from None
                    self.n_errors += 1
                    write([json.dumps({"line": lineno, "error": str(exc)})])
                    settle()
                    continue
                if done:  # else the line is held for the rate check, or resampled away
                    write(self._texts(done, verdicts))
                    settle()
            write(self._texts(self._monitored(self.rate.flush()), verdicts))
            settle()
        finally:
            offsets = self.close()
            for observer in self.observers:
                for e in offsets:
                    observer.on_alarm(e)
            write([alarm_json(e) for e in offsets])

    @staticmethod
    def _texts(done: list, verdicts: bool) -> list[str]:
        texts = []
        for _, v, events in done:
            if verdicts:
                texts.append(verdict_json(v))
            texts.extend(alarm_json(e) for e in events)
        return texts

    def warm_up(self, skills: Iterable[str], monitor: Monitor) -> None:
        """Run `monitor` (a spare one, not `self.monitor`) over two samples of every skill, so
        one-time costs (JIT compilation, caches) are not paid by the first live sample."""
        x = np.zeros(N_CHANNELS)
        x[6] = 1.0  # the identity orientation (x, y, z, w): frames built on orientations need one
        goal = {"goal": x[:7]} if needs_goal(monitor) else {}
        for skill in skills:
            monitor.start(skill, **goal)
            for k in range(2):
                monitor.update(Observation(float(k), x[:7], x[7:]))
            monitor.stop()

    def latency_summary(self) -> dict:
        """Per-line latency (arrival to verdicts written): {"n_samples" (input lines), "n_errors",
        "p50_ms", "p99_ms", "max_ms", "mean_ms", "samples_per_s"}; the rate is samples over the
        time from the stream's start to the last verdict (includes waiting for input)."""
        lat = np.asarray(self._latency_ns, dtype=float) * 1e-6
        out = {
            "n_samples": int(lat.size),
            "n_errors": self.n_errors,
            "p50_ms": None,
            "p99_ms": None,
            "max_ms": None,
            "mean_ms": None,
            "samples_per_s": None,
        }
        if lat.size:
            span = (self._last_ns - self._first_ns) * 1e-9
            out.update(
                p50_ms=float(np.percentile(lat, 50)),
                p99_ms=float(np.percentile(lat, 99)),
                max_ms=float(lat.max()),
                mean_ms=float(lat.mean()),
                samples_per_s=float(lat.size / span) if span > 0 else None,
            )
        return out


def udp_lines(
    port: int,
    host: str = "127.0.0.1",
    *,
    idle_timeout: float | None = 2.0,
    heartbeat: float | None = None,
    bufsize: int = 65536,
    ready: Any = None,
) -> Iterator[str | None]:
    """Lines received as UDP datagrams on host:port (each datagram holds one or more lines).

    Ends after `idle_timeout` seconds without a datagram (0 or None: never; the stream then runs
    until the process is stopped), or on an empty datagram. With `heartbeat`, yields `IDLE_TICK`
    after every `heartbeat` seconds without a datagram. Only loopback addresses are accepted (the
    monitor is not a network service). `ready`, if given, is called with the bound (host, port)
    once the socket listens (port 0 picks a free port).
    """
    if host not in ("127.0.0.1", "localhost", "::1"):
        raise ValidationError(f"UDP input listens on localhost only, got host {host!r}")
    family = socket.AF_INET6 if host == "::1" else socket.AF_INET
    with socket.socket(family, socket.SOCK_DGRAM) as sock:
        sock.bind((host, port))
        if ready is not None:
            ready(sock.getsockname()[:2])
        for data in _idle_ticks(lambda: sock.recv(bufsize), sock.settimeout, idle_timeout,
                                heartbeat):
            if data is IDLE_TICK:
                yield IDLE_TICK
                continue
            if not data:
                return
            yield from data.decode("utf-8", errors="replace").splitlines()


def _check_intervals(idle_timeout: float | None, heartbeat: float | None) -> None:
    for name, value in (("idle_timeout", idle_timeout), ("heartbeat", heartbeat)):
        if value is not None and not (math.isfinite(value) and value >= 0):
            raise ValidationError(f"{name} must be a non-negative number of seconds or None, "
                                  f"got {value!r}")


def _idle_ticks(receive, set_timeout, idle_timeout: float | None,
                heartbeat: float | None) -> Iterator[bytes | None]:
    """`receive()` results, with `IDLE_TICK` every `heartbeat` s of silence, ending after
    `idle_timeout` s of it (0 / None: never). `set_timeout(s)` bounds the next `receive`."""
    _check_intervals(idle_timeout, heartbeat)
    idle_timeout = idle_timeout or None
    heartbeat = heartbeat or None
    idle_since = time.monotonic()
    while True:
        waits = [w for w in (heartbeat,
                             None if idle_timeout is None
                             else idle_timeout - (time.monotonic() - idle_since)) if w is not None]
        set_timeout(max(min(waits), 1e-3) if waits else None)
        try:
            data = receive()
        except TimeoutError:
            if idle_timeout is not None and time.monotonic() - idle_since >= idle_timeout:
                return
            if heartbeat is not None:
                yield IDLE_TICK
            continue
        idle_since = time.monotonic()
        yield data


def fd_lines(fd: int, *, idle_timeout: float | None = None, heartbeat: float | None = None,
             bufsize: int = 65536) -> Iterator[str | None]:
    """Lines read from a file descriptor (a pipe such as stdin, or a file) until end of input,
    with `IDLE_TICK` after every `heartbeat` s without input and an end after `idle_timeout` s
    of it (None or 0: wait for ever), as `udp_lines`. Reads the descriptor directly, so that
    waiting for input and buffered lines do not disagree."""
    selector = selectors.DefaultSelector()
    try:
        selector.register(fd, selectors.EVENT_READ)
    except (PermissionError, ValueError):  # a regular file: always readable, never idle
        selector.close()
        selector = None
    timeout = [None]

    def receive() -> bytes:
        if selector is not None and not selector.select(timeout[0]):
            raise TimeoutError
        return os.read(fd, bufsize)

    def set_timeout(s: float | None) -> None:
        timeout[0] = s

    pending = b""
    try:
        for data in _idle_ticks(receive, set_timeout, idle_timeout, heartbeat):
            if data is IDLE_TICK:
                yield IDLE_TICK
                continue
            if not data:
                break
            pending += data
            *complete, pending = pending.split(b"\n")
            for line in complete:
                yield line.decode("utf-8", errors="replace")
        if pending:
            yield pending.decode("utf-8", errors="replace")
    finally:
        if selector is not None:
            selector.close()
