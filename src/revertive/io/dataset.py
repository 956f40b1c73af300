"""A directory of trials: one Parquet file per `Recording` plus a JSON manifest.

Layout of a dataset directory::

    dataset.json          manifest: format, format_version, channels, one summary per trial
    trials/<name>.parquet columns "t", "skill", then one float64 column per channel; the
                          trial's events and metadata are JSON in the Parquet schema metadata

The Parquet file is the source of truth for a trial; the manifest only lists the trials and
summarises them (so listing and filtering never read samples). Nothing is pickled. Events and
metadata must be JSON data; numpy scalars and arrays are stored as numbers and lists (and come
back as such).
"""

from __future__ import annotations

import json
import os
import re
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from revertive.events import Event
from revertive.exceptions import FileFormatError, ValidationError
from revertive.recording import Recording
from revertive.robot import CHANNELS

FORMAT = "revertive-dataset"
FORMAT_VERSION = 1
MANIFEST = "dataset.json"
TRIALS_DIR = "trials"
_META_KEY = b"revertive"
_RESERVED_COLUMNS = ("t", "skill")
_NAME_RE = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]*$")

#: The key that makes an event a ground-truth anomaly label: its onset time (s). Labels made by
#: `anomaly_event` and the simulator's injected disturbances (type "human_collision", ...) carry
#: it; detections logged at run time (verdicts, the executor's "anomaly" events) do not.
ANOMALY_ONSET_KEY = "onset"


def anomaly_event(
    onset: float, end: float | None = None, kind: str = "unknown", **extra: Any
) -> dict:
    """An anomaly label as stored in `Recording.events`.

    Parameters
    ----------
    onset : float
        Time (s, the recording's clock) the anomaly starts.
    end : float or None
        Time it ends (None: lasts until the end of the trial).
    kind : str
        The anomaly type ("collision", "slip", ...).
    """
    if end is not None and end < onset:
        raise ValidationError(f"anomaly end {end} is before its onset {onset}")
    return {
        "type": Event.ANOMALY,
        "t": float(onset),
        "onset": float(onset),
        "end": None if end is None else float(end),
        "kind": str(kind),
        **extra,
    }


def anomaly_labels(recording: Recording) -> list[dict]:
    """The ground-truth anomaly events of a recording: those with an "onset" time (labels from
    `anomaly_event`, injected disturbances), in recording order."""
    return [e for e in recording.events if isinstance(e, dict) and ANOMALY_ONSET_KEY in e]


def _jsonable(value: Any, where: str) -> Any:
    """Plain JSON types from numpy scalars/arrays and tuples; anything else is an error."""
    if isinstance(value, dict):
        out = {}
        for k, v in value.items():
            if not isinstance(k, str):
                raise ValidationError(
                    f"{where}: key {k!r} is not a string (JSON needs string keys)"
                )
            out[k] = _jsonable(v, f"{where}.{k}")
        return out
    if isinstance(value, (list, tuple)):
        return [_jsonable(v, f"{where}[{i}]") for i, v in enumerate(value)]
    if isinstance(value, np.ndarray):
        return _jsonable(value.tolist(), where)
    if isinstance(value, (bool, np.bool_)):
        return bool(value)
    if isinstance(value, (int, np.integer)):
        return int(value)
    if isinstance(value, (float, np.floating)):
        return float(value)
    if value is None or isinstance(value, str):
        return value
    raise ValidationError(
        f"{where} has a value of type {type(value).__name__} that JSON cannot store"
    )


@dataclass(frozen=True)
class TrialInfo:
    """Manifest entry of one trial (no samples are read to make it)."""

    name: str
    file: str
    n_samples: int
    duration: float
    skills: tuple[str, ...]
    n_anomalies: int
    metadata: dict

    @property
    def has_anomalies(self) -> bool:
        return self.n_anomalies > 0

    def as_dict(self) -> dict:
        return {
            "name": self.name,
            "file": self.file,
            "n_samples": self.n_samples,
            "duration": self.duration,
            "skills": list(self.skills),
            "n_anomalies": self.n_anomalies,
            "metadata": self.metadata,
        }

    @classmethod
    def from_dict(cls, d: dict, where: str) -> TrialInfo:
        try:
            return cls(
                name=str(d["name"]),
                file=str(d["file"]),
                n_samples=int(d["n_samples"]),
                duration=float(d["duration"]),
                skills=tuple(d["skills"]),
                n_anomalies=int(d["n_anomalies"]),
                metadata=dict(d["metadata"]),
            )
        except (KeyError, TypeError, ValueError) as exc:
            raise FileFormatError(f"{where}: malformed trial entry {d!r}: {exc!r}") from None


