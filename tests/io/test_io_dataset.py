"""Dataset format: exact round trip, listing/filtering, grouping by skill, splits, bad files."""

from __future__ import annotations

import json

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from helpers.recordings import make_recording
from revertive.exceptions import FileFormatError, ValidationError
from revertive.io import Dataset, anomaly_event
from revertive.recording import Recording

_json_scalars = st.one_of(
    st.none(),
    st.booleans(),
    st.integers(-(2**53), 2**53),
    st.floats(allow_nan=False),
    st.text(max_size=5),
)


@st.composite
def recordings(draw):
    n = draw(st.integers(0, 40))
    n_ch = draw(st.integers(1, 5))
    channels = draw(
        st.lists(
            st.text(min_size=1, max_size=6).filter(lambda c: c not in ("t", "skill")),
            min_size=n_ch,
            max_size=n_ch,
            unique=True,
        )
    )
    steps = draw(arrays(np.float64, n, elements=st.floats(1e-3, 10.0)))
    t0 = draw(st.floats(-1e6, 1e6))
    t = t0 + np.cumsum(steps)
    if n > 1 and not np.all(np.diff(t) > 0):
        t = np.arange(n, dtype=float)
    X = draw(arrays(np.float64, (n, n_ch), elements=st.floats(allow_nan=True, allow_infinity=True)))
    skill = np.array(
        draw(st.lists(st.sampled_from(["", "reach", "grasp", "ĝrasp 2"]), min_size=n, max_size=n)),
        dtype=str,
    ).reshape(n)
    events = draw(
        st.lists(
            st.dictionaries(st.text(max_size=5), _json_scalars, max_size=3).map(
                lambda d: {"t": 1.5, "type": "anomaly", **d}
            ),
            max_size=3,
        )
    )
    metadata = draw(
        st.dictionaries(
            st.text(max_size=5),
            st.one_of(_json_scalars, st.lists(_json_scalars, max_size=3)),
            max_size=4,
        )
    )
    return Recording(
        t=t, X=X, skill=skill, events=events, metadata=metadata, channels=tuple(channels)
    )


def _same(a: Recording, b: Recording) -> None:
    assert a.channels == b.channels
    np.testing.assert_array_equal(a.t, b.t)
    assert a.t.dtype == b.t.dtype == np.float64
    np.testing.assert_array_equal(a.X, b.X)  # NaN == NaN for assert_array_equal
    assert np.array_equal(np.signbit(a.X), np.signbit(b.X))
    assert a.skill.tolist() == b.skill.tolist()
    assert a.events == b.events
    assert a.metadata == b.metadata


