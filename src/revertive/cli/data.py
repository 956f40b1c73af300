"""Data commands: import, inspect, train, evaluate, monitor (argument parsing only)."""

from __future__ import annotations

import contextlib
import json
import math
import sys
from pathlib import Path
from typing import Annotated

import typer

from revertive.cli import app
from revertive.cli._options import (
    DetectorKind,
    DuplicateStamps,
    FrameKind,
    ModelKind,
    NonFinite,
    NonMonotonic,
    PresetName,
    Stale,
    UnknownLabel,
    progress_bar,
    value,
)
from revertive.exceptions import RevertiveError, ValidationError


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
        Stale | None, typer.Option(help="Stale samples (default: the mapping's, else keep).")
    ] = None,
    nan: Annotated[
        NonFinite | None,
        typer.Option(help="Non-finite values (default: the mapping's, else error)."),
    ] = None,
    duplicate_stamps: Annotated[
        DuplicateStamps | None,
        typer.Option(help="Repeated stamps (default: the mapping's, else keep_last)."),
    ] = None,
    non_monotonic: Annotated[
        NonMonotonic | None,
        typer.Option(help="Stamps going backwards (default: the mapping's, else error)."),
    ] = None,
    unknown_label: Annotated[
        UnknownLabel | None,
        typer.Option(help="Skill values not in the mapping (default: the mapping's, else error)."),
    ] = None,
    resample_hz: Annotated[
        float | None, typer.Option(help="Resample to this fixed rate (Hz).")
    ] = None,
    overwrite: Annotated[bool, typer.Option(help="Replace trials of the same name.")] = False,
    skip_existing: Annotated[
        bool, typer.Option(help="Import only files whose trial the dataset does not have yet.")
    ] = False,
    as_json: Annotated[
        bool, typer.Option("--json", help="Print the import reports as JSON.")
    ] = False,
) -> None:
    """Import recordings into a dataset; prints what was read, written, dropped and repaired."""
    from revertive.io import ImportPolicy, find_sources, import_source, load_mapping

    if overwrite and skip_existing:
        raise _fail(ValueError("--overwrite and --skip-existing exclude each other"))
    try:
        m = load_mapping(mapping) if mapping is not None else None
        base = ImportPolicy.from_dict(m.policy, m.source) if m is not None else ImportPolicy()
        policy = base.updated(
            stale=value(stale),
            nan=value(nan),
            duplicate_stamps=value(duplicate_stamps),
            non_monotonic=value(non_monotonic),
            unknown_label=value(unknown_label),
            resample_hz=resample_hz,
        )
        existing = "overwrite" if overwrite else ("skip" if skip_existing else "error")
        with progress_bar("reading", len(find_sources(source))) as advance:
            results = import_source(source, out, m, policy, existing=existing,
                                    progress=lambda p: advance(p.name))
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
        key, sep, val = item.partition("=")
        if not sep or not key:
            raise typer.BadParameter(f"{what} {item!r} is not key=value")
        try:
            out[key] = json.loads(val)
        except json.JSONDecodeError:
            out[key] = val
    return out


def _library_params(preset: PresetName, **given) -> dict:
    from revertive.introspection.presets import get_preset

    monitor = {k: given.pop(k) for k in ("debounce", "warmup") if given.get(k) is not None}
    params = get_preset(value(preset)).library_params(**given)
    params["monitor_params"] = {**(params["monitor_params"] or {}), **monitor} or None
    return params


_PRESET_HELP = "Settings to start from (`revertive presets` lists them); options given override."


