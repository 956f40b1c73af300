"""Seeded synthetic skill executions for the introspection benchmarks and tests.

Each skill is a smooth 13-D trajectory (position, quaternion x y z w, force, torque): a
minimum-jerk reach from a start to a goal through a via point, a rotation about a fixed axis, a
wrench made of a sensor bias, an inertial term, an optional contact ramp (grasp-like) and noise.
Executions vary in duration (`time_warp`), in the placement of the goal (`extra_variation`), in
which via point they pass (`n_modes` > 1 gives multimodal executions) and by a slow random drift.

Disturbed copies imitate a collision: a short half-sine burst on the wrench channels plus a pose
shift that ramps in during the burst and then decays to a residual offset, at a random onset.
`strength` scales both.

Everything is drawn from explicit `numpy.random.Generator`s: the skills from `random_state` at
construction, each execution from the generator passed to `nominal` / `disturbed`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from revertive._validation import check_random_state, check_scalar
from revertive.exceptions import ValidationError

__all__ = ["Disturbance", "SyntheticSkills"]


@dataclass(frozen=True)
class Disturbance:
    """Ground truth of one injected disturbance (sample indices)."""

    onset: int
    length: int
    force: tuple[float, float, float]
    shift: tuple[float, float, float]


@dataclass(frozen=True)
class _Template:
    start: np.ndarray  # (3,)
    goal: np.ndarray  # (3,)
    vias: np.ndarray  # (n_modes, 3) bump directions
    axis: np.ndarray  # (3,) unit rotation axis
    angle: float
    q0: np.ndarray  # (4,) x y z w
    bias: np.ndarray  # (6,)
    contact: np.ndarray  # (6,) wrench at full contact (zeros: no contact)
    contact_at: float  # phase where contact ramps in


def _quat_mul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product of (..., 4) quaternions in x y z w order."""
    ax, ay, az, aw = np.moveaxis(a, -1, 0)
    bx, by, bz, bw = np.moveaxis(b, -1, 0)
    return np.stack([
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
        aw * bw - ax * bx - ay * by - az * bz,
    ], axis=-1)


