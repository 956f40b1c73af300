"""The campaign's default introspection settings on simulated signals (issues 6 and 8).

A library trained with `DEFAULT_MODEL_PARAMS` / `DEFAULT_DETECTOR_PARAMS` / `DEFAULT_MONITOR_PARAMS`
on a few nominal expert executions of one skill must stay silent on a fresh nominal execution and
flag a strong push within 1 s of its onset (the benchmark `benchmarks/sim_introspection.py`
measures the rates; this only guards the defaults against regressions).
"""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("mujoco")

from revertive.experiments.pipeline import (  # noqa: E402
    DEFAULT_DETECTOR_PARAMS,
    DEFAULT_MODEL_PARAMS,
    DEFAULT_MONITOR_PARAMS,
)
from revertive.introspection import SkillLibrary  # noqa: E402
from revertive.sim import HumanCollision, make  # noqa: E402

pytestmark = pytest.mark.sim

TASK, SKILL = "pick_and_place", "pre_place"


def _segment(rec, skill):
    (name, a, b), = [s for s in rec.segments() if s[0] == skill]
    return rec.t[a:b], rec.X[a:b]


@pytest.fixture(scope="module")
def recordings():
    seeds = [int(s.generate_state(1)[0]) for s in np.random.SeedSequence(2024).spawn(8)]
    train = []
    for s in seeds[:6]:
        env = make(TASK, seed=s)
        train.append(_segment(env.demonstrate(until=SKILL), SKILL)[1])
    nominal = _segment(make(TASK, seed=seeds[6]).demonstrate(until=SKILL), SKILL)
    env = make(TASK, seed=seeds[7])
    push = HumanCollision(node=SKILL, at=1.0, force=100.0, duration=0.3, link="hand")
    pushed = _segment(env.demonstrate(disturbances=[push], until=SKILL), SKILL)
    (onset,) = [e["onset"] for e in env.disturbance_log()]
    return train, nominal, pushed, onset


@pytest.mark.slow
@pytest.mark.parametrize("model", ["shdp", "hmm"])
def test_defaults_flag_a_push_and_stay_silent_on_nominal(recordings, model):
    train, (t_nom, X_nom), (t_push, X_push), onset = recordings
    lib = SkillLibrary(model=model, detector="f2", target_false_alarm=0.01, random_state=0,
                       model_params=DEFAULT_MODEL_PARAMS[model],
                       detector_params=DEFAULT_DETECTOR_PARAMS.get("f2") or None)
    lib.fit({SKILL: train})
    assert lib.calibration_[SKILL]["loo_false_alarm_rate"] == 0.0
    monitor = lib.monitor(**DEFAULT_MONITOR_PARAMS)
    assert not any(v.anomalous for v in monitor.run(SKILL, X_nom))
    flags = [t_push[i] for i, v in enumerate(monitor.run(SKILL, X_push)) if v.anomalous]
    assert flags, "the push was not detected"
    assert onset <= flags[0] <= onset + 1.0
