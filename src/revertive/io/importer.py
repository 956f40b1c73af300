"""Import files or folders of recordings into a `Dataset` (what `revertive import` calls)."""

from __future__ import annotations

import os
from collections.abc import Callable
from pathlib import Path

from revertive.exceptions import ValidationError
from revertive.io.csvfile import read_csv
from revertive.io.dataset import MANIFEST, Dataset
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


#: What an import does with a trial the dataset already has.
EXISTING_POLICIES = ("error", "overwrite", "skip")


def import_source(
    source: str | os.PathLike,
    out: str | os.PathLike,
    mapping: Mapping | str | os.PathLike | None = None,
    policy: ImportPolicy | None = None,
    *,
    overwrite: bool = False,
    existing: str | None = None,
    progress: Callable[[Path], None] | None = None,
) -> list[tuple[str, ImportReport]]:
    """Import every recording under `source` into the dataset at `out` (created if needed).

    Trials are named after their files' stems. Every file is read and checked before anything is
    written, so a bad file leaves the dataset unchanged. `existing` says what to do with trials the
    dataset already has: "error" (default; the message lists them all), "overwrite" (also
    `overwrite=True`) or "skip" (their files are not read; they are left out of the result).
    `progress` is called with each file's path after it is read. Returns (trial name, report)
    pairs.
    """
    existing = existing or ("overwrite" if overwrite else "error")
    if existing not in EXISTING_POLICIES:
        raise ValidationError(f"existing={existing!r} is not one of {EXISTING_POLICIES}")
    mapping = load_mapping(mapping) if mapping is not None else None
    paths = find_sources(source)
    names = [p.stem if p.suffix else p.name for p in paths]
    if len(set(names)) != len(names):
        raise ValidationError(f"{source}: several files give the same trial name: {names}")
    have = set(Dataset.open(out).names) if (Path(out) / MANIFEST).is_file() else set()
    clash = [n for n in names if n in have]
    if clash and existing == "error":
        raise ValidationError(
            f"dataset {out} already has trials {clash}: pass --overwrite to replace them or "
            "--skip-existing to import only the new files"
        )
    imported = []
    for name, path in zip(names, paths, strict=True):
        if existing == "skip" and name in have:
            continue
        imported.append((name, *read_recording(path, mapping, policy)))
        if progress is not None:
            progress(path)
    if not imported:
        return []
    channels = imported[0][1].channels
    for n, rec, _ in imported:
        if rec.channels != channels:
            raise ValidationError(f"{n}: channels {rec.channels} differ from {channels}")
    meta = {"mapping": mapping.name} if mapping is not None else {}
    ds = Dataset.create(out, channels, metadata=meta, exist_ok=True)
    for n, rec, _ in imported:
        ds.add(rec, name=n, overwrite=existing == "overwrite")
    return [(n, rep) for n, _, rep in imported]
