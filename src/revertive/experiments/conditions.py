"""The paper's experimental conditions (section VII) and campaign plans built from them."""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass, field, fields, replace

from revertive._validation import check_scalar
from revertive.exceptions import ValidationError
from revertive.experiments.campaign import TrialSpec
from revertive.experiments.regimes import REGIMES, WRENCH_SOURCES
from revertive.introspection.frames import FRAMES
from revertive.introspection.presets import (
    REVERT_ALLOWANCE,
    REVERT_POSITION_FLOOR,
    REVERT_WARMUP_FACTOR,
    revert_warmup_samples,
)
from revertive.task.executor import (
    ESCALATE_AFTER,
    STILL_FOR,
    STILL_SPEED,
    STILL_TIMEOUT,
    STILL_WINDOW,
)
from revertive.task.policies import POLICIES

#: Condition key -> the paper's label.
CONDITIONS: dict[str, str] = {
    "nominal": "(i) no anomalies",
    "no_recovery": "(ii) anomalies without recovery",
    "one_per_node": "(iii) one anomaly per node",
    "many_per_node": "(iv) multiple anomalies per node",
}
TASKS = ("pick_and_place", "drawer")
DISTURBANCES = ("human", "tool")
#: Introspection variants a campaign can compare: the paper's two models (with the F2 detector),
#: and the model-free envelope yardstick (issue 8).
INTROSPECTION = ("hmm", "shdp", "envelope")
MODELS = INTROSPECTION

#: Trial counts of the paper (section VII). Conditions (i) and (ii) are the paper's baselines; it
#: gives no counts for them, so we use its 10-trial batches.
PAPER_TRIALS: dict[tuple[str, str, str], int] = {
    ("pick_and_place", "human", "nominal"): 10,
    ("pick_and_place", "human", "no_recovery"): 10,
    ("pick_and_place", "human", "one_per_node"): 27,
    ("pick_and_place", "human", "many_per_node"): 42,
    ("drawer", "human", "nominal"): 10,
    ("drawer", "human", "no_recovery"): 10,
    ("drawer", "human", "one_per_node"): 24,
    ("drawer", "human", "many_per_node"): 30,
    # Tool collisions: pick-and-place only, one row in Table I (its 88.89 % = 24/27).
    ("pick_and_place", "tool", "no_recovery"): 10,
    ("pick_and_place", "tool", "one_per_node"): 27,
}


#: Position frames of the revert motions' models (`SkillLibrary.skill_frames`): "path", from the
#: revert's start to its goal, or "goal", as every other skill (docs/introspection.md).
REVERT_FRAMES = tuple(f for f in FRAMES if f != "world")

#: Revert settings set in the libraries (their monitors apply them), not in the trials' specs.
_LIBRARY_SETTINGS = ("revert_tare", "revert_allowance", "revert_position_floor")

#: The simulator's sample rate (`revertive.sim.SimEnv`'s default), at which the campaigns run.
SIM_RATE_HZ = 200.0

#: Recovery policies a campaign can pair on every disturbed trial.
POLICY_NAMES = tuple(POLICIES)
#: The policy of condition (ii), "anomalies without recovery": stop at the first flag.
STOP_POLICY = "stop"
#: The counterfactual every rescue and harm rate is measured against.
COUNTERFACTUAL_POLICY = "none"


def _opt(help: str, flag: str | None = None, zero_is_none: bool = False,
         aliases: tuple[str, ...] = (), needs_monitor_reverts: bool = False) -> dict:
    """Field metadata from which `revertive reproduce` builds its option (see cli/experiments);
    `needs_monitor_reverts`: the field changes nothing without `monitor_reverts`."""
    return {"help": help, "flag": flag, "zero_is_none": zero_is_none, "aliases": aliases,
            "needs_monitor_reverts": needs_monitor_reverts}


def _revert_opt(help: str) -> dict:
    """`_opt` of a setting of the monitored reverts: 0 is off, and it needs `monitor_reverts`."""
    return _opt(help, zero_is_none=True, needs_monitor_reverts=True)


