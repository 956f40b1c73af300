"""`revertive run`: one trial in the simulator, through the executor, from learned skills."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated

import typer

from revertive.cli import app
from revertive.cli._options import EscalateAfter, StillFor, StillSpeed, executor_settings
from revertive.cli.data import LIVE_VIEW_HELP, live_view
from revertive.introspection.presets import get_preset
from revertive.task.executor import ESCALATE_AFTER, STILL_SPEED

#: The monitor settings of the campaigns (`revertive.experiments.pipeline.DEFAULT_MONITOR_PARAMS`).
_CAMPAIGN_MONITOR = get_preset("campaign").monitor_params


@app.command()
def run(
    task: str = typer.Argument(..., help="Task name: pick_and_place or drawer."),
    library: Annotated[Path | None, typer.Option(
        help="A saved SkillLibrary directory (default: cached, trained on first use under "
             "$REVERTIVE_CACHE or ~/.cache/revertive).")] = None,
    seed: int = typer.Option(0, help="Trial seed."),
    disturb: Annotated[list[str] | None, typer.Option(
        "--disturb", help="NODE:KIND[:field=value,...], KIND human (fields at, force, duration, "
                          "link, direction=x/y/z, follows) or tool (at, speed, link, follows), e.g. "
                          "pre_place:human:force=150,link=hand,at=0.4,duration=0.4; fields left "
                          "out are drawn at random (repeatable).")] = None,
    policy: str = typer.Option("revert", help="Recovery policy: none, stop, retry, restart, revert or learned."),
    wrench: str = typer.Option("ft", help="Wrench source: ft (wrist sensor) or joint_torque."),
    model: str = typer.Option("hmm", help="Model of the cached library: hmm or shdp."),
    warmup: Annotated[int | None, typer.Option(
        help="Samples after each skill start that the monitor never flags (default: the "
             f"library's, else the campaigns' {_CAMPAIGN_MONITOR['warmup']}).")] = None,
    debounce: Annotated[int | None, typer.Option(
        help="Consecutive over-threshold samples needed to flag (default: the library's, else "
             f"the campaigns' {_CAMPAIGN_MONITOR['debounce']}).")] = None,
    revert_monitoring: bool = typer.Option(
        True, "--monitor-reverts/--no-monitor-reverts", "--revert-monitoring/--no-revert-monitoring",
        help="Introspect revert motions too (with the library's models of them; the cached "
             "library has none)."),
    still_speed: StillSpeed = STILL_SPEED,
    still_for: StillFor = None,
    escalate_after: EscalateAfter = ESCALATE_AFTER,
    no_recovery: bool = typer.Option(False, "--no-recovery", help="Stop at the first anomaly."),
    as_json: bool = typer.Option(False, "--json", help="Print success, policy, the disturbance "
                                                      "log, anomalies and reverts as JSON."),
    episode_json: bool = typer.Option(False, "--episode-json", help="Print the whole episode "
                                                                    "as JSON instead."),
    samples: bool = typer.Option(False, help="With --episode-json: include the sample stream."),
    mcap: Annotated[Path | None, typer.Option(
        help="Log the episode to this MCAP file (samples, verdicts, alarms, task nodes; opens "
             "in Foxglove).")] = None,
    foxglove: Annotated[str | None, typer.Option(
        help="Live Foxglove view of the monitored samples while the episode runs. "
             + LIVE_VIEW_HELP)] = None,
) -> None:
    """Run one episode and print its log."""
    from revertive.exceptions import RevertiveError
    from revertive.experiments.trial import run_trial
    from revertive.io.mcap_log import ObservedMonitor

    observed: list[ObservedMonitor] = []
    view = None

    def wrap(monitor):
        observed.append(ObservedMonitor(monitor, [view] if view is not None else []))
        return observed[-1]

    try:
        view = live_view(foxglove)
        episode = run_trial(task, library=library, seed=seed, disturb=disturb or (), policy=policy,
                            wrench=wrench, model=model, recovery=not no_recovery,
                            monitor_params={"warmup": warmup, "debounce": debounce},
                            **executor_settings(revert_monitoring, still_speed, escalate_after, still_for),
                            wrap_monitor=wrap if mcap or view else None)
        if mcap is not None:
            _episode_log(mcap, episode, observed[0].verdicts)
    except (RevertiveError, OSError) as exc:
        typer.echo(f"error: {exc}", err=True)
        raise typer.Exit(2) from None
    finally:
        if view is not None:
            view.close()
    if episode_json:
        typer.echo(episode.to_json(samples=samples))
        return
    if as_json:
        typer.echo(json.dumps(run_summary(episode), indent=1))
        return
    for e in episode.events:
        extra = {k: v for k, v in e.items() if k not in ("t", "type", "node", "goal", "revert_pose")}
        detail = " ".join(f"{k}={v}" for k, v in extra.items())
        typer.echo(f"{e['t']:8.3f}  {e['type']:<26} {e['node'] or '':<18} {detail}")
    s = episode.summary()
    typer.echo(f"\n{s['task']}: {s['outcome']} (success={s['success']}), {s['anomalies']} anomalies, "
               f"{s['reverts']} reverts ({s['recovered']} recovered), {s['duration']:.1f} s simulated")


def run_summary(episode) -> dict:
    """What `revertive run --json` prints: the outcome, the policy, ground truth and responses."""
    d = json.loads(episode.to_json(samples=False))  # plain JSON values (arrays as lists)
    meta = d.get("metadata", {})
    return {
        "success": d["success"], "outcome": d["outcome"], "reason": d.get("reason"),
        "policy": d["policy"], "seed": meta.get("seed"), "wrench": meta.get("wrench"),
        "disturbances": meta.get("disturbances", []),
        "disturbance_log": meta.get("ground_truth", []),
        "anomalies": d.get("anomalies", []), "reverts": d.get("reverts", []),
    }


def _episode_log(path: Path, episode, verdicts: list) -> None:
    from revertive.introspection.alarms import AlarmTracker
    from revertive.io.mcap_log import write_episode

    tracker = AlarmTracker()
    alarms = [e for v in verdicts for e in tracker.update(v)] + tracker.close()
    write_episode(path, episode.recording, verdicts, alarms,
                  metadata={"source": "revertive run", **episode.summary(),
                            "metadata": episode.metadata})
