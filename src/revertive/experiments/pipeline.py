"""The per-task pipeline of the reproduction, on the simulator.

1. Record `n_demos` demonstrations with the scripted expert (the paper's kinesthetic teaching).
2. Learn each node's motion from them (`MotionLibrary`: DMPs or interpolation, per the task file).
3. Record the nominal training executions of those learned skills with the executor: `n_demos`
   undisturbed runs; `n_revert_runs` runs in which a `ScheduledFlagMonitor` raises one scripted
   flag in every node (no physical contact); and `n_revert_runs` runs with a real push in every
   node and flags at the true onsets (`GroundTruthMonitor`), whose pushed segments are blanked;
   optionally (`n_struck_runs`) as many with a tool strike in every node instead of a push.
   These give nominal executions of nodes re-executed after a revert (from where a collision
   left the arm and the object) and of the revert motions themselves ("revert:<target>"; models
   of those only with `revert_models=True`: the paper switched introspection off during reverts,
   and so do the campaigns by default).
4. Train and calibrate (cross-validation) one `SkillLibrary` per model on those executions, in the
   goal frame by default (positions relative to each execution's goal, see `SkillLibrary`); the
   revert motions, with `revert_models`, in `revert_frame` (campaigns: "path", from each revert's
   start to its goal; `revertive.introspection.frames`).

Everything is written under one directory (demos and training runs as `revertive.io.Dataset`s,
motions and libraries in their pickle-free formats) and reused when it already exists; a reused
demonstration or training run must carry the recipe this code would record it with (simulator
options, scripted disturbances and flags: `check_recipe`), else `StaleArtefactError`.
"""

from __future__ import annotations

import json
from collections.abc import Callable, Sequence
from dataclasses import dataclass, fields, is_dataclass, replace
from pathlib import Path

import numpy as np

from revertive._parallel import process_map
from revertive._persist import atomic_write_json, config_hash
from revertive.events import REVERT_PREFIX
from revertive.exceptions import StaleArtefactError, ValidationError
from revertive.introspection import SkillLibrary, presets
from revertive.introspection.presets import get_preset, revert_noise_floor
from revertive.io import Dataset
from revertive.recording import Recording
from revertive.robot import Observation
from revertive.skills.library import MotionLibrary
from revertive.task import Executor, TaskGraph, load_task
from revertive.verdict import Verdict

#: The campaigns' model, detector and monitor settings: the "campaign" preset
#: (`revertive.introspection.presets`; the measurements behind each value are in docs/presets.md).
_CAMPAIGN = get_preset("campaign")
SENSOR_NOISE_FLOOR = presets.SENSOR_NOISE_FLOOR
DEFAULT_MODEL_PARAMS: dict[str, dict] = {k: dict(v) for k, v in _CAMPAIGN.model_params.items()}
DEFAULT_DETECTOR_PARAMS: dict[str, dict] = {
    k: dict(v) for k, v in _CAMPAIGN.detector_params.items()}
DEFAULT_MONITOR_PARAMS: dict = dict(_CAMPAIGN.monitor_params)


class ScheduledFlagMonitor:
    """A monitor that raises one scripted flag per node, at a random fraction of its duration.

    Used only to *record nominal revert motions* for training (no physical disturbance happens);
    every other sample gets a nominal verdict.
    """

    def __init__(self, durations: dict[str, float], rng: np.random.Generator,
                 window: tuple[float, float] = (0.2, 0.8)) -> None:
        self._at = {n: float(rng.uniform(*window)) * d for n, d in durations.items()}
        self._fired: set[str] = set()
        self._skill: str | None = None
        self._t0 = 0.0

    @property
    def flag_times(self) -> dict[str, float]:
        """When each node's flag fires, in seconds after the node starts."""
        return dict(self._at)

    def start(self, skill: str) -> None:
        self._skill, self._t0 = skill, float("nan")

    def update(self, obs: Observation | np.ndarray) -> Verdict:
        t = float(obs.t) if isinstance(obs, Observation) else float("nan")
        if self._t0 != self._t0:  # first sample of this skill
            self._t0 = t
        skill = self._skill or ""
        fire = (skill in self._at and skill not in self._fired
                and t - self._t0 >= self._at[skill])
        if fire:
            self._fired.add(skill)
        return Verdict(t, skill, fire, float(fire), 0.5, 0.0, "threshold" if fire else "nominal")

    def stop(self) -> None:
        self._skill = None


