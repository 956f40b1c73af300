"""Fixtures of the io tests: the shared Baxter bags (skipped if absent) and synthetic trials."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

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


@pytest.fixture(scope="session")
def small_library(tmp_path_factory):
    """A fitted SkillLibrary (2-state HMMs) on three smooth synthetic trials, and its folder."""
    from helpers.recordings import smooth_trial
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
