"""One simulated trial from learned skills: what `revertive run` calls.

Needs the simulator (`revertive.sim`) and an introspection library
(`revertive.introspection.SkillLibrary`). Without a library directory, the experiments pipeline
(`revertive.experiments.pipeline.prepare_task`) records demonstrations with the scripted expert,
learns the motions, records nominal training runs (revert motions included) and trains and
calibrates a library, all cached under ``$REVERTIVE_CACHE`` (default ``~/.cache/revertive``) so
the next run starts at once.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from revertive.exceptions import ValidationError
from revertive.task.episode import Episode
from revertive.task.executor import Executor
from revertive.task.policies import POLICIES, LearnedRevertPolicy, make_policy

__all__ = ["cache_dir", "parse_disturbance", "run_trial"]

_KINDS = ("human", "tool")
#: Seed of the cached training artefacts: fixed, so every trial seed reuses the same library.
PREPARE_SEED = 0


def cache_dir() -> Path:
    """Where trained artefacts are cached: $REVERTIVE_CACHE or ~/.cache/revertive."""
    return Path(os.environ.get("REVERTIVE_CACHE") or Path.home() / ".cache" / "revertive")


def parse_disturbance(text: str, nodes: Sequence[str]) -> tuple[str, str]:
    """Parse "NODE:human" / "NODE:tool"; the error names the bad part and the choices."""
    node, sep, kind = text.partition(":")
    if not sep or kind not in _KINDS:
        raise ValidationError(f"disturbance {text!r}: expected NODE:human or NODE:tool")
    if node not in nodes:
        raise ValidationError(f"disturbance {text!r}: unknown node {node!r} (nodes: {list(nodes)})")
    return node, kind


def run_trial(
    task: str,
    *,
    library: str | Path | None = None,
    seed: int = 0,
    disturb: Sequence[str] = (),
    policy: str = "revert",
    model: str = "hmm",
    detector: str = "f2",
    n_demos: int = 6,
    recovery: bool = True,
    max_recoveries_per_node: int = 5,
    max_recoveries: int = 20,
    monitor_params: dict | None = None,
    monitor_reverts: bool = True,
    cache: str | Path | None = None,
) -> Episode:
    """Run one episode of `task` in the simulator and return its `Episode`.

    Parameters
    ----------
    library : path, optional
        A saved `SkillLibrary` directory; default: the cached one (trained on first use).
    seed : int
        Trial seed (scene layout, noise, disturbance fields, policy sampling).
    disturb : list of "NODE:human" / "NODE:tool"
        One collision in the named node each (its onset and force drawn by the simulator, see
        `revertive.sim.disturbances`); repeat a node for several.
    policy : {"none", "stop", "retry", "restart", "revert", "learned"}
        Recovery policy (`revertive.task.policies.POLICIES`); "learned" loads and saves its
        beliefs in the cache (it learns across runs).
    model, detector, n_demos : training settings of the cached library (ignored with `library`).
    monitor_params : dict, optional
        Passed to `SkillLibrary.monitor()` (debounce, warmup, max_dropouts).
    monitor_reverts : bool
        Introspect the revert motions too (see `Executor`).
    """
    if policy not in POLICIES:
        make_policy(policy)  # the error names the allowed policies
    from revertive.experiments.pipeline import prepare_task
    from revertive.introspection import SkillLibrary
    from revertive.sim import HumanCollision, ToolCollision, make
    from revertive.skills import MotionLibrary
    from revertive.task.graph import load_task

    root = Path(cache) if cache is not None else cache_dir()
    base = load_task(task)
    disturbances = [parse_disturbance(d, [n.name for n in base]) for d in disturb]
    if library is not None and not Path(library).is_dir():
        raise ValidationError(f"library directory {library} does not exist")
    if library is None:
        prepared = prepare_task(task, root, models=(model,), n_demos=n_demos, seed=PREPARE_SEED,
                                detector=detector)
        library_path, motions_path = prepared.libraries[model], prepared.motions
    else:
        library_path = Path(library)
        # The motions come from the demonstrations cached for this task (recorded if missing).
        prepared_motions = root / task / "motions.json"
        if not prepared_motions.is_file():
            from revertive.experiments.pipeline import record_demonstrations

            demos = record_demonstrations(task, root / task / "demos", n_demos, PREPARE_SEED)
            prepared_motions.parent.mkdir(parents=True, exist_ok=True)
            MotionLibrary.from_recordings(demos, kinds={n.name: n.motion for n in base}).save(prepared_motions)
        motions_path = prepared_motions
    graph = base.with_motions(MotionLibrary.load(motions_path))
    monitor = SkillLibrary.load(library_path).monitor(**(monitor_params or {}))
    env = make(task, seed=seed)
    env.set_disturbances([(HumanCollision if kind == "human" else ToolCollision)(node=node)
                          for node, kind in disturbances])
    policy_path = root / task / "learned_policy.json"
    if policy == "learned":
        chosen = LearnedRevertPolicy.load(policy_path) if policy_path.is_file() else LearnedRevertPolicy()
    else:
        chosen = make_policy(policy)
    executor = Executor(max_recoveries_per_node=max_recoveries_per_node, max_recoveries=max_recoveries,
                        recovery=recovery, monitor_reverts=monitor_reverts)
    episode = executor.run(graph, env, monitor, chosen, np.random.default_rng(seed))
    episode.metadata.update({
        "seed": seed, "library": str(library_path), "motions": str(motions_path),
        "disturbances": [f"{n}:{k}" for n, k in disturbances],
        "ground_truth": env.disturbance_log(), "physical": env.outcome(),
    })
    if policy == "learned":
        chosen.update(episode)
        policy_path.parent.mkdir(parents=True, exist_ok=True)
        chosen.save(policy_path)
    return episode
