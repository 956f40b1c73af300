"""Fixtures of the io tests: the shared Baxter bags (skipped if absent) and synthetic trials."""

from __future__ import annotations

import os
import sys
from pathlib import Path

import numpy as np
import pytest

from revertive.recording import Recording

sys.path.insert(0, str(Path(__file__).resolve().parent))  # for the _bags helper module

REPO_ROOT = Path(__file__).resolve().parents[2]


def shared_dir() -> Path:
    """The shared folder: $REVERTIVE_SHARED, else ../shared next to the checkout."""
    env = os.environ.get("REVERTIVE_SHARED")
    return Path(env) if env else (REPO_ROOT / ".." / "shared").resolve()


@pytest.fixture(scope="session")
def baxter_dir() -> Path:
    folder = shared_dir() / "data" / "baxter_pick_and_place"
    bags = sorted(folder.glob("*.bag"))
    if len(bags) < 3:
        pytest.skip(
            f"the Baxter bags are not at {folder} (set REVERTIVE_SHARED to the shared "
            "folder holding data/baxter_pick_and_place)"
        )
    return folder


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


@pytest.fixture(scope="session")
def small_library(tmp_path_factory):
    """A fitted SkillLibrary (2-state HMMs) on three smooth synthetic trials, and its folder."""
    from revertive.introspection import SkillLibrary
    from revertive.io import Dataset

    root = tmp_path_factory.mktemp("lib")
    ds = Dataset.create(root / "dataset")
    for seed in range(3):
        ds.add(smooth_trial(seed), name=f"s{seed}")
    library = SkillLibrary(
        model="hmm", detector="f2", random_state=0, model_params={"n_states": 2, "n_iter": 10}
    ).fit(ds.samples_by_skill())
    library.save(root / "library")
    return library, root / "library", ds
