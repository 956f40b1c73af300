"""Live streaming into a monitor: samples in as JSON lines (a pipe, a file or UDP), verdicts out.

Input: one JSON object per line (or per UDP datagram line)::

    {"t": 12.34, "x": [13 numbers], "skill": "pick"}
    {"t": 12.35, "pose": [7 numbers], "wrench": [6 numbers]}

`x` (the 13-D pose + wrench sample) or `pose` and `wrench` are required; `t` (seconds) is
optional (default: the sample's index in the stream); `skill` switches the running skill (the
monitor is stopped and started on the new one) and may be left out while the skill is unchanged;
`"skill": ""` or null means no skill runs (the sample gets the verdict reason "idle").
`null` entries in a sample are missing values (the monitor's dropout policy applies).

Output: one JSON object per input line, in order: the verdict fields (`t`, `skill`,
`anomalous`, `metric`, `threshold`, `log_lik`, `reason`; NaN written as null), or
`{"line": n, "error": "..."}` for a line that could not be used (counted in `n_errors`; with
`on_error="raise"` it stops the stream instead).

Python API: wrap any `Monitor` (e.g. `SkillLibrary.monitor()`) in `StreamMonitor` and call
`feed(sample)` per sample from any source, or `run_jsonl(lines, out)` over an iterable of lines.
Latency is measured per sample from the line's arrival to its verdict being written.
"""

from __future__ import annotations

import json
import math
import socket
import time
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from typing import Any, TextIO

import numpy as np

from revertive.exceptions import ValidationError
from revertive.robot import N_CHANNELS, Observation
from revertive.verdict import Monitor, Verdict

_IDLE = "idle"


@dataclass(frozen=True)
class StreamSample:
    """One parsed input sample: time, the 13-D vector (NaN = missing) and the skill (None: keep
    the running one, "": no skill)."""

    t: float | None
    x: np.ndarray
    skill: str | None


def _vector(value: Any, n: int, key: str) -> np.ndarray:
    if not isinstance(value, list) or len(value) != n:
        got = f"{len(value)} values" if isinstance(value, list) else type(value).__name__
        raise ValidationError(f"'{key}' must be a list of {n} numbers, got {got}")
    out = np.empty(n)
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
    skill = obj.get("skill", None) if "skill" in obj else None
    if "skill" in obj:
        skill = "" if obj["skill"] is None else obj["skill"]
        if not isinstance(skill, str):
            raise ValidationError(f"'skill' must be a string or null, got {skill!r}")
    return StreamSample(None if t is None else float(t), x, skill)


def _num(v: float) -> float | None:
    return None if v is None or not math.isfinite(v) else float(v)


def verdict_json(v: Verdict) -> str:
    """One verdict as a JSON line (NaN and infinities written as null)."""
    return json.dumps(
        {
            "t": v.t,
            "skill": v.skill,
            "anomalous": bool(v.anomalous),
            "metric": _num(v.metric),
            "threshold": _num(v.threshold),
            "log_lik": _num(v.log_lik),
            "reason": v.reason,
        }
    )


class StreamMonitor:
    """Feeds samples from any source into a `Monitor`, following skill switches.

    Parameters
    ----------
    monitor : Monitor
        Anything with `start(skill)`, `update(obs) -> Verdict`, `stop()` (e.g.
        `SkillLibrary.monitor()`).
    """

    def __init__(self, monitor: Monitor) -> None:
        self.monitor = monitor
        self.skill = ""
        self.n_samples = 0
        self.n_errors = 0
        self._start_error: str | None = None
        self._first_ns = self._last_ns = 0
        self._latency_ns: list[int] = []

    def feed(self, sample: StreamSample) -> Verdict:
        """One sample in, its verdict out (reason "idle" while no skill runs)."""
        t = float(self.n_samples) if sample.t is None else sample.t
        self.n_samples += 1
        if sample.skill is not None and sample.skill != self.skill:
            if self.skill and self._start_error is None:
                self.monitor.stop()
            self.skill, self._start_error = sample.skill, None
            if self.skill:
                try:
                    self.monitor.start(self.skill)
                except ValidationError as exc:  # e.g. a skill the library does not know
                    self._start_error = str(exc)
        if not self.skill:
            return Verdict(t, "", False, math.nan, math.nan, math.nan, _IDLE)
        if self._start_error is not None:
            # every sample of a skill that could not be started is reported, none is skipped
            raise ValidationError(f"skill {self.skill!r} is not monitored: {self._start_error}")
        return self.monitor.update(Observation(t, sample.x[:7], sample.x[7:]))

    def close(self) -> None:
        """Stop the running skill, if any."""
        if self.skill and self._start_error is None:
            self.monitor.stop()
        self.skill, self._start_error = "", None

    def run_jsonl(
        self, lines: Iterable[str], out: TextIO, *, on_error: str = "report", flush: bool = True
    ) -> None:
        """Read JSON lines, write one JSON verdict (or error) line per input line."""
        if on_error not in ("report", "raise"):
            raise ValidationError(f"on_error must be 'report' or 'raise', got {on_error!r}")
        clock = time.perf_counter_ns
        self._first_ns = self._first_ns or clock()
        for lineno, line in enumerate(lines, start=1):
            arrived = clock()
            if not line.strip():
                continue
            try:
                text = verdict_json(self.feed(parse_sample(line)))
            except ValidationError as exc:
                if on_error == "raise":
                    raise ValidationError(f"input line {lineno}: {exc}") from None
                self.n_errors += 1
                text = json.dumps({"line": lineno, "error": str(exc)})
            out.write(text + "\n")
            if flush:
                out.flush()
            done = clock()
            self._latency_ns.append(done - arrived)
            self._last_ns = done
        self.close()

    def warm_up(self, skills: Iterable[str], monitor: Monitor) -> None:
        """Run `monitor` (a spare one, not `self.monitor`) over two samples of every skill, so
        one-time costs (JIT compilation, caches) are not paid by the first live sample."""
        x = np.zeros(N_CHANNELS)
        for skill in skills:
            monitor.start(skill)
            for k in range(2):
                monitor.update(Observation(float(k), x[:7], x[7:]))
            monitor.stop()

    def latency_summary(self) -> dict:
        """Per-sample latency (line arrival to verdict written): {"n_samples", "n_errors",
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
    idle_timeout: float = 2.0,
    bufsize: int = 65536,
    ready: Any = None,
) -> Iterator[str]:
    """Lines received as UDP datagrams on host:port (each datagram holds one or more lines).

    Ends after `idle_timeout` seconds without a datagram, or on an empty datagram. Only loopback
    addresses are accepted (the monitor is not a network service). `ready`, if given, is called
    with the bound (host, port) once the socket listens (port 0 picks a free port).
    """
    if host not in ("127.0.0.1", "localhost", "::1"):
        raise ValidationError(f"UDP input listens on localhost only, got host {host!r}")
    family = socket.AF_INET6 if host == "::1" else socket.AF_INET
    with socket.socket(family, socket.SOCK_DGRAM) as sock:
        sock.bind((host, port))
        sock.settimeout(idle_timeout)
        if ready is not None:
            ready(sock.getsockname()[:2])
        while True:
            try:
                data = sock.recv(bufsize)
            except TimeoutError:
                return
            if not data:
                return
            yield from data.decode("utf-8", errors="replace").splitlines()
