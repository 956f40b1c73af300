"""Speed measurements of the simulator (used by ``benchmarks/sim.py``)."""

from __future__ import annotations

import time

import mujoco
import numpy as np


def bare_steps_per_second(env, n_steps: int = 4000) -> float:
    """`mj_step` alone (no controller, no sensing in Python) on a copy of the reset state."""
    env.reset(np.random.default_rng(0))
    data = mujoco.MjData(env.model)
    data.qpos[:] = env.data.qpos
    start = time.perf_counter()
    for _ in range(n_steps):
        mujoco.mj_step(env.model, data)
    return n_steps / (time.perf_counter() - start)


def trial_speed(env, seed: int) -> tuple[float, float]:
    """(physics steps per second, real-time factor) of one scripted-expert demonstration."""
    start = time.perf_counter()
    rec = env.demonstrate(rng=np.random.default_rng(seed))
    wall = time.perf_counter() - start
    simulated = float(rec.t[-1])
    return simulated / env.timestep / wall, simulated / wall
