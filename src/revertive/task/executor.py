"""The executor: runs a task graph on a robot under introspection, reverting on anomalies.

Per sample: ``obs = robot.observe()``; ``verdict = monitor.update(obs)``; on an anomaly the
running skill is terminated with INVALID, the robot stopped, the event recorded, the policy asked
for a target, and the REVERT MOTION executed: an interpolated motion back to the goal pose that
precedes the target node (the goal its predecessor last reached; the home pose for the start
node), retracing the executed path when it carries an object, and putting a held part back
where it was grasped before letting go (see `retrace`); the hand then rests (see
`rest_after_revert`). Introspection
stays on during reverts, under the skill name ``"revert:<target>"``. Goals are then re-perceived
and execution resumes at the target. Recoveries are bounded per node and per episode. All run
state lives in the returned `Episode`.

What happens on a flag is the policy's `response` (`revertive.task.policies.Response`): the
above (RECOVER), end the episode (STOP, "anomaly_stopped"), or record it and carry on (IGNORE:
each run of consecutive anomalous verdicts is one "anomaly_ignored" event; skill failures still
stop the episode). A sample with `reflex_active` (the robot's collision reflex stopped it) is an
anomaly of the current node, reason "reflex": the robot is told to recover
(`SupportsReflexRecovery`) and the policy responds as to a flag; under IGNORE, or on a robot
that cannot recover, the episode ends there ("reflex_stop"), as a real arm's task would. A reflex
while the robot holds after an anomaly belongs to that anomaly: the robot recovers, the hold
starts again ("reflex_in_hold"), no new anomaly is counted.

Optional monitor capabilities are declared by protocols (`revertive.verdict`). A monitor whose
`uses_goal` is true (`SupportsGoalFrame`) gets the segment's goal pose: `start(name, goal=...)`
(the node's re-perceived goal, or the revert motion's target pose).

Monitors that do not know a skill name (e.g. no model was trained for a revert motion): if the
monitor supports ``name in monitor`` (`SupportsSkillLookup`) and the name is absent, or if
``monitor.start(name)`` raises a `KeyError`/`LookupError`/`ValueError`, that segment runs without
introspection and an "introspection_unavailable" event is logged; the next segment tries again.
The first "outside_coverage" verdict of a segment is logged the same way, with the monitor's
coverage distances when it reports them (`SupportsCoverage`; NaN otherwise).
"""

from __future__ import annotations

from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from enum import Enum

import numpy as np
from scipy.spatial.transform import Rotation

from revertive._validation import check_random_state, check_scalar
from revertive.events import Event
from revertive.exceptions import ValidationError
from revertive.robot import (
    Observation,
    Robot,
    SupportsActiveNode,
    SupportsContactMotion,
    SupportsReachability,
    SupportsReflexRecovery,
    SupportsSuccessCheck,
)
from revertive.skills.motion import InterpolatedMotion
from revertive.skills.skill import Skill, Status
from revertive.task.episode import AnomalyRecord, Episode, RevertRecord
from revertive.task.graph import EE_FRAME, TaskGraph, TaskNode, Upright, gripper_holds
from revertive.task.policies import RecoveryPolicy, Response, RevertPolicy, candidate_targets
from revertive.task.recovery import (
    REVERT_PREFIX,
    STAND_UP,
    History,
    Leg,
    LegKind,
    RetracingRevert,
    RevertMotion,
    StandUpPlan,
    StraightRevert,
    revert_skill_name,
)
from revertive.verdict import (
    Monitor,
    SupportsCoverage,
    SupportsSkillLookup,
    Verdict,
    needs_goal,
)

__all__ = ["ESCALATE_AFTER", "Executor", "Phase", "REVERT_PREFIX", "STILL_FOR", "STILL_SPEED",
           "STILL_TIMEOUT", "STILL_WINDOW", "revert_skill_name"]

#: `Executor.still_speed` (m/s) validated with monitored reverts in the simulated campaigns
#: (docs/introspection.md, "Revert motions"); the executor's own default is None (the paper's).
STILL_SPEED = 0.02
#: `Executor.still_for` (s) validated with monitored reverts in the simulated campaigns
#: (docs/introspection.md); the executor's own default is 0 (the first still window).
STILL_FOR = 0.2
#: `Executor.escalate_after` validated in the simulated campaigns (docs/campaign_config.md);
#: the executor's own default is None (the paper's).
ESCALATE_AFTER = 2

#: Seconds over which a fallen object's perceived motion is compared with `settle_speed`.
_SETTLE_WINDOW = 0.5
#: Seconds over which the hand's motion is compared with `still_speed` and `still_turn_rate`.
STILL_WINDOW = 0.1
#: `Executor.still_timeout` (s): how long after the hold a revert waits at most for a still hand.
STILL_TIMEOUT = 3.0
#: What the executor asks of a policy (`revertive.task.policies.RecoveryPolicy`).
_POLICY_HOOKS = ("name", "response", "escalates", "select_target", "on_arrival", "update")
#: Skill settings a node may set in its task file (else the executor's `skill_params`, else defaults).
SKILL_PARAMS = ("gripper_time", "goal_tolerance", "settle_time", "max_goal_error", "stiffness")