@app.command()
def train(
    dataset: Annotated[Path, typer.Argument(help="Dataset folder.")],
    out: Annotated[Path, typer.Option("--out", help="Library folder to write.")],
    preset: Annotated[PresetName, typer.Option(help=_PRESET_HELP)] = PresetName.real_robot,
    model: Annotated[ModelKind | None, typer.Option(help="Per-skill model (default: the preset's).")] = None,
    detector: Annotated[DetectorKind | None, typer.Option(help="Detector (default: the preset's).")] = None,
    target_false_alarm: Annotated[
        float | None, typer.Option(help="Target false-alarm rate per execution (default: the preset's).")
    ] = None,
    seed: Annotated[int, typer.Option(help="Random seed.")] = 0,
    trial: Annotated[
        list[str] | None, typer.Option(help="Train on these trials only (repeatable).")
    ] = None,
    nominal_only: Annotated[bool, typer.Option(help="Skip trials with anomaly labels.")] = True,
    model_param: Annotated[
        list[str] | None, typer.Option(help="Model hyperparameter key=value (over the preset's).")
    ] = None,
    detector_param: Annotated[
        list[str] | None, typer.Option(help="Detector parameter key=value (over the preset's).")
    ] = None,
    frame: Annotated[
        FrameKind | None,
        typer.Option(help="Position frame; goal needs the executor's goal events (default: the preset's)."),
    ] = None,
    revert_frame: Annotated[
        FrameKind | None,
        typer.Option(help="Position frame of the revert motions (skills named revert:...); path: "
                          "progress from each revert's start to its goal (default: --frame)."),
    ] = None,
    cv_folds: Annotated[
        int | None, typer.Option(help="Calibration folds (default: the preset's; 0: leave-one-out).")
    ] = None,
    threshold_confidence: Annotated[
        float | None, typer.Option(help="Tolerance-bound confidence of the thresholds.")
    ] = None,
    tare_samples: Annotated[
        int | None,
        typer.Option(help="Tare the wrench on each execution's first N samples (default: the "
                          "preset's; 0: no tare)."),
    ] = None,
    revert_tare: Annotated[
        int | None,
        typer.Option(help="Tare the wrench of the revert motions (skills named revert:...) on "
                          "each one's first N samples (default: --tare-samples; 0: no tare)."),
    ] = None,
    revert_allowance: Annotated[
        int | None,
        typer.Option(help="Start-wrench allowance of the revert motions (skills named "
                          "revert:...): each one's wrench deviation from its skill's median "
                          "training wrench shrunk by the deviation of its first N samples "
                          "(default and 0: none)."),
    ] = None,
    revert_position_floor: Annotated[
        float | None,
        typer.Option(help="Noise floor (m, a standard deviation) of the revert motions' position "
                          "channels (skills named revert:...): their models never believe a path "
                          "tighter than this (default, with revert motions in the trials: 0.002, "
                          "as validated in the simulated campaigns; 0: none)."),
    ] = None,
    debounce: Annotated[
        int | None, typer.Option(help="Monitors' debounce, recorded in the library (default: the preset's).")
    ] = None,
    warmup: Annotated[
        int | None, typer.Option(help="Monitors' warmup, recorded in the library (default: the preset's).")
    ] = None,
    revert_warmup: Annotated[
        int | None,
        typer.Option(help="Monitors' warmup of the revert motions (skills named revert:...) in "
                          "samples, recorded in the library (default, with revert motions in the "
                          "trials: 0.7 s at their sample rate, as validated in the simulated "
                          "campaigns; 0: the nodes' warmup)."),
    ] = None,
    revert_warmup_factor: Annotated[
        float | None,
        typer.Option(help="During a revert warmup, flag the crossings of this many times the "
                          "threshold, recorded in the library (default 10 with a revert warmup; "
                          "0: none)."),
    ] = None,
    n_jobs: Annotated[int, typer.Option(help="Processes for the calibration refits.")] = 1,
) -> None:
    """Train per-skill models with cross-validated thresholds; save the library.

    With revert motions in the trials, the library takes the revert position floor, and its
    monitors the revert warmup and factor, validated in the simulated campaigns
    (docs/introspection.md, "Revert motions") unless told otherwise."""
    from revertive.events import REVERT_PREFIX
    from revertive.introspection import SkillLibrary
    from revertive.introspection.presets import REVERT_POSITION_FLOOR, revert_noise_floor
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
        params = _library_params(
            preset, model=value(model), detector=value(detector),
            target_false_alarm=target_false_alarm, frame=value(frame),
            cv_folds=cv_folds, threshold_confidence=threshold_confidence,
            tare_samples=tare_samples, debounce=debounce, warmup=warmup,
            model_params=_params(model_param, "model parameter"),
            detector_params=_params(detector_param, "detector parameter"),
        )
        for key in ("cv_folds", "tare_samples"):  # 0: leave-one-out, no tare
            if params[key] == 0:
                params[key] = None
        if revert_frame is not None:
            params["skill_frames"] = {REVERT_PREFIX: value(revert_frame)}
        if revert_tare is not None:
            if revert_tare < 0:
                raise ValidationError(f"--revert-tare must be >= 0 (0: no tare), got {revert_tare}")
            params["skill_tare_samples"] = {REVERT_PREFIX: revert_tare or None}
        if revert_allowance is not None:
            if revert_allowance < 0:
                raise ValidationError(f"--revert-allowance must be >= 0 (0: none), got "
                                      f"{revert_allowance}")
            params["skill_wrench_allowance"] = {REVERT_PREFIX: revert_allowance or None}
        if revert_position_floor is not None and not (math.isfinite(revert_position_floor)
                                                      and revert_position_floor >= 0):
            raise ValidationError(f"--revert-position-floor must be a finite number >= 0 (0: "
                                  f"none), got {revert_position_floor:g}")
        recordings = [ds.load(n) for n in names]  # Recordings carry the goals frame="goal" needs
        skills = ds.skills(names)
        if not any(s.startswith(REVERT_PREFIX) for s in skills):
            _no_revert_motions(skills, len(chosen) - len(names), revert_frame=revert_frame,
                               revert_tare=revert_tare, revert_allowance=revert_allowance,
                               revert_position_floor=revert_position_floor,
                               revert_warmup=revert_warmup,
                               revert_warmup_factor=revert_warmup_factor)
        elif recordings:
            params["monitor_params"] = {**(params["monitor_params"] or {}), **_revert_monitoring(
                recordings, revert_warmup, revert_warmup_factor)} or None
            params["skill_noise_floor"] = revert_noise_floor(
                REVERT_POSITION_FLOOR if revert_position_floor is None else revert_position_floor)
        library = SkillLibrary(**params, random_state=seed, n_jobs=n_jobs)
        with progress_bar("training", len(skills)) as advance:
            library.fit(recordings, trial_names=names, dataset=str(dataset), progress=advance)
        library.save(out)
    except (RevertiveError, OSError) as exc:
        raise _fail(exc) from None
    typer.echo(f"trained {len(library)} skills on {len(names)} trials (preset {value(preset)}) -> {out}")
    reverts = (library.monitor_params or {}).get("skill_warmup", {}).get(REVERT_PREFIX)
    floor = (library.skill_noise_floor or {}).get(REVERT_PREFIX)
    if reverts or floor:
        factor, rate = (library.monitor_params or {}).get("warmup_factor"), library.sample_rate_hz
        said = ([f"warmup {reverts} samples"
                 + (f" ({reverts / rate:.2f} s at {rate:.4g} Hz)" if rate else "")
                 + (f", flagging {factor:g} x the threshold in it" if factor else "")]
                if reverts else [])
        said += [f"position noise floor {floor[0] * 1000:g} mm"] if floor else []
        typer.echo(f"  revert motions: {'; '.join(said)}")
    for skill, cal in library.calibration_.items():
        fa = "-" if cal["warnings"] and "by construction" in cal["warnings"][0] else \
            f"{cal['loo_false_alarm_rate']:.3f}"
        typer.echo(
            f"  {skill:<20} executions {cal['n_sequences']:>3}  folds {cal['n_folds']:>3}  "
            f"threshold {cal['threshold']:.4g}  held-out false alarms {fa}"
        )


