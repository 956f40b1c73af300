"""`revertive demo`, `revertive reproduce`, `revertive report`."""

from __future__ import annotations

import time
from pathlib import Path
from typing import Annotated

import typer

from revertive.cli import app


def _print_summary(results: Path, as_json: bool, summary: dict) -> None:
    from revertive.experiments.reproduce import summary_json

    if as_json:
        typer.echo(summary_json(summary))
        return
    text = (results / "report.md").read_text()
    typer.echo(text.split("## Figures")[0].strip())
    typer.echo(f"\nreport: {results / 'report.html'}  (Markdown: {results / 'report.md'})")


@app.command()
def demo(
    out: Annotated[Path, typer.Option(help="Results directory (reused: resumable).")] = Path(
        "results/demo"
    ),
    seed: Annotated[int, typer.Option(help="Campaign seed.")] = 0,
    n_demos: Annotated[
        int, typer.Option(help="Demonstrations (and nominal training runs) per task.")
    ] = 6,
    workers: Annotated[int, typer.Option(help="Worker processes (0: all cores).")] = 0,
    as_json: Annotated[
        bool, typer.Option("--json", help="Print machine-readable results.")
    ] = False,
) -> None:
    """A small end-to-end run on the simulator: train, disturb, recover, report."""
    from revertive.experiments.reproduce import demo_plan, run_reproduction

    t0 = time.perf_counter()
    summary = run_reproduction(
        out,
        demo_plan(seed),
        n_demos=n_demos,
        n_workers=workers or None,
        progress=not as_json,
        command="revertive demo",
    )
    summary["wall_s"] = time.perf_counter() - t0
    _print_summary(out, as_json, summary)
    if not as_json:
        typer.echo(f"demo finished in {summary['wall_s']:.0f} s")


def _command_line(ctx: typer.Context, base: str, names: tuple[str, ...]) -> str:
    """`base` plus the options among `names` that were given (not left at their defaults)."""
    parts = [base]
    for name in names:
        source = ctx.get_parameter_source(name)  # (typer may bundle its own click: compare names)
        if source is None or source.name in ("DEFAULT", "DEFAULT_MAP"):
            continue
        value, flag = ctx.params[name], "--" + name.replace("_", "-")
        if isinstance(value, bool):
            parts.append(flag if value else "--no-" + flag[2:])
        else:
            parts.append(f"{flag} {value:g}" if isinstance(value, float) else f"{flag} {value}")
    return " ".join(parts)


@app.command()
def reproduce(
    ctx: typer.Context,
    out: Annotated[Path, typer.Option(help="Results directory (resumable).")] = Path(
        "results/reproduce"
    ),
    task: Annotated[
        list[str] | None, typer.Option("--task", help="Restrict to these tasks (repeatable).")
    ] = None,
    quick: Annotated[bool, typer.Option(help="About a fifth of the paper's trial counts.")] = False,
    seed: Annotated[int, typer.Option(help="Campaign seed.")] = 0,
    n_demos: Annotated[
        int, typer.Option(help="Demonstrations per task (the paper's 10-trial batches).")
    ] = 10,
    executor: Annotated[str, typer.Option(help="local (process pool) or ray.")] = "local",
    address: Annotated[
        str | None, typer.Option(help="Ray cluster address (with --executor ray).")
    ] = None,
    workers: Annotated[int, typer.Option(help="Local worker processes (0: all cores).")] = 0,
    monitor_reverts: Annotated[
        bool, typer.Option(help="Also introspect the revert motions (trains models of them).")
    ] = False,
    escalate_after: Annotated[
        int, typer.Option(help="Revert one chart step further per anomaly after this many in a "
                               "row in one node (0: never, the paper's behaviour).")
    ] = 2,
    threshold_confidence: Annotated[
        float, typer.Option(help="Thresholds from a tolerance bound of this confidence on the "
                                 "leave-one-out peaks (0: the point estimate).")
    ] = 0.95,
    outlier_ratio: Annotated[
        float, typer.Option(help="Leave out training executions whose held-out peak exceeds "
                                 "this multiple of the median (0: use all).")
    ] = 10.0,
    cv_folds: Annotated[
        int, typer.Option(help="Calibrate thresholds on this many folds of the training "
                               "executions (0: leave-one-out, the paper's).")
    ] = 5,
    coverage: Annotated[
        float, typer.Option(help="Leave executions starting outside their skill's training "
                                 "coverage (this many nearest-neighbour spacings) unmonitored "
                                 "(0: judge all).")
    ] = 3.0,
    strike_training: Annotated[
        bool, typer.Option(help="Also train on runs with a tool strike in every node.")
    ] = False,
    max_executions: Annotated[
        int, typer.Option(help="Train each skill on at most this many executions (0: all).")
    ] = 0,
    as_json: Annotated[
        bool, typer.Option("--json", help="Print machine-readable results.")
    ] = False,
) -> None:
    """The paper's full campaign (Table I): both tasks, all conditions, HMM and sHDP-HMM."""
    from dataclasses import replace

    from revertive.experiments.conditions import CampaignPlan
    from revertive.experiments.reproduce import quick_plan, run_reproduction

    plan = quick_plan(seed, tuple(task) if task else None) if quick else CampaignPlan(seed=seed)
    if task and not quick:
        plan = replace(plan, tasks=tuple(task))
    plan = replace(plan, monitor_reverts=monitor_reverts, escalate_after=escalate_after or None,
                   threshold_confidence=threshold_confidence or None,
                   outlier_ratio=outlier_ratio or None, cv_folds=cv_folds or None,
                   max_sequences_per_skill=max_executions or None, coverage=coverage or None,
                   strike_training_runs=strike_training)
    summary = run_reproduction(
        out,
        plan,
        n_demos=n_demos,
        executor=executor,
        n_workers=workers or None,
        address=address,
        progress=not as_json,
        command=_command_line(ctx, "revertive reproduce",
                              ("quick", "monitor_reverts", "escalate_after", "threshold_confidence",
                               "outlier_ratio", "cv_folds", "max_executions", "coverage",
                               "strike_training")),
    )
    _print_summary(out, as_json, summary)


@app.command()
def report(
    results: Annotated[Path, typer.Argument(help="A results directory written by demo/reproduce.")],
    as_json: Annotated[
        bool, typer.Option("--json", help="Print machine-readable results.")
    ] = False,
) -> None:
    """Re-score a results directory and rewrite its report."""
    from revertive.experiments.report import write_report

    if not (results / "trials").is_dir():
        typer.echo(f"error: {results} holds no trial records (no trials/ folder)", err=True)
        raise typer.Exit(code=1)
    summary = write_report(results)
    _print_summary(results, as_json, summary)