class Split(NamedTuple):
    """One leave-one-out fold: train on `train`, test on `test` (trial names)."""

    train: list[str]
    test: str


def _atomic_write_bytes(path: Path, data: bytes) -> None:
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_bytes(data)
    os.replace(tmp, path)


def recording_to_table(recording: Recording) -> pa.Table:
    """The Parquet table of one recording (columns t, skill, channels; JSON schema metadata)."""
    channels = list(recording.channels)
    if len(set(channels)) != len(channels):
        dup = sorted({c for c in channels if channels.count(c) > 1})
        raise ValidationError(f"recording has duplicate channel names {dup}")
    clash = [c for c in channels if c in _RESERVED_COLUMNS]
    if clash:
        raise ValidationError(f"channel names {clash} are reserved for the time and skill columns")
    meta = {
        "format_version": FORMAT_VERSION,
        "channels": channels,
        "events": _jsonable(list(recording.events), "recording.events"),
        "metadata": _jsonable(dict(recording.metadata), "recording.metadata"),
    }
    arrays = [
        pa.array(recording.t, type=pa.float64()),
        pa.array(recording.skill.astype(str).tolist(), type=pa.string()),
    ]
    arrays += [pa.array(recording.X[:, j], type=pa.float64()) for j in range(len(channels))]
    schema = pa.schema(
        [("t", pa.float64()), ("skill", pa.string())] + [(c, pa.float64()) for c in channels],
        metadata={_META_KEY: json.dumps(meta).encode()},
    )
    return pa.Table.from_arrays(arrays, schema=schema)


def table_to_recording(table: pa.Table, where: str) -> Recording:
    """Inverse of `recording_to_table`; errors name `where` (the file)."""
    raw = (table.schema.metadata or {}).get(_META_KEY)
    if raw is None:
        raise FileFormatError(f"{where}: not a revertive trial (no 'revertive' schema metadata)")
    try:
        meta = json.loads(raw)
        version = int(meta["format_version"])
        channels = list(meta["channels"])
        events, metadata = list(meta["events"]), dict(meta["metadata"])
    except (ValueError, KeyError, TypeError) as exc:
        raise FileFormatError(f"{where}: malformed trial metadata: {exc!r}") from None
    if version != FORMAT_VERSION:
        raise FileFormatError(
            f"{where}: trial format version {version}, this revertive reads "
            f"version {FORMAT_VERSION}"
        )
    names = table.column_names
    missing = [c for c in ["t", "skill", *channels] if c not in names]
    if missing:
        raise FileFormatError(f"{where}: columns {missing} are missing (file has {names})")
    n = table.num_rows
    t = table.column("t").to_numpy(zero_copy_only=False).astype(np.float64)
    skill = np.array(table.column("skill").to_pylist(), dtype=str).reshape(n)
    X = np.empty((n, len(channels)), dtype=np.float64)
    for j, c in enumerate(channels):
        X[:, j] = table.column(c).to_numpy(zero_copy_only=False)
    try:
        return Recording(
            t=t, X=X, skill=skill, events=events, metadata=metadata, channels=tuple(channels)
        )
    except ValidationError as exc:
        raise FileFormatError(f"{where}: {exc}") from None


