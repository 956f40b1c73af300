"""ROS commands: `revertive ros monitor`, `revertive ros robot` and `revertive sim serve --ros`
(argument parsing only; they need the `ros` extra)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from revertive.cli import app
from revertive.cli._options import (
    EscalateAfter,
    MonitorReverts,
    StillFor,
    StillSpeed,
    executor_settings,
)
from revertive.exceptions import RevertiveError
from revertive.task.executor import ESCALATE_AFTER, STILL_SPEED

ros_app = typer.Typer(no_args_is_help=True, help="Run revertive on a ROS 1 graph (needs rospy).")
app.add_typer(ros_app, name="ros")

# roslaunch appends remappings (__name:=..., __log:=...); they go to rospy, not to typer.
_ROS_ARGS = {"allow_extra_args": True, "ignore_unknown_options": True}


def _ros_remappings(ctx: typer.Context) -> list[str]:
    """The extra arguments, for rospy; an option typer does not know is an error, not a
    remapping (it would be dropped silently)."""
    unknown = [a for a in ctx.args if a.startswith("-") and ":=" not in a]
    if unknown:
        raise typer.BadParameter(f"no such option: {' '.join(unknown)} (see --help; ROS "
                                 "remappings are NAME:=VALUE)")
    return list(ctx.args)


@ros_app.command("monitor", context_settings=_ROS_ARGS)
def monitor(
    ctx: typer.Context,
    library: Annotated[str | None, typer.Argument(help="Library folder (or ~library).")] = None,
    mapping: Annotated[
        str | None, typer.Option(help="Mapping TOML or shipped name (or ~mapping).")
    ] = None,
    namespace: Annotated[str | None, typer.Option(help="Output namespace (default /revertive).")] = None,
    debounce: Annotated[int | None, typer.Option(help="Samples over threshold to flag (default: the library's, else 1).")] = None,
    warmup: Annotated[int | None, typer.Option(help="Samples after a start never flagged (default: the library's, else 0).")] = None,
    max_dropouts: Annotated[int | None, typer.Option(help="Missing samples before a dropout (default: the library's, else 5).")] = None,
    expected_hz: Annotated[
        float | None, typer.Option(help="Expected sample rate (default 0: estimated from the stamps).")
    ] = None,
    stall_after: Annotated[
        float | None, typer.Option(help="WARN after this many s without a sample (default 5 periods).")
    ] = None,
    error_after: Annotated[
        float | None, typer.Option(help="ERROR after this many s without a sample (default 1).")
    ] = None,
    diagnostics_hz: Annotated[float | None, typer.Option(help="/diagnostics rate (default 5).")] = None,
    queue_size: Annotated[int | None, typer.Option(help="Subscriber queue length (default 10000).")] = None,
    stale: Annotated[str | None, typer.Option(help="keep | drop | interpolate.")] = None,
    nan: Annotated[str | None, typer.Option(help="error | drop | interpolate.")] = None,
    duplicate_stamps: Annotated[str | None, typer.Option(help="keep_last | keep_first | error.")] = None,
    non_monotonic: Annotated[str | None, typer.Option(help="error | sort.")] = None,
    unknown_label: Annotated[str | None, typer.Option(help="error | keep.")] = None,
) -> None:
    """Monitor the mapping's topics; publish verdict, anomaly, metric, threshold, log_likelihood,
    alarm under the namespace and /diagnostics. Every option is also a private parameter ~name."""
    from revertive.ros.rospy_node import run_monitor

    given = {k: v for k, v in ctx.params.items() if v is not None}
    ros_args = _ros_remappings(ctx)
    if library is not None and ":=" in library:  # roslaunch gave no library argument
        ros_args.insert(0, given.pop("library"))
    try:
        run_monitor(given, argv=["revertive", *ros_args])
    except (RevertiveError, OSError) as exc:
        typer.echo(f"error: {exc}", err=True)
        raise typer.Exit(code=1) from None


@ros_app.command("robot", context_settings=_ROS_ARGS)
def robot(
    ctx: typer.Context,
    task: Annotated[str, typer.Argument(help="Task: pick_and_place or drawer.")],
    library: Annotated[Path, typer.Option(help="A saved SkillLibrary directory.")],
    motions: Annotated[
        Path | None,
        typer.Option(help="Learned motions (MotionLibrary JSON; default: the cache's, as "
                          "`revertive run` writes them)."),
    ] = None,
    policy: Annotated[str, typer.Option(help="Recovery policy: revert or retry.")] = "revert",
    seed: Annotated[int, typer.Option(help="Seed of the policy's choices.")] = 0,
    timeout: Annotated[float, typer.Option(help="s without a sample before giving up.")] = 5.0,
    lockstep: Annotated[
        bool, typer.Option(help="Step the served simulator in lock-step with the executor.")
    ] = False,
    monitor_reverts: MonitorReverts = True,
    still_speed: StillSpeed = STILL_SPEED,
    still_for: StillFor = None,
    escalate_after: EscalateAfter = ESCALATE_AFTER,
    as_json: Annotated[bool, typer.Option("--json", help="Print the episode as JSON.")] = False,
) -> None:
    """Run one episode of TASK through the executor on a robot over ROS topics (RosRobot;
    topic names in revertive.ros.rospy_robot.RobotTopics), e.g. `revertive sim serve --ros`.
    The monitors take the library's settings (`revertive train` records them)."""
    import numpy as np

    from revertive.experiments.trial import cache_dir
    from revertive.introspection import SkillLibrary
    from revertive.ros.rospy_env import import_rospy
    from revertive.ros.rospy_robot import RosRobot
    from revertive.skills import MotionLibrary
    from revertive.task import Executor, RetryPolicy, RevertPolicy, load_task

    remaps = _ros_remappings(ctx)
    try:
        if policy not in ("revert", "retry"):
            raise typer.BadParameter(f"policy must be revert or retry, got {policy!r}")
        executor = Executor(**executor_settings(monitor_reverts, still_speed, escalate_after, still_for))
        path = motions if motions is not None else cache_dir() / task / "motions.json"
        if not path.is_file():
            raise FileNotFoundError(f"{path}: no learned motions (give --motions, or run "
                                    f"`revertive run {task}` once to learn and cache them)")
        graph = load_task(task).with_motions(MotionLibrary.load(path))
        monitor = SkillLibrary.load(library).monitor()
        rospy = import_rospy()
        rospy.init_node("revertive_executor", argv=["revertive", *remaps],
                        disable_signals=True)
        ros_robot = RosRobot(timeout=timeout, lockstep=lockstep)
        chosen = RevertPolicy() if policy == "revert" else RetryPolicy()
        episode = executor.run(graph, ros_robot, monitor, chosen, np.random.default_rng(seed))
    except (RevertiveError, OSError) as exc:
        typer.echo(f"error: {exc}", err=True)
        raise typer.Exit(code=1) from None
    if as_json:
        typer.echo(episode.to_json(samples=False))
        return
    s = episode.summary()
    typer.echo(f"{s['task']}: {s['outcome']} (success={s['success']}), {s['anomalies']} "
               f"anomalies, {s['reverts']} reverts ({s['recovered']} recovered)")


