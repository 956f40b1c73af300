"""The paper's experimental conditions (section VII) and campaign plans built from them."""

from __future__ import annotations

from dataclasses import dataclass, field, replace

from revertive._validation import check_scalar
from revertive.exceptions import ValidationError
from revertive.experiments.campaign import TrialSpec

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


@dataclass(frozen=True)
class CampaignPlan:
    """Which tasks, disturbance types, conditions and models to run, and how many trials each."""

    tasks: tuple[str, ...] = TASKS
    models: tuple[str, ...] = MODELS
    trials: dict[tuple[str, str, str], int] = field(default_factory=lambda: dict(PAPER_TRIALS))
    anomalies_per_node: int = 5
    seed: int = 0
    #: Introspect the revert motions too (an extension; the paper switched introspection off during
    #: reverts). Off by default: a revert starts wherever a collision left the arm, a state no
    #: nominal training run covers, and in the quick campaigns its models raised most false alarms.
    monitor_reverts: bool = False
    #: `Executor.escalate_after`: from the 3rd anomaly in a row in one node on, revert one more
    #: chart step back per anomaly (an extension; None: the paper's behaviour). In the quick
    #: campaign (seed 0) it turned tool-strike recovery from 40 % into 80 % (objects knocked
    #: askew in the hand are released and re-grasped) and left the other cells unchanged.
    escalate_after: int | None = 2
    #: `SkillLibrary.threshold_confidence`: thresholds from a 95 % tolerance bound on the
    #: leave-one-out peaks (None: the point estimate). Chosen on the seed-0 full campaign, where
    #: the point estimate from 12 executions put the sHDP-HMM's pre_pick_again threshold at 8.9
    #: with nominal peaks of new layouts at 9.2-10.1 (one nominal trial in ten flagged).
    threshold_confidence: float | None = 0.95
    #: `SkillLibrary.outlier_ratio`: training executions whose held-out peak is over 10 times
    #: the median are left out of their skill's model (None: all used). The training runs
    #: script reverts, and a few of those end physically off-nominal (a hand run into the open
    #: drawer, 72 N): one such execution had put the drawer's pre_grip threshold at 5e6, with
    #: the other peaks at 23-32.
    outlier_ratio: float | None = 10.0
    #: Training executions per skill: at most this many (taken at an even stride; None: all of
    #: them, 40-120 per skill in the full campaign's 30 training runs per task).
    max_sequences_per_skill: int | None = None
    #: `SkillLibrary.cv_folds`: thresholds calibrated on 5 interleaved folds (None: leave-one-
    #: out, the paper's, whose cost grows with the square of the executions: it had capped the
    #: campaigns at 12 executions per skill, a third or less of what the training runs record).
    #: 10 folds took training from 5 to 10 minutes of the 30-minute budget; 5 fit 4/5 of the data.
    cv_folds: int | None = 5
    #: `OnlineMonitor.coverage`: executions that start farther from every training start of
    #: their skill than 3 x the largest nearest-neighbour distance among those starts (at least
    #: 5 cm) run unmonitored (None: all judged). An extension: in the seed-0 campaign a pre_pick
    #: towards an object knocked next to the place zone (34 cm from every training start, whose
    #: nearest-neighbour distances are at most 2 cm) flagged on each of its 10 re-executions.
    coverage: float | None = 3.0
    #: Also record training runs with a tool strike in every node (as many as the runs with a
    #: push), for each task the plan strikes. Off by default (the committed campaigns were made
    #: without). Pick-and-place only, HMM / sHDP-HMM: on seed 1 tool-strike recovery 92.6 / 77.8
    #: -> 92.6 / 92.6 %, precision 0.85 / 0.67 -> 0.90 / 0.90; on seed 0 five pushes per node
    #: 100 -> 97.6 % (precision 1.00 -> 0.97) and tool strikes 100 / 100 -> 100 / 96.3 %.
    strike_training_runs: bool = False

    def __post_init__(self) -> None:
        for task in self.tasks:
            if task not in TASKS:
                raise ValidationError(f"unknown task {task!r}; known: {list(TASKS)}")
        for model in self.models:
            if model not in INTROSPECTION:
                raise ValidationError(f"unknown introspection {model!r}; known: {list(INTROSPECTION)}")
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
        if self.coverage is not None:
            check_scalar(self.coverage, "coverage", min_val=0.0, include_min=False)
        if self.anomalies_per_node < 1:
            raise ValidationError(f"anomalies_per_node must be >= 1, got {self.anomalies_per_node}")

    def strikes(self, task: str) -> bool:
        """Whether the plan has trials of `task` with tool strikes."""
        return any(n > 0 and t == task and d == "tool" for (t, d, _), n in self.trials.items())

    def scaled(self, factor: float, minimum: int = 1) -> CampaignPlan:
        """The same plan with every trial count multiplied by `factor` (at least `minimum`)."""
        trials = {k: max(minimum, round(n * factor)) for k, n in self.trials.items() if n > 0}
        return replace(self, trials=trials)

    def specs(self) -> list[TrialSpec]:
        """One `TrialSpec` per trial. Both models see the same seeds (paired comparison)."""
        out = []
        for (task, dist, cond), n in sorted(self.trials.items()):
            if task not in self.tasks:
                continue
            key = (TASKS.index(task), DISTURBANCES.index(dist), list(CONDITIONS).index(cond))
            for model in self.models:
                for i in range(n):
                    out.append(
                        TrialSpec(
                            trial_id=f"{task}/{dist}/{cond}/{model}/{i:03d}",
                            task=task,
                            model=model,
                            disturbance=dist if cond != "nominal" else "none",
                            condition=cond,
                            index=i,
                            campaign_seed=self.seed,
                            seed_key=(*key, i),
                            params={"anomalies_per_node": self.anomalies_per_node,
                                    "monitor_reverts": self.monitor_reverts,
                                    "escalate_after": self.escalate_after,
                                    "coverage": self.coverage},
                        )
                    )
        return out
