from __future__ import annotations

import numpy as np
import pytest

from revertive.exceptions import ValidationError
from revertive.introspection.identify import time_to_identification


def test_time_to_identification_rule():
    curves = np.array([[0, 1], [2, 1], [1, 3], [5, 4], [6, 5]], dtype=float)
    assert time_to_identification(curves, 0) == 3.0  # best from index 3 to the end
    assert np.isnan(time_to_identification(curves, 1))  # wrong at the end
    assert time_to_identification(curves[3:], 0) == 0.0


def test_identifier_online_matches_batch_and_evaluates(library, generator):
    ident = library.identifier()
    rng = np.random.default_rng(30)
    X = generator.nominal("skill_2", 1, rng)[0]
    ident.reset()
    online = [ident.update(x) for x in X]
    curves = ident.curves(X)
    np.testing.assert_allclose(ident.cum_log_lik, curves[-1])
    assert online[-1] == ident.identify(X) == library.identify(X) == ident.best
    held_out = {s: generator.nominal(s, 4, rng) for s in generator.skills}
    rep = ident.evaluate(held_out)
    assert rep.confusion.sum() == 12 and rep.confusion.shape == (3, 3)
    assert rep.accuracy >= 0.9  # the synthetic skills are well separated
    assert all(len(rep.times[s]) == 4 for s in generator.skills)
    assert 0.0 <= rep.mean_time() < 60


def test_identifier_errors(library):
    ident = library.identifier()
    with pytest.raises(ValidationError, match="have no model"):
        ident.evaluate({"pick": [np.zeros((5, 13))]})
    with pytest.raises(ValidationError, match="non-finite"):
        ident.update(np.full(13, np.nan))


def test_the_identifier_of_a_tared_library_scores_what_its_models_were_trained_on(
        train_data, hmm_params, generator):
    from revertive.introspection import SkillLibrary

    tared = SkillLibrary(model="hmm", detector="f2", model_params=hmm_params, tare_samples=5,
                         random_state=0).fit(train_data)
    ident = tared.identifier()
    rng = np.random.default_rng(31)
    for skill in generator.skills:
        X = generator.nominal(skill, 1, rng)[0]
        X[:, 7:] += 25.0  # a load on the wrench channels that the tare removes
        np.testing.assert_allclose(ident.curves(X)[-1], list(tared.log_likelihoods(X).values()))
        assert ident.identify(X) == tared.identify(X) == skill
    with pytest.raises(ValidationError, match="online identification.*use identify or curves"):
        ident.update(X[0])
