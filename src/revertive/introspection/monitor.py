"""`OnlineMonitor`: one `Verdict` per observation of the running skill, in constant time.

Lifecycle: `start(skill)` resets the skill model's online filter and the detector's stream (the
L-curve restarts at every skill, as in the paper), `update(obs)` consumes one sample, `stop()` ends
monitoring. Starting while a skill runs replaces it. Revert motions are monitored like any skill
if the library has a model for them.

Missing samples (policy): a sample with any NaN or infinite entry is a dropout. It is skipped as if
it had not arrived: neither the filter, nor the detector, nor the alignment index advance (a short
dropout barely shifts the alignment). Its verdict says `reason="missing"` with `anomalous=False`;
once `max_dropouts` consecutive samples are missing the verdicts become `anomalous=True,
reason="dropout"` until a valid sample arrives. The count of dropouts since `start` is
`n_dropouts`. Wrongly shaped input is an error (`ValidationError`), not a dropout.

Debounce: the detector must exceed its threshold on `debounce` consecutive valid samples before a
verdict is anomalous. During the first `warmup` valid samples a crossing is reported with
`reason="warmup"` and `anomalous=False`. `skill_warmup` ({skill name prefix: samples}, the
longest prefix wins, as `SkillLibrary.skill_frames`) gives some skills another warmup, e.g.
`{"revert:": 60}` for revert motions, which start wherever a collision left the arm; it takes
precedence over `warmup` for those skills. The debounce count runs on through the warmup, so a
crossing that lasts past it flags at its first sample; a dropout flags during it.

Hygiene: with a library trained with `sign_continuity` or `tare_samples`, every execution's
quaternion signs and wrench are treated as in training (`revertive.hygiene`), from its first
valid sample.

Frames: with a skill in the "goal" frame the goal's position is subtracted from every sample; in
the "path" frame (`revertive.introspection.frames`) the path runs from the execution's first
valid sample to its goal, as in training.

Coverage (optional, `coverage`): an execution whose first valid sample starts outside the
skill's training coverage (`revertive.introspection.coverage`), or, with a goal or path frame, whose
goal lies outside the coverage of the training goals, is not judged: every verdict says
`anomalous=False, reason="outside_coverage"`; `start_distance` and `goal_distance` are its
distances (m) to the nearest training start and goal (NaN when not compared).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import numpy as np

from revertive._validation import check_scalar
from revertive.exceptions import ValidationError
from revertive.hygiene import QuaternionContinuity, WrenchAllowance, WrenchTare
from revertive.introspection._prefix import by_prefix, check_prefix_map
from revertive.introspection.coverage import coverage_radius, start_distance
from revertive.introspection.frames import PathFrame, frame_needs_goal
from revertive.robot import N_CHANNELS, Observation, goal_position
from revertive.verdict import Verdict

__all__ = ["OnlineMonitor"]

_NAN = float("nan")


class OnlineMonitor:
    """Online anomaly monitor over a fitted `SkillLibrary`.

    Parameters
    ----------
    library : fitted SkillLibrary
    debounce : int, default 1
        Consecutive over-threshold samples needed to flag.
    max_dropouts : int, default 5
        Consecutive missing samples after which verdicts flag a dropout.
    warmup : int, default 0
        Valid samples after `start` during which crossings are not flagged.
    skill_warmup : dict or None, default None
        {skill name prefix: warmup} for the skills whose name starts with a prefix (the longest
        matching prefix wins); other skills take `warmup` (`warmup_of`).
    warmup_factor : float or None, default None
        During a warmup, flag the crossings of `warmup_factor` x the threshold (for `debounce`
        samples in a row, reason "threshold"; a threshold <= 0 is raised by (factor - 1) x its
        magnitude): a warmup that hides a start no training execution had still catches a
        collision there, which scores far higher. It acts in every warmup, `warmup`'s and
        `skill_warmup`'s alike. None: no threshold flag during a warmup.
    coverage : float or None, default None
        Leave executions that start outside the skill's training coverage unmonitored: farther
        from every training start than `coverage` x the largest nearest-neighbour distance
        among those starts (at least `MIN_COVERAGE_RADIUS`), or (frame="goal") whose goal is,
        by the same rule, beyond every training goal. None: judge every execution. Libraries
        that did not record starts or goals (older versions) gate nothing on them.
    """

    def __init__(self, library: Any, *, debounce: int = 1, max_dropouts: int = 5,
                 warmup: int = 0, coverage: float | None = None,
                 skill_warmup: Mapping[str, int] | None = None,
                 warmup_factor: float | None = None) -> None:
        check_scalar(debounce, "debounce", kind=int, min_val=1)
        check_scalar(max_dropouts, "max_dropouts", kind=int, min_val=1)
        check_scalar(warmup, "warmup", kind=int, min_val=0)
        for prefix, n in check_prefix_map(skill_warmup, "skill_warmup", "samples").items():
            check_scalar(n, f"skill_warmup[{prefix!r}]", kind=(int, np.integer), min_val=0)
        if coverage is not None:
            check_scalar(coverage, "coverage", min_val=0.0, include_min=False)
        if warmup_factor is not None:
            check_scalar(warmup_factor, "warmup_factor", min_val=1.0, include_min=False)
        self.library = library
        self.debounce = debounce
        self.max_dropouts = max_dropouts
        self.warmup = warmup
        self.skill_warmup = dict(skill_warmup) if skill_warmup else None
        self.warmup_factor = warmup_factor
        self.coverage = coverage
        # (training positions, coverage radius) per (skill, "starts" / "goals"), computed once
        self._coverage: dict[tuple[str, str], tuple[np.ndarray, float] | None] = {}
        self._filters: dict[str, Any] = {}  # one filter per skill, reused across starts
        self.skill: str | None = None
        self.n_dropouts = 0
        self.start_distance = _NAN
        self.goal_distance = _NAN

    def warmup_of(self, skill: str | None) -> int:
        """The warmup (valid samples) of `skill`: its longest `skill_warmup` prefix, else
        `warmup`."""
        return by_prefix(self.skill_warmup, skill, self.warmup)

    @property
    def uses_goal(self) -> bool:
        """Whether `start` needs the skill's goal (a library with a goal or path frame)."""
        return self.library.needs_goal

    # -------------------------------------------------------------------------- lifecycle
    def start(self, skill: str, goal: np.ndarray | None = None) -> None:
        """Begin monitoring `skill` from its first sample (`goal`: its goal pose, if `uses_goal`)."""
        lib = self.library
        self._unmonitored = skill not in lib
        if self._unmonitored and lib.unknown_skill != "unmonitored":
            lib.check_skill(skill)  # raises UnknownSkillError naming the known skills
        self.skill = skill
        self.n_dropouts = 0
        self.n_samples = 0  # samples received since start, missing included
        self._warmup = self.warmup_of(skill)
        self._n_valid = 0
        self._consecutive_missing = 0
        self._over = 0
        self._over_strong = 0  # consecutive crossings of warmup_factor x the threshold, in the warmup
        self._last_metric = _NAN
        self._last_threshold = _NAN
        self.start_distance = _NAN
        self.goal_distance = _NAN
        self._outside = False
        if self._unmonitored:
            return
        self._offset = None  # subtracted from every sample: the goal's position, with frame="goal"
        self._path_goal = self._path = None  # frame="path": built from the first valid sample
        frame = lib.frame_of(skill)
        if frame_needs_goal(frame):
            if goal is None:
                raise ValidationError(
                    f"skill {skill!r}: the library models positions relative to the goal "
                    f"(frame={frame!r}); call start(skill, goal=pose)"
                )
            goal_xyz = goal_position(goal)  # checks the goal
            if frame == "goal":
                self._offset = np.zeros(N_CHANNELS)
                self._offset[:3] = goal_xyz
            else:  # the path is built from the first valid sample on
                self._path_goal = np.asarray(goal, dtype=float).reshape(-1)
            if self.coverage is not None:
                self._check_goal_coverage(goal_xyz)
        if skill not in self._filters:
            self._filters[skill] = lib.models_[skill].filter()
        self._hygiene = []  # the library's sign continuity, tare and allowance, per execution
        if lib.sign_continuity:
            self._hygiene.append(QuaternionContinuity())
        tare = lib.tare_of(skill)
        if tare is not None:
            self._hygiene.append(WrenchTare(tare))
        allowance = lib.allowance_of(skill)
        if allowance is not None:
            self._hygiene.append(WrenchAllowance(allowance, lib.wrench_reference(skill)))
        self._filter = self._filters[skill]
        self._filter.reset()
        self._detector = lib.detectors_[skill]
        self._raw_input = self._detector.reads == "samples"
        self._stream = self._detector.stream()
        self._log_lik = 0.0

    def stop(self) -> None:
        """End monitoring; `update` raises until the next `start`."""
        self.skill = None

    def __contains__(self, skill: object) -> bool:
        """Whether the library has a model (hence real monitoring) for `skill`."""
        return skill in self.library

    @property
    def running(self) -> bool:
        return self.skill is not None

    # -------------------------------------------------------------------------- samples
    def update(self, obs: Observation | np.ndarray) -> Verdict:
        """Consume one sample (an `Observation` or a (13,) array) and return its verdict."""
        if self.skill is None:
            raise ValidationError("the monitor is not running: call start(skill) first")
        if isinstance(obs, Observation):
            t = obs.t
            x = obs.as_array()
        else:
            x = np.asarray(obs, dtype=float)
            if x.shape != (N_CHANNELS,):
                raise ValidationError(f"sample has shape {x.shape}, expected ({N_CHANNELS},)")
            t = float(self.n_samples)  # no clock: the sample index since start
        self.n_samples += 1
        if self._unmonitored:
            return Verdict(t, self.skill, False, _NAN, _NAN, _NAN, "unmonitored")
        if not np.all(np.isfinite(x)):
            self.n_dropouts += 1
            self._consecutive_missing += 1
            flagged = self._consecutive_missing >= self.max_dropouts
            return Verdict(t, self.skill, flagged, self._last_metric, self._last_threshold,
                           self._log_lik, "dropout" if flagged else "missing")
        self._consecutive_missing = 0
        if self._offset is not None:
            x = x - self._offset  # a new array: the caller's sample is left as it was
        elif self._path_goal is not None:
            if self._path is None:  # the path starts at the execution's first valid sample
                self._path = PathFrame(x[:7], self._path_goal)
            x = self._path.apply(x)
        for step in self._hygiene:  # each returns a new array when it changes the sample
            x = step.update(x)
        if self._n_valid == 0 and self.coverage is not None:
            self._check_coverage(x)
        if self._outside:
            self._n_valid += 1
            return Verdict(t, self.skill, False, _NAN, _NAN, _NAN, "outside_coverage")
        step = self._filter.update(x)
        self._log_lik = step.cum_log_lik
        score, metric, threshold = self._stream.update(x if self._raw_input else step.cum_log_lik)
        self._n_valid += 1
        self._last_metric, self._last_threshold = metric, threshold
        over = score > self._detector.threshold_ or math.isnan(score)
        self._over = self._over + 1 if over else 0
        if self.warmup_factor is not None and self._n_valid <= self._warmup:  # (only read there)
            thr = self._detector.threshold_  # raised by (factor - 1) x its magnitude, whatever its sign
            strong = math.isnan(score) or score > thr + (self.warmup_factor - 1.0) * abs(thr)
            self._over_strong = self._over_strong + 1 if strong else 0
        if self._over >= self.debounce:
            if self._n_valid <= self._warmup and self._over_strong < self.debounce:
                return Verdict(t, self.skill, False, metric, threshold, self._log_lik, "warmup")
            return Verdict(t, self.skill, True, metric, threshold, self._log_lik, "threshold")
        return Verdict(t, self.skill, False, metric, threshold, self._log_lik, "nominal")

    def _covered(self, key: str, position: np.ndarray) -> tuple[float, bool]:
        """(distance to the nearest training `key` ("starts" or "goals"), whether inside)."""
        if (self.skill, key) not in self._coverage:
            points = self.library.calibration_.get(self.skill, {}).get(key)
            self._coverage[self.skill, key] = (  # None: a library saved before these were recorded
                None if not points else (np.asarray(points, dtype=float),
                                         coverage_radius(np.asarray(points), self.coverage)))
        known = self._coverage[self.skill, key]
        if known is None:
            return _NAN, True  # nothing to compare with
        d = start_distance(known[0], position)
        return d, d <= known[1]

    def _check_goal_coverage(self, goal: np.ndarray) -> None:
        self.goal_distance, inside = self._covered("goals", goal)
        self._outside = not inside

    def _check_coverage(self, x: np.ndarray) -> None:
        self.start_distance, inside = self._covered("starts", x[:3])
        self._outside = self._outside or not inside

    def run(self, skill: str, X: np.ndarray, goal: np.ndarray | None = None) -> list[Verdict]:
        """Monitor a whole execution (n, 13) of `skill` sample by sample (start, updates, stop)."""
        self.start(skill, goal)
        try:
            return [self.update(x) for x in np.asarray(X, dtype=float)]
        finally:
            self.stop()
