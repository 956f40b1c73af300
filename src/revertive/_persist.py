"""Persistence shared by every artefact: atomic writes and one versioned header.

Every file revertive writes (models, detectors, libraries, motions, datasets, episodes, campaign
records, caches) goes through `atomic_write`: the bytes go to a temporary file in the target's
folder, are flushed to disk, and replace the target in one `os.replace`, so a reader (or a run
resumed after a kill) sees the old file or the new one, never a part. Every versioned record
carries `header(format, version)` and is checked on reading by `check_header`, whose errors name
the file, the record kind and the versions.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import IO, Any

import numpy as np

from revertive.exceptions import FileFormatError

__all__ = [
    "atomic_savefig",
    "atomic_savez",
    "atomic_write",
    "atomic_write_bytes",
    "atomic_write_json",
    "atomic_write_text",
    "check_header",
    "config_hash",
    "header",
    "read_json",
    "read_versioned_json",
]


def atomic_write(path: str | os.PathLike, write: Callable[[IO[bytes]], Any]) -> Path:
    """Call `write(fh)` on a temporary file beside `path`, then move it onto `path` at once.

    The folder is created if needed. If `write` raises, the temporary file is removed, the old
    `path` (if any) is left as it was, and the error propagates.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as fh:
            write(fh)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise
    return path


def atomic_write_bytes(path: str | os.PathLike, data: bytes) -> Path:
    return atomic_write(path, lambda fh: fh.write(data))


def atomic_write_text(path: str | os.PathLike, text: str) -> Path:
    return atomic_write_bytes(path, text.encode("utf-8"))


def atomic_write_json(path: str | os.PathLike, obj: Any, **dumps_kwargs: Any) -> Path:
    """`json.dumps(obj, **dumps_kwargs)` written atomically (serialised first: a value that is
    not JSON raises before anything is written)."""
    return atomic_write_text(path, json.dumps(obj, **dumps_kwargs))


def atomic_savez(path: str | os.PathLike, **arrays: np.ndarray) -> Path:
    """`np.savez` to exactly `path` (no ".npz" appended), atomically."""
    return atomic_write(path, lambda fh: np.savez(fh, **arrays))


def atomic_savefig(fig: Any, path: str | os.PathLike, **savefig_kwargs: Any) -> Path:
    """A matplotlib figure saved atomically, in the format its suffix names (".png", ".svg")."""
    fmt = Path(path).suffix.lstrip(".") or "png"
    return atomic_write(path, lambda fh: fig.savefig(fh, format=fmt, **savefig_kwargs))


def header(fmt: str, version: int) -> dict[str, Any]:
    """The fields that open every versioned record."""
    return {"format": fmt, "version": version}


def check_header(d: Any, source: str, fmt: str, version: int, what: str, *,
                 version_key: str = "version") -> dict:
    """`d` if it is a record of format `fmt` and version `version`; else `FileFormatError`
    naming `source` and `what` ("a revertive episode", ...). `version_key`: the field that holds
    the version in older formats (datasets use "format_version")."""
    if not isinstance(d, dict) or d.get("format") != fmt:
        found = d.get("format") if isinstance(d, dict) else type(d).__name__
        raise FileFormatError(f"{source}: not {what} (format {found!r}, expected {fmt!r})")
    if d.get(version_key) != version:
        raise FileFormatError(
            f"{source}: {what} format version {d.get(version_key)!r} is not supported "
            f"(this revertive reads version {version})"
        )
    return d


def read_json(path: str | os.PathLike, what: str) -> Any:
    """The parsed JSON file at `path`; `FileFormatError` if it is missing or not JSON."""
    path = Path(path)
    if not path.is_file():
        raise FileFormatError(f"{path}: missing; expected {what}")
    try:
        return json.loads(path.read_text())
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise FileFormatError(f"{path}: not valid JSON ({exc})") from None


def read_versioned_json(text: str, source: str, fmt: str, version: int, what: str) -> dict:
    """Parse a pickle-free JSON record and check its header (`check_header`)."""
    try:
        d = json.loads(text)
    except json.JSONDecodeError as exc:
        raise FileFormatError(f"{source}: not valid JSON ({exc})") from None
    return check_header(d, source, fmt, version, what)


def config_hash(config: Any, n_chars: int = 16) -> str:
    """A stable hex digest of a JSON-able configuration (keys sorted; arrays as lists): cache
    keys hash everything that shapes an artefact, so a change of any setting is a new key."""
    def plain(o: Any) -> Any:
        if isinstance(o, np.ndarray):
            return o.tolist()
        if isinstance(o, np.generic):
            return o.item()
        if isinstance(o, os.PathLike):
            return os.fspath(o)
        raise TypeError(f"{type(o).__name__} is not part of a hashable configuration")

    text = json.dumps(config, sort_keys=True, default=plain)
    return hashlib.sha256(text.encode("utf-8")).hexdigest()[:n_chars]
