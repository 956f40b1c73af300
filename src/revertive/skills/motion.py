"""Motion generators with the movement_primitives API shape.

`imitate(T, Y)`, `configure(start=, goal=)`, `step()`, `open_loop()`. Poses are (7,) arrays:
position (m) then quaternion (x, y, z, w), the layout of `revertive.robot.Observation.pose`.
`configure` plans the whole open-loop trajectory once; `sample(t)` reads it at any time (the skill
is driven by the robot's clock, whatever its rate); `step()` walks it by `dt`.
"""

from __future__ import annotations

import numpy as np
from scipy.interpolate import CubicSpline

from revertive._extras import require
from revertive._validation import check_is_fitted, check_scalar, check_sequences
from revertive.exceptions import FileFormatError, ValidationError
from revertive.robot import quaternion_slerp, wxyz_to_xyzw, xyzw_to_wxyz

__all__ = [
    "DMPMotion",
    "InterpolatedMotion",
    "minimum_jerk",
    "motion_from_dict",
    "quaternion_slerp",
]

_FORMAT_VERSION = 1


def _check_pose(pose: np.ndarray, name: str) -> np.ndarray:
    p = np.asarray(pose, dtype=float).reshape(-1)
    if p.shape != (7,):
        raise ValidationError(f"{name} has shape {p.shape}, expected (7,) (position + quaternion)")
    if not np.all(np.isfinite(p)):
        raise ValidationError(f"{name} has non-finite values: {p.tolist()}")
    n = np.linalg.norm(p[3:])
    if n < 1e-9:
        raise ValidationError(f"{name} has a zero quaternion")
    return np.concatenate([p[:3], p[3:] / n])


def _continuous_quaternions(Q: np.ndarray) -> np.ndarray:
    """Flip signs so consecutive quaternions lie in the same hemisphere (q and -q are one rotation)."""
    Q = Q / np.linalg.norm(Q, axis=1, keepdims=True)
    out = Q.copy()
    for i in range(1, len(out)):
        if np.dot(out[i - 1], out[i]) < 0.0:
            out[i] = -out[i]
    return out


def minimum_jerk(s: np.ndarray) -> np.ndarray:
    """Minimum-jerk time scaling 10 s^3 - 15 s^4 + 6 s^5 of normalised time `s`, clipped to [0, 1]."""
    s = np.clip(np.asarray(s, dtype=float), 0.0, 1.0)
    return s**3 * (10.0 - 15.0 * s + 6.0 * s**2)


class _MotionBase:
    """Shared sampling of a planned trajectory (`T_` (n,), `Y_` (n, 7))."""

    dt: float
    T_: np.ndarray | None = None
    Y_: np.ndarray | None = None

    def _require_plan(self) -> None:
        if self.Y_ is None:
            raise ValidationError(
                f"{type(self).__name__} has no plan: call configure(start=..., goal=...) first"
            )

    @property
    def duration_(self) -> float:
        self._require_plan()
        return float(self.T_[-1])

    def open_loop(self) -> tuple[np.ndarray, np.ndarray]:
        """The planned trajectory: times (n,) from 0 and poses (n, 7)."""
        self._require_plan()
        return self.T_.copy(), self.Y_.copy()

    def sample(self, t: float) -> np.ndarray:
        """The planned pose (7,) at time `t` (s since the motion start); holds the ends."""
        self._require_plan()
        T, Y = self.T_, self.Y_
        if t <= T[0]:
            return Y[0].copy()
        if t >= T[-1]:
            return Y[-1].copy()
        i = int(np.searchsorted(T, t, side="right")) - 1
        f = (t - T[i]) / (T[i + 1] - T[i])
        pos = Y[i, :3] + f * (Y[i + 1, :3] - Y[i, :3])
        return np.concatenate([pos, quaternion_slerp(Y[i, 3:], Y[i + 1, 3:], f)])

    def reset(self) -> None:
        """Rewind `step()` to the start of the plan."""
        self._t = 0.0

    def step(self) -> np.ndarray:
        """Advance by `dt` and return the planned pose (7,) there."""
        self._require_plan()
        self._t = getattr(self, "_t", 0.0) + self.dt
        return self.sample(self._t)