def _no_revert_motions(skills: list[str], n_skipped: int, **given) -> None:
    """For trials without revert motions, `revertive train`'s revert options set (not None, not
    0) are an error naming them (`n_skipped`: trials left out for their anomaly labels)."""
    from revertive.events import REVERT_PREFIX

    on = [f"--{k.replace('_', '-')}" for k, v in given.items() if v]
    if not skills or not on:
        return
    skipped = (f"; {n_skipped} trials with anomaly labels were skipped (--no-nominal-only "
               "keeps them)" if n_skipped else "")
    raise ValidationError(f"{', '.join(on)} appl{'ies' if len(on) == 1 else 'y'} to revert "
                          f"motions (skills named "
                          f"{REVERT_PREFIX}...), and the trials have none; their skills: "
                          f"{skills}{skipped}")


def _revert_monitoring(recordings: list, warmup: int | None, factor: float | None) -> dict:
    """The monitor parameters `revertive train` records for the revert motions of
    `recordings`: the validated ones where not given."""
    from revertive.introspection.presets import (
        REVERT_WARMUP_FACTOR,
        revert_monitor_params,
        revert_warmup_samples,
    )
    from revertive.recording import median_sample_rate

    if warmup is not None and warmup < 0:
        raise ValidationError(f"--revert-warmup must be >= 0 (0: the nodes' warmup), got {warmup}")
    if factor is not None and factor != 0 and not factor > 1:  # (NaN too)
        raise ValidationError(f"--revert-warmup-factor must be > 1 (0: none), got {factor:g}")
    if warmup is None:
        rate = median_sample_rate(recordings)
        if rate is None:
            raise ValidationError("the trials have no sample rate (fewer than 2 samples each): "
                                  "give --revert-warmup in samples")
        warmup = revert_warmup_samples(rate)
    if warmup == 0 and factor:
        raise ValidationError("--revert-warmup-factor needs a revert warmup (--revert-warmup > 0)")
    if factor is None:
        factor = REVERT_WARMUP_FACTOR if warmup else None
    return revert_monitor_params(warmup, factor or None)


