"""The position frames of a library's skills, and revert motions modelled along their path."""

from __future__ import annotations

import json

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from revertive.exceptions import ValidationError
from revertive.introspection import SkillLibrary
from revertive.introspection.frames import MIN_PATH_LENGTH, PathFrame, to_frame
from revertive.robot import quaternion_slerp

GOAL = np.array([0.5, 0.0, 0.3, 1.0, 0.0, 0.0, 0.0])
_PARAMS = {"n_states": 4, "covariance_type": "diag", "n_iter": 20, "min_covar": 1e-3}


def _tilted(angle: float) -> np.ndarray:
    """GOAL's orientation turned by `angle` (rad) about the world x axis."""
    return (Rotation.from_rotvec([angle, 0, 0]) * Rotation.from_quat(GOAL[3:7])).as_quat()


def _reach(start: np.ndarray, rng: np.random.Generator, n: int = 80, tilt: float = 0.0
           ) -> np.ndarray:
    """A minimum-jerk straight reach from `start` (turned by `tilt`) to GOAL, with a settle and
    sensor noise."""
    s = np.linspace(0.0, 1.0, n)
    phase = np.r_[10 * s**3 - 15 * s**4 + 6 * s**5, np.ones(20)]
    X = np.zeros((len(phase), 13))
    X[:, :3] = start + phase[:, None] * (GOAL[:3] - start) + rng.normal(0, 5e-4, (len(phase), 3))
    X[:, 3:7] = quaternion_slerp(_tilted(tilt), GOAL[3:7], phase) + rng.normal(0, 1e-3, (len(phase), 4))
    X[:, 7:] = rng.normal(0, 0.2, (len(phase), 6))
    X[:, 9] += 4.0  # a held object's weight
    return X


def _start(rng: np.random.Generator, direction: np.ndarray, distance: float) -> np.ndarray:
    return GOAL[:3] - distance * direction / np.linalg.norm(direction) + rng.normal(0, 0.002, 3)


def test_path_frame_maps_start_to_origin_and_goal_to_unit_progress():
    start = np.r_[0.2, 0.3, 0.1, _tilted(0.3)]  # a start 30 cm away, turned by 0.3 rad
    frame = PathFrame(start, GOAL)
    u = np.linspace(0, 1, 5)
    X = np.zeros((5, 13))
    X[:, :3] = start[:3] + u[:, None] * (GOAL[:3] - start[:3])
    X[:, 3:7] = quaternion_slerp(start[3:], GOAL[3:7], u)  # the planned orientations
    X[:, 7:] = 3.0
    out = frame.apply(X)
    np.testing.assert_allclose(out[:, 0], u, atol=1e-12)
    np.testing.assert_allclose(out[:, 1:3], 0.0, atol=1e-12)
    np.testing.assert_allclose(out[:, 3:7], np.tile([0, 0, 0, 1.0], (5, 1)), atol=1e-9)
    np.testing.assert_array_equal(out[:, 7:], X[:, 7:])  # the wrench as it is
    np.testing.assert_allclose(frame.axes @ frame.axes.T, np.eye(3), atol=1e-12)
    # 1 cm beside the line, horizontally, and turned 0.1 rad more: seen as just that
    side = np.r_[start[:3] + frame.axes[1] * 0.01,
                 (Rotation.from_rotvec([0.1, 0, 0]) * Rotation.from_quat(start[3:])).as_quat(),
                 np.zeros(6)]
    one = frame.apply(side)
    assert one[:3] == pytest.approx([0, 0.01, 0])
    assert Rotation.from_quat(one[3:7]).magnitude() == pytest.approx(0.1)
    np.testing.assert_allclose(to_frame(X, "path", GOAL), out)
    # a goal without orientation: the orientation channels stay as they are
    np.testing.assert_array_equal(PathFrame(start, GOAL[:3]).apply(X)[:, 3:7], X[:, 3:7])


def test_path_frame_of_vertical_and_short_paths():
    up = PathFrame(GOAL[:3] - [0, 0, 0.2], GOAL)  # straight up: still an orthonormal frame
    np.testing.assert_allclose(up.axes @ up.axes.T, np.eye(3), atol=1e-12)
    at_goal = PathFrame(GOAL[:3], GOAL)  # no displacement: progress in units of the minimum length
    assert at_goal.length == MIN_PATH_LENGTH
    x = np.r_[GOAL[:3] + [0.001, 0, 0], GOAL[3:7], np.zeros(6)]
    assert np.all(np.isfinite(at_goal.apply(x)))
    with pytest.raises(ValidationError, match="finite position"):
        PathFrame([np.nan, 0, 0], GOAL)
    with pytest.raises(ValidationError, match="finite quaternions"):
        PathFrame(np.r_[GOAL[:3], 0, 0, 0, 0], GOAL)
    with pytest.raises(ValidationError, match="needs the goal"):
        to_frame(np.zeros((3, 13)), "path", None)


