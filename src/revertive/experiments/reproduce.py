"""The paper's whole reproduction, and the small demo, as library calls (the CLI only parses)."""

from __future__ import annotations

import contextlib
import json
import platform
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from revertive._persist import read_versioned_json
from revertive.exceptions import ValidationError
from revertive.experiments.campaign import run_campaign, write_json_atomic
from revertive.experiments.conditions import CampaignPlan, demo_plan, quick_plan
from revertive.experiments.pipeline import PreparedTask, prepare_task
from revertive.experiments.report import write_report
from revertive.experiments.trial import simulated_trial

__all__ = ["claim_results_dir", "demo_plan", "provenance", "quick_plan", "run_reproduction",
           "summary_json"]


#: Format of a results directory's configuration record.
CONFIG_FORMAT, CONFIG_VERSION = "revertive.CampaignConfig", 1


def provenance(command: str, plan: CampaignPlan) -> dict:
    """What made a results directory: command, configuration (and its hash), versions, commit."""
    import mujoco
    import numpy

    import revertive

    try:
        commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True,
                                text=True, cwd=Path(__file__).parent, timeout=5).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        commit = ""
    config = {k: v for k, v in plan.to_dict().items() if k != "trials"}
    return {
        "command": command, **config, "config_hash": plan.config_hash(),
        "revertive": revertive.__version__, "commit": commit or "unknown",
        "python": sys.version.split()[0], "numpy": numpy.__version__, "mujoco": mujoco.__version__,
        "platform": platform.platform(),
    }


def claim_results_dir(out: Path, plan: CampaignPlan) -> None:
    """Record `plan` in `out/config.json`, or refuse if `out` holds another configuration's run.

    The error names every differing field, so resuming with another seed (say) cannot mix two
    campaigns' trials in one directory.
    """
    path = out / "config.json"
    if path.is_file():
        d = read_versioned_json(path.read_text(), str(path), CONFIG_FORMAT, CONFIG_VERSION,
                                "a campaign configuration")
        if d.get("hash") != plan.config_hash():
            diff = "; ".join(plan.differences(d.get("config", {}))) or "(same fields, other hash)"
            raise ValidationError(
                f"{out} holds a campaign of another configuration (hash {d.get('hash')}, this one "
                f"{plan.config_hash()}); differing fields, recorded -> requested: {diff}. "
                "Resume with the recorded options or choose another results directory."
            )
        return
    if (out / "trials").is_dir() and any((out / "trials").glob("*.json")):
        raise ValidationError(f"{out} holds trial records but no config.json (a campaign of an "
                              "older revertive): choose another results directory")
    write_json_atomic(path, {"format": CONFIG_FORMAT, "version": CONFIG_VERSION,
                             "hash": plan.config_hash(), "config": plan.to_dict()})


def run_reproduction(
    out_dir: str | Path,
    plan: CampaignPlan,
    *,
    executor: str = "local",
    n_workers: int | None = None,
    address: str | None = None,
    progress: bool = True,
    command: str = "revertive reproduce",
) -> dict:
    """Prepare every task of `plan` (cached under `out_dir/artefacts`), run its trials, report.

    Resumable: artefacts and finished trial records already in `out_dir` are reused, and only
    under the configuration that made them (`claim_results_dir`).
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    claim_results_dir(out, plan)
    prov = provenance(command, plan)
    write_json_atomic(out / "campaign.json", prov)
    n_demos = plan.n_demos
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
                        revert_models=plan.monitor_reverts, revert_frame=plan.revert_frame,
                        threshold_confidence=plan.threshold_confidence,
                        outlier_ratio=plan.outlier_ratio, regime=plan.regime, wrench=plan.wrench,
                        progress=progress)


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


def summary_json(summary: dict) -> str:
    return json.dumps(summary, indent=1, default=str)
