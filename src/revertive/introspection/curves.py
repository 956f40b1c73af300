"""A library's curves on a dataset: L(t) and the detector's metric against its threshold, per
skill and execution, as PNG figures and a self-contained HTML page (what `revertive plot` and
`revertive evaluate --html` write).

Every labelled execution of a skill the library knows is replayed through a fresh monitor, as
`revertive.introspection.evaluation` does. Each execution gets two panels: L(t), the cumulative
log-likelihood under the skill's model, and the detector's metric with its threshold (for F1 the
metric is L itself and the threshold the band's lower edge F1(t)), flagged samples in red and
labelled anomaly onsets as dotted lines. Time is seconds since the execution's start.
"""

from __future__ import annotations

import base64
import html
import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from revertive.io.dataset import Dataset

__all__ = ["ExecutionCurve", "curves_html", "library_curves", "plot_skill_curves",
           "write_evaluation_report"]

#: Executions drawn per figure row.
_COLUMNS = 3


@dataclass(frozen=True)
class ExecutionCurve:
    """One execution's monitor output: times since its start (s), L, the detector's metric and
    threshold, the verdicts' flags, and the labelled anomaly onsets (s since its start)."""

    trial: str
    skill: str
    t0: float
    t: np.ndarray
    log_lik: np.ndarray
    metric: np.ndarray
    threshold: np.ndarray
    anomalous: np.ndarray
    onsets: tuple[float, ...]

    @property
    def n_flags(self) -> int:
        """Rising edges of the flags (as `revertive.introspection.metrics.flag_times` counts)."""
        return int(np.sum(np.diff(np.r_[0, self.anomalous.astype(int)]) == 1))

    @property
    def first_flag(self) -> float | None:
        hits = np.flatnonzero(self.anomalous)
        return float(self.t[hits[0]]) if hits.size else None


def library_curves(library: Any, dataset: Dataset, names: Sequence[str] | None = None, *,
                   debounce: int | None = None, warmup: int | None = None) -> list[ExecutionCurve]:
    """The curves of every execution of a skill the library knows, in the dataset's order
    (`debounce`, `warmup`: None takes the library's monitor settings)."""
    from revertive.introspection.evaluation import replay_executions

    chosen = dataset.names if names is None else list(names)
    monitor = library.monitor(debounce=debounce, warmup=warmup)
    out = []
    for ex in replay_executions(library, dataset, chosen, monitor):
        t0 = float(ex.t[0])
        out.append(ExecutionCurve(
            ex.trial, ex.skill, t0, ex.t - t0,
            np.array([v.log_lik for v in ex.verdicts], dtype=float),
            np.array([v.metric for v in ex.verdicts], dtype=float),
            np.array([v.threshold for v in ex.verdicts], dtype=float),
            np.array([v.anomalous for v in ex.verdicts], dtype=bool),
            tuple(o - t0 for o in ex.onsets)))
    return out