class Executor:
    """Runs tasks with revertive recovery.

    Parameters
    ----------
    max_recoveries_per_node : int
        Anomalies handled per node (an anomaly during a revert towards X counts for X); one more
        ends the episode as "recovery_failed".
    max_recoveries : int
        Anomalies handled per episode.
    recovery : bool
        False: the condition "anomalies without recovery" (the first anomaly stops the episode,
        outcome "anomaly_stopped") whatever the policy; the same as the policy "stop".
    max_duration : float
        Time budget (s of robot time) of one episode; beyond it the outcome is "timeout".
    hold_after_anomaly : float
        Seconds the robot holds still (stopped, no skill, no introspection, samples labelled "")
        after an anomaly before the policy is asked and the revert starts: a push lasting longer
        than one sample, or the arm still swinging after it, would otherwise flag the revert
        motion at once (seen in the simulator with 0.3 s; 1 s lets a human collision end).
        The world is perceived at the end of the hold.
    still_speed, still_turn_rate, still_timeout, still_for : float or None, float, float, float
        With `still_speed` (m/s), the hold after an anomaly also lasts until the hand is still:
        in every 0.1 s window ending in the latest `still_for` s (so over `still_for` + 0.1 s;
        one window with 0) it moved less than `still_speed` and turned less than
        `still_turn_rate` (rad/s). After a strike the stopped arm springs back to where it
        stopped; a revert started during that starts moving, from a pose and with a wrench no
        revert of the training runs had (docs/introspection.md, "Revert motions"). An arm
        swinging about its hold pose is slow for a moment at each turn: `still_for` > 0 waits
        past those. After `still_timeout` s beyond the hold the revert starts anyway
        ("still_timeout" event). None (default): the revert starts when the hold ends.
    monitor_reverts : bool
        Introspect revert motions (default; under the name "revert:<target>"). False runs them
        unmonitored, as the paper did (an "introspection_unavailable" event is logged).
    final_settle : float
        Seconds observed after the last node, the robot stopped (no skill, samples labelled ""),
        so the scene comes to rest before the robot's own success check, if any.
    escalate_after : int or None
        Persistent faults: after this many anomalies in a row in one node (none completed it),
        each further one reverts one more step back along the chart than the policy's target
        (its static dependency, ignoring `stable_if`). A revert that leaves the fault in place,
        e.g. an object knocked askew in the hand, flags again at once; going further back (to
        "pick": release and re-grasp) removes it. None (default): the paper's behaviour.
        Only policies that follow the chart escalate (`escalates`: revert, learned); a retry
        stays a retry. With the chart policy (`RevertPolicy`, conditions on), a revert to a node chosen because
        its `stable_if` held is checked again on arrival: if the condition broke on the way (a
        held object pivoting out of the grasp) the revert goes on back along the chart
        ("revert_extended"; the revert record keeps `policy_target` and `extended_from`).
    retrace : bool
        A revert that carries an object (the robot reports its gripper closed on something, and the
        node that grasped it declares `carries = "<frame>"` in the task file) back over more than
        the current node retraces the executed path: a leg to the start pose of every node it
        undoes, latest first (the path the object came along); and if the target starts with an
        open gripper, the object is put down where it was grasped before the gripper opens (never
        dropped from where the arm happens to be). A grasp that declares `restores = "<frame>"`
        (a drawer handle: held, not carried) instead goes straight back to the grasp pose, which
        moves the part back to how it was grasped, and lets go there. Legs before the last are
        labelled "revert:<target>/retrace" (a "revert_leg" event each). A `restores` grasp the
        revert undoes whose part the hand no longer holds but left displaced (a push knocked the
        hand off a drawer half open) is restored the same way, after re-grasping the part where
        it is now: a leg to the grasp's approach pose and one to its grasp pose, both re-read
        from the world, the gripper closing at the end. False: one straight leg to the target's
        start pose (the paper).
    max_stand_ups : int
        A node whose `requires` fails but declares a remedy (`Upright(stand_up=...)`: a fallen
        cylinder is stood back up where it stood when the episode began, `revertive.skills.StandUp`)
        runs that motion, unmonitored and labelled "" (no skill), returns the hand to where it
        was and starts the node again, at most this many times per episode; then (or without a
        remedy) the episode ends as "precondition_failed". Events "stand_up_start",
        "stand_up_leg", "stand_up_done". The hand first waits (still) for the object to come to
        rest (see `settle_speed`): a cylinder knocked onto its side rolls, and a grasp planned
        where it lay closes on air. A grasp that closes on nothing ("stand_up_missed": the
        gripper reports nothing between its fingers) lifts the hand straight up and counts as an
        attempt; the next one plans from where the object lies then.
    settle_speed, settle_timeout : float
        An object counts as at rest once its perceived position moves less than `settle_speed`
        m/s over half a second (perception noise included); the hand waits at most
        `settle_timeout` s for that ("settle_timeout" event), then plans from the latest
        perception.
    restore_tolerance : float
        Metres the grasp pose of a `restores` node may have moved since it ran before its part
        counts as displaced (see `retrace`).
    revert_speed, min_revert_duration : float
        Each revert leg lasts max(min_revert_duration, distance / revert_speed) seconds.
    rest_after_revert : float
        Seconds the hand holds the revert's final pose before the target node re-runs (samples
        keep the revert's label). The hand arrives still moving (the controller lags the
        interpolated path), and a node started at once begins with a wrench transient that no
        nominal execution has: in the simulator, a pick re-run after a put-down was flagged
        within 0.1 s in most trials that escalated that far.
    skill_params : dict, optional
        Keyword arguments for every node's `Skill` (gripper_time, goal_tolerance, settle_time,
        max_goal_error, stiffness). A node's own values (TOML keys of the same names) win.
    reset : bool
        Call `robot.reset(rng)` at the start (else the first sample is `robot.observe()`).
    """

    def __init__(
        self,
        max_recoveries_per_node: int = 5,
        max_recoveries: int = 20,
        *,
        recovery: bool = True,
        max_duration: float = 300.0,
        hold_after_anomaly: float = 1.0,
        still_speed: float | None = None,
        still_turn_rate: float = 0.2,
        still_timeout: float = STILL_TIMEOUT,
        still_for: float = 0.0,
        final_settle: float = 0.5,
        monitor_reverts: bool = True,
        escalate_after: int | None = None,
        retrace: bool = True,
        revert_speed: float = 0.15,
        min_revert_duration: float = 1.0,
        rest_after_revert: float = 0.3,
        restore_tolerance: float = 0.02,
        max_stand_ups: int = 2,
        settle_speed: float = 0.01,
        settle_timeout: float = 5.0,
        skill_params: dict | None = None,
        reset: bool = True,
    ) -> None:
        self.max_recoveries_per_node = max_recoveries_per_node
        self.max_recoveries = max_recoveries
        self.recovery = recovery
        self.max_duration = max_duration
        self.hold_after_anomaly = hold_after_anomaly
        self.still_speed = still_speed
        self.still_turn_rate = still_turn_rate
        self.still_timeout = still_timeout
        self.still_for = still_for
        self.final_settle = final_settle
        self.monitor_reverts = monitor_reverts
        self.escalate_after = escalate_after
        self.retrace = retrace
        self.revert_speed = revert_speed
        self.min_revert_duration = min_revert_duration
        self.rest_after_revert = rest_after_revert
        self.restore_tolerance = restore_tolerance
        self.max_stand_ups = max_stand_ups
        self.settle_speed = settle_speed
        self.settle_timeout = settle_timeout
        self.skill_params = skill_params
        self.reset = reset

    # --- set-up ---------------------------------------------------------------------------------
    def _check(self, task: TaskGraph) -> None:
        check_scalar(self.max_recoveries_per_node, "max_recoveries_per_node", kind=int, min_val=0)
        check_scalar(self.max_recoveries, "max_recoveries", kind=int, min_val=0)
        check_scalar(self.max_duration, "max_duration", min_val=0.0, include_min=False)
        check_scalar(self.hold_after_anomaly, "hold_after_anomaly", min_val=0.0)
        if self.still_speed is not None:
            check_scalar(self.still_speed, "still_speed", min_val=0.0, include_min=False)
        check_scalar(self.still_turn_rate, "still_turn_rate", min_val=0.0, include_min=False)
        check_scalar(self.still_timeout, "still_timeout", min_val=0.0)
        check_scalar(self.still_for, "still_for", min_val=0.0)
        if self.still_for > 0 and self.still_speed is None:
            raise ValidationError(f"still_for={self.still_for:g} needs a still_speed (the check "
                                  "it prolongs)")
        if self.still_for > 0 and self.still_for + STILL_WINDOW >= self.still_timeout:
            raise ValidationError(f"still_for={self.still_for:g} s plus the {STILL_WINDOW:g} s "
                                  f"window must be shorter than still_timeout="
                                  f"{self.still_timeout:g} s, or no revert ever starts still")
        check_scalar(self.final_settle, "final_settle", min_val=0.0)
        check_scalar(self.revert_speed, "revert_speed", min_val=0.0, include_min=False)
        check_scalar(self.min_revert_duration, "min_revert_duration", min_val=0.0, include_min=False)
        check_scalar(self.rest_after_revert, "rest_after_revert", min_val=0.0)
        check_scalar(self.restore_tolerance, "restore_tolerance", min_val=0.0)
        check_scalar(self.max_stand_ups, "max_stand_ups", kind=int, min_val=0)
        check_scalar(self.settle_speed, "settle_speed", min_val=0.0, include_min=False)
        check_scalar(self.settle_timeout, "settle_timeout", min_val=0.0)
        if self.escalate_after is not None:
            check_scalar(self.escalate_after, "escalate_after", kind=int, min_val=1)
        if not isinstance(task, TaskGraph):
            raise ValidationError(f"task must be a TaskGraph, got {type(task).__name__}")
        task.check_chain("the executor")

    def _make_skill(self, node: TaskNode, robot: Robot) -> Skill:
        motion = node.motion
        if isinstance(motion, str):
            if motion == "interpolated":
                motion = InterpolatedMotion(duration=node.duration)
            else:
                raise ValidationError(
                    f"node {node.name!r} needs a learned {motion!r} motion: attach one with "
                    "task.with_motions(MotionLibrary.from_recordings(...))"
                )
        params = dict(self.skill_params or {})
        params.update({k: v for k, v in node.extra.items() if k in SKILL_PARAMS})
        skill = Skill(node.name, motion, gripper_before=node.gripper_before, gripper=node.gripper, **params)
        skill.setup(robot)
        return skill

    # --- the loop -------------------------------------------------------------------------------
    def run(
        self,
        task: TaskGraph,
        robot: Robot,
        monitor: Monitor | None = None,
        policy: RecoveryPolicy | None = None,
        rng: np.random.Generator | int | None = None,
    ) -> Episode:
        """Run `task` once on `robot` under `policy` (default `RevertPolicy()`); returns the `Episode`."""
        self._check(task)
        rng = check_random_state(rng)
        policy = RevertPolicy() if policy is None else policy
        missing = [h for h in _POLICY_HOOKS if not hasattr(policy, h)]
        if missing:
            raise ValidationError(f"policy {type(policy).__name__} lacks {missing} of the recovery "
                                  "policy hooks (subclass revertive.task.policies.Policy)")
        skills = {n.name: self._make_skill(n, robot) for n in task}
        motion = RetracingRevert(self.restore_tolerance) if self.retrace else StraightRevert()
        return _Run(self, task, robot, monitor, policy, rng, skills, motion).execute()