@pytest.fixture(scope="module")
def reverts() -> list[np.ndarray]:
    """Reverts to one goal from 5-35 cm away, all from the same side (+y), as in training."""
    rng = np.random.default_rng(3)
    return [_reach(_start(rng, np.array([0.1, 1.0, 0.0]), d), rng)
            for d in np.linspace(0.05, 0.35, 8)]


@pytest.fixture(scope="module")
def libraries(reverts):
    data, goals = {"revert:place": reverts}, {"revert:place": [GOAL] * len(reverts)}
    common = {"model": "hmm", "detector": "f2", "model_params": _PARAMS, "random_state": 0}
    goal = SkillLibrary(frame="goal", **common).fit(data, goals)
    path = SkillLibrary(frame="goal", skill_frames={"revert:": "path"}, **common).fit(data, goals)
    return goal, path


def test_a_revert_from_an_unseen_start_looks_nominal_along_its_path(libraries):
    goal_lib, path_lib = libraries
    rng = np.random.default_rng(8)
    # a collision left the arm 20 cm off to -x and below, turned by 0.15 rad: a start no
    # training revert had
    X = _reach(_start(rng, np.array([1.0, 0.0, 0.5]), 0.2), rng, tilt=0.15)
    assert any(v.anomalous for v in goal_lib.monitor().run("revert:place", X, goal=GOAL))
    assert not any(v.anomalous for v in path_lib.monitor().run("revert:place", X, goal=GOAL))
    # the monitor's online frame is the one the models were trained in
    online = path_lib.monitor().run("revert:place", X, goal=GOAL)[-1].log_lik
    assert online == pytest.approx(
        path_lib.models_["revert:place"].score(path_lib.prepare(X, GOAL, skill="revert:place")))


def test_a_second_collision_during_a_revert_is_still_caught(libraries):
    _, path_lib = libraries
    rng = np.random.default_rng(9)
    X = _reach(_start(rng, np.array([1.0, 0.0, 0.5]), 0.2), rng, tilt=0.15)
    X[40:60, 7] += 25.0  # a push: the wrench is judged as it is
    verdicts = path_lib.monitor().run("revert:place", X, goal=GOAL)
    flagged = [i for i, v in enumerate(verdicts) if v.anomalous]
    assert flagged and 40 <= flagged[0] < 60


def test_skill_frames_pick_the_longest_prefix_round_trip_and_are_checked(libraries, tmp_path):
    goal_lib, path_lib = libraries
    # unset, it is left out of the manifest: such libraries still load in older versions
    manifest = json.loads((goal_lib.save(tmp_path / "goal") / "manifest.json").read_text())
    assert "skill_frames" not in manifest["params"]
    lib = SkillLibrary(frame="goal", skill_frames={"revert:": "path", "revert:pick": "world"})
    assert lib.frame_of("revert:place") == "path"
    assert lib.frame_of("revert:pick/retrace") == "world"
    assert lib.frame_of("pick") == "goal" and lib.frame_of(None) == "goal"
    assert SkillLibrary(skill_frames={"revert:": "path"}).needs_goal
    assert not SkillLibrary().needs_goal
    again = SkillLibrary.load(path_lib.save(tmp_path / "lib"))
    assert again.skill_frames == {"revert:": "path"} and again.monitor().uses_goal
    assert again.training_["skill_frames"] == {"revert:": "path"}
    with pytest.raises(ValidationError, match="frame='path'.*goal=pose"):
        again.monitor().start("revert:place")
    for bad, match in (({"revert:": "tool"}, r"skill_frames\['revert:'\] must be one of"),
                       ({"": "path"}, "non-empty skill name prefixes"),
                       (["revert:"], "must be a mapping")):
        with pytest.raises(ValidationError, match=match):
            SkillLibrary(model="hmm", model_params=_PARAMS, skill_frames=bad).fit(
                {"revert:place": [np.zeros((10, 13))] * 3})