def plot_skill_curves(curves: Sequence[ExecutionCurve], *, metric_name: str = "metric",
                      title: str = "", path: str | Path | None = None):
    """One figure of one skill's executions: per execution, L(t) above and the metric against
    its threshold below. Returns the Figure (closed after writing if `path` is given)."""
    from revertive.introspection.figures import plt

    n = len(curves)
    cols = min(_COLUMNS, n)
    rows = math.ceil(n / cols)
    fig, axes = plt.subplots(2 * rows, cols, figsize=(4.2 * cols, 3.6 * rows), squeeze=False,
                             gridspec_kw={"height_ratios": [1, 1] * rows})
    for k in range(rows * cols):
        ax_l, ax_m = axes[2 * (k // cols), k % cols], axes[2 * (k // cols) + 1, k % cols]
        if k >= n:
            ax_l.axis("off")
            ax_m.axis("off")
            continue
        c = curves[k]
        ax_l.plot(c.t, c.log_lik, color="C0", lw=1)
        ax_l.set_title(f"{c.trial} @ {c.t0:.2f} s", fontsize=9)
        ax_l.set_ylabel("L", fontsize=8)
        ax_m.plot(c.t, c.metric, color="C0", lw=1, label=metric_name)
        ax_m.plot(c.t, c.threshold, color="C3", lw=1, ls="--", label="threshold")
        ax_m.plot(c.t[c.anomalous], c.metric[c.anomalous], "o", color="C3", ms=2.5,
                  label="flagged")
        for o in c.onsets:
            for ax in (ax_l, ax_m):
                ax.axvline(o, color="k", lw=0.8, ls=":")
        ax_m.set_xlabel("s since skill start", fontsize=8)
        ax_m.set_ylabel(metric_name, fontsize=8)
        if k == 0:
            ax_m.legend(fontsize=7, loc="best")
        for ax in (ax_l, ax_m):
            ax.tick_params(labelsize=7)
    fig.suptitle(title)
    fig.tight_layout()
    if path is not None:
        fig.savefig(path, dpi=100)
        plt.close(fig)
    return fig


def img_tag(path: Path, caption: str) -> str:
    """A figure with the PNG at `path` embedded (the page needs no other file)."""
    data = base64.b64encode(Path(path).read_bytes()).decode("ascii")
    return (f'<figure><img alt="{html.escape(caption)}" src="data:image/png;base64,{data}">'
            f"<figcaption>{html.escape(caption)}</figcaption></figure>")


def html_page(title: str, body: str) -> str:
    style = ("body{font-family:sans-serif;max-width:1300px;margin:2em auto;}table{border-collapse:"
             "collapse;font-size:12px;margin:1em 0}td,th{border:1px solid #999;padding:3px 6px}"
             "th{background:#eee}img{max-width:100%}figure{margin:1em 0}"
             "tr.flagged td{background:#fdd}")
    return (f"<!DOCTYPE html><html><head><meta charset='utf-8'><title>{html.escape(title)}</title>"
            f"<style>{style}</style></head><body><h1>{html.escape(title)}</h1>{body}</body></html>")


def html_table(header: Sequence[str], rows: Sequence[Sequence[Any]],
               flagged: Sequence[bool] | None = None) -> str:
    th = "".join(f"<th>{html.escape(str(h))}</th>" for h in header)
    trs = "".join(
        ("<tr class='flagged'>" if flagged is not None and flagged[i] else "<tr>")
        + "".join(f"<td>{html.escape(_cell(v))}</td>" for v in r) + "</tr>"
        for i, r in enumerate(rows))
    return f"<table><thead><tr>{th}</tr></thead><tbody>{trs}</tbody></table>"


def _cell(v: Any) -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "-"
    return f"{v:.3f}" if isinstance(v, float) else str(v)


def execution_table(curves: Sequence[ExecutionCurve]) -> str:
    """HTML table of the executions: trial, skill, start, duration, flags, first flag, onsets."""
    rows = [(c.trial, c.skill, c.t0, float(c.t[-1]), c.n_flags, c.first_flag,
             ", ".join(f"{o:.2f}" for o in c.onsets) or "-") for c in curves]
    return html_table(["trial", "skill", "start s", "duration s", "flags", "first flag s",
                       "anomaly onsets s"], rows, [bool(r[4]) for r in rows])


def curves_html(curves: Sequence[ExecutionCurve], out_dir: str | Path, *,
                metric_names: dict[str, str] | None = None, title: str = "revertive curves",
                intro: str = "", page: str | Path | None = None) -> Path:
    """Write one PNG per skill (`<skill>.png`, unsafe characters replaced) under `out_dir` and
    an HTML page embedding them (`page`, default `out_dir/curves.html`); returns the page."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    figures = []
    for skill in dict.fromkeys(c.skill for c in curves):
        mine = [c for c in curves if c.skill == skill]
        safe = "".join(ch if ch.isalnum() or ch in "-_" else "_" for ch in skill)
        png = out_dir / f"{safe}.png"
        metric = (metric_names or {}).get(skill, "metric")
        plot_skill_curves(mine, metric_name=metric, path=png,
                          title=f"{skill}: L(t) and {metric} against the threshold")
        figures.append(img_tag(png, f"{skill}: {len(mine)} executions"))
    body = (intro + "<h2>Executions</h2>" + execution_table(curves) + "<h2>Curves</h2>"
            + "".join(figures))
    page = out_dir / "curves.html" if page is None else Path(page)
    page.write_text(html_page(title, body))
    return page


_SKILL_COLUMNS = (("executions", "n_executions"), ("nominal", "n_nominal_executions"),
                  ("false alarms", "n_false_alarms"),
                  ("nominal runs with a false alarm", "n_executions_with_false_alarm"),
                  ("false alarms / min", "false_alarms_per_minute"), ("detected", "n_tp"),
                  ("missed", "n_fn"), ("recall", "recall"), ("median delay s", "median_delay"))


def write_evaluation_report(result: dict, curves: Sequence[ExecutionCurve], path: str | Path, *,
                            metric_names: dict[str, str] | None = None,
                            provenance: dict | None = None) -> Path:
    """The HTML report of `revertive evaluate`: per-skill counts (`evaluate_library`'s result),
    every execution, and the curves (PNGs under `<path stem>_figures/`, embedded in the page)."""
    path = Path(path)
    rows = [(skill, *(s[key] for _, key in _SKILL_COLUMNS))
            for skill, s in [*result["per_skill"].items(), ("(all)", result["overall"])]]
    intro = "".join(f"<p><b>{html.escape(str(k))}</b>: {html.escape(str(v))}</p>"
                    for k, v in (provenance or {}).items())
    intro += (f"<h2>Per skill</h2><p>Detection window {result['tolerance']} s after an "
              "anomaly onset; every flag in a trial without anomaly labels is a false alarm.</p>"
              + html_table(["skill", *(name for name, _ in _SKILL_COLUMNS)], rows))
    if result.get("unmonitored"):
        intro += (f"<p>Unmonitored (skill not in the library): "
                  f"{html.escape(str(result['unmonitored']))}</p>")
    return curves_html(curves, path.parent / f"{path.stem}_figures", metric_names=metric_names,
                       title="revertive evaluation", intro=intro, page=path)
