"""Campaign reports: the trial table (Parquet), Table I beside the paper's numbers, Table II (rescue
and harm of each policy against the counterfactual), figures, and a self-contained HTML page
(figures embedded), from a results directory of trial records."""

from __future__ import annotations

import base64
import html
import json
import math
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from revertive._persist import atomic_savefig, atomic_write_text
from revertive.experiments.campaign import load_records, write_json_atomic
from revertive.experiments.conditions import CONDITIONS, COUNTERFACTUAL_POLICY, STOP_POLICY
from revertive.experiments.scoring import CellScores, score_campaign, spec_policy

#: Table I of the paper: (disturbance, task, condition) -> model -> (F, micro R, micro P, macro R,
#: macro P), in percent.
PAPER_TABLE: dict[tuple[str, str, str], dict[str, tuple[float, ...]]] = {
    ("human", "pick_and_place", "one_per_node"): {
        "hmm": (88.00, 88.00, 95.65, 88.00, 96.67),
        "shdp": (82.00, 81.48, 100, 82.00, 100),
    },
    ("human", "pick_and_place", "many_per_node"): {
        "hmm": (84.06, 82.93, 97.14, 83.50, 97.14),
        "shdp": (85.00, 84.09, 94.87, 85.06, 95.28),
    },
    ("human", "drawer", "one_per_node"): {
        "hmm": (80.00, 80.00, 100, 80.00, 100),
        "shdp": (91.67, 90.00, 81.82, 90.00, 85.33),
    },
    ("human", "drawer", "many_per_node"): {
        "hmm": (72.34, 71.79, 100, 72.34, 100),
        "shdp": (93.33, 93.33, 100, 93.33, 100),
    },
    ("tool", "pick_and_place", "one_per_node"): {
        "hmm": (71.43, 71.43, 100, 71.43, 100),
        "shdp": (88.89, 100, 88.89, 100, 88.89),
    },
}
TASK_LABEL = {"pick_and_place": "Pick & Place", "drawer": "Open Drawer"}
COND_SHORT = {
    "one_per_node": "1 An. / skill",
    "many_per_node": "Mult. An. / skill",
    "nominal": "no anomaly",
    "no_recovery": "no recovery",
}
MODEL_LABEL = {"hmm": "HMM", "shdp": "sHDP-HMM", "envelope": "envelope"}


#: The policy whose cells make Table I: the paper's chart (condition (ii): its stop row).
TABLE_ONE_POLICY = "revert"


def _pct(x: float) -> str:
    return "-" if x is None or (isinstance(x, float) and math.isnan(x)) else f"{100 * x:.1f}%"


def _rate(x: float, ci, k: int | None = None, n: int | None = None) -> str:
    """"92.6% [76.6-98.0]", with "k/n " first when given."""
    if x is None or math.isnan(x):
        return "-"
    counts = f"{k}/{n} " if k is not None and n is not None else ""
    return f"{counts}{100 * x:.1f}% [{100 * ci[0]:.0f}-{100 * ci[1]:.0f}]"


def table_one_cells(cells: Sequence[CellScores]) -> list[CellScores]:
    """The cells of Table I: policy "revert", and "stop" for condition (ii)."""
    return [c for c in cells if c.policy == (STOP_POLICY if c.condition == "no_recovery"
                                             else TABLE_ONE_POLICY)]


def trial_rows(records: Sequence[dict]) -> list[dict]:
    """One flat row per trial record (the Parquet table)."""
    rows = []
    for r in records:
        s, res = r["spec"], r.get("result", {})
        rows.append(
            {
                "trial_id": s["trial_id"],
                "task": s["task"],
                "model": s["model"],
                "disturbance": s["disturbance"],
                "condition": s["condition"],
                "policy": spec_policy(s),
                "index": s["index"],
                "seed": int(
                    np.random.SeedSequence(
                        s["campaign_seed"], spawn_key=tuple(s["seed_key"])
                    ).generate_state(1, dtype=np.uint32)[0]
                ),
                "status": r["status"],
                "success": bool(res.get("success", False)),
                "outcome": str(res.get("outcome", "")),
                "n_disturbances": len(res.get("disturbances", [])),
                "n_flags": len(res.get("flags", [])),
                "n_reverts": len(res.get("reverts", [])),
                "n_unjudged_executions": sum(u["reason"] != "warmup"
                                             for u in res.get("unjudged", [])),
                "n_disturbances_unjudged": sum(bool(d.get("unjudged"))
                                               for d in res.get("disturbances", [])),
                "duration_s": float(res.get("duration_s", 0.0)),
                "wall_s": float(r.get("runtime", {}).get("wall_s", float("nan"))),
            }
        )
    return rows