class InterpolatedMotion(_MotionBase):
    """Point-to-point Cartesian motion: minimum-jerk or cubic-spline position, slerp orientation.

    Parameters
    ----------
    duration : float
        Motion time (s).
    profile : {"minimum_jerk", "cubic"}
        Time scaling: minimum jerk (zero velocity and acceleration at both ends) or a clamped cubic
        spline through `via` points (zero end velocities, like a joint trajectory server).
    via : array (k, 3), optional
        Offsets (m) from the straight start-goal line at evenly spaced intermediate times, through
        which the cubic spline passes (cubic profile only).
    dt : float
        Planning resolution and `step()` period (s).
    """

    def __init__(
        self,
        duration: float = 2.0,
        profile: str = "minimum_jerk",
        via: np.ndarray | None = None,
        dt: float = 0.005,
    ) -> None:
        self.duration = duration
        self.profile = profile
        self.via = via
        self.dt = dt

    def imitate(self, T: np.ndarray, Y: np.ndarray) -> InterpolatedMotion:
        """Take the duration of a demonstration (the path itself is not learned)."""
        T = np.asarray(T, dtype=float).reshape(-1)
        if T.size < 2:
            raise ValidationError(f"demonstration has {T.size} samples, at least 2 are needed")
        self.duration = float(T[-1] - T[0])
        return self

    def configure(self, start: np.ndarray | None = None, goal: np.ndarray | None = None) -> InterpolatedMotion:
        """Plan from `start` to `goal` (poses (7,)); None keeps the previous one."""
        check_scalar(self.duration, "duration", min_val=0.0, include_min=False)
        check_scalar(self.dt, "dt", min_val=0.0, include_min=False)
        if self.profile not in ("minimum_jerk", "cubic"):
            raise ValidationError(
                f"profile must be 'minimum_jerk' or 'cubic', got {self.profile!r}"
            )
        self.start_ = _check_pose(start, "start") if start is not None else getattr(self, "start_", None)
        self.goal_ = _check_pose(goal, "goal") if goal is not None else getattr(self, "goal_", None)
        if self.start_ is None or self.goal_ is None:
            raise ValidationError("InterpolatedMotion.configure needs a start and a goal the first time")
        n = max(2, int(np.ceil(self.duration / self.dt)) + 1)
        T = np.linspace(0.0, self.duration, n)
        if self.profile == "minimum_jerk":
            s = minimum_jerk(T / self.duration)
            pos = self.start_[:3] + s[:, None] * (self.goal_[:3] - self.start_[:3])
        else:
            via = np.zeros((0, 3)) if self.via is None else np.asarray(self.via, dtype=float).reshape(-1, 3)
            knots_t = np.linspace(0.0, self.duration, len(via) + 2)
            line = self.start_[:3] + (knots_t / self.duration)[:, None] * (self.goal_[:3] - self.start_[:3])
            knots = line.copy()
            knots[1:-1] += via
            pos = CubicSpline(knots_t, knots, bc_type="clamped")(T)
            s = minimum_jerk(T / self.duration)
        quat = quaternion_slerp(self.start_[3:], self.goal_[3:], s)
        self.T_, self.Y_ = T, np.hstack([pos, quat])
        self.reset()
        return self

    def to_dict(self) -> dict:
        via = None if self.via is None else np.asarray(self.via, float).tolist()
        return {"class": "InterpolatedMotion", "version": _FORMAT_VERSION,
                "params": {"duration": float(self.duration), "profile": self.profile,
                           "via": via, "dt": float(self.dt)}}


def _to_wxyz(Y: np.ndarray) -> np.ndarray:
    """Poses (n, 7) with scalar-first quaternions, the order movement_primitives uses."""
    return np.hstack([Y[:, :3], xyzw_to_wxyz(Y[:, 3:7])])


def _to_xyzw(Y: np.ndarray) -> np.ndarray:
    return np.hstack([Y[:, :3], wxyz_to_xyzw(Y[:, 3:7])])


