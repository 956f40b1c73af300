"""Introspection figures (matplotlib, Agg backend, PNG): functions of fitted objects, no state.

- `plot_l_curves`: training L-curves with the F1 band and the growing std (paper figs. 4-5);
- `plot_metric`: a detector's metric along one execution with its threshold and flags (fig. 6);
- `plot_identification`: L-curves of every skill model along one execution;
- `plot_confusion`: a confusion matrix;
- `plot_curves`: generic x/y lines (e.g. recall versus disturbance strength per detector).

Each returns the matplotlib Figure and writes it to `path` if given.
"""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence

import matplotlib

matplotlib.use("Agg")  # files only: never needs a display

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.figure import Figure  # noqa: E402

from revertive._persist import atomic_savefig  # noqa: E402
from revertive.introspection.thresholds import F1Threshold  # noqa: E402

__all__ = [
    "plot_confusion",
    "plot_curves",
    "plot_identification",
    "plot_l_curves",
    "plot_metric",
]


def _finish(fig: Figure, path: str | os.PathLike | None) -> Figure:
    fig.tight_layout()
    if path is not None:
        atomic_savefig(fig, path, dpi=110)
        plt.close(fig)
    return fig


def plot_l_curves(curves: Sequence[np.ndarray], detector, *, title: str = "",
                  path: str | os.PathLike | None = None) -> Figure:
    """Training L-curves, their mean and the F1 band (top); std_ along the skill (bottom)."""
    fig, (ax, ax_std) = plt.subplots(2, 1, figsize=(7, 5.5), sharex=True,
                                     gridspec_kw={"height_ratios": [3, 1.4]})
    n = max(len(c) for c in curves)
    for c in curves:
        ax.plot(c, color="0.6", lw=0.8)
    mean, std = detector.band(n)
    k = detector.threshold_ if isinstance(detector, F1Threshold) else detector.k
    ax.plot(mean, color="C0", lw=2, label="mean L")
    ax.plot(mean - k * std, color="C3", lw=1.5, ls="--", label=f"F1 = mean - {k:.2f} std")
    ax.set_ylabel("cumulative log-likelihood L")
    ax.legend(loc="best")
    ax.set_title(title or "training L-curves and the F1 threshold")
    ax_std.plot(std, color="C2")
    ax_std.set_ylabel("std of L")
    ax_std.set_xlabel("sample index since skill start")
    return _finish(fig, path)


def plot_metric(scores: np.ndarray, threshold: float, *, onset: int | None = None,
                label: str = "metric", title: str = "",
                path: str | os.PathLike | None = None) -> Figure:
    """A detector score along one execution, its threshold, flagged samples, the true onset."""
    scores = np.asarray(scores, dtype=float)
    fig, ax = plt.subplots(figsize=(7, 3.2))
    ax.plot(scores, color="C0", lw=1, label=label)
    ax.axhline(threshold, color="C3", ls="--", label="threshold")
    flagged = np.flatnonzero(scores > threshold)
    ax.plot(flagged, scores[flagged], "o", color="C3", ms=3, label="flagged")
    if onset is not None:
        ax.axvline(onset, color="k", lw=0.8, ls=":", label="disturbance onset")
    ax.set_yscale("symlog", linthresh=max(abs(threshold), 1e-3))
    ax.set_xlabel("sample index since skill start")
    ax.set_title(title)
    ax.legend(loc="upper left", fontsize=8)
    return _finish(fig, path)


def plot_identification(curves: np.ndarray, labels: Sequence[str], *, true_skill: str = "",
                        title: str = "", path: str | os.PathLike | None = None) -> Figure:
    """L-curves (n, n_models) of every skill model along one execution."""
    fig, ax = plt.subplots(figsize=(7, 3.6))
    for j, name in enumerate(labels):
        ax.plot(curves[:, j], lw=2.0 if name == true_skill else 1.0,
                label=name + (" (true)" if name == true_skill else ""))
    ax.set_yscale("symlog", linthresh=100.0)
    ax.set_xlabel("sample index since skill start")
    ax.set_ylabel("L under each model")
    ax.set_title(title or "skill identification")
    ax.legend(fontsize=8)
    return _finish(fig, path)


def plot_confusion(matrix: np.ndarray, labels: Sequence[str], *, title: str = "",
                   path: str | os.PathLike | None = None) -> Figure:
    """Confusion matrix: rows the true skill, columns the identified one."""
    matrix = np.asarray(matrix)
    fig, ax = plt.subplots(figsize=(1.2 * len(labels) + 2, 1.0 * len(labels) + 1.6))
    ax.imshow(matrix, cmap="Blues")
    for i in range(matrix.shape[0]):
        for j in range(matrix.shape[1]):
            ax.text(j, i, str(matrix[i, j]), ha="center", va="center",
                    color="white" if matrix[i, j] > matrix.max() / 2 else "black")
    ax.set_xticks(range(len(labels)), labels, rotation=30, ha="right")
    ax.set_yticks(range(len(labels)), labels)
    ax.set_xlabel("identified")
    ax.set_ylabel("true")
    ax.set_title(title or "skill identification")
    return _finish(fig, path)


def plot_curves(x: Sequence[float], lines: Mapping[str, Sequence[float]], *, xlabel: str,
                ylabel: str, title: str = "", path: str | os.PathLike | None = None) -> Figure:
    """Several named lines over the same x (e.g. recall versus disturbance strength)."""
    fig, ax = plt.subplots(figsize=(6, 3.8))
    for name, y in lines.items():
        ax.plot(x, y, "o-", label=name)
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.set_title(title)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    return _finish(fig, path)
