"""`revertive demo`, `revertive reproduce`, `revertive report`.

The campaign options of `demo` and `reproduce` are built from the fields of `CampaignPlan` (their
help text and flag from the fields' metadata, their defaults from the command's base plan), so the
CLI has no copy of a default.
"""

from __future__ import annotations

import dataclasses
import functools
import inspect
import time
import types
import typing
from collections.abc import Callable
from pathlib import Path
from typing import Annotated

import typer

from revertive.cli import app
from revertive.experiments.conditions import CampaignPlan, demo_plan, quick_plan


def _print_summary(results: Path, as_json: bool, summary: dict) -> None:
    from revertive.experiments.reproduce import summary_json

    if as_json:
        typer.echo(summary_json(summary))
        return
    text = (results / "report.md").read_text()
    typer.echo(text.split("## Figures")[0].strip())
    typer.echo(f"\nreport: {results / 'report.html'}  (Markdown: {results / 'report.md'})")


def _plan_fields() -> list[dataclasses.Field]:
    return [f for f in dataclasses.fields(CampaignPlan) if "help" in f.metadata]


def _base_type(f: dataclasses.Field) -> type:
    """The field's type without None: int, float, bool, str or tuple."""
    hint = typing.get_type_hints(CampaignPlan)[f.name]
    if isinstance(hint, types.UnionType) or typing.get_origin(hint) is typing.Union:
        hint = next(a for a in typing.get_args(hint) if a is not type(None))
    return tuple if typing.get_origin(hint) is tuple else hint


def _flag(f: dataclasses.Field) -> str:
    """The field's command-line option: its metadata's "flag", else --field-name."""
    return f.metadata.get("flag") or "--" + f.name.replace("_", "-")


def _option(f: dataclasses.Field, base: CampaignPlan) -> inspect.Parameter:
    kind, value = _base_type(f), getattr(base, f.name)
    flag = _flag(f)
    names, help = (flag, *f.metadata.get("aliases", ())), f.metadata["help"]
    if kind is bool:
        opt, annotation = typer.Option(f"{flag}/--no-{flag[2:]}", help=help), bool
    elif kind is tuple:
        opt, annotation, value = typer.Option(*names, help=help), str, ",".join(value)
    else:
        if value is None:
            value = 0  # zero_is_none fields: 0 stands for None on the command line
        opt, annotation = typer.Option(*names, help=help), kind
    return inspect.Parameter(f.name, inspect.Parameter.KEYWORD_ONLY, default=value,
                             annotation=Annotated[annotation, opt])


def _to_plan_value(f: dataclasses.Field, value):
    if _base_type(f) is tuple:
        return tuple(v.strip() for v in str(value).split(",") if v.strip())
    if f.metadata.get("zero_is_none") and value == 0:
        return None
    return value


def plan_options(base: Callable[[], CampaignPlan]) -> Callable:
    """Give a command one option per `CampaignPlan` field, defaulting to `base()`'s values.

    The command receives `plan_config` (field -> value, as the plan takes it) and `given` (the
    names of the options given on the command line) instead of the options.
    """
    plan_fields = _plan_fields()
    names = [f.name for f in plan_fields]

    def decorate(fn: Callable) -> Callable:
        sig = inspect.signature(fn, eval_str=True)
        own = [p for p in sig.parameters.values() if p.name not in ("plan_config", "given")]
        extra = [_option(f, base()) for f in plan_fields]

        @functools.wraps(fn)
        def wrapper(*args, **kwargs):
            # typer may hand over its bundled click's context, not a `typer.Context` instance
            ctx = next((a for a in [*args, *kwargs.values()]
                        if hasattr(a, "get_parameter_source")), None)
            config = {f.name: _to_plan_value(f, kwargs.pop(f.name)) for f in plan_fields}
            given = tuple(n for n in names if ctx is not None and _given(ctx, n))
            _check_needs_monitor_reverts(plan_fields, config, given)
            return fn(*args, plan_config=config, given=given, **kwargs)

        params = [*own, *extra]
        wrapper.__signature__ = sig.replace(parameters=params)
        wrapper.__annotations__ = {p.name: p.annotation for p in params}
        return wrapper

    return decorate


def _check_needs_monitor_reverts(plan_fields: list[dataclasses.Field], config: dict,
                                 given: tuple[str, ...]) -> None:
    """Options of the revert motions' monitors change nothing without --monitor-reverts: say so."""
    if config.get("monitor_reverts"):
        if ("revert_warmup_factor" in given and config.get("revert_warmup_factor") is not None
                and config.get("revert_warmup") is None):
            typer.echo("error: --revert-warmup-factor applies during the reverts' warmup: it "
                       "needs a --revert-warmup above 0", err=True)
            raise typer.Exit(code=2)
        if ("still_for" in given and config.get("still_for") is not None
                and config.get("still_speed") is None):
            typer.echo("error: --still-for prolongs the still check: it needs a --still-speed "
                       "above 0", err=True)
            raise typer.Exit(code=2)
        return
    idle = [_flag(f) for f in plan_fields
            if f.name in given and f.metadata.get("needs_monitor_reverts")]
    if idle:
        many = len(idle) > 1
        typer.echo(f"error: {', '.join(idle)} {'apply' if many else 'applies'} to the revert "
                   f"motions' monitors: {'they need' if many else 'it needs'} --monitor-reverts",
                   err=True)
        raise typer.Exit(code=2)


