"""The paper's whole reproduction, and the small demo, as library calls (the CLI only parses)."""

from __future__ import annotations

import contextlib
import json
import platform
import subprocess
import sys
from collections.abc import Iterator
from dataclasses import replace
from pathlib import Path
from typing import Any

from revertive.experiments.campaign import run_campaign, write_json_atomic
from revertive.experiments.conditions import CampaignPlan
from revertive.experiments.pipeline import PreparedTask, prepare_task
from revertive.experiments.report import write_report
from revertive.experiments.trial import simulated_trial


def provenance(command: str, plan: CampaignPlan, n_demos: int) -> dict:
    """What made a results directory: command, seed, versions, commit."""
    import mujoco
    import numpy

    import revertive

    try:
        commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True,
                                text=True, cwd=Path(__file__).parent, timeout=5).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        commit = ""
    return {
        "command": command, "seed": plan.seed, "n_demos": n_demos,
        "anomalies_per_node": plan.anomalies_per_node, "monitor_reverts": plan.monitor_reverts,
        "escalate_after": plan.escalate_after, "threshold_confidence": plan.threshold_confidence,
        "outlier_ratio": plan.outlier_ratio,
        "max_sequences_per_skill": plan.max_sequences_per_skill, "cv_folds": plan.cv_folds,
        "coverage": plan.coverage, "strike_training_runs": plan.strike_training_runs,
        "revertive": revertive.__version__, "commit": commit or "unknown",
        "python": sys.version.split()[0], "numpy": numpy.__version__, "mujoco": mujoco.__version__,
        "platform": platform.platform(),
    }


def run_reproduction(
    out_dir: str | Path,
    plan: CampaignPlan,
    *,
    n_demos: int = 10,
    executor: str = "local",
    n_workers: int | None = None,
    address: str | None = None,
    progress: bool = True,
    command: str = "revertive reproduce",
) -> dict:
    """Prepare every task of `plan` (cached under `out_dir/artefacts`), run its trials, report.

    Resumable: artefacts and finished trial records already in `out_dir` are reused.
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    prov = provenance(command, plan, n_demos)
    write_json_atomic(out / "campaign.json", prov)
    prepared = {}
    with _preparation_bar(progress) as bar:
        for task in plan.tasks:
            prepared[task] = _prepare(task, out, plan, n_demos, n_workers, bar).to_dict()
    specs = [s for s in plan.specs() if s.task in prepared]
    prog = run_campaign(specs, simulated_trial, out, context={"prepared": prepared},
                        executor=executor, n_workers=n_workers, address=address, progress=progress)
    summary = write_report(out, provenance=prov)
    summary["progress"] = {"total": prog.total, "skipped": prog.skipped, "done": prog.done,
                           "failed": prog.failed}
    return summary


def _prepare(task: str, out: Path, plan: CampaignPlan, n_demos: int, n_workers: int | None,
             progress) -> PreparedTask:
    return prepare_task(task, out / "artefacts", models=plan.models, n_demos=n_demos,
                        seed=plan.seed, n_jobs=n_workers or -1,
                        max_sequences_per_skill=plan.max_sequences_per_skill,
                        cv_folds=plan.cv_folds,
                        n_struck_runs=n_demos if plan.strike_training_runs and plan.strikes(task) else 0,
                        revert_models=plan.monitor_reverts,
                        threshold_confidence=plan.threshold_confidence,
                        outlier_ratio=plan.outlier_ratio, progress=progress)


@contextlib.contextmanager
def _preparation_bar(enabled: bool) -> Iterator:
    """A rich bar per preparation stage (demonstrations, training runs, libraries) on stderr;
    yields the `prepare_task` progress hook."""
    from rich.console import Console
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

    with Progress(TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(),
                  TimeElapsedColumn(), console=Console(stderr=True), disable=not enabled) as bar:
        stages: dict[str, Any] = {}

        def hook(stage: str, done: int, total: int) -> None:
            if stage not in stages:
                stages[stage] = bar.add_task(stage, total=total)
            bar.update(stages[stage], completed=done, total=total)

        yield hook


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
        max_sequences_per_skill=8,
    )


def quick_plan(seed: int = 0, tasks: tuple[str, ...] | None = None) -> CampaignPlan:
    """Every cell of the paper's campaign with about a fifth of its trials."""
    plan = CampaignPlan(seed=seed).scaled(0.2, minimum=2)
    if tasks:
        plan = replace(plan, tasks=tuple(tasks))
    return plan


def summary_json(summary: dict) -> str:
    return json.dumps(summary, indent=1, default=str)
