"""`SkillLibrary`: per skill node, a fitted nominal model and its calibrated detector.

One `fit` call trains a model per skill (`revertive.models.make_model`), fits the chosen detector
on the skill's nominal training executions and calibrates its threshold by cross-validation
(leave-one-out, or `cv_folds` folds) for the target false-alarm rate (`revertive.introspection.calibration`). The library hands out online
monitors (`monitor()`), identifies skills (`identify`) and is saved as one directory.

Directory format (version 1), pickle-free::

    manifest.json          {"format": "revertive-skill-library", "version": 1, "params": {...},
                            "skills": [{"name", "model_file", "detector_file", "detector", ...}]}
    skills/000-model.npz   the model of skill 0 (`revertive.models` file: arrays + JSON)
    skills/000-detector.npz  detector arrays (its JSON description sits in the manifest)

Skill names are free text (revert motions such as "revert:pre_pick" included): files are named by
the skill's index, never by its name.

Frames: with `frame="goal"` the position channels (x, y, z) are modelled relative to the goal the
skill was started with (the executor's re-perceived goal), so an execution towards an object
that was pushed elsewhere looks like the nominal ones; fitting then needs each execution's goal
(read from the executor's events in `Recording`s, or given as `goals`) and monitors need
`start(skill, goal=...)`. The default `"world"` models the raw channels (recordings without goals,
such as the Baxter bags). With `frame="path"` positions are the progress along the straight line
from the execution's first sample to its goal and the offsets across it
(`revertive.introspection.frames`). `skill_frames` gives some skills another frame than `frame`, by
name prefix: `skill_frames={"revert:": "path"}` models every revert motion along its path, so a
revert from wherever a collision left the arm looks like the training reverts from elsewhere.
`skill_tare_samples` does the same for the wrench tare: `{"revert:": 10}` takes every revert's
wrench relative to its start, so a held object that a collision shifted in the hand (a load no
training revert carried) does not look like a second collision. `skill_wrench_allowance`
(`{"revert:": 10}`) instead shrinks each revert's wrench deviation from its skill's median
training wrench by the deviation it started with (`revertive.hygiene`): a contact the collision
left (the hand pressed on the table) fades without looking like a collision, and neither does its
release.

Unknown skills: `monitor().start(name)` raises `UnknownSkillError` for a skill the library does not
know, unless the library was built with `unknown_skill="unmonitored"`: then the monitor runs and
every verdict says `anomalous=False, reason="unmonitored"` (never a silent "nominal"). Callers can
ask `name in library` first.
"""

from __future__ import annotations

import copy
import functools
import json
import logging
import os
import zipfile
import zlib
from collections.abc import Callable, Iterator, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from revertive._estimator import BaseEstimator
from revertive._parallel import effective_n_jobs, process_map, single_threaded
from revertive._persist import atomic_savez, atomic_write_json, check_header, header, read_json
from revertive._validation import check_is_fitted, check_scalar, check_sequences
from revertive.exceptions import FileFormatError, ValidationError
from revertive.hygiene import (
    FORCE_TORQUE,
    QUATERNION,
    allow_start_wrench,
    continuous_quaternions,
    tare_wrench,
)
from revertive.introspection._prefix import by_prefix as _by_prefix
from revertive.introspection._prefix import check_prefix_map as _check_prefix_map
from revertive.introspection.calibration import (
    calibration_statistics,
    cross_validation_folds,
    fit_and_calibrate,
    fit_skill_model,
    heldout_outliers,
)
from revertive.introspection.coverage import distinct_positions, distinct_starts
from revertive.introspection.detector import DETECTORS, Detector
from revertive.introspection.envelope import EnvelopeDetector
from revertive.introspection.frames import FRAMES, frame_needs_goal, to_frame
from revertive.introspection.thresholds import F1Threshold, F2Threshold, GradientThreshold
from revertive.recording import Recording, median_sample_rate
from revertive.robot import N_CHANNELS

__all__ = ["DETECTORS", "FRAMES", "MIN_EXECUTIONS", "RECOMMENDED_EXECUTIONS", "SkillLibrary",
           "UnknownSkillError", "make_detector", "training_provenance"]

#: The detector classes, registered as DETECTORS kinds where they are defined.
DETECTOR_CLASSES = (F1Threshold, F2Threshold, GradientThreshold, EnvelopeDetector)

logger = logging.getLogger(__name__)

FORMAT_NAME = "revertive-skill-library"
FORMAT_VERSION = 1
_UNKNOWN_POLICIES = ("raise", "unmonitored")
#: Fewest executions per skill a library trains on, and fewest it trains on without a warning.
MIN_EXECUTIONS = 3
RECOMMENDED_EXECUTIONS = 5
_MONITOR_KEYS = ("debounce", "max_dropouts", "warmup", "coverage", "skill_warmup", "warmup_factor")
#: Monitor settings added later: saved only when set, so older manifests stay as they were.
_LATER_MONITOR_KEYS = ("skill_warmup", "warmup_factor")