class DMPMotion(_MotionBase):
    """Cartesian DMP (`movement_primitives.dmp.CartesianDMP`) learned by imitation.

    Several demonstrations are time-normalised to their mean duration and their forcing-term
    weights averaged. `configure(start=, goal=)` re-targets the learned shape; the plan is the
    DMP's open loop over its execution time (the skill then holds the goal until it settles; the
    open loop is not run longer because the learned forcing term extrapolates badly past the end).

    Parameters
    ----------
    n_weights_per_dim : int
        Radial basis functions per dimension of the forcing term.
    dt : float
        Integration step, output period and `step()` period (s). The open loop is integrated
        at `dt` itself rather than movement_primitives' 1 ms internal step: 2.3 times faster
        per `configure`, quaternions within 1.2e-4, positions identical (docs/performance.md).
    alpha_y, beta_y : float
        Transformation-system gains (critically damped when beta_y = alpha_y / 4).
    regularization : float
        Ridge coefficient of the weight regression.
    generalization : {"chord", "raw"}
        How the position path follows a new start and goal. "raw": the DMP's own re-targeting
        (the forcing term is learned in world coordinates, so a new start-goal direction bends
        the path sideways). "chord": the DMP reproduces the demonstrated path, which is then
        mapped so that the demo's start-goal chord becomes the new one (stretched along it,
        rotated by the smallest rotation); deviations from the chord keep their size in metres,
        so a 5 cm lift stays a 5 cm lift. Demonstrations shorter than 1 cm fall back to "raw".
        Orientation is always the DMP's own re-targeting.
    """

    def __init__(
        self,
        n_weights_per_dim: int = 30,
        dt: float = 0.005,
        alpha_y: float = 25.0,
        beta_y: float = 6.25,
        regularization: float = 1e-6,
        generalization: str = "chord",
    ) -> None:
        self.n_weights_per_dim = n_weights_per_dim
        self.dt = dt
        self.alpha_y = alpha_y
        self.beta_y = beta_y
        self.regularization = regularization
        self.generalization = generalization

    def _new_dmp(self, execution_time: float):
        require("sim", {"movement_primitives": "movement_primitives"}, "CartesianDMPMotion")
        from movement_primitives.dmp import CartesianDMP

        return CartesianDMP(
            execution_time=execution_time, dt=self.dt, n_weights_per_dim=self.n_weights_per_dim,
            alpha_y=self.alpha_y, beta_y=self.beta_y, int_dt=self.dt,
        )

    def imitate(
        self, T: np.ndarray | list[np.ndarray], Y: np.ndarray | list[np.ndarray]
    ) -> DMPMotion:
        """Learn from one demonstration (T (n,), Y (n, 7)) or lists of several.

        Returns self. Discards any earlier fit.
        """
        check_scalar(self.n_weights_per_dim, "n_weights_per_dim", kind=int, min_val=2)
        check_scalar(self.dt, "dt", min_val=0.0, include_min=False)
        if isinstance(Y, np.ndarray) and Y.ndim == 2:
            Ts, Ys = [T], [Y]
        else:
            Ts, Ys = list(T), list(Y)
        if len(Ts) != len(Ys):
            raise ValidationError(f"{len(Ts)} time vectors for {len(Ys)} demonstrations")
        Ys = check_sequences(Ys, n_features=7, min_length=3, name="Y")
        norm_T = []
        for i, (t, y) in enumerate(zip(Ts, Ys, strict=True)):
            t = np.asarray(t, dtype=float).reshape(-1)
            if t.shape != (len(y),):
                raise ValidationError(f"demonstration {i}: T has shape {t.shape}, expected ({len(y)},)")
            if not np.all(np.diff(t) > 0):
                raise ValidationError(f"demonstration {i}: T is not strictly increasing")
            norm_T.append(t - t[0])
        duration = float(np.mean([t[-1] for t in norm_T]))
        weights, starts, goals = [], [], []
        for t, y in zip(norm_T, Ys, strict=True):
            y = np.hstack([y[:, :3], _continuous_quaternions(y[:, 3:])])
            t_scaled = t * (duration / t[-1])
            dmp = self._new_dmp(duration)
            dmp.imitate(t_scaled, _to_wxyz(y), regularization_coefficient=self.regularization)
            weights.append(dmp.get_weights())
            starts.append(y[0])
            goals.append(y[-1])
        self.execution_time_ = duration
        self.weights_ = np.mean(weights, axis=0)
        self.demo_start_ = _check_pose(np.mean(starts, axis=0), "demo start")
        self.demo_goal_ = _check_pose(np.mean(goals, axis=0), "demo goal")
        self.n_demonstrations_ = len(Ys)
        self.start_, self.goal_ = self.demo_start_.copy(), self.demo_goal_.copy()
        self.T_ = self.Y_ = None
        return self

    def configure(self, start: np.ndarray | None = None, goal: np.ndarray | None = None) -> DMPMotion:
        """Re-target the learned motion to `start` -> `goal` (None keeps the previous one)."""
        check_is_fitted(self, "weights_")
        if self.generalization not in ("chord", "raw"):
            raise ValidationError(f"generalization must be 'chord' or 'raw', got {self.generalization!r}")
        if start is not None:
            self.start_ = _check_pose(start, "start")
        if goal is not None:
            self.goal_ = _check_pose(goal, "goal")
        dmp = self._new_dmp(self.execution_time_)
        dmp.set_weights(self.weights_)
        goal_q = self.goal_[3:] if np.dot(self.goal_[3:], self.start_[3:]) >= 0 else -self.goal_[3:]
        demo_chord = self.demo_goal_[:3] - self.demo_start_[:3]
        new_chord = self.goal_[:3] - self.start_[:3]
        chord = self.generalization == "chord" and np.linalg.norm(demo_chord) > 0.01
        # With "chord", positions run from the demo's own start to its goal and are mapped below.
        p0, p1 = (self.demo_start_[:3], self.demo_goal_[:3]) if chord else (self.start_[:3], self.goal_[:3])
        start_wxyz = _to_wxyz(np.concatenate([p0, self.start_[3:]])[None])[0]
        goal_wxyz = _to_wxyz(np.concatenate([p1, goal_q])[None])[0]
        dmp.configure(start_y=start_wxyz, goal_y=goal_wxyz)
        T, Y = dmp.open_loop()
        Y = _to_xyzw(np.asarray(Y))
        if chord:
            Y[:, :3] = _map_chord(Y[:, :3] - p0, demo_chord, new_chord) + self.start_[:3]
        Y[:, 3:] /= np.linalg.norm(Y[:, 3:], axis=1, keepdims=True)
        self.T_, self.Y_ = np.asarray(T, dtype=float), Y
        self.reset()
        return self

    def to_dict(self) -> dict:
        """JSON-ready description (hyperparameters and learned arrays as lists)."""
        check_is_fitted(self, "weights_")
        return {
            "class": "DMPMotion", "version": _FORMAT_VERSION,
            "params": {"n_weights_per_dim": self.n_weights_per_dim, "dt": self.dt,
                       "alpha_y": self.alpha_y, "beta_y": self.beta_y,
                       "regularization": self.regularization,
                       "generalization": self.generalization},
            "fitted": {"execution_time_": self.execution_time_, "weights_": self.weights_.tolist(),
                       "demo_start_": self.demo_start_.tolist(), "demo_goal_": self.demo_goal_.tolist(),
                       "n_demonstrations_": self.n_demonstrations_},
        }


