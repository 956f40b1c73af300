"""Data commands: import, inspect, train, evaluate, monitor (argument parsing only)."""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Annotated

import typer

from revertive.cli import app
from revertive.exceptions import RevertiveError


def _fail(exc: BaseException) -> typer.Exit:
    typer.echo(f"error: {exc}", err=True)
    return typer.Exit(code=1)


@app.command("import")
def import_(
    source: Annotated[
        Path, typer.Argument(help="A .bag file, ROS 2 bag folder, .csv file, or a folder of them.")
    ],
    out: Annotated[Path, typer.Option("--out", help="Dataset folder (created if needed).")],
    mapping: Annotated[
        str | None,
        typer.Option(
            "--mapping",
            help="Mapping TOML file or shipped mapping "
            "name (e.g. baxter_tag_multimodal); needed for bags.",
        ),
    ] = None,
    stale: Annotated[
        str | None, typer.Option(help="Stale samples: keep | drop | interpolate.")
    ] = None,
    nan: Annotated[
        str | None, typer.Option(help="Non-finite values: error | drop | interpolate.")
    ] = None,
    duplicate_stamps: Annotated[
        str | None, typer.Option(help="keep_last | keep_first | error.")
    ] = None,
    non_monotonic: Annotated[
        str | None, typer.Option(help="Stamps going backwards: error | sort.")
    ] = None,
    unknown_label: Annotated[
        str | None, typer.Option(help="Skill values not in the mapping: error | keep.")
    ] = None,
    resample_hz: Annotated[
        float | None, typer.Option(help="Resample to this fixed rate (Hz).")
    ] = None,
    overwrite: Annotated[bool, typer.Option(help="Replace trials of the same name.")] = False,
    as_json: Annotated[
        bool, typer.Option("--json", help="Print the import reports as JSON.")
    ] = False,
) -> None:
    """Import recordings into a dataset; prints what was read, written, dropped and repaired."""
    from revertive.io import ImportPolicy, import_source, load_mapping

    try:
        m = load_mapping(mapping) if mapping is not None else None
        base = ImportPolicy.from_dict(m.policy, m.source) if m is not None else ImportPolicy()
        policy = base.updated(
            stale=stale,
            nan=nan,
            duplicate_stamps=duplicate_stamps,
            non_monotonic=non_monotonic,
            unknown_label=unknown_label,
            resample_hz=resample_hz,
        )
        results = import_source(source, out, m, policy, overwrite=overwrite)
    except (RevertiveError, OSError) as exc:
        raise _fail(exc) from None
    if as_json:
        typer.echo(json.dumps({name: rep.as_dict() for name, rep in results}, indent=1))
        return
    for name, rep in results:
        typer.echo(f"[{name}] {rep}")
    total = sum(rep.samples_written for _, rep in results)
    typer.echo(f"{len(results)} trials, {total} samples written to {out}")


@app.command()
def inspect(
    dataset: Annotated[Path, typer.Argument(help="Dataset folder.")],
    as_json: Annotated[bool, typer.Option("--json", help="Print the summary as JSON.")] = False,
) -> None:
    """Summarize a dataset: trials, skills, durations, rates, channel statistics."""
    from revertive.io import Dataset, format_summary, summarize

    try:
        summary = summarize(Dataset.open(dataset))
    except (RevertiveError, OSError) as exc:
        raise _fail(exc) from None
    typer.echo(json.dumps(summary, indent=1) if as_json else format_summary(summary))


def _params(items: list[str] | None, what: str) -> dict:
    """key=value pairs (values parsed as JSON when they can be, else kept as text)."""
    out = {}
    for item in items or []:
        key, sep, value = item.partition("=")
        if not sep or not key:
            raise typer.BadParameter(f"{what} {item!r} is not key=value")
        try:
            out[key] = json.loads(value)
        except json.JSONDecodeError:
            out[key] = value
    return out