def write_trial_table(records: Sequence[dict], path: Path) -> None:
    import pyarrow as pa
    import pyarrow.parquet as pq

    rows = trial_rows(records)
    if not rows:
        return
    table = pa.Table.from_pylist(rows)
    pq.write_table(table, path)


def table_one_markdown(cells: Sequence[CellScores]) -> str:
    """Table I in the paper's layout: ours, with the paper's value in parentheses.

    The envelope yardstick (not in the paper) gets its own columns, without paper values. Only
    the cells of `table_one_cells` (the paper's policy) count.
    """
    cells = table_one_cells(cells)
    by_key = {(c.disturbance, c.task, c.condition, c.model): c for c in cells}
    models = [m for m in ("hmm", "shdp", "envelope") if any(c.model == m for c in cells)]
    head = (
        "| | "
        + " | ".join(
            f"{MODEL_LABEL[m]} {col}"
            for m in models
            for col in ("F (recovery)", "micro R", "micro P", "macro R", "macro P")
        )
        + " |"
    )
    lines = [head, "|" + "---|" * (1 + 5 * len(models))]
    for dist, task, cond in PAPER_TABLE:
        if not any((dist, task, cond, m) in by_key for m in models):
            continue
        label = f"{dist} collision, {TASK_LABEL[task]} ({COND_SHORT[cond]})"
        vals = []
        for m in models:
            c = by_key.get((dist, task, cond, m))
            paper = PAPER_TABLE[(dist, task, cond)].get(m, (None,) * 5)
            ours = (
                (None,) * 5
                if c is None
                else (
                    c.recovery_rate,
                    c.micro_recall,
                    c.micro_precision,
                    c.macro_recall,
                    c.macro_precision,
                )
            )
            vals += [
                (_pct(o) if o is not None else "-") + ("" if p is None else f" ({p:.1f}%)")
                for o, p in zip(ours, paper, strict=True)
            ]
        lines.append(f"| {label} | " + " | ".join(vals) + " |")
    return "\n".join(lines)


def table_two_markdown(cells: Sequence[CellScores]) -> str:
    """Table II: per disturbed cell and policy, each model's success, rescue and harm rates.

    Rescue: success among the trials whose counterfactual twin (policy "none") failed; harm:
    failure among those whose twin succeeded; 95 % Wilson intervals in brackets.
    """
    paired = [c for c in cells if c.n_would_fail is not None and c.condition != "nominal"]
    models = [m for m in ("hmm", "shdp", "envelope") if any(c.model == m for c in paired)]
    if not paired:
        return "(no cell has counterfactual trials: run with policy none among --policies)"
    head = "| cell | policy | " + " | ".join(
        f"{MODEL_LABEL[m]} {col}" for m in models for col in ("success", "rescue", "harm")) + " |"
    lines = [head, "|" + "---|" * (2 + 3 * len(models))]
    by_key = {(c.task, c.disturbance, c.condition, c.policy, c.model): c for c in paired}
    rows = sorted({(c.task, c.disturbance, c.condition, c.policy) for c in paired},
                  key=lambda r: (r[:3], r[3] != COUNTERFACTUAL_POLICY, r[3]))
    for task, dist, cond, policy in rows:
        vals = []
        for m in models:
            c = by_key.get((task, dist, cond, policy, m))
            if c is None:
                vals += ["-"] * 3
                continue
            n_ok = round(c.recovery_rate * c.n_trials)
            rescued = None if math.isnan(c.rescue_rate) else round(c.rescue_rate * c.n_would_fail)
            harmed = None if math.isnan(c.harm_rate) else round(c.harm_rate * c.n_would_succeed)
            vals += [_rate(c.recovery_rate, c.recovery_ci, n_ok, c.n_trials),
                     _rate(c.rescue_rate, c.rescue_ci, rescued, c.n_would_fail),
                     _rate(c.harm_rate, c.harm_ci, harmed, c.n_would_succeed)]
        label = f"{dist} collision, {TASK_LABEL[task]} ({COND_SHORT[cond]})"
        lines.append(f"| {label} | {policy} | " + " | ".join(vals) + " |")
    return "\n".join(lines)


