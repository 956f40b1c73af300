"""A `Robot` over ROS 1 topics (`RosRobot`) and the other end, any `Robot` served on them
(`RobotServer`, what `revertive sim serve --ros TASK` runs on the simulator).

Topics (`RobotTopics`, every name configurable; defaults under /revertive_robot):

- `ee_pose` (geometry_msgs/PoseStamped) and `wrench` (geometry_msgs/WrenchStamped): one pair per
  sample, with the same stamp (the robot's time since its reset); a pair is one `Observation`.
- `gripper_state` (std_msgs/Float64MultiArray): [opening (m), 1 if commanded closed else 0].
- `objects` (tf2_msgs/TFMessage, default /tf): object poses by `child_frame_id`, in the base frame.
- `pose_target` (geometry_msgs/PoseStamped), `gripper_command` (std_msgs/String "open"/"close"),
  `stiffness` (std_msgs/Float64): the commands.
- `active_node` (std_msgs/String): the executor's running node ("" none), which a served
  simulator uses to fire its disturbances; a real robot may ignore it.
- `success` (std_msgs/Bool, latched): the served robot's own task check, published on request
  (`check_success`, std_msgs/Empty); `RosRobot.success()` asks and waits for the answer. A
  served simulator answers on `ground_truth` (std_msgs/String, latched) too: the JSON list of
  the disturbances it fired (`SimEnv.disturbance_log`), for scoring.

Lock-step (`lockstep=True` on both ends): `RosRobot.observe()` first publishes on `tick`
(std_msgs/UInt64) the number of commands it has sent so far, and the server steps only once a
tick has come and that many commands have arrived (ticks and commands travel on different
connections, so the count, not the arrival order, says when a step's commands are in). The
simulation then runs as it does in process, at most as fast as real time; without lock-step it
runs on the wall clock and the executor's commands take effect when they arrive, late when the
machine is short of CPU.

`RosRobot.observe()` blocks until the next pair arrives and returns samples in order, none
skipped. A robot cannot be reset by software: `reset(rng)` returns the next sample (the served
simulator was reset with its trial's seed when it started).
"""

from __future__ import annotations

import json
import logging
import queue
import threading
import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from revertive.exceptions import RevertiveError
from revertive.robot import Command, Observation
from revertive.ros.rospy_env import import_rospy

_log = logging.getLogger(__name__)

__all__ = ["RobotServer", "RobotTopics", "RosRobot"]


class RobotTimeout(RevertiveError, TimeoutError):
    """The robot's topics went silent."""


@dataclass(frozen=True)
class RobotTopics:
    """Topic names of a robot on ROS (see the module docstring)."""

    ee_pose: str = "/revertive_robot/ee_pose"
    wrench: str = "/revertive_robot/wrench"
    gripper_state: str = "/revertive_robot/gripper_state"
    objects: str = "/tf"
    pose_target: str = "/revertive_robot/pose_target"
    gripper_command: str = "/revertive_robot/gripper_command"
    stiffness: str = "/revertive_robot/stiffness"
    active_node: str = "/revertive_robot/active_node"
    success: str = "/revertive_robot/success"
    check_success: str = "/revertive_robot/check_success"
    ground_truth: str = "/revertive_robot/ground_truth"
    tick: str = "/revertive_robot/tick"


def _pose_of(p: Any) -> np.ndarray:
    return np.array([p.position.x, p.position.y, p.position.z, p.orientation.x,
                     p.orientation.y, p.orientation.z, p.orientation.w])


def _set_pose(p: Any, pose: np.ndarray) -> None:
    (p.position.x, p.position.y, p.position.z, p.orientation.x, p.orientation.y,
     p.orientation.z, p.orientation.w) = (float(v) for v in pose)