def _check_against_training(lib, ds, names: list[str]) -> None:
    """Warn (stderr) about trials the library was trained on and trials at another rate."""
    rate = lib.sample_rate_hz
    shared, off_rate = [], []
    for name in names:
        rec = ds.load(name)
        if lib.trained_on(rec):
            shared.append(name)
        r = rec.sample_rate()
        if rate is not None and r is not None and abs(r - rate) > 0.05 * rate:
            off_rate.append(f"{name} ({r:.4g} Hz)")
    if shared:
        typer.echo(f"warning: the library was trained on trials {shared}: their false alarms "
                   "are in-sample, not an estimate for new recordings", err=True)
    if off_rate:
        typer.echo(f"warning: the library was trained at {rate:.4g} Hz; trials "
                   f"{', '.join(off_rate)} are at another rate (resample them on import)",
                   err=True)


@app.command()
def evaluate(
    library: Annotated[Path, typer.Argument(help="Library folder (from `revertive train`).")],
    dataset: Annotated[Path, typer.Argument(help="Dataset folder.")],
    trial: Annotated[
        list[str] | None, typer.Option(help="Evaluate on these trials only (repeatable).")
    ] = None,
    tolerance: Annotated[float, typer.Option(help="Detection window after an onset (s).")] = 1.0,
    debounce: Annotated[
        int | None,
        typer.Option(help="Consecutive samples over threshold to flag (default: the library's).")
    ] = None,
    warmup: Annotated[
        int | None, typer.Option(help="Samples after a skill starts that never flag (default: the library's).")
    ] = None,
    as_json: Annotated[bool, typer.Option("--json", help="Print the result as JSON.")] = False,
    html: Annotated[
        Path | None, typer.Option(help="Also write an HTML report here (tables and the curves "
                                       "of every execution; PNGs in <name>_figures/).")
    ] = None,
) -> None:
    """False alarms on nominal trials; detections, misses and delays on labelled ones, per skill."""
    from revertive.introspection import SkillLibrary
    from revertive.introspection.evaluation import evaluate_library, format_evaluation
    from revertive.io import Dataset

    try:
        lib = SkillLibrary.load(library)
        ds = Dataset.open(dataset)
        names = list(trial) if trial else ds.names
        _check_against_training(lib, ds, names)
        result = evaluate_library(lib, ds, names, tolerance=tolerance, debounce=debounce,
                                  warmup=warmup)
        if html is not None:
            _evaluation_report(html, result, lib, library, ds, names, debounce, warmup)
    except (RevertiveError, OSError) as exc:
        raise _fail(exc) from None
    typer.echo(json.dumps(result, indent=1) if as_json else format_evaluation(result))


def _evaluation_report(path: Path, result: dict, lib, library: Path, ds, names: list[str],
                       debounce: int | None, warmup: int | None) -> None:
    from revertive.cli.view import metric_names
    from revertive.introspection.curves import library_curves, write_evaluation_report

    curves = library_curves(lib, ds, names, debounce=debounce, warmup=warmup)
    monitor = lib.monitor(debounce=debounce, warmup=warmup)
    write_evaluation_report(result, curves, path, metric_names=metric_names(lib),
                            provenance={"library": str(library), "dataset": str(ds.path),
                                        "debounce": monitor.debounce, "warmup": monitor.warmup})