class Phase(Enum):
    """What a run is doing; each sample is handled by its phase's step."""

    NODE = "node"      # a task node's skill runs, monitored
    LEG = "leg"        # a recovery leg runs: a revert motion (monitored) or a stand-up (not)
    HOLD = "hold"      # stopped after an anomaly; the recovery starts when the hold ends
    REST = "rest"      # the hand rests at the end of a recovery before its node runs again
    SETTLE = "settle"  # the hand waits, still, for a fallen object to rest before its stand-up
    DONE = "done"      # the episode ended


@dataclass
class _Hold:
    """Between an anomaly at `t` in `node` (while `skill` ran) and the start of its recovery;
    with `Executor.still_speed`, the hand's latest (time, pose) samples, back to the newest one
    at least a `STILL_WINDOW` old, and since when every window has been still (None: not now)."""

    until: float
    node: str
    skill: str
    t: float
    poses: deque = field(default_factory=deque)
    still_since: float | None = None


@dataclass
class _Settle:
    """Waiting for `frame` to rest (it moved from `ref` since `t_ref`) before standing it up."""

    node: str
    remedy: object
    frame: str
    t_ref: float
    ref: np.ndarray
    until: float


@dataclass
class _Motion:
    """The recovery legs of one revert or stand-up: the one running and those still to run."""

    kind: LegKind
    leg: Leg
    todo: list[Leg]
    stand_up: StandUpPlan | None = None


