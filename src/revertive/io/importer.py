"""Import files or folders of recordings into a `Dataset` (what `revertive import` calls)."""

from __future__ import annotations

import os
from pathlib import Path

from revertive.exceptions import ValidationError
from revertive.io.csvfile import read_csv
from revertive.io.dataset import Dataset
from revertive.io.mapping import Mapping, load_mapping
from revertive.io.report import ImportPolicy, ImportReport
from revertive.io.rosbag import read_bag
from revertive.recording import Recording


def _is_ros2_dir(path: Path) -> bool:
    return path.is_dir() and (path / "metadata.yaml").is_file()


def find_sources(source: str | os.PathLike) -> list[Path]:
    """The importable files under `source`: itself if it is a bag, ROS 2 bag folder or CSV file,
    else the `.bag`/`.csv` files and ROS 2 bag folders directly inside it, sorted by name."""
    path = Path(source)
    if not path.exists():
        raise FileNotFoundError(f"{path}: no such file or directory")
    if path.is_file() or _is_ros2_dir(path):
        return [path]
    found = sorted(
        p
        for p in path.iterdir()
        if (p.is_file() and p.suffix in (".bag", ".csv")) or _is_ros2_dir(p)
    )
    if not found:
        raise ValidationError(f"{path}: no .bag, .csv files or ROS 2 bag folders inside")
    return found


def read_recording(
    path: str | os.PathLike,
    mapping: Mapping | str | os.PathLike | None,
    policy: ImportPolicy | None = None,
) -> tuple[Recording, ImportReport]:
    """Import one bag (ROS 1 file or ROS 2 folder) or CSV file, chosen by its form."""
    path = Path(path)
    if path.suffix == ".csv":
        return read_csv(path, mapping, policy)
    if path.suffix == ".bag" or _is_ros2_dir(path):
        if mapping is None:
            raise ValidationError(f"{path}: importing a bag needs a mapping file (--mapping)")
        return read_bag(path, mapping, policy)
    raise ValidationError(
        f"{path}: unknown kind of file (expected .bag, .csv or a ROS 2 bag "
        "folder with metadata.yaml)"
    )


def import_source(
    source: str | os.PathLike,
    out: str | os.PathLike,
    mapping: Mapping | str | os.PathLike | None = None,
    policy: ImportPolicy | None = None,
    *,
    overwrite: bool = False,
) -> list[tuple[str, ImportReport]]:
    """Import every recording under `source` into the dataset at `out` (created if needed).

    Trials are named after their files' stems. Every file is read and checked before anything is
    written, so a bad file leaves the dataset unchanged. Returns (trial name, report) pairs.
    """
    mapping = load_mapping(mapping) if mapping is not None else None
    paths = find_sources(source)
    imported = [
        (p.stem if p.suffix else p.name, *read_recording(p, mapping, policy)) for p in paths
    ]
    names = [n for n, _, _ in imported]
    if len(set(names)) != len(names):
        raise ValidationError(f"{source}: several files give the same trial name: {names}")
    channels = imported[0][1].channels
    for n, rec, _ in imported:
        if rec.channels != channels:
            raise ValidationError(f"{n}: channels {rec.channels} differ from {channels}")
    meta = {"mapping": mapping.name} if mapping is not None else {}
    ds = Dataset.create(out, channels, metadata=meta, exist_ok=True)
    for n in names:
        if n in ds and not overwrite:
            raise ValidationError(f"dataset {out} already has a trial {n!r} (use overwrite)")
    for n, rec, _ in imported:
        ds.add(rec, name=n, overwrite=overwrite)
    return [(n, rep) for n, _, rep in imported]