def test_a_stream_warms_up_a_path_frame_library(libraries):
    from revertive.io.stream import StreamMonitor

    _, path_lib = libraries
    monitor = path_lib.monitor()
    StreamMonitor(path_lib.monitor(), sample_rate_hz=200.0).warm_up(path_lib.skills, monitor)
    # the warmed-up monitor judges a real execution afterwards
    verdicts = monitor.run("revert:place", _reach(_start(np.random.default_rng(9), np.array(
        [0.1, 1.0, 0.0]), 0.2), np.random.default_rng(9)), goal=GOAL)
    assert verdicts and not any(v.anomalous for v in verdicts)


@pytest.fixture(scope="module")
def tared_library(reverts):
    data, goals = {"revert:place": reverts}, {"revert:place": [GOAL] * len(reverts)}
    return SkillLibrary(model="hmm", detector="f2", model_params=_PARAMS, random_state=0,
                        frame="goal", skill_frames={"revert:": "path"},
                        skill_tare_samples={"revert:": 5}).fit(data, goals)


def _shifted_load_revert(seed: int) -> np.ndarray:
    """A revert from an unseen start whose held object a collision shifted in the hand: a
    torque and force offset no training revert carried."""
    rng = np.random.default_rng(seed)
    X = _reach(_start(rng, np.array([1.0, 0.0, 0.5]), 0.2), rng, tilt=0.15)
    X[:, 7:] += [1.5, -1.0, 2.0, 0.4, -0.3, 0.2]
    return X


def test_a_tared_revert_ignores_a_load_shifted_in_the_hand_but_not_a_second_collision(
        libraries, tared_library):
    _, path_lib = libraries
    X = _shifted_load_revert(8)
    assert any(v.anomalous for v in path_lib.monitor().run("revert:place", X, goal=GOAL))
    verdicts = tared_library.monitor().run("revert:place", X, goal=GOAL)
    assert not any(v.anomalous for v in verdicts)
    # online and batch see the same tared samples
    assert verdicts[-1].log_lik == pytest.approx(tared_library.models_["revert:place"].score(
        tared_library.prepare(X, GOAL, skill="revert:place")))
    X[40:60, 7] += 25.0  # a second collision: a change after the start, still caught
    flagged = [i for i, v in enumerate(tared_library.monitor().run("revert:place", X, goal=GOAL))
               if v.anomalous]
    assert flagged and 40 <= flagged[0] < 60


def test_skill_tare_samples_pick_the_longest_prefix_round_trip_and_are_checked(
        libraries, tared_library, tmp_path):
    goal_lib, _ = libraries
    manifest = json.loads((goal_lib.save(tmp_path / "goal") / "manifest.json").read_text())
    assert "skill_tare_samples" not in manifest["params"]  # unset: left out, as skill_frames
    lib = SkillLibrary(tare_samples=10, skill_tare_samples={"revert:": 5, "revert:pick": None})
    assert lib.tare_of("revert:place") == 5
    assert lib.tare_of("revert:pick/retrace") is None
    assert lib.tare_of("pick") == 10 and lib.tare_of(None) == 10
    X = _shifted_load_revert(11)
    np.testing.assert_array_equal(tared_library.prepare(X, GOAL, skill="pick")[:, 7:], X[:, 7:])
    assert np.abs(tared_library.prepare(X, GOAL, skill="revert:place")[:5, 7:].mean(0)).max() < 0.5
    again = SkillLibrary.load(tared_library.save(tmp_path / "tared"))
    assert again.skill_tare_samples == {"revert:": 5}
    assert again.training_["skill_wrench_tare_samples"] == {"revert:": 5}
    assert again.monitor().run("revert:place", X, goal=GOAL)[-1].log_lik == pytest.approx(
        tared_library.monitor().run("revert:place", X, goal=GOAL)[-1].log_lik)
    for bad, match in (({"revert:": 0}, r"skill_tare_samples\['revert:'\]"),
                       ({"revert:": 2.5}, r"skill_tare_samples\['revert:'\]"),
                       ({"": 5}, "non-empty skill name prefixes"),
                       (5, "must be a mapping")):
        with pytest.raises(ValidationError, match=match):
            SkillLibrary(model="hmm", model_params=_PARAMS, skill_tare_samples=bad).fit(
                {"revert:place": [np.zeros((10, 13))] * 3})
        with pytest.raises(ValidationError, match=match.replace("tare_samples",
                                                                 "wrench_allowance")):
            SkillLibrary(model="hmm", model_params=_PARAMS, skill_wrench_allowance=bad).fit(
                {"revert:place": [np.zeros((10, 13))] * 3})
    longest = SkillLibrary(skill_wrench_allowance={"revert:": 10, "revert:place": None})
    assert (longest.allowance_of("revert:place"), longest.allowance_of("revert:pick"),
            longest.allowance_of("place")) == (None, 10, None)