@app.command()
def crossval(
    dataset: Annotated[Path, typer.Argument(help="Dataset folder.")],
    preset: Annotated[PresetName, typer.Option(help=_PRESET_HELP)] = PresetName.real_robot,
    model: Annotated[ModelKind | None, typer.Option(help="Per-skill model (default: the preset's).")] = None,
    detector: Annotated[DetectorKind | None, typer.Option(help="Detector (default: the preset's).")] = None,
    target_false_alarm: Annotated[
        float | None, typer.Option(help="Target false-alarm rate per execution (default: the preset's).")
    ] = None,
    seed: Annotated[int, typer.Option(help="Random seed.")] = 0,
    trial: Annotated[list[str] | None, typer.Option(help="Use these trials only.")] = None,
    model_param: Annotated[
        list[str] | None, typer.Option(help="Model hyperparameter key=value (over the preset's).")
    ] = None,
    as_json: Annotated[bool, typer.Option("--json", help="Print the result as JSON.")] = False,
) -> None:
    """Leave-one-out over trials: train on all but one, evaluate on it, for every trial."""
    from revertive.introspection.evaluation import format_evaluation, leave_one_out_evaluation
    from revertive.io import Dataset

    try:
        ds = Dataset.open(dataset)
        params = _library_params(preset, model=value(model), detector=value(detector),
                                 target_false_alarm=target_false_alarm,
                                 model_params=_params(model_param, "model parameter"))
        names = list(trial) if trial else None
        with progress_bar("folds", len(ds.leave_one_out(names))) as advance:
            result = leave_one_out_evaluation(ds, names, progress=advance, random_state=seed,
                                              **params)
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
def presets(
    as_json: Annotated[bool, typer.Option("--json", help="Print the presets as JSON.")] = False,
) -> None:
    """The named settings `train`, `crossval`, `evaluate` and `monitor` start from."""
    from revertive.introspection.presets import DEFAULT_PRESET, PRESETS

    if as_json:
        typer.echo(json.dumps({k: p.as_dict() for k, p in PRESETS.items()}, indent=1))
        return
    for name, p in PRESETS.items():
        d = p.as_dict()
        typer.echo(f"{name}{' (default)' if name == DEFAULT_PRESET else ''}: {p.purpose}")
        typer.echo(f"  validated on: {p.validated_on}")
        for key in ("model", "detector", "target_false_alarm", "frame", "cv_folds",
                    "threshold_confidence", "outlier_ratio", "tare_samples", "sign_continuity"):
            typer.echo(f"  {key:<21} {d[key]}")
        typer.echo(f"  {'model_params':<21} {json.dumps(d['model_params'].get(p.model, {}))}")
        typer.echo(f"  {'detector_params':<21} "
                   f"{json.dumps(d['detector_params'].get(p.detector, {}))}")
        typer.echo(f"  {'monitor_params':<21} {json.dumps(d['monitor_params'])}")


@contextlib.contextmanager
def _sigterm_stops():
    """Within: SIGTERM ends a long-running command like Ctrl-C, so its files are closed
    properly (the previous handler is restored after; nothing changes off the main thread)."""
    import signal
    import threading

    def stop(signum, frame):
        raise KeyboardInterrupt

    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = signal.signal(signal.SIGTERM, stop)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)


