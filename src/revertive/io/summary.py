"""Dataset summary (what `revertive inspect` prints): trials, skills, durations, rates, channels."""

from __future__ import annotations

import numpy as np

from revertive.io.dataset import Dataset, anomaly_labels


def summarize(dataset: Dataset) -> dict:
    """A JSON-ready summary of a dataset (reads every trial once).

    Keys: "path", "n_trials", "n_samples", "channels", "trials" (name, samples, duration s,
    rate Hz = 1 / median sample period, skills, anomalies), "skills" (executions, samples,
    mean/min/max duration s) and "channel_stats" (mean, std, min, max over all samples).
    """
    trials, skills = [], {}
    n_total = 0
    s1 = np.zeros(len(dataset.channels))
    s2 = np.zeros(len(dataset.channels))
    lo = np.full(len(dataset.channels), np.inf)
    hi = np.full(len(dataset.channels), -np.inf)
    for name in dataset.names:
        rec = dataset.load(name)
        n = len(rec)
        dt = np.diff(rec.t)
        trials.append(
            {
                "name": name,
                "n_samples": n,
                "duration": float(rec.t[-1] - rec.t[0]) if n else 0.0,
                "rate_hz": float(1.0 / np.median(dt)) if dt.size else 0.0,
                "skills": rec.skills,
                "n_anomalies": len(anomaly_labels(rec)),
            }
        )
        for skill_name, a, b in rec.segments():
            s = skills.setdefault(skill_name, {"n_executions": 0, "n_samples": 0, "durations": []})
            s["n_executions"] += 1
            s["n_samples"] += b - a
            s["durations"].append(float(rec.t[b - 1] - rec.t[a]))
        if n:
            # Mean/std by running sums (shifted by the first trial's mean would be more stable;
            # the 13 pose/wrench channels are O(1..100), so plain sums in float64 are fine).
            n_total += n
            s1 += rec.X.sum(axis=0)
            s2 += (rec.X**2).sum(axis=0)
            lo = np.minimum(lo, rec.X.min(axis=0))
            hi = np.maximum(hi, rec.X.max(axis=0))
    stats = {}
    for j, c in enumerate(dataset.channels):
        if n_total:
            mean = s1[j] / n_total
            std = float(np.sqrt(max(s2[j] / n_total - mean**2, 0.0)))
            stats[c] = {"mean": float(mean), "std": std, "min": float(lo[j]), "max": float(hi[j])}
    skill_out = {
        k: {
            "n_executions": v["n_executions"],
            "n_samples": v["n_samples"],
            "mean_duration": float(np.mean(v["durations"])),
            "min_duration": float(np.min(v["durations"])),
            "max_duration": float(np.max(v["durations"])),
        }
        for k, v in skills.items()
    }
    return {
        "path": str(dataset.path),
        "n_trials": len(dataset),
        "n_samples": n_total,
        "channels": list(dataset.channels),
        "trials": trials,
        "skills": skill_out,
        "channel_stats": stats,
    }


def format_summary(summary: dict) -> str:
    """Human-readable text of `summarize`'s result."""
    lines = [
        f"dataset {summary['path']}: {summary['n_trials']} trials, "
        f"{summary['n_samples']} samples, channels {', '.join(summary['channels'])}",
        "",
        f"{'trial':<20} {'samples':>8} {'duration s':>10} {'rate Hz':>8} {'anom':>5}  skills",
    ]
    for t in summary["trials"]:
        lines.append(
            f"{t['name']:<20} {t['n_samples']:>8} {t['duration']:>10.2f} "
            f"{t['rate_hz']:>8.1f} {t['n_anomalies']:>5}  {' '.join(t['skills'])}"
        )
    lines += [
        "",
        f"{'skill':<20} {'runs':>5} {'samples':>8} {'mean s':>8} {'min s':>8} {'max s':>8}",
    ]
    for k, v in summary["skills"].items():
        lines.append(
            f"{k:<20} {v['n_executions']:>5} {v['n_samples']:>8} "
            f"{v['mean_duration']:>8.2f} {v['min_duration']:>8.2f} {v['max_duration']:>8.2f}"
        )
    lines += ["", f"{'channel':<10} {'mean':>12} {'std':>12} {'min':>12} {'max':>12}"]
    for c, s in summary["channel_stats"].items():
        lines.append(
            f"{c:<10} {s['mean']:>12.5g} {s['std']:>12.5g} {s['min']:>12.5g} {s['max']:>12.5g}"
        )
    return "\n".join(lines)