def _given(ctx: typer.Context, name: str) -> bool:
    source = ctx.get_parameter_source(name)  # (typer may bundle its own click: compare names)
    return source is not None and source.name not in ("DEFAULT", "DEFAULT_MAP")


def _command_line(ctx: typer.Context, base: str, names: tuple[str, ...]) -> str:
    """`base` plus the options among `names` that were given (not left at their defaults)."""
    flags = {f.name: f.metadata.get("flag") for f in _plan_fields()}
    parts = [base]
    for name in names:
        if not _given(ctx, name):
            continue
        value, flag = ctx.params[name], flags.get(name) or "--" + name.replace("_", "-")
        if isinstance(value, bool):
            parts.append(flag if value else "--no-" + flag[2:])
        else:
            parts.append(f"{flag} {value:g}" if isinstance(value, float) else f"{flag} {value}")
    return " ".join(parts)


def _make_plan(base: CampaignPlan, config: dict) -> CampaignPlan:
    from revertive.exceptions import ValidationError

    try:
        return dataclasses.replace(base, **config)
    except ValidationError as exc:
        typer.echo(f"error: {exc}", err=True)
        raise typer.Exit(code=2) from None


@app.command()
@plan_options(demo_plan)
def demo(
    ctx: typer.Context,
    plan_config: dict,
    given: tuple[str, ...],
    out: Annotated[Path, typer.Option(help="Results directory (reused: resumable).")] = Path(
        "results/demo"
    ),
    workers: Annotated[int, typer.Option(help="Worker processes (0: all cores).")] = 0,
    as_json: Annotated[
        bool, typer.Option("--json", help="Print machine-readable results.")
    ] = False,
    allow_code_change: Annotated[bool, typer.Option(
        "--allow-code-change",
        help="Resume a results directory made by other code (sources or library versions) "
             "anyway; the mix is recorded in its code.json.")] = False,
) -> None:
    """A small end-to-end run on the simulator: train, disturb, recover, report."""
    t0 = time.perf_counter()
    plan = _make_plan(demo_plan(), plan_config)
    summary = _run(out, plan, workers=workers, as_json=as_json,
                   command=_command_line(ctx, "revertive demo", given),
                   allow_code_change=allow_code_change)
    summary["wall_s"] = time.perf_counter() - t0
    _print_summary(out, as_json, summary)
    if not as_json:
        typer.echo(f"demo finished in {summary['wall_s']:.0f} s")


def _run(out: Path, plan: CampaignPlan, *, workers: int, as_json: bool, command: str,
         executor: str = "local", address: str | None = None,
         allow_code_change: bool = False) -> dict:
    from revertive.exceptions import FileFormatError, ValidationError
    from revertive.experiments.reproduce import run_reproduction

    try:
        return run_reproduction(out, plan, executor=executor, n_workers=workers or None,
                                address=address, progress=not as_json, command=command,
                                allow_code_change=allow_code_change)
    except (ValidationError, FileFormatError) as exc:  # (a damaged config.json or code.json)
        typer.echo(f"error: {exc}", err=True)
        raise typer.Exit(code=2) from None


@app.command()
@plan_options(CampaignPlan)
def reproduce(
    ctx: typer.Context,
    plan_config: dict,
    given: tuple[str, ...],
    out: Annotated[Path, typer.Option(help="Results directory (resumable).")] = Path(
        "results/reproduce"
    ),
    quick: Annotated[bool, typer.Option(help="About a fifth of the paper's trial counts.")] = False,
    executor: Annotated[str, typer.Option(help="local (process pool) or ray.")] = "local",
    address: Annotated[
        str | None, typer.Option(help="Ray cluster address (with --executor ray).")
    ] = None,
    workers: Annotated[int, typer.Option(help="Local worker processes (0: all cores).")] = 0,
    as_json: Annotated[
        bool, typer.Option("--json", help="Print machine-readable results.")
    ] = False,
    allow_code_change: Annotated[bool, typer.Option(
        "--allow-code-change",
        help="Resume a results directory made by other code (sources or library versions) "
             "anyway; the mix is recorded in its code.json.")] = False,
) -> None:
    """The paper's full campaign (Table I, Table II): both tasks, all conditions, every model."""
    base = quick_plan() if quick else CampaignPlan()
    plan = _make_plan(base, plan_config)
    command = _command_line(ctx, "revertive reproduce" + (" --quick" if quick else ""), given)
    summary = _run(out, plan, workers=workers, as_json=as_json, command=command,
                   executor=executor, address=address, allow_code_change=allow_code_change)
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