def _smallest_rotation(u0: np.ndarray, u1: np.ndarray) -> np.ndarray:
    """Rotation matrix turning unit vector u0 onto unit vector u1 about their common normal."""
    v = np.cross(u0, u1)
    c = float(np.dot(u0, u1))
    if c < -1.0 + 1e-9:  # opposite: half a turn about any axis perpendicular to u0
        axis = np.cross(u0, [1.0, 0.0, 0.0])
        if np.linalg.norm(axis) < 1e-6:
            axis = np.cross(u0, [0.0, 1.0, 0.0])
        axis /= np.linalg.norm(axis)
        return 2.0 * np.outer(axis, axis) - np.eye(3)
    vx = np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])
    return np.eye(3) + vx + vx @ vx / (1.0 + c)


def _map_chord(P: np.ndarray, demo_chord: np.ndarray, new_chord: np.ndarray) -> np.ndarray:
    """Map positions P (relative to the demo start) from the demo chord to the new one.

    The component along the chord is stretched by |new| / |demo|; the perpendicular deviation is
    kept in metres; both are turned by the smallest rotation between the chord directions.
    """
    n0, n1 = np.linalg.norm(demo_chord), np.linalg.norm(new_chord)
    u0 = demo_chord / n0
    along = P @ u0
    perp = P - np.outer(along, u0)
    if n1 < 1e-9:  # start == goal: keep only the deviation, which returns to zero at the end
        return perp
    R = _smallest_rotation(u0, new_chord / n1)
    return np.outer(along * (n1 / n0), u0) @ R.T + perp @ R.T


def motion_from_dict(d: dict, source: str = "<dict>") -> DMPMotion | InterpolatedMotion:
    """Rebuild a motion saved with `to_dict()`; errors name `source` and the bad field."""
    if not isinstance(d, dict) or "class" not in d:
        raise FileFormatError(f"{source}: not a motion description (no 'class' field)")
    if d.get("version") != _FORMAT_VERSION:
        raise FileFormatError(f"{source}: motion format version {d.get('version')!r}, expected {_FORMAT_VERSION}")
    params = d.get("params", {})
    try:
        if d["class"] == "InterpolatedMotion":
            return InterpolatedMotion(**params)
        if d["class"] == "DMPMotion":
            m = DMPMotion(**params)
            f = d["fitted"]
            m.execution_time_ = float(f["execution_time_"])
            m.weights_ = np.asarray(f["weights_"], dtype=float)
            if m.weights_.shape != (6 * m.n_weights_per_dim,):
                raise FileFormatError(
                    f"{source}: weights_ has shape {m.weights_.shape}, expected ({6 * m.n_weights_per_dim},)"
                )
            m.demo_start_ = _check_pose(f["demo_start_"], "demo_start_")
            m.demo_goal_ = _check_pose(f["demo_goal_"], "demo_goal_")
            m.n_demonstrations_ = int(f["n_demonstrations_"])
            m.start_, m.goal_ = m.demo_start_.copy(), m.demo_goal_.copy()
            return m
    except (KeyError, TypeError) as exc:
        raise FileFormatError(f"{source}: missing or bad field {exc}") from None
    raise FileFormatError(f"{source}: unknown motion class {d['class']!r}")
