"""Synthetic trials shared by the io tests."""

from __future__ import annotations

import numpy as np

from revertive.recording import Recording


def make_recording(
    n: int = 50,
    seed: int = 0,
    skills: tuple[str, ...] = ("reach", "grasp"),
    events: list | None = None,
    metadata: dict | None = None,
) -> Recording:
    """A synthetic 13-channel trial: idle, then each skill for an equal share, then idle."""
    rng = np.random.default_rng(seed)
    t = np.cumsum(rng.uniform(0.005, 0.015, size=n))
    X = rng.normal(size=(n, 13))
    skill = np.full(n, "", dtype=object)
    bounds = np.linspace(n // 10, n - n // 10, len(skills) + 1).astype(int)
    for s, a, b in zip(skills, bounds[:-1], bounds[1:], strict=True):
        skill[a:b] = s
    return Recording(
        t=t,
        X=X,
        skill=skill.astype(str),
        events=events or [],
        metadata=metadata or {"robot": "test"},
    )


def smooth_trial(
    seed: int,
    n_per_skill: int = 60,
    skills: tuple[str, ...] = ("reach", "grasp"),
    noise: float = 0.01,
    events: list | None = None,
) -> Recording:
    """A trial whose skills follow fixed smooth paths plus noise (learnable by a small HMM)."""
    rng = np.random.default_rng(seed)
    parts, labels = [], []
    for k, s in enumerate(skills):
        phase = np.linspace(0.0, 1.0, n_per_skill)[:, None]
        base = np.sin(2.0 * np.pi * (phase + k / 3.0) + np.arange(13)[None, :] / 4.0)
        parts.append(base + noise * rng.normal(size=base.shape))
        labels += [s] * n_per_skill
    X = np.concatenate(parts)
    t = np.arange(X.shape[0]) * 0.01
    return Recording(
        t=t,
        X=X,
        skill=np.array(labels),
        events=events or [],
        metadata={"robot": "synthetic", "seed": seed},
    )