class UnknownSkillError(ValidationError, KeyError):
    """A skill name the library has no model for."""

    def __str__(self) -> str:  # KeyError would print the message quoted
        return str(self.args[0]) if self.args else ""


def make_detector(kind: str, **params: Any) -> Detector:
    """An unfitted detector of a registered kind: "f1", "f2", "gradient" or "envelope"."""
    return DETECTORS.make(kind, **params)


def _skill_seed(random_state: int, name: str) -> int:
    # keyed by the name, so adding a skill never changes the others' models
    seq = np.random.SeedSequence([int(random_state), zlib.crc32(name.encode("utf-8"))])
    return int(seq.generate_state(1)[0])


def _group_data(data: Mapping[str, Sequence[np.ndarray]] | Sequence[Recording],
                goals: Mapping[str, Sequence[Any]] | None = None,
                ) -> tuple[dict[str, list[np.ndarray]], dict[str, list[Any]]]:
    """Executions per skill, and the goal of each (None where unknown)."""
    if isinstance(data, Mapping):
        if not data:
            raise ValidationError("no skills to fit: the mapping is empty")
        groups = {str(k): list(v) if not isinstance(v, np.ndarray) else [v] for k, v in data.items()}
        goal_groups: dict[str, list[Any]] = {k: [None] * len(v) for k, v in groups.items()}
        for k, g in (goals or {}).items():
            if str(k) not in groups:
                raise ValidationError(f"goals given for skill {k!r}, which has no executions")
            g = list(g)
            if len(g) != len(groups[str(k)]):
                raise ValidationError(
                    f"skill {k!r}: {len(g)} goals for {len(groups[str(k)])} executions"
                )
            goal_groups[str(k)] = g
        return groups, goal_groups
    if goals is not None:
        raise ValidationError("goals are read from the recordings' events; pass goals only with a mapping")
    groups, goal_groups = {}, {}
    for i, rec in enumerate(data):
        if not isinstance(rec, Recording):
            raise ValidationError(
                f"item {i} is a {type(rec).__name__}; expected a Recording (or pass a mapping "
                "{skill: [X, ...]})"
            )
        for name, X, goal in rec.executions():
            groups.setdefault(name, []).append(X)
            goal_groups.setdefault(name, []).append(goal)
    if not groups:
        raise ValidationError("no labelled skill segments in the recordings")
    return groups, goal_groups


def _versions() -> dict[str, str]:
    import platform
    from importlib import metadata

    out = {"python": platform.python_version()}
    for pkg in ("revertive", "numpy", "scipy", "scikit-learn", "hmmlearn", "numba"):
        try:
            out[pkg] = metadata.version(pkg)
        except metadata.PackageNotFoundError:
            out[pkg] = "not installed"
    return out


def _jsonable_params(model: Any) -> dict[str, Any] | None:
    get = getattr(model, "get_params", None)
    if get is None:
        return None
    return json.loads(json.dumps(get(), default=lambda v: v.tolist() if hasattr(v, "tolist")
                                 else str(v)))


def _noise_floor(floor: Any, n_features: int) -> np.ndarray:
    """`revertive.models.check_noise_floor`, imported when used (the models import hmmlearn)."""
    from revertive.models import check_noise_floor

    return check_noise_floor(floor, n_features)


def _jsonable_floors(floors: Mapping[str, Any]) -> dict[str, list[float] | None]:
    """{prefix: noise floor} as JSON: 13 floats each, None kept (that prefix has none)."""
    return {p: None if f is None else _noise_floor(f, N_CHANNELS).tolist()
            for p, f in floors.items()}


def training_provenance(data: Any, trial_names: Sequence[str] | None, dataset: str | None,
                        library: Any) -> dict[str, Any]:
    """What a library was trained on, for its manifest: sample rate, channels and units, position
    frame, the recordings (names and content hashes) and the package versions."""
    out: dict[str, Any] = {"dataset": dataset, "position_frame": library.frame,
                           "wrench_tare_samples": library.tare_samples,
                           "quaternion_sign_continuity": library.sign_continuity,
                           "sample_rate_hz": None, "channels": None, "units": None, "trials": [],
                           "package_versions": _versions()}
    if library.skill_frames:
        out["skill_frames"] = dict(library.skill_frames)
    if library.skill_tare_samples:
        out["skill_wrench_tare_samples"] = dict(library.skill_tare_samples)
    if library.skill_wrench_allowance:
        out["skill_wrench_allowance_samples"] = dict(library.skill_wrench_allowance)
    if library.skill_noise_floor:
        out["skill_noise_floor"] = _jsonable_floors(library.skill_noise_floor)
    if isinstance(data, Mapping):
        return out
    recs = list(data)
    if trial_names is not None and len(trial_names) != len(recs):
        raise ValidationError(f"{len(trial_names)} trial names for {len(recs)} recordings")
    out["sample_rate_hz"] = median_sample_rate(recs)
    out["channels"] = list(recs[0].channels)
    units = recs[0].metadata.get("units")
    out["units"] = dict(units) if isinstance(units, Mapping) else None
    out["trials"] = [{"name": None if trial_names is None else str(trial_names[i]),
                      "sha256": rec.content_hash(), "n_samples": len(rec)}
                     for i, rec in enumerate(recs)]
    return out