@pytest.fixture(scope="module")
def node_and_revert_library(reverts):
    """The same motions known as a node ("place") and as a revert ("revert:place")."""
    data = {"place": reverts, "revert:place": reverts}
    goals = {k: [GOAL] * len(reverts) for k in data}
    return SkillLibrary(model="hmm", detector="f2", model_params=_PARAMS, random_state=0,
                        frame="goal", skill_frames={"revert:": "path"}).fit(data, goals)


def _struck_early(seed: int, at: int) -> np.ndarray:
    """A nominal reach with a force pulse from sample `at` on (15 samples)."""
    rng = np.random.default_rng(seed)
    X = _reach(_start(rng, np.array([0.1, 1.0, 0.0]), 0.2), rng)
    X[at:at + 15, 7] += 25.0
    return X


def test_a_revert_warmup_suppresses_early_flags_in_reverts_only(node_and_revert_library):
    lib = node_and_revert_library
    X = _struck_early(4, at=10)
    for skill in ("place", "revert:place"):  # without skill_warmup both are flagged early
        flags = [i for i, v in enumerate(lib.monitor(warmup=5).run(skill, X, goal=GOAL))
                 if v.anomalous]
        assert flags and flags[0] < 30
    monitor = lib.monitor(warmup=5, skill_warmup={"revert:": 40})
    assert monitor.warmup_of("revert:place/retrace") == 40 and monitor.warmup_of("place") == 5
    verdicts = monitor.run("revert:place", X, goal=GOAL)
    assert not any(v.anomalous for v in verdicts[:40])
    assert any(v.reason == "warmup" for v in verdicts[10:40])  # reported, not flagged
    node = [i for i, v in enumerate(monitor.run("place", X, goal=GOAL)) if v.anomalous]
    assert node and node[0] < 30  # the node keeps its warmup of 5
    # a collision after the revert's warmup is caught
    late = [i for i, v in enumerate(monitor.run("revert:place", _struck_early(4, at=50),
                                                goal=GOAL)) if v.anomalous]
    assert late and 50 <= late[0] < 65
    # the longest prefix wins
    longer = lib.monitor(warmup=5, skill_warmup={"revert:": 40, "revert:pl": 0})
    assert longer.warmup_of("revert:place") == 0 and longer.warmup_of("revert:pick") == 40


def _pulsed(magnitude: float) -> np.ndarray:
    X = _struck_early(4, at=10)
    X[10:25, 7] += magnitude - 25.0  # the same reach, a pulse of `magnitude` N instead
    return X


def test_a_warmup_factor_lets_a_collision_through_the_warmup_but_not_a_mild_start(
        node_and_revert_library):
    lib = node_and_revert_library
    plain = lib.monitor(warmup=5, skill_warmup={"revert:": 40})
    mild, strong = _pulsed(3.0), _pulsed(25.0)
    for X in (mild, strong):  # a warmup alone hides both
        verdicts = plain.run("revert:place", X, goal=GOAL)
        assert not any(v.anomalous for v in verdicts[:40])
        assert any(v.reason == "warmup" for v in verdicts[10:40])
    peak_mild = max(v.metric / v.threshold for v in plain.run("revert:place", mild, goal=GOAL)[:40])
    assert 1.0 < peak_mild < 10.0  # over the threshold, under 10 x it
    factor = lib.monitor(warmup=5, skill_warmup={"revert:": 40}, warmup_factor=10.0)
    assert not any(v.anomalous for v in factor.run("revert:place", mild, goal=GOAL)[:40])
    flags = [i for i, v in enumerate(factor.run("revert:place", strong, goal=GOAL)) if v.anomalous]
    assert flags and 10 <= flags[0] < 25 and factor.run("revert:place", strong, goal=GOAL)[
        flags[0]].reason == "threshold"
    for bad in (0.5, 1.0):  # 1 x the threshold would end the warmup: refused
        with pytest.raises(ValidationError, match="warmup_factor"):
            lib.monitor(warmup_factor=bad)


