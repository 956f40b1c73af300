"""One persistence layer: atomic writes, one versioned header, configuration hashes."""

from __future__ import annotations

import json

import numpy as np
import pytest

from revertive._persist import (
    atomic_savez,
    atomic_write,
    atomic_write_json,
    check_header,
    config_hash,
    header,
    read_json,
)
from revertive.exceptions import FileFormatError


def test_a_failed_write_keeps_the_old_file_and_leaves_no_temporary(tmp_path):
    path = tmp_path / "record.json"
    atomic_write_json(path, {"a": 1})

    def half_then_fail(fh):
        fh.write(b'{"a": 2, "b"')
        raise RuntimeError("killed mid-write")

    with pytest.raises(RuntimeError, match="killed mid-write"):
        atomic_write(path, half_then_fail)
    assert json.loads(path.read_text()) == {"a": 1}
    assert sorted(p.name for p in tmp_path.iterdir()) == ["record.json"]
    with pytest.raises(TypeError):  # not JSON: refused before the file is touched
        atomic_write_json(path, {"a": object()})
    assert json.loads(path.read_text()) == {"a": 1}


def test_savez_writes_exactly_the_named_file(tmp_path):
    path = atomic_savez(tmp_path / "sub" / "arrays.bin", x=np.arange(3))
    assert path.name == "arrays.bin" and sorted(p.name for p in path.parent.iterdir()) == ["arrays.bin"]
    with np.load(path) as f:
        assert f["x"].tolist() == [0, 1, 2]


def test_check_header_names_the_file_the_kind_and_the_versions(tmp_path):
    d = {**header("revertive-thing", 2), "x": 1}
    assert check_header(d, "f.json", "revertive-thing", 2, "a thing") is d
    with pytest.raises(FileFormatError, match=r"f.json: not a thing \(format 'other'"):
        check_header({**d, "format": "other"}, "f.json", "revertive-thing", 2, "a thing")
    with pytest.raises(FileFormatError, match="a thing format version 1 is not supported .*version 2"):
        check_header({**d, "version": 1}, "f.json", "revertive-thing", 2, "a thing")
    with pytest.raises(FileFormatError, match="format_version 3|version 3"):
        check_header({"format": "ds", "format_version": 3}, "m.json", "ds", 1, "a dataset",
                     version_key="format_version")
    (tmp_path / "bad.json").write_text("{")
    with pytest.raises(FileFormatError, match="bad.json: not valid JSON"):
        read_json(tmp_path / "bad.json", "a thing")
    with pytest.raises(FileFormatError, match="nope.json: missing; expected a thing"):
        read_json(tmp_path / "nope.json", "a thing")


def test_config_hash_covers_every_field_and_ignores_key_order():
    base = {"detector_params": {"window": 5}, "target_false_alarm": 0.01, "seed": 0}
    assert config_hash(base) == config_hash(dict(reversed(list(base.items()))))
    for changed in ({"detector_params": {"window": 4}}, {"target_false_alarm": 0.02},
                    {"seed": 1}):
        assert config_hash({**base, **changed}) != config_hash(base)
    with pytest.raises(TypeError, match="not part of a hashable configuration"):
        config_hash({"x": object()})


def test_library_folders_differ_with_any_library_setting():
    from revertive.experiments.pipeline import _library_name
    from revertive.introspection import SkillLibrary

    training = {"n_demos": 6, "seed": 0}
    names = {
        _library_name(SkillLibrary(model="hmm", detector="f2", **kw), training)
        for kw in ({}, {"target_false_alarm": 0.02}, {"detector_params": {"window": 3}},
                   {"random_state": 1})
    }
    names.add(_library_name(SkillLibrary(model="hmm", detector="f2"), {**training, "seed": 1}))
    assert len(names) == 5 and all(n.startswith("hmm-f2-world-c") for n in names)
    same = _library_name(SkillLibrary(model="hmm", detector="f2", n_jobs=2, cache_dir="x"), training)
    assert same in names  # worker count and cache folder change no result