def _num(x: float, fmt: str) -> str:
    return "-" if x is None or math.isnan(x) else format(x, fmt)


def all_cells_markdown(cells: Sequence[CellScores]) -> str:
    """Every cell, every condition and policy: recovery, detection, false alarms, unjudged time."""
    lines = [
        "| task | disturbance | condition | model | policy | trials | recovery [95 % CI] "
        "| detection F | micro R | micro P | median delay (s) | trials w/o false alarm "
        "| false alarms / nominal min | median completion (s) | reverts / trial "
        "| unjudged executions (s) | disturbances in unjudged time |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for c in cells:
        unjudged = ", ".join(f"{k} {v}" for k, v in c.disturbances_unjudged.items()) or "0"
        lines.append(
            f"| {c.task} | {c.disturbance} | {CONDITIONS[c.condition]} | {MODEL_LABEL.get(c.model, c.model)} "
            f"| {c.policy} | {c.n_trials} | {_rate(c.recovery_rate, c.recovery_ci)} "
            f"| {_pct(c.detection_f)} | {_pct(c.micro_recall)} | {_pct(c.micro_precision)} "
            f"| {_num(c.median_delay_s, '.3f')} | {_pct(c.trials_without_false_alarm)} "
            f"| {_num(c.false_alarms_per_minute, '.2f')} | {_num(c.median_completion_s, '.1f')} "
            f"| {_num(c.reverts_per_trial, '.2f')} | {c.n_unjudged_executions} ({c.unjudged_s:.1f}) "
            f"| {unjudged} |"
        )
    return "\n".join(lines)


def _dress_bars(ax, labels: Sequence[str], width: float, ylabel: str, title: str, *,
                tick_kw: dict, legend_size: int) -> None:
    """Ticks under each bar group, a 0-105 % axis, labels and a legend."""
    ax.set_xticks(np.arange(len(labels)) + 0.4 - width / 2, labels, **tick_kw)
    ax.set_ylim(0, 105)
    ax.set_ylabel(ylabel)
    ax.set_title(title)
    ax.legend(fontsize=legend_size)


def plot_success_per_policy(cells: Sequence[CellScores], path: Path) -> bool:
    """Bars of the success rate (95 % Wilson interval) per disturbed cell, policy and model."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    sub = [c for c in cells if c.condition in ("one_per_node", "many_per_node")]
    policies = sorted({c.policy for c in sub}, key=lambda p: (p != COUNTERFACTUAL_POLICY, p))
    if len(policies) < 2:
        return False
    models = sorted({c.model for c in sub})
    rows = sorted({(c.task, c.disturbance, c.condition) for c in sub})
    fig, axes = plt.subplots(1, len(models), figsize=(5 * len(models), 3.8), squeeze=False)
    width = 0.8 / len(policies)
    by_key = {(c.task, c.disturbance, c.condition, c.model, c.policy): c for c in sub}
    for ax, model in zip(axes[0], models, strict=True):
        for j, policy in enumerate(policies):
            got = [by_key.get((*r, model, policy)) for r in rows]
            rate = [100 * c.recovery_rate if c else np.nan for c in got]
            err = np.array([[100 * (c.recovery_rate - c.recovery_ci[0]),
                             100 * (c.recovery_ci[1] - c.recovery_rate)] if c else [0.0, 0.0]
                            for c in got]).T.clip(min=0.0)
            ax.bar(np.arange(len(rows)) + j * width, rate, width, yerr=err, capsize=2,
                   label=policy)
        _dress_bars(ax, [f"{TASK_LABEL[t]}\n{d} {COND_SHORT[c]}" for t, d, c in rows], width,
                    "success (%)", f"{MODEL_LABEL.get(model, model)}: success per policy",
                    tick_kw={"fontsize": 7}, legend_size=7)
    fig.tight_layout()
    atomic_savefig(fig, path, dpi=110)
    plt.close(fig)
    return True


def plot_recovery_per_node(cells: Sequence[CellScores], path: Path) -> bool:
    """Bars of the recovery rate per disturbed node, for the cells of Table I."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    disturbed = [c for c in table_one_cells(cells)
                 if c.condition in ("one_per_node", "many_per_node")]
    if not disturbed:
        return False
    fig, axes = plt.subplots(1, len({c.task for c in disturbed}), figsize=(11, 3.6), squeeze=False)
    for ax, task in zip(axes[0], sorted({c.task for c in disturbed}), strict=True):
        sub = [c for c in disturbed if c.task == task]
        nodes = sorted({n for c in sub for n in c.per_node_recovery})
        width = 0.8 / max(1, len(sub))
        for j, c in enumerate(sub):
            ax.bar(np.arange(len(nodes)) + j * width,
                   [100 * c.per_node_recovery.get(n, np.nan) for n in nodes], width,
                   label=f"{MODEL_LABEL.get(c.model, c.model)} {c.disturbance} {COND_SHORT[c.condition]}")
        _dress_bars(ax, nodes, width, "recovery rate (%)",
                    f"{TASK_LABEL[task]}: recovery by disturbed node",
                    tick_kw={"rotation": 20, "fontsize": 8}, legend_size=6)
    fig.tight_layout()
    atomic_savefig(fig, path, dpi=110)
    plt.close(fig)
    return True


