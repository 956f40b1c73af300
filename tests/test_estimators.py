"""One estimator protocol: every model, detector and SkillLibrary clones with scikit-learn."""

from __future__ import annotations

import numpy as np
import pytest
from sklearn.base import clone

from revertive.exceptions import ValidationError
from revertive.introspection import DETECTORS, Detector, SkillLibrary
from revertive.models import MODELS


def _estimators():
    for kind in MODELS:
        yield MODELS.make(kind, random_state=3)
    for kind in DETECTORS:
        yield DETECTORS.make(kind)
    yield SkillLibrary(model="hmm", detector="envelope", model_params={"n_states": 2},
                       target_false_alarm=0.05)


@pytest.mark.parametrize("est", list(_estimators()), ids=lambda e: type(e).__name__)
def test_sklearn_clone_copies_the_hyperparameters(est):
    twin = clone(est)
    assert type(twin) is type(est) and twin is not est
    assert twin.get_params(deep=False) == est.get_params(deep=False)
    name = next(iter(est.get_params(deep=False)))
    with pytest.raises(ValidationError, match="unknown parameter 'no_such'"):
        est.set_params(no_such=1)
    assert est.set_params(**{name: getattr(est, name)}) is est


def test_clone_of_a_fitted_detector_is_unfitted():
    rng = np.random.default_rng(0)
    det = DETECTORS.make("envelope", k=2.5).fit([rng.normal(size=(30, 13)) for _ in range(3)])
    twin = clone(det)
    assert twin.k == 2.5 and not hasattr(twin, "mean_") and hasattr(det, "mean_")


def test_every_detector_implements_the_interface():
    for kind, cls in DETECTORS.classes().items():
        assert issubclass(cls, Detector) and cls.kind == kind
        assert cls.reads in ("curves", "samples")


def test_registries_name_the_known_kinds():
    with pytest.raises(ValidationError, match=r"unknown detector kind 'f3'.*'envelope', 'f1'"):
        DETECTORS.make("f3")
    with pytest.raises(ValidationError, match="bad parameters for detector 'f1'"):
        DETECTORS.make("f1", window=3)
    with pytest.raises(ValidationError, match=r"unknown model kind 'lstm'.*'hmm', 'shdp'"):
        MODELS.make("lstm")
