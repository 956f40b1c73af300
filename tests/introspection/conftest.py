"""Shared fixtures: small seeded synthetic skills and a small fitted library (HMM, fast)."""

from __future__ import annotations

import numpy as np
import pytest

from revertive.introspection.synthetic import SyntheticSkills


@pytest.fixture(scope="session")
def generator() -> SyntheticSkills:
    return SyntheticSkills(n_skills=3, n_samples=60, random_state=3)


@pytest.fixture(scope="session")
def train_data(generator) -> dict[str, list[np.ndarray]]:
    rng = np.random.default_rng(11)
    return {s: generator.nominal(s, 5, rng) for s in generator.skills}


@pytest.fixture(scope="session")
def hmm_params() -> dict:
    return {"n_states": 3, "covariance_type": "diag", "n_iter": 20}


@pytest.fixture(scope="session")
def library(train_data, hmm_params):
    from revertive.introspection import SkillLibrary

    return SkillLibrary(model="hmm", detector="f2", model_params=hmm_params,
                        random_state=0).fit(train_data)
