from __future__ import annotations

import numpy as np

from revertive.introspection import F1Threshold
from revertive.introspection.figures import (
    plot_confusion,
    plot_curves,
    plot_identification,
    plot_l_curves,
    plot_metric,
)


def _is_png(path) -> bool:
    return path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and path.stat().st_size > 2000


def test_figures_are_written_as_png(tmp_path, library, generator):
    skill = "skill_0"
    model = library.models_[skill]
    X = generator.nominal(skill, 1, np.random.default_rng(40))[0]
    Xd, d = generator.disturb(X, np.random.default_rng(41))
    curves = [model.cumulative_log_likelihood(x) for x in generator.nominal(
        skill, 4, np.random.default_rng(42))]
    plot_l_curves(curves, F1Threshold().fit(curves), path=tmp_path / "l.png")
    det = library.detectors_[skill]
    plot_metric(det.score_curve(model.cumulative_log_likelihood(Xd)), det.threshold_,
                onset=d.onset, label="F2", path=tmp_path / "f2.png")
    ident = library.identifier()
    plot_identification(ident.curves(X), ident.labels, true_skill=skill, path=tmp_path / "id.png")
    plot_confusion(np.array([[3, 1], [0, 4]]), ["a", "b"], path=tmp_path / "cm.png")
    plot_curves([0.1, 0.5, 1.0], {"f2": [0.2, 0.8, 1.0]}, xlabel="strength", ylabel="recall",
                path=tmp_path / "r.png")
    for name in ("l", "f2", "id", "cm", "r"):
        assert _is_png(tmp_path / f"{name}.png"), name