class RosRobot:
    """The `Robot` protocol over ROS topics (call after `rospy.init_node`).

    Parameters
    ----------
    topics : RobotTopics
    timeout : float
        Seconds `observe()` waits for a sample before raising `RobotTimeout`.
    """

    def __init__(self, topics: RobotTopics | None = None, timeout: float = 5.0,
                 lockstep: bool = False) -> None:
        self.rospy = rospy = import_rospy()
        from geometry_msgs.msg import PoseStamped, WrenchStamped
        from std_msgs.msg import Bool, Empty, Float64, Float64MultiArray, String, UInt64
        from tf2_msgs.msg import TFMessage

        self.topics = t = topics or RobotTopics()
        self.timeout = timeout
        self.lockstep = lockstep
        self._n_sent = 0
        self._samples: queue.Queue[Observation] = queue.Queue()
        self._halves: dict[int, dict[str, np.ndarray]] = {}
        #: Pose or wrench messages whose other half never came with the same stamp (dropped once a
        #: later sample completes; counted, and logged on the first).
        self.n_unmatched_halves = 0
        self._lock = threading.Lock()
        self._objects: dict[str, np.ndarray] = {}
        self._gripper = np.array([np.nan, 0.0])
        self._success: queue.Queue[bool] = queue.Queue()
        self._last: Observation | None = None
        self._start: np.ndarray | None = None
        self._msg = {"PoseStamped": PoseStamped, "String": String, "Float64": Float64,
                     "Empty": Empty}
        sub = rospy.Subscriber
        self._subs = [
            sub(t.ee_pose, PoseStamped, self._half, callback_args="pose", tcp_nodelay=True,
                queue_size=10000),
            sub(t.wrench, WrenchStamped, self._half, callback_args="wrench", tcp_nodelay=True,
                queue_size=10000),
            sub(t.gripper_state, Float64MultiArray, self._on_gripper, queue_size=100),
            sub(t.objects, TFMessage, self._on_tf, queue_size=100),
            sub(t.success, Bool, lambda m: self._success.put(bool(m.data)), queue_size=10),
        ]

        def pub(name: str, cls: Any) -> Any:
            return rospy.Publisher(name, cls, queue_size=100, tcp_nodelay=True)

        self._target, self._grip = pub(t.pose_target, PoseStamped), pub(t.gripper_command, String)
        self._stiff, self._node = pub(t.stiffness, Float64), pub(t.active_node, String)
        self._check = pub(t.check_success, Empty)
        self._tick, self._uint = pub(t.tick, UInt64), UInt64

    # ----------------------------------------------------------------- subscriptions
    def _half(self, msg: Any, kind: str) -> None:
        stamp = msg.header.stamp.to_nsec()
        if kind == "pose":
            value = _pose_of(msg.pose)
        else:
            f, tq = msg.wrench.force, msg.wrench.torque
            value = np.array([f.x, f.y, f.z, tq.x, tq.y, tq.z])
        with self._lock:
            halves = self._halves.setdefault(stamp, {})
            halves[kind] = value
            if len(halves) == 2:
                del self._halves[stamp]
                self._drop_unmatched_before(stamp)
                self._samples.put(Observation(stamp * 1e-9, halves["pose"], halves["wrench"]))

    def _drop_unmatched_before(self, stamp: int) -> None:
        stale = [k for k in self._halves if k < stamp]
        for k in stale:
            if self.n_unmatched_halves == 0:
                _log.warning("robot sample at stamp %d ns has only %s; dropped (later ones are "
                             "counted in n_unmatched_halves)", k, sorted(self._halves[k]))
            self.n_unmatched_halves += len(self._halves.pop(k))

    def _on_gripper(self, msg: Any) -> None:
        with self._lock:
            self._gripper = np.asarray(msg.data[:2], dtype=float)

    def _on_tf(self, msg: Any) -> None:
        with self._lock:
            for tr in msg.transforms:
                p, q = tr.transform.translation, tr.transform.rotation
                self._objects[tr.child_frame_id] = np.array([p.x, p.y, p.z, q.x, q.y, q.z, q.w])

    # ----------------------------------------------------------------- Robot protocol
    def wait_for_connection(self, timeout: float = 30.0) -> None:
        """Block until the robot's end of every command topic is connected."""
        deadline = time.monotonic() + timeout
        pubs = (self._target, self._grip, self._node) + ((self._tick,) if self.lockstep else ())
        while not all(p.get_num_connections() > 0 for p in pubs):
            if time.monotonic() > deadline:
                raise RobotTimeout(f"no robot subscribes to {self.topics.pose_target} and the "
                                   f"other command topics after {timeout} s")
            time.sleep(0.05)

    def reset(self, rng: np.random.Generator | None = None) -> Observation:
        """The next sample (a robot is not reset by software; `rng` is unused)."""
        self.wait_for_connection()
        while not self._samples.empty():  # start from the freshest sample
            self._samples.get_nowait()
        obs = self.observe()
        self._start = obs.pose.copy()
        self._wait_for_objects()
        return obs

    def _wait_for_objects(self) -> None:
        """Block until the first object poses arrived: they come on their own topic, so the first
        sample can be processed before them, and the first node's goal would not be found."""
        deadline = time.monotonic() + self.timeout
        while True:
            with self._lock:
                if self._objects:
                    return
            if time.monotonic() > deadline:
                raise RobotTimeout(f"no object pose on {self.topics.objects} for {self.timeout} s")
            time.sleep(0.01)

    def observe(self) -> Observation:
        if self.lockstep:
            self._tick.publish(self._uint(self._n_sent))
        try:
            obs = self._samples.get(timeout=self.timeout)
        except queue.Empty:
            raise RobotTimeout(f"no sample on {self.topics.ee_pose} + {self.topics.wrench} "
                               f"for {self.timeout} s") from None
        self._last = obs
        if self._start is None:
            self._start = obs.pose.copy()
        return obs

    def command(self, target: Command) -> None:
        if target.pose is not None:
            msg = self._msg["PoseStamped"]()
            msg.header.stamp = self.rospy.Time.now()
            _set_pose(msg.pose, target.pose)
            self._target.publish(msg)
            self._n_sent += 1
        if target.gripper is not None:
            self._grip.publish(self._msg["String"](target.gripper))
            self._n_sent += 1
        if target.stiffness is not None:
            self._stiff.publish(self._msg["Float64"](float(target.stiffness)))
            self._n_sent += 1

    def stop(self) -> None:
        """Hold the last measured pose."""
        if self._last is not None:
            self.command(Command(pose=self._last.pose))

    def time(self) -> float:
        return 0.0 if self._last is None else self._last.t

    def perceive(self) -> dict[str, np.ndarray]:
        with self._lock:
            world = {k: v.copy() for k, v in self._objects.items()}
            world["gripper"] = self._gripper.copy()
        if self._last is not None:
            world["ee"] = self._last.pose.copy()
        if self._start is not None:
            world["start"] = self._start.copy()
        return world

    def set_active_node(self, name: str | None) -> None:
        self._node.publish(self._msg["String"](name or ""))
        self._n_sent += 1

    def success(self) -> bool | None:
        """The robot's own task check, or None when it does not answer within `timeout`."""
        while not self._success.empty():
            self._success.get_nowait()
        self._check.publish(self._msg["Empty"]())
        try:
            return self._success.get(timeout=self.timeout)
        except queue.Empty:
            return None

    def close(self) -> None:
        for s in self._subs:
            s.unregister()
        for p in (self._target, self._grip, self._stiff, self._node, self._check, self._tick):
            p.unregister()