class SkillLibrary(BaseEstimator):
    """Nominal models and calibrated detectors for a set of skills.

    Parameters
    ----------
    model : {"shdp", "hmm"}, default "shdp"
        The per-skill model (`revertive.models.make_model`).
    detector : {"f2", "f1", "gradient", "envelope"}, default "f2"
    target_false_alarm : float, default 0.01
        Target fraction of nominal executions that raise at least one false alarm.
    threshold_confidence : float or None, default None
        Calibrate to a tolerance bound: thresholds that keep the false-alarm rate at or below
        the target with this probability, given how few executions the tail is estimated from
        (`threshold_for_false_alarm`); None: the point estimate.
    random_state : int or None, default 0
        Base seed; each skill's model and each calibration fold get their own derived seed.
    model_params, detector_params : dict or None
        Extra parameters of the model and of the detector.
    n_jobs : int, default 1
        Processes for the calibration refits (-1: all CPUs).
    cache_dir : path or None
        Where calibration folds are cached (reused across fits with the same data and model).
    cv_folds : int or None, default None
        Calibrate on this many interleaved folds (`fold_indices`) instead of leaving out one
        execution at a time (None, the paper's leave-one-out). Leave-one-out refits the model
        once per execution, so its cost grows with the square of their number; with k folds it
        grows linearly, and a skill can be trained on every execution there is.
    unknown_skill : {"raise", "unmonitored"}, default "raise"
        What a monitor does when started on a skill the library does not know.
    frame : {"world", "goal", "path"}, default "world"
        Coordinates of the position channels (see the module docstring).
    skill_frames : dict or None, default None
        {skill name prefix: frame}: the frame of the skills whose names start with a key (the
        longest matching key wins), e.g. {"revert:": "path"}; every other skill uses `frame`.
    min_executions : int, default 3
        Fewest executions a skill may be trained on (`MIN_EXECUTIONS`); fewer is an error naming
        the skill. Below `RECOMMENDED_EXECUTIONS` a skill trains with a logged warning.
    tare_samples : int or None, default None
        Take each execution's wrench relative to the mean of its first `tare_samples` samples,
        in training and in the monitors (`revertive.hygiene`); None: the raw wrench.
    skill_tare_samples : dict or None, default None
        {skill name prefix: int or None}: the tare of the skills whose names start with a key
        (the longest matching key wins), e.g. {"revert:": 10}; every other skill uses
        `tare_samples`.
    skill_wrench_allowance : dict or None, default None
        {skill name prefix: int or None}: the start-wrench allowance (samples) of the skills whose
        names start with a key (the longest matching key wins), e.g. {"revert:": 10}: each
        execution's wrench deviation from the skill's median training wrench
        (`calibration_[skill]["wrench_reference"]`, over all its executions, those the outlier
        screening leaves out included) shrunk by its start deviation, in training and in the
        monitors (`revertive.hygiene.allow_start_wrench`); other skills: none.
    skill_noise_floor : dict or None, default None
        {skill name prefix: float or 13 floats}: a noise floor (raw-unit standard deviations,
        as the models' `noise_floor`) of the skills whose names start with a key (the longest
        matching key wins), raised channel by channel over `model_params`' `noise_floor` for
        those skills, e.g. {"revert:": per_channel(position=0.002, ...)}: revert motions modelled
        along their path deviate from it by a fraction of a millimetre in training, less than
        an arm tracks a path under load (docs/introspection.md); other skills: none.
    sign_continuity : bool, default False
        Choose each execution's quaternion signs for continuity (`revertive.hygiene`), in
        training and in the monitors.
    monitor_params : dict or None
        Defaults of `monitor()` (debounce, warmup, max_dropouts, coverage, skill_warmup,
        warmup_factor), e.g. a
        preset's; saved in the manifest's params and loaded with them.
    preset : str or None
        The name of the preset these parameters came from (recorded, not used).
    outlier_ratio : float or None, default None
        Screen the training executions: one whose held-out peak exceeds this multiple of the
        median held-out peak (`heldout_outliers`) is left out, and the skill refitted and
        recalibrated once on the others; `calibration_[skill]["excluded"]` lists them. None:
        every execution is used.

    Attributes
    ----------
    skills_ : tuple of str
    models_ : dict skill -> fitted model
    detectors_ : dict skill -> fitted, calibrated detector
    calibration_ : dict skill -> {"n_sequences", "loo_false_alarm_rate", "margin", "threshold",
        "excluded" (indices into the skill's executions as given to `fit`), "starts" (distinct
        start positions of the executions it was fitted on, in the library's frame) and with
        a goal or path frame "goals" (their distinct goal positions, robot frame)}
    """

    def __init__(
        self,
        model: str = "shdp",
        detector: str = "f2",
        target_false_alarm: float = 0.01,
        random_state: int | None = 0,
        model_params: dict[str, Any] | None = None,
        detector_params: dict[str, Any] | None = None,
        *,
        n_jobs: int = 1,
        cache_dir: str | os.PathLike | None = None,
        unknown_skill: str = "raise",
        frame: str = "world",
        skill_frames: dict[str, str] | None = None,
        threshold_confidence: float | None = None,
        outlier_ratio: float | None = None,
        cv_folds: int | None = None,
        min_executions: int = MIN_EXECUTIONS,
        tare_samples: int | None = None,
        skill_tare_samples: dict[str, int | None] | None = None,
        skill_wrench_allowance: dict[str, int | None] | None = None,
        skill_noise_floor: dict[str, Any] | None = None,
        sign_continuity: bool = False,
        monitor_params: dict[str, Any] | None = None,
        preset: str | None = None,
    ) -> None:
        self.model = model
        self.detector = detector
        self.target_false_alarm = target_false_alarm
        self.random_state = random_state
        self.model_params = model_params
        self.detector_params = detector_params
        self.n_jobs = n_jobs
        self.cache_dir = cache_dir
        self.unknown_skill = unknown_skill
        self.frame = frame
        self.skill_frames = skill_frames
        self.threshold_confidence = threshold_confidence
        self.outlier_ratio = outlier_ratio
        self.cv_folds = cv_folds
        self.min_executions = min_executions
        self.tare_samples = tare_samples
        self.skill_tare_samples = skill_tare_samples
        self.skill_wrench_allowance = skill_wrench_allowance
        self.skill_noise_floor = skill_noise_floor
        self.sign_continuity = sign_continuity
        self.monitor_params = monitor_params
        self.preset = preset

    def __repr__(self) -> str:
        return f"SkillLibrary(model={self.model!r}, detector={self.detector!r}, ...)"

    # ------------------------------------------------------------------------------- fitting
    def _validate_params(self) -> None:
        from revertive.models import MODELS

        if self.model not in MODELS:
            raise ValidationError(f"model must be one of {sorted(MODELS)}, got {self.model!r}")
        if self.detector not in DETECTORS:
            raise ValidationError(
                f"detector must be one of {sorted(DETECTORS)}, got {self.detector!r}"
            )
        check_scalar(self.target_false_alarm, "target_false_alarm", min_val=0.0, max_val=1.0,
                     include_min=False, include_max=False)
        if self.threshold_confidence is not None:
            check_scalar(self.threshold_confidence, "threshold_confidence", min_val=0.0, max_val=1.0,
                         include_min=False, include_max=False)
        if self.outlier_ratio is not None:
            check_scalar(self.outlier_ratio, "outlier_ratio", min_val=1.0, include_min=False)
        if self.cv_folds is not None:
            check_scalar(self.cv_folds, "cv_folds", kind=(int, np.integer), min_val=2)
        if self.unknown_skill not in _UNKNOWN_POLICIES:
            raise ValidationError(
                f"unknown_skill must be one of {_UNKNOWN_POLICIES}, got {self.unknown_skill!r}"
            )
        if self.random_state is not None:
            check_scalar(self.random_state, "random_state", kind=(int, np.integer))
        if self.frame not in FRAMES:
            raise ValidationError(f"frame must be one of {FRAMES}, got {self.frame!r}")
        for prefix, frame in _check_prefix_map(self.skill_frames, "skill_frames",
                                               "frame").items():
            if frame not in FRAMES:
                raise ValidationError(f"skill_frames[{prefix!r}] must be one of {FRAMES}, "
                                      f"got {frame!r}")
        check_scalar(self.min_executions, "min_executions", kind=(int, np.integer), min_val=2)
        if self.tare_samples is not None:
            check_scalar(self.tare_samples, "tare_samples", kind=(int, np.integer), min_val=1)
        for name, what in (("skill_tare_samples", "tare samples"),
                           ("skill_wrench_allowance", "allowance samples")):
            for prefix, n in _check_prefix_map(getattr(self, name), name, what).items():
                if n is not None:
                    check_scalar(n, f"{name}[{prefix!r}]", kind=(int, np.integer), min_val=1)
        for prefix, floor in _check_prefix_map(self.skill_noise_floor, "skill_noise_floor",
                                               "noise floor").items():
            try:
                _noise_floor(floor, N_CHANNELS)
            except ValidationError as exc:
                raise ValidationError(f"skill_noise_floor[{prefix!r}]: {exc}") from None
        unknown = set(self.monitor_params or {}) - set(_MONITOR_KEYS)
        if unknown:
            raise ValidationError(f"unknown monitor parameters {sorted(unknown)}; expected some "
                                  f"of {list(_MONITOR_KEYS)}")

    def frame_of(self, skill: str | None) -> str:
        """The frame of `skill`'s position channels: its longest `skill_frames` prefix, else
        `frame` (also for `skill=None`)."""
        return _by_prefix(self.skill_frames, skill, self.frame)

    def tare_of(self, skill: str | None) -> int | None:
        """The wrench tare (samples) of `skill`: its longest `skill_tare_samples` prefix, else
        `tare_samples` (also for `skill=None`)."""
        return _by_prefix(self.skill_tare_samples, skill, self.tare_samples)

    def allowance_of(self, skill: str | None) -> int | None:
        """The start-wrench allowance (samples) of `skill`: its longest `skill_wrench_allowance`
        prefix, else None."""
        return _by_prefix(self.skill_wrench_allowance, skill, None)

    def model_params_of(self, skill: str, model_params: dict | None = None) -> dict:
        """The model parameters `skill` is fitted with: `model_params` (default the library's)
        with its longest `skill_noise_floor` prefix's floor raised over their `noise_floor`."""
        params = dict((self.model_params or {}) if model_params is None else model_params)
        floor = _by_prefix(self.skill_noise_floor, skill, None)
        if floor is not None:
            raised = np.maximum(_noise_floor(params.get("noise_floor"), N_CHANNELS),
                                _noise_floor(floor, N_CHANNELS))
            params["noise_floor"] = tuple(float(v) for v in raised)
        return params

    def wrench_reference(self, skill: str) -> np.ndarray:
        """The median training wrench (6,) of a skill with a start-wrench allowance."""
        check_is_fitted(self, "skills_")
        ref = self.calibration_.get(skill, {}).get("wrench_reference")
        if ref is None:
            raise ValidationError(f"skill {skill!r} has no calibration_[{skill!r}]"
                                  "['wrench_reference']: refit the library with a "
                                  "skill_wrench_allowance that covers it")
        return np.asarray(ref, dtype=float)

    @property
    def needs_goal(self) -> bool:
        """Whether some skill's frame is computed from its goal (monitors need `start(goal=)`)."""
        frames = {self.frame, *(self.skill_frames or {}).values()}
        return any(frame_needs_goal(f) for f in frames)

    def prepare(self, X: np.ndarray, goal: Any = None, where: str = "X",
                skill: str | None = None) -> np.ndarray:
        """One whole execution of `skill` as its model sees it: its frame, quaternion signs,
        wrench tare and start-wrench allowance."""
        X = self._prepare_hygiene(X, goal, where, skill)
        allowance = self.allowance_of(skill)
        if allowance is not None:
            X = allow_start_wrench(X, allowance, self.wrench_reference(skill))
        return X

    def _prepare_hygiene(self, X: np.ndarray, goal: Any, where: str, skill: str | None
                         ) -> np.ndarray:
        """`prepare` without the start-wrench allowance (which needs the fitted reference)."""
        X = self.to_model_frame(X, goal, where, skill)
        if self.sign_continuity:
            X = X.copy()
            X[:, QUATERNION] = continuous_quaternions(X[:, QUATERNION])[0]
        tare = self.tare_of(skill)
        if tare is not None:
            X = tare_wrench(X, tare)
        return X

    def to_model_frame(self, X: np.ndarray, goal: Any = None, where: str = "X",
                       skill: str | None = None) -> np.ndarray:
        """`X`, one whole execution, in the coordinates of `skill`'s model (`frame_of`)."""
        frame = self.frame_of(skill)
        if frame_needs_goal(frame) and goal is None:
            raise ValidationError(
                f"{where}: this library models positions relative to the skill's goal "
                f"(frame={frame!r}); give the goal pose the skill was started with"
            )
        return to_frame(X, frame, goal)

    def fit(self, data: Mapping[str, Sequence[np.ndarray]] | Sequence[Recording],
            goals: Mapping[str, Sequence[Any]] | None = None, *,
            trial_names: Sequence[str] | None = None, dataset: str | None = None,
            progress: Callable[[str], None] | None = None) -> SkillLibrary:
        """Fit every skill's model and detector, calibrated by cross-validation.

        Parameters
        ----------
        data : {skill: [X_i of shape (n_i, 13), ...]} (at least `min_executions` per skill), or a
            list of `Recording`s whose labelled segments are grouped by skill.
        goals : {skill: [goal_i (7,), ...]}, optional
            With a mapping and frame="goal": each execution's goal (Recordings carry theirs).
        trial_names, dataset : optional
            Names of the recordings in `data` and the dataset they came from, recorded in the
            manifest with each recording's content hash (`training_`).
        progress : callable, optional
            Called with each skill's name after it is fitted and calibrated.

        Returns
        -------
        self
        """
        self._validate_params()
        groups, goal_groups = _group_data(data, goals)
        self._check_counts(groups)
        base_seed = (self.random_state if self.random_state is not None
                     else int(np.random.SeedSequence().generate_state(1)[0]))
        model_params = dict(self.model_params or {})
        names = list(groups)

        def report(i: int, result: tuple) -> None:
            for record in result[3] if len(result) > 3 else ():  # logged in a worker process
                logging.getLogger(record.name).handle(record)
            _log_calibration(names[i], result[2])
            if progress is not None:
                progress(names[i])

        # Skills fit in worker processes, each refitting its folds in its own process: one pool
        # for the whole library (a pool per skill cost more in start-up than its folds saved).
        if effective_n_jobs(self.n_jobs) > 1 and len(names) > 1:
            worker = copy.copy(self)
            worker.n_jobs = 1
            jobs = [(worker, name, groups[name], goal_groups[name], base_seed, model_params)
                    for name in names]
            results = process_map(_fit_and_calibrate_skill, jobs, self.n_jobs, on_result=report)
        else:
            results = []
            for name in names:
                # one BLAS thread, as in a worker: the rounding must not depend on n_jobs
                results.append(single_threaded(self._fit_and_calibrate, name, groups[name],
                                               goal_groups[name], base_seed, model_params))
                report(len(results) - 1, results[-1])
        models = {name: r[0] for name, r in zip(names, results, strict=True)}
        detectors = {name: r[1] for name, r in zip(names, results, strict=True)}
        calibration = {name: r[2] for name, r in zip(names, results, strict=True)}
        self.skills_ = tuple(groups)
        self.models_ = models
        self.detectors_ = detectors
        self.calibration_ = calibration
        self.training_ = training_provenance(data, trial_names, dataset, self)
        return self

    def _fit_and_calibrate(self, name: str, raw: Sequence[np.ndarray], goals: Sequence[Any],
                           base_seed: int, model_params: dict) -> tuple[Any, Any, dict]:
        """One skill's model, detector and calibration record (outliers left out, refitted)."""
        try:
            seqs = check_sequences(raw, n_features=N_CHANNELS, min_length=2,
                                   name=f"skill {name!r}")
        except ValidationError as exc:
            raise ValidationError(f"skill {name!r}: {exc}") from None
        seqs = [self._prepare_hygiene(X, g, f"skill {name!r}, execution {i}", name)
                for i, (X, g) in enumerate(zip(seqs, goals, strict=True))]
        allowance = self.allowance_of(name)
        reference = None
        if allowance is not None:
            reference = np.median(np.concatenate([X[:, FORCE_TORQUE] for X in seqs]), axis=0)
            seqs = [allow_start_wrench(X, allowance, reference) for X in seqs]
        seed = _skill_seed(base_seed, name)
        model_params = self.model_params_of(name, model_params)
        est, det = self._fit_skill(name, seqs, seed, model_params)
        excluded: list[int] = []
        outliers = ""
        if self.outlier_ratio is not None:
            excluded = heldout_outliers(det.loo_peaks_, self.outlier_ratio).tolist()
            if excluded:
                outliers = (f"leaving out training executions {excluded} (held-out peaks "
                            f"{np.round(det.loo_peaks_[excluded], 3).tolist()}, median "
                            f"{float(np.median(det.loo_peaks_)):.3g})")
                est, det = self._fit_skill(name, [X for i, X in enumerate(seqs) if i not in excluded],
                                           seed, model_params)
        calibration = {
            "n_sequences": len(seqs) - len(excluded),
            "excluded": excluded,
            "excluded_because": outliers,
            "loo_false_alarm_rate": det.loo_false_alarm_rate_,
            "margin": det.margin_,
            "threshold": det.threshold_,
            **calibration_statistics(det, len(seqs) - len(excluded), self.cv_folds,
                                     self.target_false_alarm),
            # where its executions started (see `revertive.introspection.coverage`)
            "starts": distinct_starts([X for i, X in enumerate(seqs) if i not in excluded]).tolist(),
        }
        if reference is not None:
            calibration["wrench_reference"] = reference.tolist()
        if frame_needs_goal(self.frame_of(name)):  # where the arm worked (starts are relative)
            calibration["goals"] = distinct_positions(
                [g for i, g in enumerate(goals) if i not in excluded]).tolist()
        return est, det, calibration

    def _check_counts(self, groups: Mapping[str, list]) -> None:
        """Refuse skills with fewer than `min_executions` executions; warn on few."""
        few = {name: len(v) for name, v in groups.items() if len(v) < self.min_executions}
        if few:
            listed = "; ".join(f"skill {n!r} has {k} execution{'s' * (k != 1)}"
                               for n, k in few.items())
            raise ValidationError(
                f"{listed}; record at least {self.min_executions} executions of each skill "
                "(calibration holds executions out to set the threshold)")
        for name, v in groups.items():
            if len(v) < RECOMMENDED_EXECUTIONS:
                logger.warning("skill %r has %d executions; it trains, but its threshold rests on "
                               "%d held-out peaks (record %d or more)", name, len(v), len(v),
                               RECOMMENDED_EXECUTIONS)

    def _fit_skill(self, name: str, seqs: list[np.ndarray], seed: int, model_params: dict
                   ) -> tuple[Any, Any]:
        """One skill's model (on all of `seqs`) and its detector, calibrated by cross-validation."""
        det = make_detector(self.detector, **(self.detector_params or {}))
        try:
            est, curves = fit_skill_model(self.model, model_params, seed, seqs,
                                          cache_dir=self.cache_dir)
        except ValidationError as exc:  # the same class (a ParameterError stays one)
            raise type(exc)(f"skill {name!r}: {exc}") from None
        fit_and_calibrate(
            det, seqs, curves,
            lambda: cross_validation_folds(seqs, self.model, model_params, n_folds=self.cv_folds,
                                           random_state=seed, n_jobs=self.n_jobs,
                                           cache_dir=self.cache_dir),
            self.target_false_alarm, self.threshold_confidence, self.cv_folds)
        return est, det

    # ------------------------------------------------------------------------------- queries
    @property
    def skills(self) -> tuple[str, ...]:
        """Names of the skills the library knows (in fit order)."""
        check_is_fitted(self, "skills_")
        return self.skills_

    def __contains__(self, skill: object) -> bool:
        return skill in getattr(self, "models_", {})

    def __len__(self) -> int:
        return len(getattr(self, "skills_", ()))

    def __iter__(self) -> Iterator[str]:
        return iter(self.skills)

    def check_skill(self, skill: str) -> None:
        """Raise `UnknownSkillError` (naming the known skills) unless the skill is known."""
        check_is_fitted(self, "skills_")
        if skill not in self.models_:
            raise UnknownSkillError(
                f"skill {skill!r} is not in the library; known skills: {list(self.skills_)}"
            )

    def log_likelihoods(self, X: np.ndarray, goal: Any = None) -> dict[str, float]:
        """log p(X | model of each skill), one float per skill (`goal`: with frame="goal")."""
        check_is_fitted(self, "skills_")
        (X,) = check_sequences([X], n_features=N_CHANNELS, name="X")
        return {name: self.models_[name].score(self.prepare(X, goal, "X", name))
                for name in self.skills_}

    def identify(self, X: np.ndarray, goal: Any = None) -> str:
        """The skill whose model explains the whole execution X (n, 13) best."""
        scores = self.log_likelihoods(X, goal)
        return max(scores, key=scores.__getitem__)

    def monitor(self, *, debounce: int | None = None, max_dropouts: int | None = None,
                warmup: int | None = None, coverage: float | None = None,
                skill_warmup: dict[str, int] | None = None,
                warmup_factor: float | None = None) -> OnlineMonitor:
        """A new `OnlineMonitor` on this library (see its docstring for the parameters).

        A parameter left None takes the library's `monitor_params` value (a preset's), else the
        monitor's own default (debounce 1, max_dropouts 5, warmup 0, no coverage, no
        per-skill warmup, no flag during a warmup).
        """
        check_is_fitted(self, "skills_")
        given = {"debounce": debounce, "max_dropouts": max_dropouts, "warmup": warmup,
                 "coverage": coverage, "skill_warmup": skill_warmup, "warmup_factor": warmup_factor}
        params = {**(self.monitor_params or {}),
                  **{k: v for k, v in given.items() if v is not None}}
        return OnlineMonitor(self, **params)

    # ------------------------------------------------------------------------------- provenance
    @property
    def sample_rate_hz(self) -> float | None:
        """The median sample rate of the training recordings (Hz), None where unknown (a library
        fitted on arrays, or saved before rates were recorded)."""
        check_is_fitted(self, "skills_")
        return getattr(self, "training_", {}).get("sample_rate_hz")

    def trained_on(self, recording: Recording) -> bool:
        """Whether `recording` (same samples, any name) is one the library was trained on."""
        check_is_fitted(self, "skills_")
        hashes = {t.get("sha256") for t in getattr(self, "training_", {}).get("trials", [])}
        return recording.content_hash() in hashes

    def identifier(self) -> SkillIdentifier:
        """A new `SkillIdentifier` over every model of the library; with a frame other than
        "world", a tare or sign continuity it scores each skill's prepared execution (`prepare`,
        without a goal), and is batch only."""
        check_is_fitted(self, "skills_")
        models = {name: self.models_[name] for name in self.skills_}
        if not self.sign_continuity and all(
                self.frame_of(name) == "world" and self.tare_of(name) is None
                and self.allowance_of(name) is None for name in models):
            return SkillIdentifier(models)
        return SkillIdentifier(models, prepare={
            name: functools.partial(self.prepare, where="X", skill=name) for name in models})

    # ------------------------------------------------------------------------------- files
    def _file_params(self) -> dict[str, Any]:
        """The hyperparameters as JSON (a path as text)."""
        params = self.get_params(deep=False)
        for key in ("skill_frames", "skill_tare_samples", "skill_wrench_allowance",
                    "skill_noise_floor"):
            if params[key] is None:  # left out: libraries without them load in older versions
                del params[key]
        if params.get("skill_noise_floor"):
            params["skill_noise_floor"] = _jsonable_floors(params["skill_noise_floor"])
        if params.get("tare_samples") is not None:  # numpy integers are not JSON
            params["tare_samples"] = int(params["tare_samples"])
        for key in ("skill_tare_samples", "skill_wrench_allowance"):
            if params.get(key):
                params[key] = {p: None if n is None else int(n) for p, n in params[key].items()}
        if params["cache_dir"] is not None:
            params["cache_dir"] = os.fspath(params["cache_dir"])
        return params

    def save(self, directory: str | os.PathLike) -> Path:
        """Write the library to `directory` (created; existing library files are replaced)."""
        check_is_fitted(self, "skills_")
        root = Path(directory)
        (root / "skills").mkdir(parents=True, exist_ok=True)
        entries = []
        for i, name in enumerate(self.skills_):
            model_file = f"skills/{i:03d}-model.npz"
            det_file = f"skills/{i:03d}-detector.npz"
            self.models_[name].save(root / model_file)
            det_meta, det_arrays = self.detectors_[name].to_arrays()
            atomic_savez(root / det_file, **det_arrays)
            entries.append({
                "name": name, "model_file": model_file, "detector_file": det_file,
                "detector": det_meta, "calibration": self.calibration_[name],
                # every hyperparameter of the fitted model, its own defaults included
                "model_params": _jsonable_params(self.models_[name]),
            })
        mon = self.monitor()  # the settings its monitors start with, defaults included
        manifest = {**header(FORMAT_NAME, FORMAT_VERSION), "params": self._file_params(),
                    "training": getattr(self, "training_", {}),
                    # (skill_warmup, warmup_factor left out when unset: manifests stay as
                    # they were)
                    "monitor": {k: getattr(mon, k) for k in _MONITOR_KEYS
                                if k not in _LATER_MONITOR_KEYS or getattr(mon, k)},
                    "skills": entries}
        atomic_write_json(root / "manifest.json", manifest, indent=1)
        return root

    @classmethod
    def load(cls, directory: str | os.PathLike) -> SkillLibrary:
        """Read a library written by `save`; `FileFormatError` names the missing or bad file."""
        from revertive.models import load_model

        root = Path(directory)
        path = root / "manifest.json"
        manifest = check_header(read_json(path, f"a saved SkillLibrary in {root}"), str(path),
                                FORMAT_NAME, FORMAT_VERSION, "a revertive skill library manifest")
        try:
            lib = cls(**manifest["params"])
            entries = list(manifest["skills"])
        except (KeyError, TypeError) as exc:
            raise FileFormatError(f"{path}: bad 'params' or 'skills' field: {exc}") from None
        models, detectors, calibration = {}, {}, {}
        for i, entry in enumerate(entries):
            try:
                name = str(entry["name"])
                model_path = root / entry["model_file"]
                det_path = root / entry["detector_file"]
                det_meta = entry["detector"]
                kind = det_meta["kind"]
            except (KeyError, TypeError) as exc:
                raise FileFormatError(f"{path}: skill entry {i} lacks field {exc}") from None
            if kind not in DETECTORS:
                raise FileFormatError(f"{path}: skill {name!r} has unknown detector kind {kind!r}")
            for p in (model_path, det_path):
                if not p.is_file():
                    raise FileFormatError(f"{p}: missing (listed for skill {name!r} in {path})")
            models[name] = load_model(model_path)
            try:
                with np.load(det_path, allow_pickle=False) as f:
                    arrays = {k: f[k] for k in f.files}
            except (zipfile.BadZipFile, OSError, ValueError, EOFError) as exc:
                raise FileFormatError(
                    f"{det_path}: cannot be read as detector arrays (corrupted or truncated?): "
                    f"{exc}"
                ) from None
            try:
                detectors[name] = DETECTORS[kind].from_arrays(det_meta, arrays)
            except FileFormatError as exc:
                raise FileFormatError(f"{det_path}: {exc}") from None
            calibration[name] = dict(entry.get("calibration", {}))
        lib.skills_ = tuple(models)
        lib.models_ = models
        lib.detectors_ = detectors
        lib.calibration_ = calibration
        lib.training_ = dict(manifest.get("training") or {})
        return lib