@settings(
    max_examples=40, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
@given(rec=recordings())
def test_round_trip_is_exact(tmp_path_factory, rec):
    path = tmp_path_factory.mktemp("ds")
    ds = Dataset.create(path / "d", channels=rec.channels)
    name = ds.add(rec)
    _same(rec, ds.load(name))
    _same(rec, Dataset.open(path / "d")[name])  # through the manifest, fresh object


def test_add_list_filter(tmp_path):
    ds = Dataset.create(tmp_path / "d")
    ds.add(make_recording(seed=1, metadata={"robot": "a", "task": "pick"}), name="one")
    ds.add(
        make_recording(
            seed=2,
            skills=("reach",),
            metadata={"robot": "b", "task": "pick"},
            events=[anomaly_event(0.1, 0.2, "collision")],
        ),
        name="two",
    )
    third = ds.add(make_recording(seed=3, metadata={"robot": "a", "task": "place"}))
    assert third == "trial_0003"
    ds = Dataset.open(tmp_path / "d")
    assert ds.names == ["one", "two", "trial_0003"]
    assert ds.filter(has_anomalies=True) == ["two"]
    assert ds.filter(has_anomalies=False) == ["one", "trial_0003"]
    assert ds.filter(robot="a") == ["one", "trial_0003"]
    assert ds.filter(robot="a", task="pick") == ["one"]
    assert ds.filter(skill="grasp") == ["one", "trial_0003"]
    assert ds.info("two").n_anomalies == 1 and ds.info("two").skills == ("reach",)
    assert ds.skills() == ["reach", "grasp"]
    with pytest.raises(ValidationError, match="already has a trial named 'one'"):
        ds.add(make_recording(), name="one")
    with pytest.raises(KeyError, match="no trial 'nope'"):
        ds.load("nope")


def test_samples_by_skill_one_sequence_per_execution(tmp_path):
    rec = make_recording(n=60, skills=("reach", "grasp", "reach"))
    ds = Dataset.create(tmp_path / "d")
    ds.add(rec, name="a")
    ds.add(make_recording(n=40, seed=5), name="b")
    groups = ds.samples_by_skill()
    assert [len(groups["reach"]), len(groups["grasp"])] == [3, 2]
    # the executions are exactly the contiguous runs of the label, in order
    a, b = np.flatnonzero(rec.skill == "reach")[[0, -1]]
    runs = [s for s in rec.segments() if s[0] == "reach"]
    np.testing.assert_array_equal(groups["reach"][0], rec.X[runs[0][1] : runs[0][2]])
    np.testing.assert_array_equal(groups["reach"][1], rec.X[runs[1][1] : runs[1][2]])
    assert runs[0][1] == a and runs[1][2] == b + 1
    only_b = ds.samples_by_skill(["b"], skills=["grasp"])
    assert list(only_b) == ["grasp"] and len(only_b["grasp"]) == 1
    with pytest.raises(ValidationError, match=r"skills \['place'\] never appear"):
        ds.samples_by_skill(skills=["place"])


def test_leave_one_out(tmp_path):
    ds = Dataset.create(tmp_path / "d")
    for i in range(3):
        ds.add(make_recording(seed=i), name=f"r{i}")
    splits = ds.leave_one_out()
    assert [s.test for s in splits] == ["r0", "r1", "r2"]
    for s in splits:
        assert sorted(s.train + [s.test]) == ["r0", "r1", "r2"] and s.test not in s.train
    with pytest.raises(ValidationError, match="at least 2 trials"):
        ds.leave_one_out(["r0"])


def test_bad_input_and_files(tmp_path):
    ds = Dataset.create(tmp_path / "d")
    with pytest.raises(ValidationError, match="has channels"):
        ds.add(Recording(t=[0.0], X=[[1.0]], skill=[""], channels=("a",)))
    with pytest.raises(ValidationError, match="reserved"):
        Dataset.create(tmp_path / "e", channels=("t", "b")).add(
            Recording(t=[0.0], X=[[1.0, 2.0]], skill=[""], channels=("t", "b"))
        )
    with pytest.raises(ValidationError, match="JSON cannot store"):
        ds.add(make_recording(metadata={"obj": object()}))
    with pytest.raises(FileExistsError):
        Dataset.create(tmp_path / "d")
    name = ds.add(make_recording())
    (tmp_path / "d" / "trials" / f"{name}.parquet").write_bytes(b"PAR1garbage")
    with pytest.raises(FileFormatError, match=f"{name}.parquet: cannot read Parquet"):
        Dataset.open(tmp_path / "d").load(name)
    (tmp_path / "d" / "trials" / f"{name}.parquet").unlink()
    with pytest.raises(FileFormatError, match="its file is missing"):
        Dataset.open(tmp_path / "d").load(name)
    manifest = json.loads((tmp_path / "d" / "dataset.json").read_text())
    manifest["format_version"] = 99
    (tmp_path / "d" / "dataset.json").write_text(json.dumps(manifest))
    with pytest.raises(FileFormatError, match="format version 99"):
        Dataset.open(tmp_path / "d")
    (tmp_path / "d" / "dataset.json").write_text("{not json")
    with pytest.raises(FileFormatError, match="not valid JSON"):
        Dataset.open(tmp_path / "d")
    with pytest.raises(FileFormatError, match="not a dataset"):
        Dataset.open(tmp_path / "nothing")
