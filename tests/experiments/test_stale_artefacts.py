"""Demonstrations and training runs carry the recipe they were recorded with (simulator options,
scripted disturbances and flags), and a changed recipe makes a reused one an error, not a silent
reuse. Fast: the check runs before anything is simulated."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from revertive.exceptions import StaleArtefactError
from revertive.experiments import pipeline, regimes
from revertive.experiments.pipeline import (
    RECIPE_KEY,
    check_recipe,
    record_demonstrations,
    record_training_runs,
    recording_recipe,
    training_env_options,
)
from revertive.io import Dataset
from revertive.recording import Recording
from revertive.task import load_task

TASK = "pick_and_place"


def _recording(recipe: dict | None) -> Recording:
    n = 20
    X = np.zeros((n, 13))
    X[:, 3] = 1.0  # a unit quaternion
    metadata = {"task": TASK} if recipe is None else {"task": TASK, RECIPE_KEY: recipe}
    return Recording(np.arange(n) / 200.0, X, np.array(["pick"] * n), metadata=metadata)


def _durations() -> dict[str, float]:
    return {node.name: node.duration for node in load_task(TASK)}


def _hard_recipe(kind: str = "disturbed", key0: int = 3, i: int = 1) -> dict:
    return pipeline._training_recipe(TASK, kind, key0, i, 0, "hard", training_env_options("hard"),
                                     _durations())


def test_the_recipe_follows_the_hard_schedule_and_its_ranges(monkeypatch):
    odd, even = _hard_recipe(i=1), _hard_recipe(i=0)
    assert odd == _hard_recipe(i=1)  # a pure function of the run
    knocks = [d for d in odd["disturbances"] if d["node"] == odd["disturbances"][0]["node"]
              and d["follows"] is None]
    assert len(knocks) == pipeline.HARD_TRAINING_KNOCKS  # the odd runs' knocks on one grip node
    monkeypatch.setattr(pipeline, "HARD_TRAINING_KNOCKS", pipeline.HARD_TRAINING_KNOCKS + 1)
    assert _hard_recipe(i=1) != odd and _hard_recipe(i=0) == even
    monkeypatch.undo()
    monkeypatch.setattr(regimes, "KNOCK_FORCE", (40.0, 50.0))
    assert _hard_recipe(i=0) != even
    monkeypatch.undo()
    options = training_env_options("hard")
    options["physics"] = dataclasses.replace(options["physics"], grip_force=(5.0, 8.0))
    other_physics = pipeline._training_recipe(TASK, "disturbed", 3, 0, 0, "hard", options,
                                              _durations())
    assert other_physics["disturbances"] == even["disturbances"] and other_physics != even
    revert = _hard_recipe("revert", 2, 0)
    assert revert["disturbances"] == [] and set(revert["flag_times"]) == set(_durations())


def test_a_recipe_survives_a_dataset_round_trip(tmp_path):
    recipe = _hard_recipe()
    ds = Dataset.create(tmp_path / "training", metadata={"task": TASK})
    ds.add(_recording(recipe), name="disturbed_s0_001")
    check_recipe(Dataset.open(tmp_path / "training").load("disturbed_s0_001"), recipe, "run",
                 tmp_path)  # bit for bit: floats, tuples as lists, dataclasses by their fields


def _training_dataset(tmp_path, recipe: dict | None, name: str = "disturbed_s0_001"):
    out = tmp_path / "artefacts" / f"{TASK}-hard-ft" / "training"
    Dataset.create(out, metadata={"task": TASK}).add(_recording(recipe), name=name)
    return out


def test_a_training_run_of_another_schedule_is_refused_naming_the_difference(tmp_path, monkeypatch):
    out = _training_dataset(tmp_path, _hard_recipe())
    monkeypatch.setattr(pipeline, "HARD_TRAINING_KNOCKS", pipeline.HARD_TRAINING_KNOCKS + 1)
    with pytest.raises(StaleArtefactError) as err:
        record_training_runs(TASK, load_task(TASK), out, 0, 2, 0, regime="hard",
                             env_options=training_env_options("hard"))
    message = str(err.value)
    info = Dataset.open(out).info("disturbed_s0_001")
    assert f"{out / info.file} was recorded with another recipe" in message  # the file itself
    assert "disturbances: 5 recorded, 6 now" in message  # three knocks, then four (+2 pushes)
    assert f"Delete {out.parent}" in message and "--out" in message


def test_an_unstamped_training_run_is_refused(tmp_path):
    out = _training_dataset(tmp_path, None, name="nominal_s0_000")
    with pytest.raises(StaleArtefactError, match="carries no recipe"):
        record_training_runs(TASK, load_task(TASK), out, 1, 0, 0, regime="hard",
                             env_options=training_env_options("hard"))


def test_a_demonstration_of_other_physics_is_refused(tmp_path):
    out = tmp_path / "artefacts" / f"{TASK}-hard-ft" / "demos"
    ds = Dataset.create(out, metadata={"task": TASK})
    ds.add(_recording(recording_recipe(training_env_options("paper"))), name="demo_s0_000")
    with pytest.raises(StaleArtefactError, match=r"demo_s0_000\.parquet was recorded with another recipe "
                                                 r"\(first difference: env_options"):
        record_demonstrations(TASK, out, 3, 0, env_options=training_env_options("hard"))