@dataclass(frozen=True)
class PreparedTask:
    """Paths of everything the trials of one task need."""

    task: str
    root: Path
    motions: Path
    libraries: dict[str, Path]

    def graph(self) -> TaskGraph:
        return load_task(self.task).with_motions(MotionLibrary.load(self.motions))

    def to_dict(self) -> dict:
        return {"task": self.task, "root": str(self.root), "motions": str(self.motions),
                "libraries": {k: str(v) for k, v in self.libraries.items()}}

    @classmethod
    def from_dict(cls, d: dict) -> PreparedTask:
        return cls(d["task"], Path(d["root"]), Path(d["motions"]),
                   {k: Path(v) for k, v in d["libraries"].items()})


def _seed(base: int, *key: int) -> int:
    return int(np.random.SeedSequence(base, spawn_key=key).generate_state(1, dtype=np.uint32)[0])


def _dataset(path: Path, task: str) -> Dataset:
    return Dataset.create(path, metadata={"task": task, "source": "revertive.sim"}, exist_ok=True)


#: Metadata key of what a demonstration or training run was recorded with: its simulator options
#: and its scripted events (disturbances, flag times). A reused recording must carry the recipe
#: this code would record it with (`check_recipe`; docs/campaign_config.md, "Stale artefacts").
RECIPE_KEY = "recipe"


def _plain(o: object) -> dict:
    if is_dataclass(o) and not isinstance(o, type):
        return {"type": type(o).__name__, **{f.name: getattr(o, f.name) for f in fields(o)}}
    raise TypeError(f"{type(o).__name__} is not part of a recording's recipe")


def recording_recipe(env_options: dict | None, disturbances: Sequence = (),
                     flag_times: dict[str, float] | None = None) -> dict:
    """The recipe of a recording as plain JSON (dataclasses by type and fields): what is stored
    under `RECIPE_KEY` and compared on reuse."""
    recipe = {"env_options": env_options or {}, "disturbances": list(disturbances),
              "flag_times": flag_times or {}}
    return json.loads(json.dumps(recipe, sort_keys=True, default=_plain))


def _stamped(rec: Recording, recipe: dict) -> Recording:
    return replace(rec, metadata={**rec.metadata, RECIPE_KEY: recipe})


def _first_difference(recorded: dict, expected: dict) -> str:
    for key in sorted(set(recorded) | set(expected)):
        a, b = recorded.get(key), expected.get(key)
        if a == b:
            continue
        if isinstance(a, list) and isinstance(b, list):
            if len(a) != len(b):
                return f"{key}: {len(a)} recorded, {len(b)} now"
            i = next(i for i, (x, y) in enumerate(zip(a, b, strict=True)) if x != y)
            return f"{key}[{i}]: {a[i]} recorded, {b[i]} now"
        return f"{key}: {a} recorded, {b} now"
    return "(none)"


def check_recipe(rec: Recording, expected: dict, where: str, artefacts: Path) -> None:
    """`StaleArtefactError` unless `rec` was recorded with the recipe `expected`.

    A stale recording is not re-recorded here: the libraries trained on it cannot tell, and the
    records of trials that used them would no longer match their artefacts; the error names the
    folder to delete (`artefacts`) so that everything in it is made again.
    """
    found = rec.metadata.get(RECIPE_KEY)
    if found == expected:
        return
    why = ("carries no recipe (recorded by a revertive from before recordings were stamped)"
           if found is None else
           f"was recorded with another recipe (first difference: {_first_difference(found, expected)})")
    raise StaleArtefactError(
        f"{where} {why}: the artefacts under {artefacts} (demonstrations, training runs, motions "
        f"and the libraries trained on them) are stale. Delete {artefacts} to record them again "
        "with this code, or prepare into another directory (revertive reproduce: another --out)."
    )