def _figures(
    records: Sequence[dict], cells: Sequence[CellScores], fig_dir: Path
) -> list[tuple[str, Path]]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig_dir.mkdir(parents=True, exist_ok=True)
    out: list[tuple[str, Path]] = []
    p = fig_dir / "success_per_policy.png"
    if plot_success_per_policy(cells, p):
        out.append(("Success per policy (95 % Wilson intervals)", p))
    p = fig_dir / "recovery_per_node.png"
    if plot_recovery_per_node(cells, p):
        out.append(("Recovery rate per disturbed node", p))
    delays = {}
    for r in records:
        res = r.get("result", {})
        for d in res.get("detections", []):
            delays.setdefault(MODEL_LABEL.get(r["spec"]["model"], r["spec"]["model"]), []).append(d)
    if delays:
        fig, ax = plt.subplots(figsize=(6, 3.4))
        for name, ds in sorted(delays.items()):
            ax.hist(1000 * np.asarray(ds), bins=30, alpha=0.6, label=f"{name} (n={len(ds)})")
        ax.set_xlabel("detection delay (ms)")
        ax.set_ylabel("detections")
        ax.legend()
        fig.tight_layout()
        p = fig_dir / "delay_histogram.png"
        atomic_savefig(fig, p, dpi=110)
        plt.close(fig)
        out.append(("Detection delay histogram", p))
    sample = next(
        (
            r
            for r in records
            if r.get("result", {}).get("timeline") and r["result"].get("disturbances")
        ),
        None,
    )
    if sample is not None:
        p = fig_dir / "trial_timeline.png"
        plot_timeline(sample, p)
        out.append((f"Timeline of trial {sample['spec']['trial_id']}", p))
    return out


