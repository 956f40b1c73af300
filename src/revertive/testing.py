"""`FakeRobot`: a small scripted robot implementing `revertive.robot.Robot` for unit tests.

It tracks the commanded pose with a first-order lag, has a two-state gripper that carries an
object frame when closed near it, perceives a dict of frames that tests may move, and can play
scripted wrench bursts (optionally pushing the hand and knocking the held object out) while a
named node runs. No physics engine: every sample is a few numpy operations, deterministic.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from revertive.exceptions import ValidationError
from revertive.robot import Command, Observation, quaternion_slerp

__all__ = ["FakeRobot", "WrenchBurst"]


@dataclass
class WrenchBurst:
    """A scripted disturbance.

    Fires `after` seconds after `node` becomes active (via `set_active_node`; `node=None` means
    `after` seconds after reset), lasts `duration` s, adds `wrench` (6,) to the measured wrench,
    displaces the hand by `push` (3,) metres spread over the burst, and releases the held object
    (it drops to the table height `drop_z`) when `drop_object`, and trips the robot's collision
    reflex when `reflex` (see `FakeRobot.recover_from_reflex`). Each burst fires at most once.
    """

    node: str | None = None
    after: float = 0.2
    duration: float = 0.1
    wrench: tuple[float, ...] = (30.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    push: tuple[float, float, float] = (0.0, 0.0, 0.0)
    drop_object: bool = False
    reflex: bool = False
    fired_at: float | None = field(default=None, compare=False)


class FakeRobot:
    """Scripted robot for tests (implements `revertive.robot.Robot`).

    Parameters
    ----------
    frames : dict of str -> array (7,)
        Perceived object poses by name (position, quaternion x y z w). Tests may move them via
        `robot.frames[name] = ...`. The frame "start" is set to the home pose at every reset.
    home : array (7,), optional
        End-effector pose at reset; default: origin-ish pose 0.5 m above the table.
    dt : float
        Sample period (s).
    tracking_time : float
        Time constant (s) of the first-order tracking of the commanded pose.
    bursts : list of WrenchBurst
        Scripted disturbances.
    attach_radius : float
        A closing gripper grasps the object frame (`held_frame`) when the hand is this close (m).
    place_frame, place_radius : str, float
        `success()` is True when the `held_frame` rests (released) within `place_radius` of
        `place_frame` in the horizontal plane. Without `place_frame`, `success()` is None.
    noise : float
        Standard deviation of Gaussian noise on the measured wrench (N), drawn from the reset rng.

    A burst with `reflex=True` trips a collision reflex, as a Panda's: the hand holds where it
    is, observations say `reflex_active`, and pose commands are ignored until
    `recover_from_reflex()` (gripper commands still act). `n_reflex_recoveries` counts the calls.
    """

    def __init__(
        self,
        frames: dict[str, np.ndarray] | None = None,
        *,
        home: np.ndarray | None = None,
        dt: float = 0.01,
        tracking_time: float = 0.03,
        bursts: list[WrenchBurst] | None = None,
        held_frame: str = "object",
        attach_radius: float = 0.02,
        place_frame: str | None = None,
        place_radius: float = 0.05,
        drop_z: float = 0.0,
        noise: float = 0.0,
    ) -> None:
        self.initial_frames = {k: np.asarray(v, dtype=float).copy() for k, v in (frames or {}).items()}
        self.home = np.array([0.4, 0.0, 0.5, 1.0, 0.0, 0.0, 0.0]) if home is None else np.asarray(home, float)
        if self.home.shape != (7,):
            raise ValidationError(f"FakeRobot home has shape {self.home.shape}, expected (7,)")
        self.dt = float(dt)
        self.tracking_time = float(tracking_time)
        self.bursts = list(bursts or [])
        self.held_frame = held_frame
        self.attach_radius = float(attach_radius)
        self.place_frame = place_frame
        self.place_radius = float(place_radius)
        self.drop_z = float(drop_z)
        self.noise = float(noise)
        self.commands: list[Command] = []
        self.active_nodes: list[tuple[float, str | None]] = []
        self.reset(np.random.default_rng(0))

    # --- Robot protocol -------------------------------------------------------------------------
    def reset(self, rng: np.random.Generator) -> Observation:
        self._rng = rng
        self._t = 0.0
        self.frames = {k: v.copy() for k, v in self.initial_frames.items()}
        self.frames["start"] = self.home.copy()
        self.pose = self.home.copy()
        self.target = self.home.copy()
        self.gripper = "open"
        self.holding = False
        self._grasp_offset = np.zeros(3)
        self._node: str | None = None
        self._node_since = 0.0
        for b in self.bursts:
            b.fired_at = None
        self.commands = []
        self.active_nodes = []
        self.reflex_active = False
        self.n_reflex_recoveries = 0
        return self._observation(np.zeros(6))

    def observe(self) -> Observation:
        self._t += self.dt
        wrench = np.zeros(6)
        push = np.zeros(3)
        for b in self.bursts:
            onset = self._burst_onset(b)
            if onset is None or not (onset <= self._t < onset + b.duration):
                continue
            if b.fired_at is None:
                b.fired_at = self._t
                if b.drop_object and self.holding:
                    self._release(drop=True)
                if b.reflex:
                    self.reflex_active = True
                    self.target = self.pose.copy()
            wrench += np.asarray(b.wrench, dtype=float)
            push += np.asarray(b.push, dtype=float) * self.dt / b.duration
        alpha = min(1.0, self.dt / self.tracking_time)
        self.pose[:3] += alpha * (self.target[:3] - self.pose[:3]) + push
        self.pose[3:] = quaternion_slerp(self.pose[3:], self.target[3:], alpha)
        if self.holding:
            self.frames[self.held_frame][:3] = self.pose[:3] + self._grasp_offset
        if self.noise > 0:
            wrench = wrench + self._rng.normal(0.0, self.noise, 6)
        return self._observation(wrench)

    def command(self, target: Command) -> None:
        self.commands.append(target)
        if target.pose is not None and not self.reflex_active:
            self.target = target.pose.copy()
        if target.gripper == "close" and self.gripper != "close":
            self.gripper = "close"
            obj = self.frames.get(self.held_frame)
            if obj is not None and np.linalg.norm(obj[:3] - self.pose[:3]) <= self.attach_radius:
                self.holding = True
                self._grasp_offset = obj[:3] - self.pose[:3]
        elif target.gripper == "open" and self.gripper != "open":
            self.gripper = "open"
            if self.holding:
                self._release(drop=False)

    def stop(self) -> None:
        self.target = self.pose.copy()

    def recover_from_reflex(self) -> None:
        """Clear the collision reflex: pose commands act again, from the pose the hand holds."""
        self.reflex_active = False
        self.target = self.pose.copy()
        self.n_reflex_recoveries += 1

    def time(self) -> float:
        return self._t

    def perceive(self) -> dict[str, np.ndarray]:
        """The frames, plus the gripper state ("gripper": [opening m, closed 0/1]): 0.08 m open,
        0.06 m closed on the held object, 0 closed on nothing."""
        world = {k: v.copy() for k, v in self.frames.items()}
        closed = self.gripper == "close"
        world["gripper"] = np.array([(0.06 if self.holding else 0.0) if closed else 0.08, float(closed)])
        return world

    # --- extras the executor uses when present ----------------------------------------------------
    def set_active_node(self, name: str | None) -> None:
        """Record which node runs (bursts with `node=name` are timed from this call)."""
        self._node = name
        self._node_since = self._t
        self.active_nodes.append((self._t, name))

    def success(self) -> bool | None:
        """Whether the held object was released inside the place zone (None without a zone)."""
        if self.place_frame is None:
            return None
        obj = self.frames.get(self.held_frame)
        if obj is None or self.holding:
            return False
        zone = self.frames[self.place_frame]
        return bool(np.linalg.norm(obj[:2] - zone[:2]) <= self.place_radius)

    # --- internals ---------------------------------------------------------------------------------
    def _burst_onset(self, b: WrenchBurst) -> float | None:
        if b.fired_at is not None:
            return b.fired_at
        if b.node is None:
            return b.after
        if self._node != b.node:
            return None
        return self._node_since + b.after

    def _release(self, *, drop: bool) -> None:
        self.holding = False
        if drop:
            self.frames[self.held_frame][2] = self.drop_z

    def _observation(self, wrench: np.ndarray) -> Observation:
        return Observation(self._t, self.pose.copy(), wrench, reflex_active=self.reflex_active)