#: Called as progress(stage, done, total) while a task is prepared (a progress bar's hook).
PrepareProgress = Callable[[str, int, int], None]


def _noop(stage: str, done: int, total: int) -> None:
    pass


def training_env_options(regime: str = "paper", wrench: str = "ft") -> dict:
    """The simulator options demonstrations and training runs of `regime` are recorded with.

    A library must see the physics and the wrench source its trials will run with (drawn masses,
    frictions and stiffness, sensor drift, joint-torque estimates); the collision reflex is left
    out because teaching and training runs are not meant to be stopped by it.
    """
    from revertive.experiments.regimes import trial_settings

    _, options = trial_settings({"regime": regime, "wrench": wrench})
    options.pop("reflex", None)
    return options


def record_demonstrations(task: str, out: Path, n: int, seed: int,
                          progress: PrepareProgress = _noop, env_options: dict | None = None,
                          n_jobs: int | None = 1) -> list[Recording]:
    """`n` successful expert demonstrations (failed ones are retried with the next seed, counted);
    `env_options` go to `revertive.sim.make`. Attempts run in `n_jobs` processes; the result
    is the first `n` successful attempts in attempt order, however many processes ran them."""
    ds = _dataset(out, task)
    recipe = recording_recipe(env_options)
    recs: dict[int, Recording] = {}
    attempt = 0
    while len(recs) < n and attempt < 3 * n:
        batch = list(range(attempt, min(attempt + n - len(recs), 3 * n)))
        attempt = batch[-1] + 1
        todo = []
        for a in batch:
            name = _demo_name(seed, a)  # by seed and attempt: a failed attempt leaves a gap
            if name in ds:
                recs[a] = ds.load(name)
                check_recipe(recs[a], recipe, str(ds.path / ds.info(name).file), out.parent)
                progress(f"{task}: demonstrations", len(recs), n)
            else:
                todo.append(a)

        def keep(i: int, rec: Recording | None, todo: list[int] = todo) -> None:
            if rec is not None:
                ds.add(rec, name=_demo_name(seed, todo[i]))
                recs[todo[i]] = rec
                progress(f"{task}: demonstrations", len(recs), n)

        process_map(_demonstration, [(task, _seed(seed, 0, a), env_options) for a in todo],
                    n_jobs, on_result=keep)
    if len(recs) < n:
        raise RuntimeError(f"{task}: the scripted expert succeeded only {len(recs)} times in {3 * n}")
    return [recs[a] for a in sorted(recs)]


def _demo_name(seed: int, attempt: int) -> str:
    return f"demo_s{seed}_{attempt:03d}"


def _demonstration(task: str, env_seed: int, env_options: dict | None) -> Recording | None:
    """One scripted demonstration (a worker job); None when the expert failed."""
    from revertive.sim import make

    env = make(task, seed=env_seed, **(env_options or {}))
    rec = env.demonstrate()
    return _stamped(rec, recording_recipe(env_options)) if env.success() else None


class GroundTruthMonitor:
    """Flags at the onset of every physical disturbance, read from the simulator's ground truth.

    Used only to record revert motions that start where real collisions leave the arm (the
    situations the revert models will see at test time); never used to score anything.
    """

    def __init__(self, env) -> None:
        self._env, self._seen, self._skill = env, 0, ""

    def start(self, skill: str) -> None:
        self._skill = skill

    def update(self, obs: Observation | np.ndarray) -> Verdict:
        n = len(self._env.disturbance_log())
        fire, self._seen = n > self._seen, n
        t = float(obs.t) if isinstance(obs, Observation) else float("nan")
        return Verdict(t, self._skill, fire, float(fire), 0.5, 0.0, "threshold" if fire else "nominal")

    def stop(self) -> None:
        self._skill = ""