def plot_timeline(record: dict, path: Path) -> None:
    """One trial: node segments (reverts hatched), disturbances, flags."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    res = record["result"]
    segs = res["timeline"]
    names = list(dict.fromkeys(s["node"] for s in segs))
    fig, ax = plt.subplots(figsize=(10, 0.45 * len(names) + 1.6))
    cmap = plt.get_cmap("tab10")
    for s in segs:
        y = names.index(s["node"])
        ax.barh(
            y,
            s["t_end"] - s["t_start"],
            left=s["t_start"],
            color=cmap(y % 10),
            hatch="//" if s.get("kind") == "revert" else None,
            edgecolor="k",
            linewidth=0.4,
        )
    for d in res.get("disturbances", []):
        ax.axvline(d["t"], color="red", lw=1.2)
    for f in res.get("flags", []):
        ax.axvline(f["t"], color="black", ls="--", lw=1)
    ax.set_yticks(range(len(names)), names, fontsize=8)
    ax.set_xlabel("time (s)  -  red: disturbance onset, dashed: anomaly flag, hatched: revert")
    ax.set_title(f"{record['spec']['trial_id']}: success={res.get('success')}", fontsize=9)
    fig.tight_layout()
    atomic_savefig(fig, path, dpi=110)
    plt.close(fig)


def _img_tag(path: Path, caption: str) -> str:
    data = base64.b64encode(path.read_bytes()).decode("ascii")
    return (
        f'<figure><img alt="{html.escape(caption)}" src="data:image/png;base64,{data}">'
        f"<figcaption>{html.escape(caption)}</figcaption></figure>"
    )


def _md_table_to_html(md: str) -> str:
    rows = [r.strip().strip("|").split("|") for r in md.splitlines() if r.strip()]
    head, body = rows[0], rows[2:]
    th = "".join(f"<th>{html.escape(c.strip())}</th>" for c in head)
    trs = "".join(
        "<tr>" + "".join(f"<td>{html.escape(c.strip())}</td>" for c in r) + "</tr>" for r in body
    )
    return f"<table><thead><tr>{th}</tr></thead><tbody>{trs}</tbody></table>"


T2_TEXT = (
    "Every trial spec runs under each policy on one seed stream; policy none (introspection "
    "runs, the executor never acts) is the counterfactual. Rescue: success among the trials "
    "whose none twin failed; harm: failure among those whose none twin succeeded. 95 % Wilson "
    "intervals in brackets."
)


def write_report(
    results_dir: str | Path,
    extra_figures: Sequence[tuple[str, Path]] = (),
    provenance: dict | None = None,
) -> dict:
    """Score all records in `results_dir`; write trials.parquet, scores.json, report.md, report.html."""
    results_dir = Path(results_dir)
    records = load_records(results_dir)
    cells = score_campaign(records)
    write_trial_table(records, results_dir / "trials.parquet")
    meta_path = results_dir / "campaign.json"
    provenance = dict(
        provenance or (json.loads(meta_path.read_text()) if meta_path.is_file() else {})
    )
    summary = {
        "provenance": provenance,
        "cells": [c.as_row() for c in cells],
        "n_records": len(records),
    }
    write_json_atomic(results_dir / "scores.json", summary)
    figures = list(extra_figures) + _figures(records, cells, results_dir / "figures")
    t1, t2, tall = table_one_markdown(cells), table_two_markdown(cells), all_cells_markdown(cells)
    prov = "\n".join(f"- {k}: `{v}`" for k, v in provenance.items())
    md = (
        "# revertive campaign report\n\n"
        + (prov + "\n\n" if prov else "")
        + "## Table I (ours, paper in parentheses)\n\nF is the recovery success rate (the physical "
        "success check at the end of each disturbed trial), as in the paper's Table I.\n\n"
        + t1
        + "\n\n## Table II (rescue and harm against the counterfactual)\n\n" + T2_TEXT + "\n\n"
        + t2
        + "\n\n## All conditions\n\n"
        + tall
        + "\n\n## Figures\n\n"
        + "\n".join(
            f"![{c}](figures/{p.name})" if p.parent == results_dir / "figures" else f"![{c}]({p})"
            for c, p in figures
        )
        + "\n"
    )
    atomic_write_text(results_dir / "report.md", md)
    style = (
        "body{font-family:sans-serif;max-width:1200px;margin:2em auto;}table{border-collapse:"
        "collapse;font-size:12px;margin:1em 0}td,th{border:1px solid #999;padding:3px 6px}"
        "th{background:#eee}img{max-width:100%}figure{margin:1em 0}"
    )
    page = (
        f"<!DOCTYPE html><html><head><meta charset='utf-8'><title>revertive report</title>"
        f"<style>{style}</style></head><body><h1>revertive campaign report</h1>"
        + "".join(
            f"<p><b>{html.escape(str(k))}</b>: {html.escape(str(v))}</p>"
            for k, v in provenance.items()
        )
        + "<h2 id='table1'>Table I (ours, paper in parentheses)</h2>"
        + _md_table_to_html(t1)
        + "<h2 id='table2'>Table II (rescue and harm against the counterfactual)</h2>"
        + f"<p>{html.escape(T2_TEXT)}</p>"
        + (_md_table_to_html(t2) if t2.startswith("|") else f"<p>{html.escape(t2)}</p>")
        + "<h2>All conditions</h2>"
        + _md_table_to_html(tall)
        + "<h2>Figures</h2>"
        + "".join(_img_tag(p, c) for c, p in figures)
        + "</body></html>"
    )
    atomic_write_text(results_dir / "report.html", page)
    return summary