class RobotServer:
    """Serve a `Robot` (the simulator) on `RobotTopics`, in real time.

    Each loop applies the commands received since the previous sample, takes one sample
    (`robot.observe()`), publishes it (pose and wrench with the sample's time as stamp), the
    gripper state and the perceived objects on `objects`, then sleeps until the sample's time has
    come on the wall clock. A loop that falls behind is counted in `n_late` (then it runs as
    fast as it can until it has caught up). Call after `rospy.init_node`.
    """

    def __init__(self, robot: Any, topics: RobotTopics | None = None, base_frame: str = "world",
                 lockstep: bool = False) -> None:
        self.rospy = rospy = import_rospy()
        from geometry_msgs.msg import PoseStamped, WrenchStamped
        from std_msgs.msg import Bool, Empty, Float64, Float64MultiArray, String, UInt64
        from tf2_msgs.msg import TFMessage

        self.lockstep = lockstep
        self._n_received = 0
        self._ticks: queue.Queue[int] = queue.Queue()

        self.robot, self.topics, self.base_frame = robot, topics or RobotTopics(), base_frame
        t = self.topics
        self._inbox: queue.Queue[tuple[str, Any]] = queue.Queue()
        self.n_samples = self.n_late = 0
        self._cls = {"PoseStamped": PoseStamped, "WrenchStamped": WrenchStamped,
                     "Float64MultiArray": Float64MultiArray, "TFMessage": TFMessage, "Bool": Bool}

        def pub(name: str, cls: Any, latch: bool = False) -> Any:
            return rospy.Publisher(name, cls, queue_size=1000, tcp_nodelay=True, latch=latch)

        self._pose, self._wrench = pub(t.ee_pose, PoseStamped), pub(t.wrench, WrenchStamped)
        self._gripper = pub(t.gripper_state, Float64MultiArray)
        self._objects, self._success = pub(t.objects, TFMessage), pub(t.success, Bool, True)
        self._truth = pub(t.ground_truth, String, True)
        self._string = String

        def inbox(kind: str):
            return lambda msg: self._inbox.put((kind, msg))

        sub = rospy.Subscriber
        self._subs = [sub(t.pose_target, PoseStamped, inbox("pose"), tcp_nodelay=True),
                      sub(t.gripper_command, String, inbox("gripper"), tcp_nodelay=True),
                      sub(t.stiffness, Float64, inbox("stiffness"), tcp_nodelay=True),
                      sub(t.active_node, String, inbox("node"), tcp_nodelay=True),
                      sub(t.check_success, Empty, inbox("success"), tcp_nodelay=True),
                      sub(t.tick, UInt64, lambda m: self._ticks.put(int(m.data)),
                          tcp_nodelay=True, queue_size=1000)]

    def _apply(self) -> None:
        while True:
            try:
                kind, msg = self._inbox.get_nowait()
            except queue.Empty:
                return
            self._n_received += kind != "success"
            if kind == "pose":
                self.robot.command(Command(pose=_pose_of(msg.pose)))
            elif kind == "gripper":
                if msg.data in ("open", "close"):
                    self.robot.command(Command(gripper=msg.data))
                else:
                    self.rospy.logwarn("gripper command %r is not 'open' or 'close'", msg.data)
            elif kind == "stiffness":
                self.robot.command(Command(stiffness=float(msg.data)))
            elif kind == "node":
                self.robot.set_active_node(msg.data or None)
            elif kind == "success":
                log = getattr(self.robot, "disturbance_log", None)  # a simulator's ground truth
                if callable(log):
                    self._truth.publish(self._string(json.dumps(log())))
                self._success.publish(self._cls["Bool"](bool(self.robot.success())))

    def _publish(self, obs: Observation) -> None:
        import genpy

        ns = int(round(obs.t * 1e9))
        stamp = genpy.Time(ns // 1_000_000_000, ns % 1_000_000_000)
        pose = self._cls["PoseStamped"]()
        pose.header.stamp, pose.header.frame_id = stamp, self.base_frame
        _set_pose(pose.pose, obs.pose)
        wrench = self._cls["WrenchStamped"]()
        wrench.header.stamp, wrench.header.frame_id = stamp, "ft_sensor"
        f, tq = wrench.wrench.force, wrench.wrench.torque
        f.x, f.y, f.z, tq.x, tq.y, tq.z = (float(v) for v in obs.wrench)
        world = self.robot.perceive()
        self._gripper.publish(self._cls["Float64MultiArray"](
            data=[float(v) for v in world.pop("gripper", [np.nan, 0.0])]))
        from geometry_msgs.msg import TransformStamped

        tf = self._cls["TFMessage"]()
        for name, p in world.items():
            if name in ("ee", "start"):
                continue
            tr = TransformStamped()
            tr.header.stamp, tr.header.frame_id, tr.child_frame_id = stamp, self.base_frame, name
            v, q = tr.transform.translation, tr.transform.rotation
            v.x, v.y, v.z, q.x, q.y, q.z, q.w = (float(x) for x in p[:7])
            tf.transforms.append(tr)
        self._objects.publish(tf)
        self._wrench.publish(wrench)
        self._pose.publish(pose)

    def _wait_for_tick(self) -> bool:
        """Lock-step: True once a tick has come and every command it counts was applied."""
        try:
            n_sent = self._ticks.get(timeout=0.1)
        except queue.Empty:
            return False
        deadline = time.monotonic() + 5.0
        while self._n_received < n_sent and time.monotonic() < deadline:
            time.sleep(0.0005)
            self._apply()
        if self._n_received < n_sent:
            self.rospy.logwarn("lock-step: %d commands announced, %d arrived in 5 s",
                               n_sent, self._n_received)
        return True

    def serve(self, first: Observation, duration: float | None = None) -> None:
        """Publish `first` (the sample after the robot's reset), then run until shutdown or
        `duration` simulated seconds."""
        self._publish(first)
        t0_wall, t0 = time.monotonic(), first.t
        while not self.rospy.is_shutdown():
            self._apply()
            if self.lockstep and not self._wait_for_tick():
                continue
            obs = self.robot.observe()
            self.n_samples += 1
            self._publish(obs)
            if duration is not None and obs.t - t0 >= duration:
                return
            ahead = (obs.t - t0) - (time.monotonic() - t0_wall)
            if ahead > 0:
                time.sleep(ahead)
            elif ahead < -0.01 and self.lockstep:  # it waited for the client: a new time origin
                t0_wall, t0 = time.monotonic(), obs.t
            elif ahead < -0.01:
                self.n_late += 1