def test_a_skill_warmup_round_trips_with_the_monitor_params_and_is_checked(
        node_and_revert_library, tmp_path):
    lib = node_and_revert_library
    manifest = json.loads((lib.save(tmp_path / "plain") / "manifest.json").read_text())
    assert "skill_warmup" not in manifest["monitor"]  # unset: manifests as before
    assert "warmup_factor" not in manifest["monitor"]
    lib.monitor_params = {"warmup": 5, "skill_warmup": {"revert:": 60}, "warmup_factor": 10.0}
    try:
        manifest = json.loads((lib.save(tmp_path / "wu") / "manifest.json").read_text())
    finally:
        lib.monitor_params = None
    assert manifest["monitor"]["skill_warmup"] == {"revert:": 60}
    assert manifest["params"]["monitor_params"]["skill_warmup"] == {"revert:": 60}
    assert manifest["monitor"]["warmup_factor"] == 10.0
    back = SkillLibrary.load(tmp_path / "wu").monitor()
    assert back.warmup_of("revert:place") == 60 and back.warmup_of("place") == 5
    assert back.warmup_factor == 10.0
    for bad, match in (({"revert:": -1}, r"skill_warmup\['revert:'\]"),
                       ({"revert:": 2.5}, r"skill_warmup\['revert:'\]"),
                       ({"": 5}, "skill_warmup: keys are non-empty skill name prefixes"),
                       (5, "skill_warmup must be a mapping")):
        with pytest.raises(ValidationError, match=match):
            lib.monitor(skill_warmup=bad)


def _strayed(seed: int, offset: float) -> np.ndarray:
    """A nominal revert from an unseen start that strays `offset` (m) sideways mid-way."""
    rng = np.random.default_rng(seed)
    X = _reach(_start(rng, np.array([0.1, 1.0, 0.0]), 0.2), rng)
    X[30:60, 0] += offset
    return X


def test_a_position_floor_lets_a_revert_stray_millimetres_but_not_collide(reverts, tmp_path):
    # the training reverts stray 0.5 mm from their path: a model that believes it flags a
    # revert 5 mm off (2.1 x its threshold); with a 2 mm floor it does not, and a push is still
    # caught
    data, goals = {"revert:place": reverts}, {"revert:place": [GOAL] * len(reverts)}
    common = {"model": "hmm", "detector": "f2", "model_params": {**_PARAMS, "noise_floor": 0.0},
              "random_state": 0, "frame": "goal", "skill_frames": {"revert:": "path"}}
    floor = (0.002,) * 3 + (0.0,) * 10
    tight = SkillLibrary(**common).fit(data, goals)
    floored = SkillLibrary(skill_noise_floor={"revert:": floor}, **common).fit(data, goals)
    assert floored.models_["revert:place"].noise_floor == floor
    assert floored.model_params_of("place") == common["model_params"]
    X = _strayed(21, 0.005)
    assert any(v.anomalous for v in tight.monitor().run("revert:place", X, goal=GOAL))
    assert not any(v.anomalous for v in floored.monitor().run("revert:place", X, goal=GOAL))
    X[40:60, 7] += 25.0
    flagged = [i for i, v in enumerate(floored.monitor().run("revert:place", X, goal=GOAL))
               if v.anomalous]
    assert flagged and 40 <= flagged[0] < 60
    again = SkillLibrary.load(floored.save(tmp_path / "floored"))
    assert again.skill_noise_floor == {"revert:": list(floor)}
    assert again.training_["skill_noise_floor"] == {"revert:": list(floor)}
    assert again.models_["revert:place"].noise_floor == pytest.approx(floor)
    manifest = json.loads((tight.save(tmp_path / "tight") / "manifest.json").read_text())
    assert "skill_noise_floor" not in manifest["params"]  # unset: left out, as skill_frames
    # the longest prefix wins, and the floor is raised over the models', never lowered
    lib = SkillLibrary(model_params={"noise_floor": 0.01},
                       skill_noise_floor={"revert:": 0.002, "revert:pick": 0.05, "revert:up": None})
    assert lib.model_params_of("revert:place")["noise_floor"] == (0.01,) * 13
    assert lib.model_params_of("revert:pick/retrace")["noise_floor"] == (0.05,) * 13
    assert lib.model_params_of("revert:up") == {"noise_floor": 0.01}  # None: no floor of its own
    assert lib._file_params()["skill_noise_floor"]["revert:up"] is None  # saved as given
    for bad, match in (({"revert:": [0.1, 0.2]}, r"skill_noise_floor\['revert:'\].*shape"),
                       ({"revert:": -1.0}, r"skill_noise_floor\['revert:'\].*>= 0"),
                       ({"": 0.1}, "non-empty skill name prefixes")):
        with pytest.raises(ValidationError, match=match):
            SkillLibrary(model="hmm", model_params=_PARAMS, skill_noise_floor=bad).fit(
                {"revert:place": [np.zeros((10, 13))] * 3})