sim_app = typer.Typer(no_args_is_help=True, help="The MuJoCo simulator as a service.")
app.add_typer(sim_app, name="sim")


@sim_app.command("serve", context_settings=_ROS_ARGS)
def sim_serve(
    ctx: typer.Context,
    task: Annotated[str, typer.Argument(help="Task: pick_and_place or drawer.")],
    ros: Annotated[bool, typer.Option("--ros", help="Serve on ROS 1 topics (the only transport).")] = False,
    seed: Annotated[int, typer.Option(help="Trial seed (layout, noise, disturbances).")] = 0,
    disturb: Annotated[
        list[str] | None, typer.Option("--disturb", help="NODE:human|tool[:field=value,...], as `revertive run` (repeatable).")
    ] = None,
    duration: Annotated[
        float | None, typer.Option(help="Stop after this many simulated seconds (default: never).")
    ] = None,
    lockstep: Annotated[
        bool, typer.Option(help="Step only when the client's tick says its commands are in "
                                "(at most real time); else run on the wall clock.")
    ] = False,
) -> None:
    """Run the simulator in real time as a robot on ROS topics (see revertive.ros.rospy_robot)."""
    if not ros:
        typer.echo("error: only --ros is supported: `revertive sim serve --ros TASK`", err=True)
        raise typer.Exit(code=2)
    import numpy as np

    from revertive.experiments.trial import parse_disturbance
    from revertive.ros.rospy_env import import_rospy
    from revertive.ros.rospy_robot import RobotServer
    from revertive.sim import make
    from revertive.task.graph import load_task

    remaps = _ros_remappings(ctx)
    try:
        nodes = [n.name for n in load_task(task)]
        chosen = [parse_disturbance(d, nodes) for d in disturb or ()]
        env = make(task, seed=seed)
        env.set_disturbances(chosen)
        first = env.reset(np.random.default_rng(seed))  # as `revertive run` seeds its trial
        rospy = import_rospy()
        rospy.init_node("revertive_sim", argv=["revertive", *remaps])
        server = RobotServer(env, lockstep=lockstep)
        rospy.loginfo("revertive sim: %s seed %d, disturbances %s", task, seed, chosen)
        server.serve(first, duration)
        rospy.loginfo("revertive sim: %d samples, %d late", server.n_samples, server.n_late)
    except (RevertiveError, OSError) as exc:
        typer.echo(f"error: {exc}", err=True)
        raise typer.Exit(code=1) from None