class Dataset:
    """Trials on disk, listed by a manifest.

    Use `Dataset.create(path)` for a new one and `Dataset.open(path)` for an existing one; every
    `add` writes the trial file and then the manifest, so the directory is always consistent.

    Parameters
    ----------
    path : Path
        The dataset directory.
    channels : tuple of str
        Channel names every trial of this dataset has, in column order.
    """

    def __init__(
        self,
        path: Path,
        channels: tuple[str, ...],
        trials: list[TrialInfo],
        metadata: dict | None = None,
    ) -> None:
        self.path = Path(path)
        self.channels = tuple(channels)
        self.metadata = dict(metadata or {})
        self._trials: dict[str, TrialInfo] = {t.name: t for t in trials}

    # -- construction --------------------------------------------------------------------------
    @classmethod
    def create(
        cls,
        path: str | os.PathLike,
        channels: Sequence[str] = CHANNELS,
        *,
        metadata: dict | None = None,
        exist_ok: bool = False,
    ) -> Dataset:
        """Make a new, empty dataset directory (or open it if `exist_ok` and it exists)."""
        path = Path(path)
        if (path / MANIFEST).exists():
            if not exist_ok:
                raise FileExistsError(f"{path} already holds a dataset ({MANIFEST} exists)")
            ds = cls.open(path)
            if ds.channels != tuple(channels):
                raise ValidationError(f"{path} has channels {ds.channels}, not {tuple(channels)}")
            return ds
        if path.exists() and any(path.iterdir()):
            raise FileExistsError(
                f"{path} exists and is not empty; refusing to create a dataset there"
            )
        (path / TRIALS_DIR).mkdir(parents=True, exist_ok=True)
        ds = cls(path, tuple(channels), [], _jsonable(metadata or {}, "dataset metadata"))
        ds._write_manifest()
        return ds

    @classmethod
    def open(cls, path: str | os.PathLike) -> Dataset:
        """Open an existing dataset; a missing, foreign or newer manifest is a `FileFormatError`."""
        path = Path(path)
        mpath = path / MANIFEST
        if not mpath.is_file():
            raise FileFormatError(f"{path} is not a dataset: {MANIFEST} not found")
        try:
            manifest = json.loads(mpath.read_text())
        except (ValueError, UnicodeDecodeError) as exc:
            raise FileFormatError(f"{mpath}: not valid JSON: {exc}") from None
        if not isinstance(manifest, dict) or manifest.get("format") != FORMAT:
            raise FileFormatError(f"{mpath}: not a revertive dataset manifest")
        if manifest.get("format_version") != FORMAT_VERSION:
            raise FileFormatError(
                f"{mpath}: format version {manifest.get('format_version')!r}, "
                f"this revertive reads version {FORMAT_VERSION}"
            )
        trials = [TrialInfo.from_dict(d, str(mpath)) for d in manifest.get("trials", [])]
        return cls(path, tuple(manifest["channels"]), trials, manifest.get("metadata", {}))

    def _write_manifest(self) -> None:
        manifest = {
            "format": FORMAT,
            "format_version": FORMAT_VERSION,
            "channels": list(self.channels),
            "metadata": self.metadata,
            "trials": [t.as_dict() for t in self._trials.values()],
        }
        _atomic_write_bytes(self.path / MANIFEST, json.dumps(manifest, indent=1).encode())

    # -- writing -------------------------------------------------------------------------------
    def add(self, recording: Recording, name: str | None = None, *, overwrite: bool = False) -> str:
        """Store a recording as a new trial and return its name (default "trial_0001", ...)."""
        if not isinstance(recording, Recording):
            raise ValidationError(
                f"Dataset.add expects a Recording, got {type(recording).__name__}"
            )
        if recording.channels != self.channels:
            raise ValidationError(
                f"recording has channels {recording.channels}, this dataset "
                f"({self.path}) has {self.channels}"
            )
        if name is None:
            i = len(self._trials) + 1
            while f"trial_{i:04d}" in self._trials:
                i += 1
            name = f"trial_{i:04d}"
        if not _NAME_RE.match(name):
            raise ValidationError(f"trial name {name!r} must be letters, digits, '_', '-', '.'")
        if name in self._trials and not overwrite:
            raise ValidationError(f"dataset {self.path} already has a trial named {name!r}")
        table = recording_to_table(recording)
        rel = f"{TRIALS_DIR}/{name}.parquet"
        target = self.path / rel
        tmp = target.with_name(target.name + ".tmp")
        pq.write_table(table, tmp)
        os.replace(tmp, target)
        duration = float(recording.t[-1] - recording.t[0]) if len(recording) else 0.0
        self._trials[name] = TrialInfo(
            name=name,
            file=rel,
            n_samples=len(recording),
            duration=duration,
            skills=tuple(recording.skills),
            n_anomalies=len(anomaly_labels(recording)),
            metadata=_jsonable(dict(recording.metadata), "recording.metadata"),
        )
        self._write_manifest()
        return name

    def remove(self, name: str) -> None:
        """Delete a trial (its file and its manifest entry)."""
        info = self.info(name)
        (self.path / info.file).unlink(missing_ok=True)
        del self._trials[name]
        self._write_manifest()

    # -- reading -------------------------------------------------------------------------------
    def __len__(self) -> int:
        return len(self._trials)

    def __contains__(self, name: object) -> bool:
        return name in self._trials

    def __iter__(self) -> Iterator[Recording]:
        for name in self.names:
            yield self.load(name)

    def __getitem__(self, name: str) -> Recording:
        return self.load(name)

    @property
    def names(self) -> list[str]:
        """Trial names in the order they were added."""
        return list(self._trials)

    def trials(self) -> list[TrialInfo]:
        """Manifest entries of all trials."""
        return list(self._trials.values())

    def info(self, name: str) -> TrialInfo:
        if name not in self._trials:
            raise KeyError(f"dataset {self.path} has no trial {name!r}; trials: {self.names}")
        return self._trials[name]

    def load(self, name: str) -> Recording:
        """Read one trial back from its Parquet file."""
        info = self.info(name)
        fpath = self.path / info.file
        if not fpath.is_file():
            raise FileFormatError(
                f"{fpath}: trial {name!r} is listed in {MANIFEST} but its file is missing"
            )
        try:
            table = pq.read_table(fpath)
        except (pa.ArrowInvalid, OSError) as exc:
            raise FileFormatError(f"{fpath}: cannot read Parquet: {exc}") from None
        rec = table_to_recording(table, str(fpath))
        if rec.channels != self.channels:
            raise FileFormatError(
                f"{fpath}: channels {rec.channels} differ from the dataset's {self.channels}"
            )
        return rec

    def filter(
        self, *, has_anomalies: bool | None = None, skill: str | None = None, **metadata: Any
    ) -> list[str]:
        """Names of the trials matching every given criterion.

        `has_anomalies` keeps trials with (True) or without (False) anomaly events; `skill` keeps
        trials where that skill runs; each keyword in `metadata` must equal the trial's metadata
        value of that key.
        """
        out = []
        for t in self._trials.values():
            if has_anomalies is not None and t.has_anomalies != has_anomalies:
                continue
            if skill is not None and skill not in t.skills:
                continue
            if any(t.metadata.get(k, _MISSING) != v for k, v in metadata.items()):
                continue
            out.append(t.name)
        return out

    def skills(self, names: Sequence[str] | None = None) -> list[str]:
        """Skills of the given trials (default all) in order of first appearance."""
        seen: dict[str, None] = {}
        for n in self._select(names):
            for s in self.info(n).skills:
                seen.setdefault(s, None)
        return list(seen)

    def _select(self, names: Sequence[str] | None) -> list[str]:
        if names is None:
            return self.names
        if isinstance(names, str):
            raise ValidationError("names must be a list of trial names, not one string")
        unknown = [n for n in names if n not in self._trials]
        if unknown:
            raise KeyError(f"dataset {self.path} has no trials {unknown}; trials: {self.names}")
        return list(names)

    def samples_by_skill(
        self, names: Sequence[str] | None = None, skills: Sequence[str] | None = None
    ) -> dict[str, list[np.ndarray]]:
        """{skill: [X, ...]}: each contiguous execution of a skill in a trial is one sequence.

        `names` restricts to those trials (default all); `skills` to those skills, each of which
        must appear in at least one selected trial (a skill that never appears is an error).
        """
        groups: dict[str, list[np.ndarray]] = {}
        for n in self._select(names):
            for skill_name, seqs in self.load(n).by_skill().items():
                groups.setdefault(skill_name, []).extend(seqs)
        if skills is not None:
            absent = [s for s in skills if s not in groups]
            if absent:
                raise ValidationError(
                    f"skills {absent} never appear in trials "
                    f"{self._select(names)}; skills present: {sorted(groups)}"
                )
            groups = {s: groups[s] for s in skills}
        return groups

    def leave_one_out(self, names: Sequence[str] | None = None) -> list[Split]:
        """One `Split` per trial: that trial is the test set, all the others the training set."""
        chosen = self._select(names)
        if len(chosen) < 2:
            raise ValidationError(f"leave-one-out needs at least 2 trials, got {len(chosen)}")
        return [Split([m for m in chosen if m != n], n) for n in chosen]

    def __repr__(self) -> str:
        return f"Dataset({str(self.path)!r}, {len(self)} trials, channels={list(self.channels)})"


_MISSING = object()