class SyntheticSkills:
    """A family of skill-like trajectory generators.

    Parameters
    ----------
    n_skills : int, default 4
    n_samples : int, default 150
        Nominal number of samples of an execution (before time warping).
    time_warp : float, default 0.1
        Executions last n_samples * (1 + u), u uniform in [-time_warp, time_warp].
    extra_variation : float, default 1.0
        Scale of the goal placement variation between executions (1.0 = 1 cm std).
    n_modes : int, default 1
        Number of alternative via points an execution chooses from (multimodal variation).
    noise : float, default 1.0
        Scale of the sensor noise.
    random_state : int, Generator or None, default 0
        Draws the skills themselves.
    """

    def __init__(
        self,
        n_skills: int = 4,
        n_samples: int = 150,
        *,
        time_warp: float = 0.1,
        extra_variation: float = 1.0,
        n_modes: int = 1,
        noise: float = 1.0,
        random_state: int | np.random.Generator | None = 0,
    ) -> None:
        check_scalar(n_skills, "n_skills", kind=int, min_val=1)
        check_scalar(n_samples, "n_samples", kind=int, min_val=20)
        check_scalar(time_warp, "time_warp", min_val=0.0, max_val=0.9)
        check_scalar(extra_variation, "extra_variation", min_val=0.0)
        check_scalar(n_modes, "n_modes", kind=int, min_val=1)
        check_scalar(noise, "noise", min_val=0.0)
        self.n_skills = n_skills
        self.n_samples = n_samples
        self.time_warp = time_warp
        self.extra_variation = extra_variation
        self.n_modes = n_modes
        self.noise = noise
        self.random_state = random_state
        rng = check_random_state(random_state)
        self.skills = tuple(f"skill_{i}" for i in range(n_skills))
        self._templates = {}
        position = np.array([0.6, -0.2, 0.2])
        for name in self.skills:
            goal = position + rng.uniform(-0.15, 0.15, 3)
            vias = rng.normal(0.0, 0.05, (n_modes, 3))
            axis = rng.normal(size=3)
            q0 = rng.normal(size=4)
            has_contact = rng.random() < 0.5
            contact = np.concatenate([rng.normal(0, 5.0, 3), rng.normal(0, 0.3, 3)])
            self._templates[name] = _Template(
                start=position.copy(),
                goal=goal,
                vias=vias,
                axis=axis / np.linalg.norm(axis),
                angle=float(rng.uniform(-0.6, 0.6)),
                q0=q0 / np.linalg.norm(q0),
                bias=np.concatenate([rng.normal(0, 3.0, 3), rng.normal(0, 0.2, 3)]),
                contact=contact if has_contact else np.zeros(6),
                contact_at=float(rng.uniform(0.5, 0.8)),
            )
            position = goal  # skills chain: the next starts where this one ends

    def _template(self, skill: str) -> _Template:
        if skill not in self._templates:
            raise ValidationError(f"unknown synthetic skill {skill!r}; known: {list(self.skills)}")
        return self._templates[skill]

    def _one(self, skill: str, rng: np.random.Generator) -> np.ndarray:
        tpl = self._template(skill)
        warp = rng.uniform(-self.time_warp, self.time_warp) if self.time_warp else 0.0
        n = max(20, int(round(self.n_samples * (1.0 + warp))))
        s = np.linspace(0.0, 1.0, n)
        h = 10 * s**3 - 15 * s**4 + 6 * s**5  # minimum-jerk phase
        goal = tpl.goal + rng.normal(0.0, 0.01 * self.extra_variation, 3)
        start = tpl.start + rng.normal(0.0, 0.002, 3)
        via = tpl.vias[rng.integers(self.n_modes)]
        # slow drift: two random low-frequency sines per axis (2 mm)
        freq = rng.uniform(0.5, 2.0, (2, 3))
        phase = rng.uniform(0, 2 * np.pi, (2, 3))
        drift = 0.001 * np.sum(np.sin(2 * np.pi * freq[:, None, :] * s[None, :, None]
                                      + phase[:, None, :]), axis=0)
        pos = start + (goal - start) * h[:, None] + via * np.sin(np.pi * s)[:, None] + drift
        angle = (tpl.angle + rng.normal(0.0, 0.03 * self.extra_variation)) * h
        rot = np.concatenate([np.sin(angle / 2)[:, None] * tpl.axis, np.cos(angle / 2)[:, None]],
                             axis=1)
        quat = _quat_mul(rot, np.broadcast_to(tpl.q0, rot.shape))
        # wrench: bias + inertial force (proportional to acceleration) + contact ramp
        acc = np.gradient(np.gradient(pos, axis=0), axis=0) * n**2
        contact = 1.0 / (1.0 + np.exp(-(s - tpl.contact_at) / 0.03))
        wrench = (tpl.bias + np.concatenate([2.0 * acc, np.zeros((n, 3))], axis=1)
                  + contact[:, None] * tpl.contact * rng.uniform(0.8, 1.2))
        scale = self.noise
        pos = pos + rng.normal(0.0, 0.0005 * scale, pos.shape)
        quat = quat + rng.normal(0.0, 0.001 * scale, quat.shape)
        quat /= np.linalg.norm(quat, axis=1, keepdims=True)
        wrench = wrench + np.concatenate([rng.normal(0.0, 0.3 * scale, (n, 3)),
                                          rng.normal(0.0, 0.02 * scale, (n, 3))], axis=1)
        return np.concatenate([pos, quat, wrench], axis=1)

    def nominal(self, skill: str, n: int, rng: np.random.Generator) -> list[np.ndarray]:
        """`n` nominal executions of `skill`, each an array of shape (n_i, 13)."""
        check_scalar(n, "n", kind=int, min_val=0)
        return [self._one(skill, rng) for _ in range(n)]

    def disturb(self, X: np.ndarray, rng: np.random.Generator, *, strength: float = 1.0,
                onset: int | None = None, time_scale: float = 1.0
                ) -> tuple[np.ndarray, Disturbance]:
        """A disturbed copy of one execution and the disturbance's ground truth.

        `time_scale` stretches the burst (5-15 samples at 1) for data sampled `time_scale` times
        faster, so that the same draws give the same pulse in seconds at every rate.
        """
        check_scalar(strength, "strength", min_val=0.0)
        check_scalar(time_scale, "time_scale", min_val=0.0, include_min=False)
        X = np.array(X, dtype=float)
        n = X.shape[0]
        length = max(1, round(int(rng.integers(5, 16)) * time_scale))
        if onset is None:
            onset = int(rng.integers(int(0.15 * n), max(int(0.75 * n), int(0.15 * n) + 1)))
        if not 0 <= onset < n:
            raise ValidationError(f"onset {onset} is outside the execution (0..{n - 1})")
        direction = rng.normal(size=3)
        direction /= np.linalg.norm(direction)
        force = strength * rng.uniform(10.0, 20.0) * direction
        torque = strength * rng.uniform(0.5, 1.5) * rng.normal(size=3) / np.sqrt(3)
        shift_dir = rng.normal(size=3)
        shift = strength * rng.uniform(0.01, 0.02) * shift_dir / np.linalg.norm(shift_dir)
        k = np.arange(n - onset)
        burst = np.where(k < length, np.sin(np.pi * (k + 0.5) / length), 0.0)
        ramp = np.minimum((k + 1) / length, 1.0)
        decay = np.where(k < length, 1.0,
                         0.3 + 0.7 * np.exp(-(k - length) / (40.0 * time_scale)))
        X[onset:, 7:10] += burst[:, None] * force
        X[onset:, 10:13] += burst[:, None] * torque
        X[onset:, 0:3] += (ramp * decay)[:, None] * shift
        return X, Disturbance(onset, length, tuple(force), tuple(shift))

    def disturbed(self, skill: str, n: int, rng: np.random.Generator, *, strength: float = 1.0
                  ) -> tuple[list[np.ndarray], list[Disturbance]]:
        """`n` disturbed executions of `skill` and their disturbances."""
        out, truth = [], []
        for X in self.nominal(skill, n, rng):
            Xd, d = self.disturb(X, rng, strength=strength)
            out.append(Xd)
            truth.append(d)
        return out, truth
