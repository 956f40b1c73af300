"""revertive.models: introspection models of nominal skill signals.

- `GaussianHMM`: the baseline HMM (fitted by hmmlearn);
- `StickyHDPHMM`: the sticky HDP-HMM with Gaussian or autoregressive emissions, fitted by memoized
  variational inference with birth, merge and delete moves;
- one interface (`BaseHMM`): `fit`, `score`, `score_samples`, `cumulative_log_likelihood`,
  `decode`/`predict`, `filter()` (`OnlineFilter`), `BatchFilter`, `save` / `load_model`.
"""

from __future__ import annotations

from typing import Any

from revertive.models._scaling import check_noise_floor
from revertive.models.base import (
    MODELS,
    BaseHMM,
    BatchFilter,
    FilterStep,
    OnlineFilter,
    load_model,
    model_from_arrays,
)
from revertive.models.hmm import GaussianHMM
from revertive.models.shdp import StickyHDPHMM
from revertive.models.synthetic import SyntheticData, make_synthetic

__all__ = [
    "MODELS",
    "BaseHMM",
    "BatchFilter",
    "FilterStep",
    "GaussianHMM",
    "OnlineFilter",
    "StickyHDPHMM",
    "SyntheticData",
    "check_noise_floor",
    "load_model",
    "make_model",
    "make_synthetic",
    "model_from_arrays",
]


def make_model(kind: str, **params: Any) -> BaseHMM:
    """Build an unfitted model: `kind` "hmm" (`GaussianHMM`) or "shdp" (`StickyHDPHMM`)."""
    return MODELS.make(kind, **params)