@app.command()
def train(
    dataset: Annotated[Path, typer.Argument(help="Dataset folder.")],
    out: Annotated[Path, typer.Option("--out", help="Library folder to write.")],
    model: Annotated[str, typer.Option(help="Per-skill model: shdp | hmm.")] = "shdp",
    detector: Annotated[str, typer.Option(help="Detector: f2 | f1 | gradient | envelope.")] = "f2",
    target_false_alarm: Annotated[
        float, typer.Option(help="Target false-alarm rate per execution.")
    ] = 0.01,
    seed: Annotated[int, typer.Option(help="Random seed.")] = 0,
    trial: Annotated[
        list[str] | None, typer.Option(help="Train on these trials only (repeatable).")
    ] = None,
    nominal_only: Annotated[bool, typer.Option(help="Skip trials with anomaly labels.")] = True,
    model_param: Annotated[
        list[str] | None, typer.Option(help="Model hyperparameter key=value.")
    ] = None,
    detector_param: Annotated[
        list[str] | None, typer.Option(help="Detector parameter key=value.")
    ] = None,
    frame: Annotated[
        str, typer.Option(help="Position frame: world | goal (needs the executor's goal events).")
    ] = "world",
) -> None:
    """Train per-skill models with leave-one-out calibrated thresholds; save the library."""
    from revertive.introspection import SkillLibrary
    from revertive.io import Dataset

    try:
        ds = Dataset.open(dataset)
        chosen = list(trial) if trial else ds.names
        names = [n for n in chosen if not (nominal_only and ds.info(n).has_anomalies)]
        if len(names) < len(chosen):
            typer.echo(
                f"skipping {len(chosen) - len(names)} trials with anomaly labels "
                "(--no-nominal-only to keep them)"
            )
        library = SkillLibrary(
            model=model,
            detector=detector,
            target_false_alarm=target_false_alarm,
            random_state=seed,
            model_params=_params(model_param, "model parameter") or None,
            detector_params=_params(detector_param, "detector parameter") or None,
            frame=frame,
        )
        library.fit([ds.load(n) for n in names])  # Recordings carry the goals frame="goal" needs
        library.save(out)
    except (RevertiveError, OSError) as exc:
        raise _fail(exc) from None
    typer.echo(f"trained {len(library)} skills on {len(names)} trials -> {out}")
    for skill, cal in library.calibration_.items():
        typer.echo(
            f"  {skill:<20} executions {cal['n_sequences']:>3}  threshold "
            f"{cal['threshold']:.4g}  leave-one-out false alarms "
            f"{cal['loo_false_alarm_rate']:.3f}"
        )


@app.command()
def evaluate(
    library: Annotated[Path, typer.Argument(help="Library folder (from `revertive train`).")],
    dataset: Annotated[Path, typer.Argument(help="Dataset folder.")],
    trial: Annotated[
        list[str] | None, typer.Option(help="Evaluate on these trials only (repeatable).")
    ] = None,
    tolerance: Annotated[float, typer.Option(help="Detection window after an onset (s).")] = 1.0,
    debounce: Annotated[int, typer.Option(help="Consecutive samples over threshold to flag.")] = 1,
    as_json: Annotated[bool, typer.Option("--json", help="Print the result as JSON.")] = False,
) -> None:
    """False alarms on nominal trials and detection on labelled anomalous ones, per skill."""
    from revertive.introspection import SkillLibrary
    from revertive.introspection.evaluation import evaluate_library, format_evaluation
    from revertive.io import Dataset

    try:
        lib = SkillLibrary.load(library)
        result = evaluate_library(
            lib,
            Dataset.open(dataset),
            list(trial) if trial else None,
            tolerance=tolerance,
            debounce=debounce,
        )
    except (RevertiveError, OSError) as exc:
        raise _fail(exc) from None
    typer.echo(json.dumps(result, indent=1) if as_json else format_evaluation(result))