# imported last: both modules use SkillLibrary only through duck typing
from revertive.introspection.identify import SkillIdentifier  # noqa: E402
from revertive.introspection.monitor import OnlineMonitor  # noqa: E402


def _fit_and_calibrate_skill(library: SkillLibrary, name: str, raw: Sequence[np.ndarray],
                             goals: Sequence[Any], base_seed: int, model_params: dict
                             ) -> tuple[Any, Any, dict]:
    """`library._fit_and_calibrate` of one skill (a worker process's job), with the log records
    it made, for the parent to re-emit (a spawned worker's log reaches no handler of the parent)."""
    records: list[logging.LogRecord] = []
    handler = _Collect(records)
    package = logging.getLogger("revertive")
    package.addHandler(handler)
    try:
        return (*library._fit_and_calibrate(name, raw, goals, base_seed, model_params), records)
    finally:
        package.removeHandler(handler)


class _Collect(logging.Handler):
    """Keeps log records, made picklable (message formatted, arguments and traceback dropped)."""

    def __init__(self, records: list[logging.LogRecord]) -> None:
        super().__init__(logging.NOTSET)
        self.records = records

    def emit(self, record: logging.LogRecord) -> None:
        record.msg, record.args, record.exc_info, record.exc_text = record.getMessage(), None, None, None
        self.records.append(record)


def _log_calibration(name: str, calibration: dict) -> None:
    """Warn about a skill's calibration (in the fitting process, wherever the skill was fitted)."""
    if calibration.get("excluded_because"):
        logger.warning("skill %r: %s", name, calibration["excluded_because"])
    for message in calibration["warnings"]:
        logger.warning("skill %r: %s", name, message)
