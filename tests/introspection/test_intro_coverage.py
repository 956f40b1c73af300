"""Training coverage: executions that start where no training execution did are not judged."""

from __future__ import annotations

import numpy as np
import pytest

from revertive.exceptions import ValidationError
from revertive.introspection.coverage import (
    MIN_COVERAGE_RADIUS,
    coverage_radius,
    distinct_starts,
    start_distance,
)


def test_distinct_starts_radius_and_distance():
    X = [np.array([[0.0, 0.0, 0.0, 9.0]]), np.array([[0.0005, 0.0, 0.0, 1.0]]),  # one start twice
         np.array([[0.1, 0.0, 0.0, 0.0]]), np.array([[0.1, 0.03, 0.0, 0.0]])]
    starts = distinct_starts(X)
    assert starts.tolist() == [[0.0, 0.0, 0.0], [0.1, 0.0, 0.0], [0.1, 0.03, 0.0]]
    # the sparsest start is 10 cm from its nearest neighbour
    assert coverage_radius(starts, 3.0) == pytest.approx(0.3)
    assert coverage_radius(starts[:1], 3.0) == MIN_COVERAGE_RADIUS  # one start: the floor
    close = np.array([[0.0, 0.0, 0.0], [0.002, 0.0, 0.0], [0.004, 0.0, 0.0]])
    assert coverage_radius(close, 3.0) == MIN_COVERAGE_RADIUS  # starts 2 mm apart: the floor
    assert start_distance(starts, [0.1, 0.07, 0.0]) == pytest.approx(0.04)
    assert start_distance(np.zeros((0, 3)), [0, 0, 0]) == np.inf


def _shifted(X: np.ndarray, dx: float) -> np.ndarray:
    Y = X.copy()
    Y[:, 0] += dx
    return Y


def test_a_monitor_with_coverage_leaves_far_starts_unjudged_and_judges_the_rest(library, generator):
    rng = np.random.default_rng(5)
    skill = library.skills[0]
    starts = np.asarray(library.calibration_[skill]["starts"])
    assert starts.shape[1] == 3 and len(starts) >= 1
    X = generator.nominal(skill, 1, rng)[0]
    far = _shifted(X, 5.0)  # metres away from every training start
    plain, gated = library.monitor(), library.monitor(coverage=3.0)
    flagged = [v.anomalous for v in plain.run(skill, far)]
    assert any(flagged)  # without coverage the model flags what it has never seen
    verdicts = gated.run(skill, far)
    assert {v.reason for v in verdicts} == {"outside_coverage"} and not any(v.anomalous for v in verdicts)
    assert gated.start_distance > 4.0
    # a start the training covers: the very same verdicts as without coverage
    a = plain.run(skill, X)
    b = gated.run(skill, X)
    assert [(v.anomalous, v.reason) for v in a] == [(v.anomalous, v.reason) for v in b]
    assert gated.start_distance < coverage_radius(starts, 3.0)
    with pytest.raises(ValidationError, match="coverage"):
        library.monitor(coverage=0.0)


def test_starts_survive_a_round_trip_and_old_libraries_gate_nothing(tmp_path, library, generator):
    from revertive.introspection import SkillLibrary

    again = SkillLibrary.load(library.save(tmp_path / "lib"))
    skill = library.skills[0]
    assert again.calibration_[skill]["starts"] == library.calibration_[skill]["starts"]
    for name in again.calibration_:
        del again.calibration_[name]["starts"]  # as saved before starts were recorded
    far = _shifted(generator.nominal(skill, 1, np.random.default_rng(5))[0], 5.0)
    verdicts = again.monitor(coverage=3.0).run(skill, far)
    assert "outside_coverage" not in {v.reason for v in verdicts}


def test_goal_frame_libraries_gate_goals_beyond_the_training_goals(tmp_path, generator, hmm_params):
    # frame="goal": every execution starts at the same place relative to its goal, so only the
    # goal says where the arm works; goals 5 m from every training goal are not judged
    from revertive.introspection import SkillLibrary

    rng = np.random.default_rng(11)
    skill = generator.skills[0]
    seqs = generator.nominal(skill, 6, rng)
    goals = [np.r_[0.5 + 0.03 * i, 0.0, 0.2, 0.0, 0.0, 0.0, 1.0] for i in range(6)]
    # the goal-relative data: each execution shifted to its goal (as recorded in the robot frame)
    data = {skill: [X + np.r_[g[:3], np.zeros(10)] for X, g in zip(seqs, goals, strict=True)]}
    lib = SkillLibrary(model="hmm", detector="f2", model_params=hmm_params, frame="goal",
                       random_state=0).fit(data, goals={skill: goals})
    kept = np.asarray(lib.calibration_[skill]["goals"])
    assert kept.shape == (6, 3)
    radius = coverage_radius(kept, 3.0)
    assert radius == pytest.approx(max(MIN_COVERAGE_RADIUS, 0.09))
    X = generator.nominal(skill, 1, np.random.default_rng(5))[0]
    plain, gated = lib.monitor(), lib.monitor(coverage=3.0)
    near, far = goals[2], np.r_[5.5, 0.0, 0.2, 0.0, 0.0, 0.0, 1.0]
    a = plain.run(skill, X + np.r_[near[:3], np.zeros(10)], goal=near)
    b = gated.run(skill, X + np.r_[near[:3], np.zeros(10)], goal=near)
    assert [(v.anomalous, v.reason) for v in a] == [(v.anomalous, v.reason) for v in b]
    assert gated.goal_distance == pytest.approx(0.0)
    # the same execution towards a goal no training execution had: unjudged, though it starts
    # (relative to its goal) exactly like the nominal ones
    verdicts = gated.run(skill, X + np.r_[far[:3], np.zeros(10)], goal=far)
    assert {v.reason for v in verdicts} == {"outside_coverage"}
    assert gated.goal_distance == pytest.approx(5.0 - 0.15) and gated.start_distance < radius
    again = SkillLibrary.load(lib.save(tmp_path / "lib"))
    assert again.calibration_[skill]["goals"] == lib.calibration_[skill]["goals"]
