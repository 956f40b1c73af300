"""Campaigns: many independent, seeded trials run on a local process pool or a Ray cluster.

Each trial is a pure function of its `TrialSpec` (which carries its own seed) and a read-only
context, so results are identical whichever executor runs them and in whatever order. Every
finished trial is written at once as one JSON record (atomically: temporary file, then rename), so a
killed campaign loses only the trials in flight; re-running skips the records already on disk.
How a trial ran (wall time, worker) goes to `runtime/`, apart from its record, so a record's bytes
depend on its spec alone: killed and resumed, a campaign writes what an uninterrupted one writes.
"""

from __future__ import annotations

import json
import os
import re
import time
import traceback
from collections.abc import Callable, Iterable, Sequence
from concurrent.futures import FIRST_COMPLETED, wait
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from revertive._parallel import single_threaded, worker_pool
from revertive._persist import atomic_write_json
from revertive.exceptions import ValidationError

#: Record fields that describe how a trial ran, not what it computed (excluded from comparisons).
RUNTIME_FIELDS = ("runtime",)

TrialFn = Callable[["TrialSpec", dict], dict]


@dataclass(frozen=True)
class TrialSpec:
    """One trial of a campaign. `seed_key` identifies its random stream under the campaign seed."""

    trial_id: str
    task: str
    model: str
    disturbance: str
    condition: str
    index: int
    campaign_seed: int
    seed_key: tuple[int, ...]
    params: dict = field(default_factory=dict)
    #: Recovery policy the trial runs under (`revertive.task.policies`).
    policy: str = "revert"
    #: `CampaignPlan.config_hash()` of the campaign the trial belongs to.
    config_hash: str = ""

    def rng(self) -> np.random.Generator:
        """The trial's own generator: `SeedSequence(campaign_seed).spawn`-equivalent, order-free."""
        return np.random.default_rng(
            np.random.SeedSequence(self.campaign_seed, spawn_key=self.seed_key)
        )

    def seed(self) -> int:
        """A 32-bit integer seed derived from the trial's stream (for APIs that take an int)."""
        ss = np.random.SeedSequence(self.campaign_seed, spawn_key=self.seed_key)
        return int(ss.generate_state(1, dtype=np.uint32)[0])

    def to_dict(self) -> dict:
        d = asdict(self)
        d["seed_key"] = list(self.seed_key)
        return d


def _safe_name(trial_id: str) -> str:
    return re.sub(r"[^A-Za-z0-9_.-]+", "__", trial_id)


def record_path(out_dir: Path, trial_id: str) -> Path:
    return Path(out_dir) / "trials" / f"{_safe_name(trial_id)}.json"


def runtime_path(out_dir: Path, trial_id: str) -> Path:
    return Path(out_dir) / "runtime" / f"{_safe_name(trial_id)}.json"


def write_json_atomic(path: Path, obj: Any) -> None:
    """Write a campaign record as JSON so that a reader never sees a partial file (a kill leaves
    the old state)."""
    atomic_write_json(path, obj, indent=1, sort_keys=True, default=_json_default)


def _json_default(o: Any) -> Any:
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, np.integer):
        return int(o)
    if isinstance(o, np.floating):
        return float(o)
    if isinstance(o, np.bool_):
        return bool(o)
    raise TypeError(f"not JSON serialisable: {type(o).__name__}")


def load_records(out_dir: Path) -> list[dict]:
    """All finished trial records in a results directory, sorted by trial id.

    Each record gets its `runtime` (from `runtime/`) back when one was written.
    """
    d = Path(out_dir) / "trials"
    if not d.is_dir():
        return []
    out = []
    for p in sorted(d.glob("*.json")):
        try:
            rec = json.loads(p.read_text())
        except json.JSONDecodeError as exc:
            raise ValidationError(f"{p}: trial record is not valid JSON ({exc})") from None
        side = Path(out_dir) / "runtime" / p.name
        if "runtime" not in rec and side.is_file():
            try:
                rec["runtime"] = json.loads(side.read_text())
            except json.JSONDecodeError:
                pass  # how a trial ran is informative only; its record stands without it
        out.append(rec)
    return sorted(out, key=lambda r: r["spec"]["trial_id"])


def _run_one(trial_fn: TrialFn, spec: TrialSpec, context: dict) -> dict:
    start = time.perf_counter()
    try:
        result = single_threaded(trial_fn, spec, context)  # the same rounding on any executor
        status, error = "ok", None
    except Exception:  # a failed trial is recorded and retried on resume, never fatal
        result, status, error = {}, "error", traceback.format_exc()
    return {
        "spec": spec.to_dict(),
        "status": status,
        "error": error,
        "result": result,
        "runtime": {"wall_s": time.perf_counter() - start, "pid": os.getpid()},
    }


@dataclass
class CampaignProgress:
    """Counts shown by the progress bar and returned at the end."""

    total: int = 0
    skipped: int = 0
    done: int = 0
    failed: int = 0
    successes: int = 0
    scored: int = 0

    @property
    def recovery_rate(self) -> float:
        return self.successes / self.scored if self.scored else float("nan")


