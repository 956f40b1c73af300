"""A small learned pick-and-place (motions and a library) for tests that run whole episodes in
the simulator: learned in a few seconds, good enough to detect and revert a push."""

from __future__ import annotations

from pathlib import Path

import numpy as np

TASK = "pick_and_place"


def learn_task(folder: Path) -> Path:
    """Write motions.json (from three expert demonstrations) and library/ (HMMs, F2, goal frame,
    revert motions unmonitored) trained on four nominal in-process executions into `folder`."""
    import revertive.sim as sim  # the dev extra installs the simulator: no skip
    from revertive.introspection import SkillLibrary
    from revertive.skills import MotionLibrary
    from revertive.task import Executor, load_task

    demos = [sim.make(TASK, seed=s).demonstrate() for s in range(100, 103)]
    base = load_task(TASK)
    motions = MotionLibrary.from_recordings(demos, kinds={n.name: n.motion for n in base})
    graph = base.with_motions(motions)
    runs = []
    for seed in range(200, 204):
        env = sim.make(TASK, seed=seed)
        ep = Executor().run(graph, env, None, None, np.random.default_rng(seed))
        assert ep.success and env.success()
        runs.append(ep.recording)
    library = SkillLibrary(model="hmm", detector="f2", frame="goal", random_state=0,
                           unknown_skill="unmonitored",
                           model_params={"n_states": 4, "n_iter": 10}).fit(runs)
    folder.mkdir(parents=True, exist_ok=True)
    library.save(folder / "library")
    motions.save(folder / "motions.json")
    return folder
