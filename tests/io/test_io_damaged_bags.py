"""Property: a damaged bag never crashes the importer with a foreign exception or loses data
silently -- it is either rejected with a `FileFormatError`/`ValidationError` naming the file, or
imported with every message accounted for."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from helpers.bags import SAMPLE_MAPPING, synthetic_samples, write_ros1_bag
from revertive.exceptions import FileFormatError, ValidationError
from revertive.io import Mapping, read_bag


@pytest.fixture(scope="module")
def clean_bag(tmp_path_factory):
    import tomllib

    folder = tmp_path_factory.mktemp("bag")
    bag = write_ros1_bag(folder / "clean.bag", *synthetic_samples(200), chunk_threshold=3000)
    return bag.read_bytes(), Mapping.from_dict(tomllib.loads(SAMPLE_MAPPING), "tagged.toml")


def _check(path, mapping):
    try:
        rec, rep = read_bag(path, mapping)
    except (FileFormatError, ValidationError) as exc:
        assert str(path) in str(exc)
        return None
    assert rep.accounted_for() and len(rec) == rep.samples_written
    assert rep.messages_read["/tagged"] == rep.messages_used["/tagged"] + rep.n_dropped()
    return rec


@settings(
    max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
@given(data=st.data())
def test_random_byte_damage(clean_bag, tmp_path_factory, data):
    raw, mapping = clean_bag
    damaged = bytearray(raw)
    for _ in range(data.draw(st.integers(1, 3), label="n_damaged_spans")):
        start = data.draw(st.integers(0, len(raw) - 1), label="offset")
        length = data.draw(st.integers(1, 64), label="length")
        fill = data.draw(st.binary(min_size=length, max_size=length), label="bytes")
        damaged[start : start + length] = fill[: len(damaged) - start]
    path = tmp_path_factory.mktemp("dmg") / "damaged.bag"
    path.write_bytes(bytes(damaged))
    _check(path, mapping)


@settings(
    max_examples=25, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
@given(cut=st.floats(0.0, 0.9999))
def test_any_truncation_is_rejected(clean_bag, tmp_path_factory, cut):
    raw, mapping = clean_bag
    path = tmp_path_factory.mktemp("cut") / "truncated.bag"
    path.write_bytes(raw[: int(cut * len(raw))])
    with pytest.raises(FileFormatError, match="truncated.bag"):
        read_bag(path, mapping)


def test_clean_bag_imports(clean_bag, tmp_path):
    raw, mapping = clean_bag
    (tmp_path / "ok.bag").write_bytes(raw)
    rec = _check(tmp_path / "ok.bag", mapping)
    np.testing.assert_array_equal(rec.X, synthetic_samples(200)[1])