def run_campaign(
    trials: Sequence[TrialSpec],
    trial_fn: TrialFn,
    out_dir: str | Path,
    *,
    context: dict | None = None,
    executor: str = "local",
    n_workers: int | None = None,
    address: str | None = None,
    progress: bool = True,
    on_record: Callable[[dict], None] | None = None,
    runtime_extra: dict | None = None,
) -> CampaignProgress:
    """Run every trial not yet on disk; write one JSON record per finished trial.

    `executor`: "local" (a process pool on `n_workers` cores, default all; 1 runs in-process) or
    "ray" (`ray.init(address=address)`; a local instance when `address` is None).
    `runtime_extra`: fields added to every record's runtime side file, never to the record
    (`revertive reproduce`: the source hash of the code that ran the trial).
    """
    out = Path(out_dir)
    context = dict(context or {})
    ids = [t.trial_id for t in trials]
    if len(set(ids)) != len(ids):
        dup = sorted({i for i in ids if ids.count(i) > 1})
        raise ValidationError(f"duplicate trial ids in campaign: {dup[:5]}")
    todo = [t for t in trials if not _finished(record_path(out, t.trial_id))]
    prog = CampaignProgress(total=len(trials), skipped=len(trials) - len(todo))
    if executor not in ("local", "ray"):
        raise ValidationError(f"executor must be 'local' or 'ray', got {executor!r}")

    def collect(rec: dict) -> None:
        if rec["status"] == "ok":
            trial_id = rec["spec"]["trial_id"]
            write_json_atomic(runtime_path(out, trial_id), {**rec["runtime"], **(runtime_extra or {})})
            write_json_atomic(record_path(out, trial_id),
                              {k: v for k, v in rec.items() if k not in RUNTIME_FIELDS})
            prog.done += 1
            success = rec["result"].get("success")
            if success is not None and rec["spec"]["condition"] != "nominal":
                prog.scored += 1
                prog.successes += int(bool(success))
        else:
            write_json_atomic(out / "errors" / f"{_safe_name(rec['spec']['trial_id'])}.json", rec)
            prog.failed += 1
        if on_record is not None:
            on_record(rec)

    with _progress_bar(progress, prog) as bar:
        if executor == "ray":
            _run_ray(todo, trial_fn, context, address, collect, bar)
        elif (n_workers or os.cpu_count() or 1) <= 1 or len(todo) <= 1:
            for spec in todo:
                bar.running(1)
                collect(_run_one(trial_fn, spec, context))
                bar.update()
        else:
            _run_pool(todo, trial_fn, context, n_workers or os.cpu_count() or 1, collect, bar)
    return prog


def _finished(path: Path) -> bool:
    if not path.is_file():
        return False
    try:
        return json.loads(path.read_text()).get("status") == "ok"
    except (json.JSONDecodeError, OSError):
        return False  # a damaged record is redone


def _run_pool(todo, trial_fn, context, n_workers, collect, bar) -> None:
    pending = list(todo)
    # spawned: workers start clean, so a result does not depend on which one ran the trial
    # (the one-thread limit is in `_run_one`, the same on every executor)
    with worker_pool(n_workers) as pool:
        running: set = set()
        while pending or running:
            while pending and len(running) < n_workers * 2:
                running.add(pool.submit(_run_one, trial_fn, pending.pop(0), context))
            bar.running(min(len(running), n_workers))
            finished, running = wait(running, return_when=FIRST_COMPLETED)
            for fut in finished:
                collect(fut.result())
                bar.update()


def _run_ray(todo, trial_fn, context, address, collect, bar) -> None:
    try:
        import ray
    except ImportError:
        raise ValidationError("executor='ray' needs Ray: pip install 'revertive[ray]'") from None
    started = False
    if not ray.is_initialized():
        ray.init(address=address, include_dashboard=False, log_to_driver=False)
        started = True
    try:
        remote = ray.remote(_run_one)
        fn_ref, ctx_ref = ray.put(trial_fn), ray.put(context)
        refs = [remote.remote(fn_ref, spec, ctx_ref) for spec in todo]
        while refs:
            bar.running(len(refs))
            ready, refs = ray.wait(refs, num_returns=1)
            for r in ready:
                collect(ray.get(r))
                bar.update()
    finally:
        if started:
            ray.shutdown()


class _progress_bar:
    """A rich progress bar: done, running, failed and the running recovery rate."""

    def __init__(self, enabled: bool, prog: CampaignProgress) -> None:
        self.enabled, self.prog, self._bar, self._task, self._running = enabled, prog, None, None, 0

    def __enter__(self) -> _progress_bar:
        if self.enabled:
            from rich.progress import (
                BarColumn,
                MofNCompleteColumn,
                Progress,
                TextColumn,
                TimeElapsedColumn,
            )

            self._bar = Progress(
                TextColumn("[bold]trials"),
                BarColumn(),
                MofNCompleteColumn(),
                TextColumn("{task.fields[info]}"),
                TimeElapsedColumn(),
                transient=False,
            )
            self._bar.start()
            self._task = self._bar.add_task(
                "trials", total=self.prog.total, completed=self.prog.skipped, info=self._info()
            )
        return self

    def _info(self) -> str:
        p = self.prog
        rate = "-" if not p.scored else f"{100 * p.recovery_rate:.1f}%"
        return f"running {self._running} failed {p.failed} skipped {p.skipped} recovery {rate}"

    def running(self, n: int) -> None:
        self._running = n
        if self._bar is not None:
            self._bar.update(self._task, info=self._info())

    def update(self) -> None:
        if self._bar is not None:
            self._bar.update(self._task, advance=1, info=self._info())

    def __exit__(self, *exc) -> None:
        if self._bar is not None:
            self._bar.stop()


def strip_runtime(records: Iterable[dict]) -> list[dict]:
    """Records without how-it-ran fields, for comparing campaigns run by different executors."""
    return [{k: v for k, v in r.items() if k not in RUNTIME_FIELDS} for r in records]