class _MonitorSession:
    """The monitor as the executor drives it: one session per segment (node or revert leg).

    A monitor without a model for the segment's name leaves it unmonitored (logged); the first
    "outside_coverage" verdict of a segment is logged once; `flagged` is whether the latest
    verdict was anomalous (flags ignored by the policy count once per run of them).
    """

    def __init__(self, monitor: Monitor | None, ep: Episode) -> None:
        self.monitor, self.ep = monitor, ep
        self.active = self.gated = self.flagged = False

    def start(self, name: str, node: str | None, t: float, goal: np.ndarray) -> None:
        self.active = self.gated = self.flagged = False
        if self.monitor is None:
            return
        if isinstance(self.monitor, SupportsSkillLookup) and name not in self.monitor:
            self.unavailable(name, node, t, "no model for this skill")
            return
        try:
            if needs_goal(self.monitor):
                self.monitor.start(name, goal=goal)
            else:
                self.monitor.start(name)
        except (KeyError, LookupError, ValueError) as exc:
            self.unavailable(name, node, t, str(exc))
            return
        self.active = True

    def unavailable(self, name: str, node: str | None, t: float, why: str) -> None:
        self.active = False
        self.ep.log(t, Event.INTROSPECTION_UNAVAILABLE, node, skill=name, error=why)

    def stop(self) -> None:
        if self.monitor is not None and self.active:
            self.monitor.stop()
        self.active = False

    def update(self, obs: Observation, node: str | None, label: str) -> Verdict | None:
        if not self.active:
            return None
        verdict = self.monitor.update(obs)
        if verdict.reason == "outside_coverage" and not self.gated:
            # the monitor does not judge this execution: its start is unlike every training one
            self.gated = True
            self.ep.log(obs.t, Event.INTROSPECTION_UNAVAILABLE, node, skill=label, error="outside_coverage",
                        **self._coverage_distances())
        return verdict

    def _coverage_distances(self) -> dict[str, float]:
        if not isinstance(self.monitor, SupportsCoverage):
            return {"start_distance": float("nan"), "goal_distance": float("nan")}
        return {"start_distance": float(self.monitor.start_distance),
                "goal_distance": float(self.monitor.goal_distance)}