@app.command()
def monitor(
    library: Annotated[Path, typer.Argument(help="Library folder (from `revertive train`).")],
    udp: Annotated[
        int | None, typer.Option(help="Read datagrams on 127.0.0.1:PORT instead of stdin.")
    ] = None,
    replay: Annotated[
        Path | None, typer.Option(help="Replay the samples of an MCAP log (from --mcap) "
                                       "instead of reading stdin.")
    ] = None,
    idle_timeout: Annotated[
        float | None, typer.Option(help="Stop after this many s without input; 0: run until "
                                        "stopped (Ctrl-C, SIGTERM). Default: 2 with --udp, "
                                        "none on stdin (it ends at end of input).")
    ] = None,
    heartbeat: Annotated[
        float, typer.Option(help="Write a heartbeat line after every this many s without "
                                 "input; 0: none.")
    ] = 1.0,
    resample: Annotated[
        bool, typer.Option(help="Resample a stream at another rate than the library's onto "
                                "the library's (else such a stream is refused).")
    ] = False,
    verdicts: Annotated[
        bool, typer.Option(help="Write a verdict line per sample (--no-verdicts: alarm, "
                                "error and heartbeat lines only).")
    ] = True,
    mcap: Annotated[
        Path | None, typer.Option(help="Log the session to this MCAP file (opens in "
                                       "Foxglove; replay with --replay).")
    ] = None,
    foxglove: Annotated[
        str | None, typer.Option(help=LIVE_VIEW_HELP)
    ] = None,
    debounce: Annotated[
        int | None,
        typer.Option(help="Consecutive samples over threshold to flag (default: the library's).")
    ] = None,
    warmup: Annotated[
        int | None, typer.Option(help="Samples after a skill starts that never flag (default: the library's).")
    ] = None,
    on_error: Annotated[
        str, typer.Option(help="Bad input line: report (an error line) | raise.")
    ] = "report",
) -> None:
    """Stream samples (JSON lines: t, x or pose+wrench, skill, goal) in; verdicts, alarm onsets
    and offsets and heartbeats (JSON lines) out.

    UDP input listens on 127.0.0.1 only. Per-line latency (p50, p99) is printed to stderr at the
    end. Format, alarms, rates and logs: docs/streaming.md.
    """
    from revertive.introspection import SkillLibrary
    from revertive.introspection.alarms import AlarmTracker
    from revertive.io.stream import StreamMonitor

    stream = None
    try:
        lib = SkillLibrary.load(library)
        sinks = [s for s in (_session_log(mcap, library, lib), live_view(foxglove)) if s]
        stream = StreamMonitor(lib.monitor(debounce=debounce, warmup=warmup),
                               sample_rate_hz=_library_rate(lib), resample=resample,
                               alarms=AlarmTracker(), observers=sinks)
        stream.warm_up(lib.skills, lib.monitor())
        try:
            with _sigterm_stops():
                stream.run_jsonl(_monitor_input(udp, replay, idle_timeout, heartbeat),
                                 sys.stdout, on_error=on_error, verdicts=verdicts)
        except KeyboardInterrupt:
            typer.echo("stopped", err=True)
        finally:
            for sink in sinks:
                sink.close()
    except (RevertiveError, OSError) as exc:
        raise _fail(exc) from None
    _print_latency(stream.latency_summary())


LIVE_VIEW_HELP = ("Serve a live Foxglove view (WebSocket) on PORT, bound to 127.0.0.1 only, or on "
                  "HOST:PORT to listen on another address; 0 picks a free port (printed).")


def live_view(address: str | None):
    """A `LiveView` on `address` ("PORT" or "HOST:PORT"), its URL printed on stderr; or None."""
    if address is None:
        return None
    from revertive.io.live_view import LiveView, parse_address

    host, port = parse_address(address)
    view = LiveView(host, port)
    typer.echo(f"live view on ws://{host}:{view.port}", err=True)
    return view


def _library_rate(lib) -> float | None:
    """The library's sample rate (Hz) as it records it; None for a library that records none."""
    rate = lib.sample_rate_hz
    return None if rate is None else float(rate)


def _session_log(path: Path | None, library: Path, lib):
    if path is None:
        return None
    from revertive import __version__
    from revertive.io.mcap_log import McapLog

    return McapLog(path, metadata={"source": "revertive monitor", "library": str(library),
                                   "skills": list(lib.skills), "revertive": __version__})


def _monitor_input(udp: int | None, replay: Path | None, idle_timeout: float | None,
                   heartbeat: float):
    from revertive.io.stream import fd_lines, udp_lines

    if udp is not None and replay is not None:
        raise RevertiveError("--udp and --replay are two inputs: give one")
    if replay is not None:
        from revertive.io.mcap_log import replay_lines

        return replay_lines(replay)
    if udp is not None:
        return udp_lines(
            udp, idle_timeout=2.0 if idle_timeout is None else idle_timeout, heartbeat=heartbeat,
            ready=lambda addr: typer.echo(f"listening on udp {addr[0]}:{addr[1]}", err=True),
        )
    try:
        fd = sys.stdin.fileno()
    except (AttributeError, OSError, ValueError):  # a stdin without a descriptor (tests)
        return sys.stdin
    return fd_lines(fd, idle_timeout=idle_timeout, heartbeat=heartbeat)


def _print_latency(s: dict) -> None:
    if not s["n_samples"]:
        typer.echo("no samples received", err=True)
        return
    rate = s["samples_per_s"]
    typer.echo(
        f"{s['n_samples']} samples, {s['n_errors']} errors, latency p50 "
        f"{s['p50_ms']:.3f} ms, p99 {s['p99_ms']:.3f} ms, max {s['max_ms']:.3f} ms, "
        f"{'-' if rate is None else f'{rate:.0f}'} samples/s",
        err=True,
    )
