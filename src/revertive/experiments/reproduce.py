"""The paper's whole reproduction, and the small demo, as library calls (the CLI only parses)."""

from __future__ import annotations

import contextlib
import json
import platform
import sys
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from revertive._persist import read_versioned_json
from revertive.exceptions import ValidationError
from revertive.experiments.campaign import run_campaign, write_json_atomic
from revertive.experiments.conditions import CampaignPlan, demo_plan, quick_plan
from revertive.experiments.pipeline import PreparedTask, prepare_task
from revertive.experiments.provenance import (
    CODE_FORMAT,
    CODE_VERSION,
    RUNTIME_CODE_KEY,
    code_differences,
    code_identity,
    describe_code,
    read_code_history,
)
from revertive.experiments.report import write_report
from revertive.experiments.trial import simulated_trial

__all__ = ["claim_results_dir", "demo_plan", "provenance", "quick_plan", "run_reproduction",
           "summary_json"]


#: Format of a results directory's configuration record.
CONFIG_FORMAT, CONFIG_VERSION = "revertive.CampaignConfig", 1


def provenance(command: str, plan: CampaignPlan, code: dict | None = None,
               history: list[dict] | None = None) -> dict:
    """What made a results directory: command, configuration (and its hash), versions, and the
    code (`code_identity`; with `history` from `claim_results_dir`, every code that wrote to it)."""
    import mujoco
    import numpy

    code = code_identity() if code is None else code
    config = {k: v for k, v in plan.to_dict().items() if k != "trials"}
    out = {
        "command": command, **config, "config_hash": plan.config_hash(),
        "revertive": code.get("revertive"), "commit": (code.get("commit") or "unknown")[:7],
        "dirty": "unknown" if code.get("dirty") is None else code["dirty"],
        "source_hash": code.get("source_hash"),
        "python": sys.version.split()[0], "numpy": numpy.__version__, "mujoco": mujoco.__version__,
        "platform": platform.platform(),
    }
    if history and len(history) > 1:
        out["mixed_code"] = "; ".join(f"{describe_code(h)} from record {h.get('records_before')}"
                                      for h in history)
    return out


#: A results directory's record of the code that wrote to it (`revertive.experiments.provenance`).
CODE_FILE = "code.json"


def claim_results_dir(out: Path, plan: CampaignPlan, *, code: dict | None = None,
                      allow_code_change: bool = False) -> list[dict]:
    """Record `plan` in `out/config.json` and the code (`code_identity()` unless `code` is given)
    in `out/code.json`, or refuse if `out` holds another configuration's or other code's run.

    The errors name every differing field, so resuming with another seed (say), or after the
    sources changed, cannot mix two campaigns' trials in one directory. `allow_code_change`
    resumes under other code anyway and appends it to `code.json`. Returns the codes that wrote
    to `out`, oldest first.
    """
    path = out / "config.json"
    configured = path.is_file()
    if configured:
        d = read_versioned_json(path.read_text(), str(path), CONFIG_FORMAT, CONFIG_VERSION,
                                "a campaign configuration")
        if d.get("hash") != plan.config_hash():
            diff = "; ".join(plan.differences(d.get("config", {}))) or "(same fields, other hash)"
            raise ValidationError(
                f"{out} holds a campaign of another configuration (hash {d.get('hash')}, this one "
                f"{plan.config_hash()}); differing fields, recorded -> requested: {diff}. "
                "Resume with the recorded options or choose another results directory."
            )
    elif (out / "trials").is_dir() and any((out / "trials").glob("*.json")):
        raise ValidationError(f"{out} holds trial records but no config.json (a campaign of an "
                              "older revertive): choose another results directory")
    history = _claim_code(out, code_identity() if code is None else code, configured,
                          allow_code_change)
    if not configured:
        write_json_atomic(path, {"format": CONFIG_FORMAT, "version": CONFIG_VERSION,
                                 "hash": plan.config_hash(), "config": plan.to_dict()})
    return history


def _claim_code(out: Path, code: dict, configured: bool, allow_change: bool) -> list[dict]:
    """The code history of `out` with `code` appended when it differs from the last (see
    `claim_results_dir`); a directory configured before code was recorded has unknown code."""
    path = out / CODE_FILE
    if path.is_file():
        history = read_code_history(path)
    else:
        history = [{"source_hash": None, "records_before": 0}] if configured else []
    last = history[-1] if history else None
    diff = code_differences(last, code) if history else []
    if history and not diff:
        return history
    if diff and not allow_change:
        raise ValidationError(
            f"{out} holds a campaign made by other code: recorded {describe_code(last)}; "
            f"running {describe_code(code)}; differing, recorded -> running: {'; '.join(diff)}. "
            "Resume under the recorded code, choose another results directory (--out), or "
            f"pass --allow-code-change (allow_code_change=True) to go on and record the mix in "
            f"{path}."
        )
    trials = out / "trials"
    n_records = len(list(trials.glob("*.json"))) if trials.is_dir() else 0
    history = [*history, {**code, "records_before": n_records,
                          **({"allowed_change": diff} if diff else {})}]
    write_json_atomic(path, {"format": CODE_FORMAT, "version": CODE_VERSION, "code": history})
    return history


def run_reproduction(
    out_dir: str | Path,
    plan: CampaignPlan,
    *,
    executor: str = "local",
    n_workers: int | None = None,
    address: str | None = None,
    progress: bool = True,
    command: str = "revertive reproduce",
    allow_code_change: bool = False,
) -> dict:
    """Prepare every task of `plan` (cached under `out_dir/artefacts`), run its trials, report.

    Resumable: artefacts and finished trial records already in `out_dir` are reused, and only
    under the configuration and the code that made them (`claim_results_dir`; with
    `allow_code_change`, under other code too, recorded in `code.json`).
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    code = code_identity()
    history = claim_results_dir(out, plan, code=code, allow_code_change=allow_code_change)
    prov = provenance(command, plan, code, history)
    write_json_atomic(out / "campaign.json", prov)
    n_demos = plan.n_demos
    prepared = {}
    with _preparation_bar(progress) as bar:
        for task in plan.tasks:
            prepared[task] = _prepare(task, out, plan, n_demos, n_workers, bar).to_dict()
    specs = [s for s in plan.specs() if s.task in prepared]
    prog = run_campaign(specs, simulated_trial, out, context={"prepared": prepared},
                        executor=executor, n_workers=n_workers, address=address, progress=progress,
                        runtime_extra={RUNTIME_CODE_KEY: code["source_hash"]})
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
                        revert_tare=plan.revert_tare, revert_allowance=plan.revert_allowance,
                        revert_position_floor=plan.revert_position_floor,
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