def blank_disturbed_segments(rec: Recording, disturbances: list[dict], margin: float = 0.5) -> Recording:
    """`rec` with the label of every skill segment that overlaps a disturbance cleared.

    A segment is dropped whole (not cut) because detectors align executions from their start.
    """
    labels = rec.skill.copy()
    windows = [(d["onset"], d["onset"] + d["duration"] + margin) for d in disturbances]
    for _, a, b in rec.segments():
        t0, t1 = rec.t[a], rec.t[b - 1]
        if any(t0 <= w1 and w0 <= t1 for w0, w1 in windows):
            labels[a:b] = ""
    return Recording(rec.t, rec.X, labels, rec.events, {**rec.metadata, "blanked": len(windows)},
                     rec.channels)


#: Kinds of training run: (name, seed key, disturbed?)
_RUN_KINDS = (("nominal", 1), ("revert", 2), ("disturbed", 3), ("struck", 4))


#: Knocks on one grip node in the hard regime's odd disturbed training runs.
HARD_TRAINING_KNOCKS = 3


def _training_disturbances(task: str, kind: str, regime: str, index: int,
                           durations: dict[str, float], rng: np.random.Generator) -> list:
    """A disturbed training run's disturbances: the paper regime's push (or strike) in every
    node, or a hard-regime trial's schedule (knocks that drop the object or break the grip,
    leans, a follow-up and a push during the revert): one-per-node in even runs, three on one
    grip node (round-robin) in odd ones. So re-executions after such knocks are in the training
    data: towards an object dropped once, or walked towards the place zone by repeated drops."""
    from revertive.sim.disturbances import HumanCollision, ToolCollision

    disturbance = "human" if kind == "disturbed" else "tool"
    if regime == "hard":
        from revertive.experiments.regimes import hard_schedule

        if index % 2 == 0:
            return hard_schedule(task, "one_per_node", disturbance, index // 2, 1, durations, rng)
        return hard_schedule(task, "many_per_node", disturbance, index // 2,
                             HARD_TRAINING_KNOCKS, durations, rng)
    make_disturbance = HumanCollision if disturbance == "human" else ToolCollision
    return [make_disturbance(node=n) for n in durations]


def record_training_runs(task: str, graph: TaskGraph, out: Path, n_nominal: int,
                         n_revert: int, seed: int, n_struck: int = 0,
                         progress: PrepareProgress = _noop, regime: str = "paper",
                         env_options: dict | None = None, n_jobs: int | None = 1,
                         ) -> list[Recording]:
    """Executions of the learned skills and of revert motions, for training introspection.

    "nominal": undisturbed runs; "revert": a scripted flag in every node (no physical contact);
    "disturbed": a human push in every node (the hard regime's disturbances with
    `regime="hard"`) with flags at the true onsets, the segments touched by a disturbance
    blanked; "struck" (`n_struck` runs): the same with tool strikes. Runs whose task fails
    physically are left out (and so are redone, with the same result, on a resumed preparation).
    Runs go to `n_jobs` processes; each is seeded by its kind and index alone, so the
    recordings do not depend on `n_jobs`. `env_options` go to `revertive.sim.make` (`training_env_options`).
    """
    ds = _dataset(out, task)
    have = set(ds.names)
    durations = {node.name: node.duration for node in graph}
    counts = {"nominal": n_nominal, "revert": n_revert, "disturbed": n_revert, "struck": n_struck}
    runs = [(kind, key0, i) for kind, key0 in _RUN_KINDS for i in range(counts[kind])]
    recs: dict[int, Recording] = {}
    todo = []
    for j, (kind, key0, i) in enumerate(runs):
        name = f"{kind}_s{seed}_{i:03d}"
        if name in have:
            recs[j] = ds.load(name)
            expected = _training_recipe(task, kind, key0, i, seed, regime, env_options, durations)
            check_recipe(recs[j], expected, str(ds.path / ds.info(name).file), out.parent)
        else:
            todo.append(j)
    progress(f"{task}: training runs", len(runs) - len(todo), len(runs))
    finished = [len(runs) - len(todo)]

    def keep(k: int, rec: Recording | None) -> None:
        kind, _, i = runs[todo[k]]
        finished[0] += 1
        progress(f"{task}: training runs", finished[0], len(runs))
        if rec is not None:
            ds.add(rec, name=f"{kind}_s{seed}_{i:03d}")
            recs[todo[k]] = rec

    process_map(_training_run, [(task, graph, *runs[j], seed, regime, env_options, durations)
                                for j in todo], n_jobs, on_result=keep)
    if len(recs) < 3:
        raise RuntimeError(f"{task}: only {len(recs)} of {len(runs)} training runs succeeded")
    return [recs[j] for j in sorted(recs)]


def _training_events(task: str, kind: str, key0: int, i: int, seed: int, regime: str,
                     durations: dict[str, float], rng: np.random.Generator,
                     ) -> tuple[ScheduledFlagMonitor | None, list]:
    """A training run's scripted flags (a "revert" run's monitor, drawing from the run's `rng`)
    and disturbances (drawn from their own stream; the paper regime draws none from it)."""
    if kind == "revert":
        return ScheduledFlagMonitor(durations, rng), []
    if kind in ("disturbed", "struck"):
        draws = np.random.default_rng(_seed(seed, key0, i, 2))
        return None, _training_disturbances(task, kind, regime, i, durations, draws)
    return None, []


def _training_recipe(task: str, kind: str, key0: int, i: int, seed: int, regime: str,
                     env_options: dict | None, durations: dict[str, float]) -> dict:
    """The recipe (`recording_recipe`) this code records training run `kind` `i` with."""
    flags, disturbances = _training_events(task, kind, key0, i, seed, regime, durations,
                                           np.random.default_rng(_seed(seed, key0, i, 1)))
    return recording_recipe(env_options, disturbances, flags.flag_times if flags is not None else None)


def _training_run(task: str, graph: TaskGraph, kind: str, key0: int, i: int,
                  seed: int, regime: str, env_options: dict | None,
                  durations: dict[str, float]) -> Recording | None:
    """One training execution (a worker job); None when the task failed physically."""
    from revertive.sim import make

    env = make(task, seed=_seed(seed, key0, i), **(env_options or {}))
    rng = np.random.default_rng(_seed(seed, key0, i, 1))
    flags, disturbances = _training_events(task, kind, key0, i, seed, regime, durations, rng)
    monitor = flags
    if kind in ("disturbed", "struck"):
        env.set_disturbances(disturbances)
        monitor = GroundTruthMonitor(env)
    episode = Executor(max_recoveries_per_node=3, max_recoveries=3 * len(durations)).run(
        graph, env, monitor, rng=rng)
    if not env.success():
        return None
    rec = episode.recording
    if kind in ("disturbed", "struck"):
        rec = blank_disturbed_segments(rec, env.disturbance_log())
    # the very recipe reuse checks against (`check_recipe` in `record_training_runs`)
    return _stamped(rec, _training_recipe(task, kind, key0, i, seed, regime, env_options, durations))


#: A revert motion gets its own model only with at least this many training executions
#: (docs/campaign_config.md); with fewer it runs unmonitored ("introspection_unavailable").
MIN_REVERT_EXECUTIONS = 6


def training_sequences(runs: list[Recording], max_per_skill: int | None,
                       min_revert: int = MIN_REVERT_EXECUTIONS, reverts: bool = True,
                       ) -> tuple[dict[str, list[np.ndarray]], dict[str, list[np.ndarray | None]]]:
    """Each skill's executions across `runs` (at most `max_per_skill`), and the goal of each.

    Beyond the cap, executions are taken at an even stride (a fixed, seed-free choice that keeps
    every kind of training run represented); a cap keeps leave-one-out calibration affordable
    (one refit per execution; k-fold calibration needs no cap). Revert motions with
    fewer than `min_revert` executions are left out (see `MIN_REVERT_EXECUTIONS`), all of them
    with `reverts=False`. Goals come from the executor's events (`Recording.segment_goals`).
    """
    groups: dict[str, list[tuple[np.ndarray, np.ndarray | None]]] = {}
    for rec in runs:
        for name, X, goal in rec.executions():
            groups.setdefault(name, []).append((X, goal))
    groups = {n: s for n, s in groups.items()
              if not n.startswith(REVERT_PREFIX) or (reverts and len(s) >= min_revert)}
    if max_per_skill is not None:
        for name, items in groups.items():
            if len(items) > max_per_skill:
                idx = np.linspace(0, len(items) - 1, max_per_skill).round().astype(int)
                groups[name] = [items[i] for i in idx]
    return ({n: [x for x, _ in items] for n, items in groups.items()},
            {n: [g for _, g in items] for n, items in groups.items()})


def _library_name(lib: SkillLibrary, training: dict) -> str:
    """A library's folder: its model, detector and frame, then a hash of its whole configuration
    (every library hyperparameter, detector parameters, target false-alarm rate and seed
    included, and the training data's settings), so libraries of two configurations never share
    a folder. Worker counts and cache folders change no result and are left out."""
    params = {k: v for k, v in lib.get_params(deep=False).items() if k not in ("n_jobs", "cache_dir")}
    for key in ("skill_frames", "skill_tare_samples", "skill_wrench_allowance", "skill_noise_floor"):
        if params.get(key) is None:  # added later: unset, libraries keep their folders
            params.pop(key, None)
    return f"{lib.model}-{lib.detector}-{lib.frame}-c{config_hash({'library': params, 'training': training})}"


def prepare_task(
    task: str,
    root: str | Path,
    *,
    models: tuple[str, ...] = ("hmm", "shdp"),
    n_demos: int = 10,
    n_revert_runs: int | None = None,
    seed: int = 0,
    detector: str = "f2",
    target_false_alarm: float = 0.01,
    model_params: dict[str, dict] | None = None,
    n_jobs: int = 1,
    max_sequences_per_skill: int | None = 12,
    revert_models: bool = False,
    frame: str = "goal",
    revert_frame: str | None = None,
    revert_tare: int | None = None,
    revert_allowance: int | None = None,
    revert_position_floor: float | None = None,
    threshold_confidence: float | None = None,
    outlier_ratio: float | None = None,
    cv_folds: int | None = None,
    n_struck_runs: int = 0,
    regime: str = "paper",
    wrench: str = "ft",
    progress: PrepareProgress = _noop,
) -> PreparedTask:
    """Run steps 1-4 (see the module docstring), reusing whatever is already under `root`.

    `revert_models`: also train models of the revert motions (for campaigns that monitor them);
    `revert_frame`: their position frame (`SkillLibrary.skill_frames` for "revert:"; None: `frame`,
    as every other skill), e.g. "path" (docs/introspection.md, "Revert motions"); `revert_tare`:
    their wrench tare in samples (`SkillLibrary.skill_tare_samples` for "revert:"; None: none);
    `revert_allowance`: their start-wrench allowance in samples (`SkillLibrary.
    skill_wrench_allowance` for "revert:"; None: none); `revert_position_floor`: a noise floor
    (m) of their position channels (`SkillLibrary.skill_noise_floor` for "revert:"; None: none;
    not for the envelope, whose HMM only identifies skills).
    `progress(stage, done, total)` is called as demonstrations, training runs and libraries are
    made or found. `frame`: the libraries' position frame (`SkillLibrary`); "goal" by default, because a skill
    re-executed after a collision moved its object (or left the drawer half open) heads for a
    goal no nominal execution had. `regime` and `wrench`: the simulator settings of the trials
    the libraries are for (`training_env_options`); demonstrations and training runs are
    recorded with them, under `root/<task>` for the paper regime with the F/T site and under
    `root/<task>-<regime>-<wrench>` otherwise.
    """
    env_options = training_env_options(regime, wrench)
    default_sim = (regime, wrench) == ("paper", "ft")
    root = Path(root) / (task if default_sim else f"{task}-{regime}-{wrench}")
    root.mkdir(parents=True, exist_ok=True)
    if n_demos < 3:
        raise ValidationError(f"n_demos must be >= 3 (leave-one-out calibration), got {n_demos}")
    n_revert_runs = n_demos if n_revert_runs is None else n_revert_runs
    demos = record_demonstrations(task, root / "demos", n_demos, seed, progress, env_options,
                                  n_jobs=n_jobs)
    motions_path = root / "motions.json"
    base = load_task(task)
    if not motions_path.is_file():
        MotionLibrary.from_recordings(demos, kinds={n.name: n.motion for n in base}).save(motions_path)
    graph = base.with_motions(MotionLibrary.load(motions_path))
    runs = record_training_runs(task, graph, root / "training", n_demos, n_revert_runs, seed,
                                n_struck_runs, progress, regime, env_options, n_jobs=n_jobs)
    libraries = {}
    params = {**DEFAULT_MODEL_PARAMS, **(model_params or {})}
    training = {"n_demos": n_demos, "n_revert_runs": n_revert_runs, "seed": seed,
                "max_sequences_per_skill": max_sequences_per_skill, "revert_models": revert_models,
                "n_struck_runs": n_struck_runs}
    if not default_sim:  # (kept out otherwise: the paper regime's library names stay as they were)
        training.update(regime=regime, wrench=wrench)
    skill_frames = ({REVERT_PREFIX: revert_frame}
                    if revert_models and revert_frame not in (None, frame) else None)
    skill_tare = {REVERT_PREFIX: revert_tare} if revert_models and revert_tare else None
    skill_allowance = ({REVERT_PREFIX: revert_allowance}
                       if revert_models and revert_allowance else None)
    skill_floor = revert_noise_floor(revert_position_floor) if revert_models else None
    for i_model, model in enumerate(models):
        progress(f"{task}: libraries", i_model, len(models))
        # "envelope": the model-free yardstick; its library keeps an HMM only for identification
        kind, det = ("hmm", "envelope") if model == "envelope" else (model, detector)
        lib = SkillLibrary(model=kind, detector=det, target_false_alarm=target_false_alarm,
                           random_state=seed, model_params=params.get(kind) or None,
                           detector_params=DEFAULT_DETECTOR_PARAMS.get(det) or None,
                           n_jobs=n_jobs, cache_dir=root / "loo-cache", frame=frame,
                           threshold_confidence=threshold_confidence,
                           outlier_ratio=outlier_ratio, cv_folds=cv_folds,
                           skill_frames=skill_frames, skill_tare_samples=skill_tare,
                           skill_wrench_allowance=skill_allowance,
                           skill_noise_floor=None if model == "envelope" else skill_floor)
        path = root / "libraries" / _library_name(lib, training)
        if not (path / "manifest.json").is_file():
            lib.fit(*training_sequences(runs, max_sequences_per_skill, reverts=revert_models))
            lib.save(path)
        libraries[model] = path
    progress(f"{task}: libraries", len(models), len(models))
    prepared = PreparedTask(task, root, motions_path, libraries)
    atomic_write_json(root / "prepared.json", prepared.to_dict(), indent=1)
    return prepared