@dataclass(frozen=True)
class CampaignPlan:
    """The frozen configuration of an experiment: what runs, how it is trained, how many trials.

    Every field but `trials` is also an option of `revertive reproduce` (built from the fields'
    metadata); why each default is what it is: docs/campaign_config.md. `config_hash()` names the
    configuration; a results directory keeps it and refuses to resume under another. The revert
    motions' frame, tare, allowance, position floor, warmup, warmup factor, still speed and still
    time act only with `monitor_reverts` (`revert_settings()`; the command line refuses them
    without it).
    """

    seed: int = field(default=0, metadata=_opt("Campaign seed."))
    tasks: tuple[str, ...] = field(default=TASKS, metadata=_opt(
        "Tasks, comma-separated.", flag="--tasks", aliases=("--task",)))
    models: tuple[str, ...] = field(default=MODELS, metadata=_opt(
        "Introspection variants, comma-separated (hmm, shdp, envelope)."))
    policies: tuple[str, ...] = field(default=("none", "revert"), metadata=_opt(
        "Recovery policies every disturbed and nominal trial runs under, comma-separated "
        f"({', '.join(POLICY_NAMES)}); 'none' is the counterfactual of rescue and harm."))
    regime: str = field(default="paper", metadata=_opt(
        f"Physics regime: {' or '.join(REGIMES)}."))
    wrench: str = field(default="ft", metadata=_opt(
        f"Wrench source of the scenes: {' or '.join(WRENCH_SOURCES)}."))
    trials: dict[tuple[str, str, str], int] = field(default_factory=lambda: dict(PAPER_TRIALS))
    n_demos: int = field(default=10, metadata=_opt(
        "Demonstrations (and nominal training runs) per task."))
    anomalies_per_node: int = field(default=5, metadata=_opt(
        "Disturbances on one node in the multiple-anomalies condition."))
    monitor_reverts: bool = field(default=False, metadata=_opt(
        "Also introspect the revert motions (trains models of them)."))
    revert_frame: str = field(default="path", metadata=_opt(
        f"Position frame of the revert motions' models, with --monitor-reverts: "
        f"{' or '.join(REVERT_FRAMES)}.", needs_monitor_reverts=True))
    revert_tare: int | None = field(default=None, metadata=_revert_opt(
        "Wrench tare of the revert motions' models, with --monitor-reverts: each revert's "
        "wrench relative to the mean of its first this many samples (0: none)."))
    revert_allowance: int | None = field(default=REVERT_ALLOWANCE, metadata=_revert_opt(
        "Start-wrench allowance of the revert motions' models, with --monitor-reverts: each "
        "revert's wrench deviation from its skill's median training wrench shrunk by the "
        "deviation of its first this many samples (0: none)."))
    revert_position_floor: float | None = field(default=REVERT_POSITION_FLOOR, metadata=_revert_opt(
        "Noise floor (m, a standard deviation) of the revert motions' position channels, with "
        "--monitor-reverts: their models never believe a path tighter than this (0: none)."))
    revert_warmup: int | None = field(default=revert_warmup_samples(SIM_RATE_HZ), metadata=_revert_opt(
        "Monitor warmup of the revert motions, with --monitor-reverts: no flag in a revert's "
        "first this many samples but a strong one (0: the nodes' warmup)."))
    revert_warmup_factor: float | None = field(default=REVERT_WARMUP_FACTOR, metadata=_revert_opt(
        "With --monitor-reverts and a revert warmup: during a revert's warmup, flag the "
        "crossings of this many times its threshold (0: none)."))
    still_speed: float | None = field(default=STILL_SPEED, metadata=_revert_opt(
        "With --monitor-reverts: start each revert only once the hand is still, moving slower "
        "than this (m/s) over 0.1 s after the hold (0: when the hold ends)."))
    still_for: float | None = field(default=STILL_FOR, metadata=_revert_opt(
        "With --monitor-reverts and a still speed: every 0.1 s window ending in the latest this "
        "many seconds must be still before a revert starts (0: the first still window)."))
    escalate_after: int | None = field(default=ESCALATE_AFTER, metadata=_opt(
        "Revert one chart step further per anomaly after this many in a row in one node "
        "(0: never, the paper's behaviour).", zero_is_none=True))
    threshold_confidence: float | None = field(default=0.95, metadata=_opt(
        "Thresholds from a tolerance bound of this confidence on the held-out peaks "
        "(0: the point estimate).", zero_is_none=True))
    outlier_ratio: float | None = field(default=10.0, metadata=_opt(
        "Leave out training executions whose held-out peak exceeds this multiple of the "
        "median (0: use all).", zero_is_none=True))
    max_sequences_per_skill: int | None = field(default=None, metadata=_opt(
        "Train each skill on at most this many executions (0: all).", flag="--max-executions",
        zero_is_none=True))
    cv_folds: int | None = field(default=5, metadata=_opt(
        "Calibrate thresholds on this many folds of the training executions "
        "(0: leave-one-out, the paper's).", zero_is_none=True))
    coverage: float | None = field(default=3.0, metadata=_opt(
        "Leave executions starting outside their skill's training coverage (this many "
        "nearest-neighbour spacings) unmonitored (0: judge all).", zero_is_none=True))
    strike_training_runs: bool = field(default=False, metadata=_opt(
        "Also train on runs with a tool strike in every node.", flag="--strike-training"))

    def __post_init__(self) -> None:
        for task in self.tasks:
            if task not in TASKS:
                raise ValidationError(f"unknown task {task!r}; known: {list(TASKS)}")
        for model in self.models:
            if model not in INTROSPECTION:
                raise ValidationError(f"unknown introspection {model!r}; known: {list(INTROSPECTION)}")
        _check_choices("policies", self.policies, POLICY_NAMES)
        _check_choices("regime", (self.regime,), REGIMES)
        _check_choices("wrench", (self.wrench,), WRENCH_SOURCES)
        _check_choices("revert_frame", (self.revert_frame,), REVERT_FRAMES)
        for (task, dist, cond), n in self.trials.items():
            if task not in TASKS or dist not in DISTURBANCES or cond not in CONDITIONS:
                raise ValidationError(
                    f"bad campaign cell {(task, dist, cond)}: task in {TASKS}, disturbance in "
                    f"{DISTURBANCES}, condition in {list(CONDITIONS)}"
                )
            if not isinstance(n, int) or n < 0:
                raise ValidationError(
                    f"trial count for {(task, dist, cond)} must be >= 0, got {n!r}"
                )
        if self.escalate_after is not None and (not isinstance(self.escalate_after, int)
                                                or self.escalate_after < 1):
            raise ValidationError(f"escalate_after must be None or >= 1, got {self.escalate_after!r}")
        if self.threshold_confidence is not None:
            check_scalar(self.threshold_confidence, "threshold_confidence", min_val=0.0, max_val=1.0,
                         include_min=False, include_max=False)
        if self.outlier_ratio is not None:
            check_scalar(self.outlier_ratio, "outlier_ratio", min_val=1.0, include_min=False)
        if self.max_sequences_per_skill is not None:
            check_scalar(self.max_sequences_per_skill, "max_sequences_per_skill", kind=int, min_val=3)
        if self.cv_folds is not None:
            check_scalar(self.cv_folds, "cv_folds", kind=int, min_val=2)
        if self.revert_tare is not None:
            check_scalar(self.revert_tare, "revert_tare", kind=int, min_val=1)
            if not self.monitor_reverts:
                raise ValidationError("revert_tare applies to the revert motions' models: it "
                                      "needs monitor_reverts (--monitor-reverts)")
        if self.revert_allowance is not None:
            check_scalar(self.revert_allowance, "revert_allowance", kind=int, min_val=1)
        if self.revert_position_floor is not None:
            check_scalar(self.revert_position_floor, "revert_position_floor", min_val=0.0,
                         include_min=False)
        if self.revert_warmup is not None:
            check_scalar(self.revert_warmup, "revert_warmup", kind=int, min_val=1)
        if self.revert_warmup_factor is not None:
            check_scalar(self.revert_warmup_factor, "revert_warmup_factor", min_val=1.0,
                         include_min=False)
        if self.coverage is not None:
            check_scalar(self.coverage, "coverage", min_val=0.0, include_min=False)
        if self.still_speed is not None:
            check_scalar(self.still_speed, "still_speed", min_val=0.0, include_min=False)
        if self.still_for is not None:  # (the executor's still_timeout is its default)
            check_scalar(self.still_for, "still_for", min_val=0.0, include_min=False,
                         max_val=STILL_TIMEOUT - STILL_WINDOW, include_max=False)
        check_scalar(self.n_demos, "n_demos", kind=int, min_val=3)
        if self.anomalies_per_node < 1:
            raise ValidationError(f"anomalies_per_node must be >= 1, got {self.anomalies_per_node}")

    def revert_settings(self) -> dict:
        """The revert motions' tare, allowance, position floor, warmup, warmup factor, still speed
        and still time in effect: each None when off, all None without `monitor_reverts`; the
        factor applies only with a warmup, the still time only with a still speed."""
        on = self.monitor_reverts
        warmup = self.revert_warmup if on else None
        still = self.still_speed if on else None
        return {"revert_tare": self.revert_tare if on else None,
                "revert_allowance": self.revert_allowance if on else None,
                "revert_position_floor": self.revert_position_floor if on else None,
                "revert_warmup": warmup,
                "revert_warmup_factor": self.revert_warmup_factor if warmup else None,
                "still_speed": still,
                "still_for": self.still_for if still else None}

    def to_dict(self) -> dict:
        """Plain JSON values: tuples as lists, `trials` as sorted [task, disturbance, condition, n]."""
        d = {f.name: getattr(self, f.name) for f in fields(self)}
        for key, value in self.revert_settings().items():
            if value is None:  # off or without monitor_reverts: configurations keep their hash
                del d[key]
        if not self.monitor_reverts:
            del d["revert_frame"]
        d["trials"] = [[*k, n] for k, n in sorted(self.trials.items())]
        return {k: list(v) if isinstance(v, tuple) else v for k, v in d.items()}

    def config_hash(self) -> str:
        """12 hex digits naming the whole configuration (seed included)."""
        text = json.dumps(self.to_dict(), sort_keys=True)
        return hashlib.sha256(text.encode()).hexdigest()[:12]

    def differences(self, other: dict) -> list[str]:
        """"field: theirs -> ours" for every field where `other` (a `to_dict()`) differs."""
        mine = self.to_dict()
        return [f"{k}: {other.get(k)!r} -> {mine.get(k)!r}" for k in sorted(set(mine) | set(other))
                if other.get(k) != mine.get(k)]

    def strikes(self, task: str) -> bool:
        """Whether the plan has trials of `task` with tool strikes."""
        return any(n > 0 and t == task and d == "tool" for (t, d, _), n in self.trials.items())

    def trial_policies(self, condition: str) -> tuple[str, ...]:
        """The policies a cell's trials run under: condition (ii) is the paper's stop row."""
        return (STOP_POLICY,) if condition == "no_recovery" else self.policies

    def scaled(self, factor: float, minimum: int = 1) -> CampaignPlan:
        """The same plan with every trial count multiplied by `factor` (at least `minimum`)."""
        trials = {k: max(minimum, round(n * factor)) for k, n in self.trials.items() if n > 0}
        return replace(self, trials=trials)

    def specs(self) -> list[TrialSpec]:
        """One `TrialSpec` per trial and policy.

        Every model and every policy of one trial index shares its seed stream (`seed_key`), so
        layout, physics and disturbance draws are paired: they differ only once actions do.
        Trial ids carry the policy and the campaign seed.
        """
        out = []
        config_hash = self.config_hash()
        params = {"anomalies_per_node": self.anomalies_per_node,
                  "monitor_reverts": self.monitor_reverts, "escalate_after": self.escalate_after,
                  "coverage": self.coverage, "regime": self.regime, "wrench": self.wrench}
        params.update({k: v for k, v in self.revert_settings().items()  # (left out when off:
                       if v is not None and k not in _LIBRARY_SETTINGS})  # specs stay as they were)
        for (task, dist, cond), n in sorted(self.trials.items()):
            if task not in self.tasks:
                continue
            key = (TASKS.index(task), DISTURBANCES.index(dist), list(CONDITIONS).index(cond))
            for model in self.models:
                for policy in self.trial_policies(cond):
                    for i in range(n):
                        out.append(TrialSpec(
                            trial_id=f"{task}/{dist}/{cond}/{model}/{policy}/s{self.seed}-{i:03d}",
                            task=task, model=model,
                            disturbance=dist if cond != "nominal" else "none",
                            condition=cond, index=i, campaign_seed=self.seed, seed_key=(*key, i),
                            params=dict(params), policy=policy, config_hash=config_hash,
                        ))
        return out