@app.command()
def crossval(
    dataset: Annotated[Path, typer.Argument(help="Dataset folder.")],
    model: Annotated[str, typer.Option(help="Per-skill model: shdp | hmm.")] = "shdp",
    detector: Annotated[str, typer.Option(help="Detector: f2 | f1 | gradient | envelope.")] = "f2",
    target_false_alarm: Annotated[
        float, typer.Option(help="Target false-alarm rate per execution.")
    ] = 0.01,
    seed: Annotated[int, typer.Option(help="Random seed.")] = 0,
    trial: Annotated[list[str] | None, typer.Option(help="Use these trials only.")] = None,
    model_param: Annotated[
        list[str] | None, typer.Option(help="Model hyperparameter key=value.")
    ] = None,
    as_json: Annotated[bool, typer.Option("--json", help="Print the result as JSON.")] = False,
) -> None:
    """Leave-one-out over trials: train on all but one, evaluate on it, for every trial."""
    from revertive.introspection.evaluation import format_evaluation, leave_one_out_evaluation
    from revertive.io import Dataset

    try:
        result = leave_one_out_evaluation(
            Dataset.open(dataset),
            list(trial) if trial else None,
            model=model,
            detector=detector,
            target_false_alarm=target_false_alarm,
            random_state=seed,
            model_params=_params(model_param, "model parameter") or None,
        )
    except (RevertiveError, OSError) as exc:
        raise _fail(exc) from None
    if as_json:
        typer.echo(json.dumps(result, indent=1))
        return
    for fold in result["folds"]:
        typer.echo(f"test {fold['test']} (trained on {', '.join(fold['train'])}):")
        typer.echo(format_evaluation(fold["result"]))
    o = result["overall"]
    rate = o["false_alarms_per_minute"]
    typer.echo(
        f"all folds: {o['n_false_alarms']} false alarms in {o['n_executions_with_false_alarm']}"
        f"/{o['n_nominal_executions']} nominal executions "
        f"({'-' if rate is None else f'{rate:.2f}'} per minute of nominal execution)"
    )


@app.command()
def monitor(
    library: Annotated[Path, typer.Argument(help="Library folder (from `revertive train`).")],
    udp: Annotated[
        int | None, typer.Option(help="Read datagrams on 127.0.0.1:PORT instead of stdin.")
    ] = None,
    idle_timeout: Annotated[
        float, typer.Option(help="With --udp: stop after this many idle s.")
    ] = 2.0,
    debounce: Annotated[int, typer.Option(help="Consecutive samples over threshold to flag.")] = 1,
    warmup: Annotated[int, typer.Option(help="Samples after a skill starts that never flag.")] = 0,
    on_error: Annotated[
        str, typer.Option(help="Bad input line: report (an error line) | raise.")
    ] = "report",
) -> None:
    """Stream samples (JSON lines: t, x or pose+wrench, skill) in, verdicts (JSON lines) out.

    Per-sample latency (p50, p99) is printed to stderr at the end.
    """
    from revertive.introspection import SkillLibrary
    from revertive.io.stream import StreamMonitor, udp_lines

    try:
        lib = SkillLibrary.load(library)
        stream = StreamMonitor(lib.monitor(debounce=debounce, warmup=warmup))
        stream.warm_up(lib.skills, lib.monitor())
        if udp is not None:
            lines = udp_lines(
                udp,
                idle_timeout=idle_timeout,
                ready=lambda addr: typer.echo(f"listening on udp {addr[0]}:{addr[1]}", err=True),
            )
        else:
            lines = sys.stdin
        stream.run_jsonl(lines, sys.stdout, on_error=on_error)
    except (RevertiveError, OSError) as exc:
        raise _fail(exc) from None
    s = stream.latency_summary()
    if s["n_samples"]:
        rate = s["samples_per_s"]
        typer.echo(
            f"{s['n_samples']} samples, {s['n_errors']} errors, latency p50 "
            f"{s['p50_ms']:.3f} ms, p99 {s['p99_ms']:.3f} ms, max {s['max_ms']:.3f} ms, "
            f"{'-' if rate is None else f'{rate:.0f}'} samples/s",
            err=True,
        )
    else:
        typer.echo("no samples received", err=True)