class _Run:
    """One execution: a phase machine stepped once per sample (`_STEPS`); its records end up in
    the `Episode` (the object is discarded)."""

    def __init__(self, ex: Executor, task: TaskGraph, robot: Robot, monitor: Monitor | None,
                 policy: RecoveryPolicy, rng: np.random.Generator, skills: dict[str, Skill],
                 revert_motion: RevertMotion) -> None:
        self.ex, self.task, self.robot, self.policy, self.rng = ex, task, robot, policy, rng
        self.skills, self.revert_motion = skills, revert_motion
        self.ep = Episode(task=task.name, policy=policy.name or type(policy).__name__,
                          recovery_enabled=ex.recovery,
                          metadata={"max_recoveries_per_node": ex.max_recoveries_per_node,
                                    "max_recoveries": ex.max_recoveries})
        self.monitor = _MonitorSession(monitor, self.ep)
        self.tells_node = isinstance(robot, SupportsActiveNode)
        self.phase = Phase.NODE
        self.node: str | None = None          # the task node being executed, reverted to or stood up for
        self.label = ""                       # the label of the samples
        self.skill: Skill | None = None       # the node's or leg's skill
        self.hold: _Hold | None = None        # in HOLD
        self.settle: _Settle | None = None    # in SETTLE
        self.rest_until = 0.0                 # in REST
        self.motion: _Motion | None = None    # in LEG and REST
        self.history: History | None = None   # set at reset (the home pose)
        self.anomalies: list[AnomalyRecord] = []
        self.reverts: list[RevertRecord] = []
        self.recoveries_at: dict[str, int] = {}
        self.in_a_row: dict[str, int] = {}    # anomalies per node since it last completed
        self.stand_ups = 0
        self.stand_up_return: np.ndarray | None = None  # where the node waiting for a stand-up starts
        self.contact_expected = False         # the robot was told its motion makes contact
        self.first_world: dict | None = None  # the world perceived when the episode's first node started
        self.last_obs: Observation | None = None

    # --- the loop ------------------------------------------------------------------------------
    def execute(self) -> Episode:
        obs = self.robot.reset(self.rng) if self.ex.reset else self.robot.observe()
        self.last_obs = obs
        self.history = History(obs.pose.copy())
        self.ep.add_sample(obs, "")
        self.ep.metadata["home"] = self.history.home.tolist()
        t0 = obs.t
        end = self._start_node(self.task.start, obs.t)
        while end is None:
            obs = self.robot.observe()
            self.last_obs = obs
            self.ep.add_sample(obs, self.label)
            end = self._step(obs, t0)
        return end

    def _step(self, obs: Observation, t0: float) -> Episode | None:
        if obs.t - t0 > self.ex.max_duration:
            self.ep.log(obs.t, Event.TIMEOUT, self.node, budget=self.ex.max_duration)
            return self._finish(obs.t, "timeout", f"time budget of {self.ex.max_duration} s exceeded "
                                f"in {self.label!r}")
        if obs.reflex_active:
            return self._reflex(obs)
        return _STEPS[self.phase](self, obs)

    def _step_hold(self, obs: Observation) -> None:
        hold, ex = self.hold, self.ex
        if ex.still_speed is not None:
            still = self._hand_still(hold, obs)
            if obs.t < hold.until or (not still and obs.t < hold.until + ex.still_timeout):
                return
            if not still:
                self.ep.log(obs.t, Event.STILL_TIMEOUT, hold.node, waited=ex.still_timeout)
        elif obs.t < hold.until:
            return
        self._start_recovery(obs)

    def _hand_still(self, hold: _Hold, obs: Observation) -> bool:
        """Whether the hand moved and turned less than allowed between the newest pose in
        `hold.poses` at least a `STILL_WINDOW` old and this one, at every sample of the latest
        `still_for` s (windows ending there). A pose that is not finite or has no orientation (a
        dropout) starts the window again."""
        poses = hold.poses
        if not np.all(np.isfinite(obs.pose)) or not np.linalg.norm(obs.pose[3:7]) > 0:
            poses.clear()
            hold.still_since = None
            return False
        poses.append((obs.t, obs.pose.copy()))
        while len(poses) > 1 and obs.t - poses[1][0] >= STILL_WINDOW - 1e-9:
            poses.popleft()
        t_ref, ref = poses[0]
        dt = obs.t - t_ref
        still = dt >= STILL_WINDOW - 1e-9
        if still:
            moved = float(np.linalg.norm(obs.pose[:3] - ref[:3]))
            turned = float((Rotation.from_quat(ref[3:7]).inv()
                            * Rotation.from_quat(obs.pose[3:7])).magnitude())
            still = moved < self.ex.still_speed * dt and turned < self.ex.still_turn_rate * dt
        if not still:
            hold.still_since = None
            return False
        if hold.still_since is None:
            hold.still_since = obs.t
        return obs.t - hold.still_since >= self.ex.still_for - 1e-9

    def _step_rest(self, obs: Observation) -> Episode | None:
        return self._end_recovery(obs.t) if obs.t >= self.rest_until else None

    def _step_settle(self, obs: Observation) -> Episode | None:
        return self._settle(obs.t)

    def _step_motion(self, obs: Observation) -> Episode | None:
        """NODE and LEG: judge the sample, tick the skill, go on when it is done."""
        verdict = self.monitor.update(obs, self.node, self.label)
        if verdict is not None and verdict.anomalous:
            if self.policy.response is not Response.IGNORE:
                return self._interrupt(obs, verdict, None)
            self._ignore(obs, verdict)
        else:
            self.monitor.flagged = False
        status = self.skill.tick(obs)
        if status == Status.RUNNING:
            return None
        if status != Status.SUCCESS:
            return self._interrupt(obs, None, self.skill.feedback_message or status.value)
        self.monitor.stop()
        return self._leg_done(obs) if self.phase is Phase.LEG else self._node_done(obs)

    # --- nodes ---------------------------------------------------------------------------------
    def _start_node(self, name: str, t: float) -> Episode | None:
        node = self.task[name]
        world = self._world()
        if self.first_world is None:
            self.first_world = world
        goal = node.resolve_goal(world)  # goals re-read from the world every time
        end = self._unreachable(name, t, goal, f"the goal of {name!r}")
        if end is not None:
            return end
        if node.requires is not None and not node.requires(world):
            return self._wait_for_stand_up(name, t, world)
        self.phase, self.node, self.label = Phase.NODE, name, name
        self.stand_up_return = None
        self.skill = self.skills[name]
        self.skill.initialise(goal)
        self.history.last_goal[name] = goal
        self._set_active(name)
        self.ep.log(t, Event.NODE_START, name, goal=goal)
        self.monitor.start(name, name, t, goal)
        return None

    def _node_done(self, obs: Observation) -> Episode | None:
        done = self.node
        self.ep.log(obs.t, Event.NODE_DONE, done)
        self.in_a_row.pop(done, None)
        for r in self.reverts:
            if r.outcome == "pending" and r.node == done:
                r.outcome, r.t_recovered = "recovered", obs.t
        nxt = self.task[done].next
        if nxt:
            return self._start_node(nxt[0], obs.t)
        return self._finish_task(obs)

    def _finish_task(self, obs: Observation) -> Episode:
        # Hold still where the hand is (a hand still pressing towards an unreached contact goal
        # can jam the opening fingers) and let the scene come to rest.
        self.robot.stop()
        self._set_active(None)
        self.label, t_done = "", obs.t
        while obs.t - t_done < self.ex.final_settle:
            obs = self.robot.observe()
            self.ep.add_sample(obs, "")
        verdict_ok = self.robot.success() if isinstance(self.robot, SupportsSuccessCheck) else None
        if verdict_ok is False:
            return self._finish(obs.t, "task_failed", "all nodes completed but the robot's success check failed")
        return self._finish(obs.t, "success", "all nodes completed")

    # --- anomalies -----------------------------------------------------------------------------
    def _current_node(self) -> str | None:
        """The task node the run is in: the one running, reverted to, or waiting for a stand-up."""
        return self.settle.node if self.phase is Phase.SETTLE else self.node

    def _record_anomaly(self, obs: Observation, verdict: Verdict | None, failure: str | None,
                        event: Event = Event.ANOMALY) -> None:
        """Log an anomaly: a verdict, a skill failure (`failure`: its message) or a reflex (neither)."""
        t, node, label, during_revert = obs.t, self._current_node(), self.label, self.phase is Phase.LEG
        if verdict is not None:
            record = AnomalyRecord(t, node, label, verdict.reason, during_revert, float(verdict.metric),
                                   float(verdict.threshold), float(verdict.log_lik))
            self.ep.log(t, event, node, skill=label, metric=verdict.metric, threshold=verdict.threshold,
                        reason=verdict.reason)
        elif failure is not None:
            record = AnomalyRecord(t, node, label, "skill_failed", during_revert, message=failure)
            self.ep.log(t, Event.SKILL_FAILED, node, skill=label, message=failure)
        else:
            record = AnomalyRecord(t, node, label, "reflex", during_revert)
            self.ep.log(t, Event.ANOMALY, node, skill=label, reason="reflex")
        self.anomalies.append(record)

    def _ignore(self, obs: Observation, verdict: Verdict) -> None:
        """A flag under a policy that does not act on flags: recorded once per run of flags."""
        if not self.monitor.flagged:
            self._record_anomaly(obs, verdict, None, event=Event.ANOMALY_IGNORED)
        self.monitor.flagged = True

    def _reflex(self, obs: Observation) -> Episode | None:
        """The robot's collision reflex stopped it: an anomaly in the current node. Recover the
        robot from it, then handle it as a flag; without recovery the task ends there."""
        node, label = self._current_node(), self.label
        ignores = self.policy.response is Response.IGNORE
        if ignores or not isinstance(self.robot, SupportsReflexRecovery):
            self._record_anomaly(obs, None, None)
            why = (f"policy {self.ep.policy!r} does not recover" if ignores
                   else "the robot cannot be told to recover (no recover_from_reflex)")
            self.ep.log(obs.t, Event.REFLEX_STOP, node, skill=label)
            return self._finish(obs.t, "reflex_stop", f"the collision reflex stopped the robot in {label!r} "
                                f"at t={obs.t:.3f} s and {why}")
        self.robot.recover_from_reflex()
        if self.phase is Phase.HOLD:
            # The push that was just flagged (or a second one within the hold) set it off: part of
            # the anomaly being handled, so no new one; the hold restarts so the push can end.
            self.ep.log(obs.t, Event.REFLEX_IN_HOLD, node, skill=self.hold.skill)
            self.hold.until = max(self.hold.until, obs.t + self.ex.hold_after_anomaly)
            return None
        return self._interrupt(obs, None, None)

    def _interrupt(self, obs: Observation, verdict: Verdict | None, failure: str | None) -> Episode | None:
        """An anomaly (verdict), a skill failure or a reflex (neither): stop, record, bound, hold."""
        t, label, node = obs.t, self.label, self._current_node()
        if self.skill is not None and self.skill.status == Status.RUNNING:
            self.skill.terminate(Status.INVALID)
        self.robot.stop()
        self.monitor.stop()
        self._expect_contact(False)
        self._record_anomaly(obs, verdict, failure)
        self.node, self.motion = node, None
        for r in self.reverts:
            if r.outcome == "pending":
                r.outcome, r.t_interrupted = "interrupted", t
        if not self.ex.recovery or self.policy.response is not Response.RECOVER:
            self.ep.log(t, Event.ANOMALY_STOPPED, node)
            why = "recovery disabled" if not self.ex.recovery else f"policy {self.ep.policy!r}"
            return self._finish(t, "anomaly_stopped", f"anomaly in {label!r} at t={t:.3f} s with {why}")
        self.recoveries_at[node] = self.recoveries_at.get(node, 0) + 1
        self.in_a_row[node] = self.in_a_row.get(node, 0) + 1
        reason = self._bound_exceeded(node)
        if reason:
            self.ep.log(t, Event.RECOVERY_FAILED, node, reason=reason)
            return self._finish(t, "recovery_failed", reason)
        self.phase, self.hold = Phase.HOLD, _Hold(t + self.ex.hold_after_anomaly, node, label, t)
        self.label, self.skill = "", None
        self._set_active(None)
        return None

    def _bound_exceeded(self, node: str) -> str:
        """Why no further recovery is allowed ("" while one is)."""
        if self.recoveries_at[node] > self.ex.max_recoveries_per_node:
            return (f"node {node!r} needed more than max_recoveries_per_node="
                    f"{self.ex.max_recoveries_per_node} recoveries")
        if len(self.anomalies) > self.ex.max_recoveries:
            return f"the episode needed more than max_recoveries={self.ex.max_recoveries} recoveries"
        return ""

    # --- reverts -------------------------------------------------------------------------------
    def _start_recovery(self, obs: Observation) -> None:
        """End of the hold: perceive, ask the policy, start the revert motion."""
        hold, self.hold = self.hold, None
        node = hold.node
        world = self._world()
        chosen = self.policy.select_target(self.task, node, world, self.rng)
        allowed = candidate_targets(self.task, node)
        if chosen not in allowed:
            raise ValidationError(
                f"policy {self.ep.policy!r} chose {chosen!r} for node {node!r}; allowed: {allowed}"
            )
        path = self.task.chart.revert_path(node, world)
        target, steps = self._escalate(node, chosen)
        revert_pose, pose_of, info = self._start_revert(target, obs.t, obs.pose, world)
        self.reverts.append(RevertRecord(
            t=hold.t, node=node, skill=hold.skill, target=target, chart_path=path, revert_pose=revert_pose,
            pose_of=pose_of, legs=info.get("legs", 1), put_back_at=info.get("put_back_at"), t_revert=obs.t,
            policy_target=chosen, escalated=steps))

    def _escalate(self, node: str, target: str) -> tuple[str, int]:
        """`Executor.escalate_after`: (the target, steps) one static dependency further back per
        anomaly in a row beyond the limit."""
        steps = 0
        if self.ex.escalate_after is not None and self.policy.escalates:
            for _ in range(self.in_a_row.get(node, 0) - self.ex.escalate_after):
                further = self.task.chart.dependency(target)  # static: stable_if ignored
                if further is None:
                    break
                target, steps = further, steps + 1
        return target, steps

    def _start_revert(self, target: str, t: float, pose_now: np.ndarray, world: dict) -> tuple[np.ndarray, str, dict]:
        """Plan the revert from the current node to `target` and start its first leg; returns
        where it ends (pose, pose_of) and the event's extra fields (legs, put_back_at)."""
        legs = self.revert_motion.legs(self.task, self.history, self.node, target, world)
        self.node = target
        info = {"legs": len(legs)} if len(legs) > 1 else {}
        put_back = [leg.pose_of for leg in legs if leg.gripper == "open"]
        if put_back:
            info["put_back_at"] = put_back[0]
        self.motion = _Motion(LegKind.REVERT, legs[0], legs[1:])
        self._start_leg(legs[0], t, pose_now, True, **info)
        return legs[-1].pose, legs[-1].pose_of, info

    def _start_leg(self, leg: Leg, t: float, pose_now: np.ndarray, first: bool, **info) -> None:
        motion = self.motion
        if leg.replan is not None:
            try:
                leg.pose = motion.stand_up.replan(leg, self._world())
            except (KeyError, ValidationError):
                pass  # the object is out of sight or no longer lies: keep the planned pose
        if leg.reperceive:
            leg.pose = self.task[leg.pose_of].resolve_goal(self._world())
            if not motion.todo and self.reverts:  # the last leg: where the revert ends
                self.reverts[-1].revert_pose = leg.pose
        distance = float(np.linalg.norm(leg.pose[:3] - pose_now[:3]))
        duration = max(self.ex.min_revert_duration, distance / self.ex.revert_speed)
        skill = Skill(leg.label, InterpolatedMotion(duration=duration), gripper_before=leg.gripper_before,
                      gripper=leg.gripper, **(self.ex.skill_params or {}))
        skill.setup(self.robot)
        skill.initialise(leg.pose)
        motion.leg = leg
        self.phase, self.label, self.skill = Phase.LEG, leg.label, skill
        # The simulator schedules disturbances by task node and rejects other names: a revert
        # motion is no task node, so none is active during it (nor during the hold before it).
        self._set_active(None)
        if motion.kind is LegKind.STAND_UP:
            self._expect_contact(leg.contact)
            self.monitor.active = False  # a motion no nominal model covers; its samples are unlabelled
            self.ep.log(t, Event.STAND_UP_START if first else Event.STAND_UP_LEG, self.node, pose=leg.pose,
                        duration=duration, **info)
            return
        if self.ex.monitor_reverts:
            self.monitor.start(leg.label, self.node, t, leg.pose)
        else:
            self.monitor.unavailable(leg.label, self.node, t, "monitor_reverts=False")
        self.ep.log(t, Event.REVERT_START if first else Event.REVERT_LEG, self.node, skill=leg.label, target=self.node,
                    revert_pose=leg.pose, pose_of=leg.pose_of, duration=duration, **info)

    def _leg_done(self, obs: Observation) -> Episode | None:
        motion = self.motion
        if motion.kind is LegKind.STAND_UP and self._missed_grasp(obs):
            return None
        if motion.todo:
            self._start_leg(motion.todo.pop(0), obs.t, obs.pose, False)
            return None
        if self.ex.rest_after_revert > 0:
            self._expect_contact(False)  # the hand rests clear of everything
            self.phase, self.rest_until = Phase.REST, obs.t + self.ex.rest_after_revert
            return None
        return self._end_recovery(obs.t)

    def _end_recovery(self, t: float) -> Episode | None:
        if self.motion.kind is LegKind.STAND_UP:
            self._expect_contact(False)
            self.ep.log(t, Event.STAND_UP_DONE, self.node, grasped=not self.motion.leg.after_miss)
        else:
            self.ep.log(t, Event.REVERT_DONE, self.node, skill=self.label)
            if self._extend_revert(t):
                return None
        return self._start_node(self.node, t)

    def _extend_revert(self, t: float) -> bool:
        """On arrival the policy may send the revert on further back (the chart policy: the
        target was chosen because its `stable_if` held and it holds no longer, e.g. the object
        pivoted out of the grasp on the way)."""
        seen: dict[str, dict] = {}

        def perceive() -> dict:
            if "world" not in seen:  # perception is noisy: perceive once, and only if asked
                seen["world"] = self._world()
            return seen["world"]

        further = self.policy.on_arrival(self.task, self.node, perceive)
        if further == self.node:
            return False
        allowed = candidate_targets(self.task, self.node)
        if further not in allowed:
            raise ValidationError(f"policy {self.ep.policy!r} chose {further!r} on arriving at "
                                  f"{self.node!r}; allowed: {allowed}")
        world = perceive()
        stable_if = self.task[self.node].stable_if
        why = (f"{stable_if.describe()} no longer holds" if stable_if is not None
               else f"policy {self.ep.policy!r} chose {further!r} on arrival")
        self.ep.log(t, Event.REVERT_EXTENDED, self.node, target=further, reason=why)
        pending = [r for r in self.reverts if r.outcome == "pending"]
        if pending:
            pending[-1].target, pending[-1].extended_from = further, self.node
        revert_pose, pose_of, _ = self._start_revert(further, t, world[EE_FRAME], world)
        if pending:
            pending[-1].revert_pose, pending[-1].pose_of = revert_pose, pose_of
        return True

    # --- stand-ups -----------------------------------------------------------------------------
    def _wait_for_stand_up(self, name: str, t: float, world: dict) -> Episode | None:
        """`name`'s precondition fails: if it names a remedy (attempts left, the object in sight),
        hold still until the object rests (SETTLE), then stand it up; else the episode ends."""
        requires = self.task[name].requires
        remedy = requires.stand_up if isinstance(requires, Upright) else None
        if remedy is None or self.stand_ups >= self.ex.max_stand_ups or requires.frame not in world:
            return self._precondition_failed(name, t)
        if self.stand_up_return is None:
            self.stand_up_return = world[EE_FRAME].copy()
        self.robot.stop()
        self.label = ""  # waiting is no skill: its samples are unlabelled
        self._set_active(None)
        self.phase = Phase.SETTLE
        self.settle = _Settle(name, remedy, requires.frame, t, world[requires.frame][:3].copy(),
                              t + self.ex.settle_timeout)
        return None

    def _settle(self, t: float) -> Episode | None:
        """While waiting for a fallen object to rest: start its stand-up once it does."""
        s = self.settle
        timed_out = t >= s.until
        if t - s.t_ref < _SETTLE_WINDOW and not timed_out:
            return None
        world = self._world()
        now = world.get(s.frame)
        if now is None:  # out of sight: nothing to wait for (the stand-up logs why it cannot run)
            timed_out = True
        elif np.linalg.norm(now[:3] - s.ref) >= self.ex.settle_speed * (t - s.t_ref) and not timed_out:
            s.ref, s.t_ref = now[:3].copy(), t  # still moving: wait another window
            return None
        if timed_out:
            self.ep.log(t, Event.SETTLE_TIMEOUT, s.node, frame=s.frame, waited=self.ex.settle_timeout)
        if now is not None:  # it may have rolled off the table while the hand waited
            end = self._unreachable(s.node, t, now, f"{s.frame!r}, to be stood up,")
            if end is not None:
                return end
        if self._start_stand_up(s.node, t, world, s.remedy):
            return None
        return self._precondition_failed(s.node, t)

    def _start_stand_up(self, name: str, t: float, world: dict, remedy) -> bool:
        """Start the legs that stand `node.requires.frame` back up; False if it does not lie."""
        frame = self.task[name].requires.frame
        pose_now = world[EE_FRAME]
        # set down where it stood when the episode began: the state the nodes' nominal executions
        # start from (a pre_pick towards an object knocked next to the place zone is not one)
        was = (self.first_world or {}).get(frame)
        plan = StandUpPlan(remedy, frame, None if was is None else was[:2], self.history.home)
        back = pose_now if self.stand_up_return is None else self.stand_up_return
        try:
            legs = plan.legs(world, back)  # ... then back to where the node starts
        except (KeyError, ValidationError) as exc:
            self.ep.log(t, Event.STAND_UP_UNAVAILABLE, name, frame=frame, error=str(exc))
            return False
        self.stand_ups += 1
        self.node = name
        self.motion = _Motion(LegKind.STAND_UP, legs[0], legs[1:], plan)
        self._start_leg(legs[0], t, pose_now, True, frame=frame, attempt=self.stand_ups, legs=len(legs))
        return True

    def _missed_grasp(self, obs: Observation) -> bool:
        """After a stand-up grasp that closed on nothing: lift straight up, then try again."""
        leg = self.motion.leg
        if not leg.check_grasp or gripper_holds(self._world()) is not False:
            return False
        self.ep.log(obs.t, Event.STAND_UP_MISSED, self.node, attempt=self.stand_ups)
        lift = obs.pose.copy()
        lift[2] = max(lift[2], leg.lift_to)
        # the node restarts after the lift: its precondition fails again and the next attempt
        # (if any is left) waits for the object to rest and plans from where it lies then
        self.motion.todo = []
        self._start_leg(Leg(lift, STAND_UP, "", gripper="open", after_miss=True, contact=True), obs.t,
                        obs.pose, False)
        return True

    def _precondition_failed(self, name: str, t: float) -> Episode:
        # e.g. the object lies on its side: re-running the node cannot work, a person must help
        requires = self.task[name].requires
        self.ep.log(t, Event.PRECONDITION_FAILED, name, requires=requires.to_dict())
        return self._finish(t, "precondition_failed", f"{name!r} requires {requires.describe()}, "
                            "which does not hold in the perceived world")

    # --- the robot and the world ---------------------------------------------------------------
    def _set_active(self, name: str | None) -> None:
        if self.tells_node:
            self.robot.set_active_node(name)

    def _expect_contact(self, expected: bool) -> None:
        """Tell a robot that supports it whether the motion now starting makes contact on purpose
        (it raises its collision thresholds meanwhile); told again only when that changes."""
        if expected != self.contact_expected and isinstance(self.robot, SupportsContactMotion):
            self.robot.expect_contact(expected)
            self.contact_expected = expected

    def _world(self) -> dict[str, np.ndarray]:
        world = dict(self.robot.perceive())
        if EE_FRAME not in world and self.last_obs is not None:
            world[EE_FRAME] = self.last_obs.pose.copy()
        return world

    def _unreachable(self, name: str, t: float, pose: np.ndarray, what: str) -> Episode | None:
        """End the episode if the robot reports `pose` outside its workspace."""
        if not isinstance(self.robot, SupportsReachability) or self.robot.reachable(pose):
            return None
        # e.g. the object was knocked off the table: no re-execution can reach it
        self.ep.log(t, Event.GOAL_UNREACHABLE, name, goal=pose)
        return self._finish(t, "goal_unreachable",
                            f"{what} at {np.round(pose[:3], 3).tolist()} is outside the workspace")

    def _finish(self, t: float, outcome: str, reason: str) -> Episode:
        if self.skill is not None and self.skill.status == Status.RUNNING:
            self.skill.terminate(Status.INVALID)
        self.monitor.stop()
        self.robot.stop()
        self._expect_contact(False)
        self._set_active(None)
        self.phase = Phase.DONE
        for r in self.reverts:
            if r.outcome == "pending":
                r.outcome = "unresolved"
        self.ep.anomalies = [a.to_dict() for a in self.anomalies]
        self.ep.reverts = [r.to_dict() for r in self.reverts]
        self.ep.outcome, self.ep.reason = outcome, reason
        self.ep.success = outcome == "success"
        self.ep.log(t, Event.END, None, outcome=outcome, reason=reason)
        return self.ep


#: The step that handles one sample in each phase (DONE has none: the loop has ended).
_STEPS: dict[Phase, Callable[[_Run, Observation], Episode | None]] = {
    Phase.NODE: _Run._step_motion,
    Phase.LEG: _Run._step_motion,
    Phase.HOLD: _Run._step_hold,
    Phase.REST: _Run._step_rest,
    Phase.SETTLE: _Run._step_settle,
}