def _check_choices(name: str, values: tuple[str, ...], allowed: tuple[str, ...]) -> None:
    bad = [v for v in values if v not in allowed]
    if bad or not values:
        raise ValidationError(f"{name}: {', '.join(map(repr, bad)) or 'nothing given'} is not "
                              f"allowed; allowed values: {', '.join(allowed)}")


def demo_plan(seed: int = 0) -> CampaignPlan:
    """A small campaign touching every condition of the pick-and-place task, both models."""
    return CampaignPlan(
        tasks=("pick_and_place",),
        models=("hmm", "shdp"),
        trials={
            ("pick_and_place", "human", "nominal"): 2,
            ("pick_and_place", "human", "no_recovery"): 2,
            ("pick_and_place", "human", "one_per_node"): 3,
            ("pick_and_place", "human", "many_per_node"): 2,
            ("pick_and_place", "tool", "one_per_node"): 2,
        },
        anomalies_per_node=3,
        seed=seed,
        n_demos=6,
        max_sequences_per_skill=8,
    )


def quick_plan(seed: int = 0, tasks: tuple[str, ...] | None = None, **config) -> CampaignPlan:
    """Every cell of the paper's campaign with about a fifth of its trials."""
    plan = CampaignPlan(seed=seed, **config).scaled(0.2, minimum=2)
    if tasks:
        plan = replace(plan, tasks=tuple(tasks))
    return plan
