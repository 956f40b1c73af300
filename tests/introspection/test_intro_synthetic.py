from __future__ import annotations

import numpy as np
import pytest

from revertive.exceptions import ValidationError
from revertive.introspection.synthetic import SyntheticSkills


def test_generator_is_deterministic_and_shaped():
    a = SyntheticSkills(random_state=5).nominal("skill_0", 3, np.random.default_rng(1))
    b = SyntheticSkills(random_state=5).nominal("skill_0", 3, np.random.default_rng(1))
    for x, y in zip(a, b, strict=True):
        np.testing.assert_array_equal(x, y)
        assert x.shape[1] == 13
        np.testing.assert_allclose(np.linalg.norm(x[:, 3:7], axis=1), 1.0)


def test_time_warp_controls_the_duration_spread():
    rng = np.random.default_rng(2)
    fixed = SyntheticSkills(time_warp=0.0).nominal("skill_1", 5, rng)
    warped = SyntheticSkills(time_warp=0.4).nominal("skill_1", 20, rng)
    assert {len(x) for x in fixed} == {150}
    lengths = [len(x) for x in warped]
    assert min(lengths) < 120 and max(lengths) > 180


def test_disturbance_changes_only_after_the_onset_and_scales_with_strength():
    gen = SyntheticSkills()
    X = gen.nominal("skill_2", 1, np.random.default_rng(3))[0]
    Xd, d = gen.disturb(X, np.random.default_rng(4), strength=1.0)
    np.testing.assert_array_equal(Xd[: d.onset], X[: d.onset])
    burst = np.abs(Xd[d.onset: d.onset + d.length, 7:10] - X[d.onset: d.onset + d.length, 7:10])
    assert burst.max() > 5.0  # newtons
    shift = np.linalg.norm(Xd[-1, :3] - X[-1, :3])
    assert 0.002 < shift < 0.02
    Xw, dw = gen.disturb(X, np.random.default_rng(4), strength=0.1)
    assert np.abs(Xw - X).max() < 0.2 * np.abs(Xd - X).max()


def test_unknown_skill_and_bad_options():
    gen = SyntheticSkills(n_skills=2)
    with pytest.raises(ValidationError, match="unknown synthetic skill 'pick'"):
        gen.nominal("pick", 1, np.random.default_rng(0))
    with pytest.raises(ValidationError, match="time_warp"):
        SyntheticSkills(time_warp=2.0)
