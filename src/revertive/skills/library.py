"""`MotionLibrary`: one learned motion generator per node, from labelled `Recording`s.

Not to be confused with `revertive.introspection.SkillLibrary` (models and detectors): this one
holds only motion generation. Saved as one JSON file (no pickle).
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from pathlib import Path

import numpy as np

from revertive._persist import atomic_write_json, check_header, header, read_json
from revertive._validation import check_scalar
from revertive.events import REVERT_PREFIX
from revertive.exceptions import ValidationError
from revertive.recording import Recording
from revertive.skills.motion import DMPMotion, InterpolatedMotion, motion_from_dict

__all__ = ["MotionLibrary", "trim_stationary"]

_FORMAT = "revertive.MotionLibrary"
_VERSION = 1


def trim_stationary(t: np.ndarray, Y: np.ndarray, eps: float = 2e-4) -> tuple[np.ndarray, np.ndarray]:
    """Drop the still samples at both ends of a pose segment (gripper waits, settling).

    Keeps from the last sample within `eps` (m) of the first position to the first sample within
    `eps` of the last position. Returns the segment unchanged if it never moves that far.
    """
    pos = Y[:, :3]
    moved_from_start = np.linalg.norm(pos - pos[0], axis=1) > eps
    moved_from_end = np.linalg.norm(pos - pos[-1], axis=1) > eps
    if not moved_from_start.any():
        return t, Y
    a = max(int(np.argmax(moved_from_start)) - 1, 0)
    b = len(pos) - int(np.argmax(moved_from_end[::-1]))
    b = min(b + 1, len(pos))
    if b - a < 3:
        return t, Y
    return t[a:b], Y[a:b]


class MotionLibrary(Mapping):
    """Motion generators by node name (a read-only mapping once built).

    Parameters
    ----------
    motions : dict of str -> motion, optional
        Already built motions (e.g. `InterpolatedMotion`s designed by hand).
    """

    def __init__(self, motions: Mapping | None = None) -> None:
        self._motions: dict = dict(motions or {})

    def __getitem__(self, name: str):
        try:
            return self._motions[name]
        except KeyError:
            raise KeyError(f"no motion for node {name!r} in the library (has {sorted(self._motions)})") from None

    def __iter__(self):
        return iter(self._motions)

    def __len__(self) -> int:
        return len(self._motions)

    @classmethod
    def from_recordings(
        cls,
        recordings: Iterable[Recording],
        kinds: Mapping[str, str] | None = None,
        *,
        dmp_params: dict | None = None,
        trim_eps: float = 2e-4,
    ) -> MotionLibrary:
        """Learn each node's motion from the samples labelled with its name.

        Parameters
        ----------
        recordings : iterable of Recording
            Demonstrations; poses are `X[:, :7]`, labels `skill`. Labels starting with "revert:"
            and the empty label are ignored.
        kinds : dict of node -> {"dmp", "interpolated"}, optional
            Motion kind per node (e.g. `{n.name: n.motion for n in task}`); nodes absent from it
            are skipped. Default: a DMP for every label found.
        dmp_params : dict, optional
            Hyperparameters passed to `DMPMotion`.
        trim_eps : float
            Still samples at segment ends (gripper waits) are trimmed with this tolerance (m).
        """
        check_scalar(trim_eps, "trim_eps", min_val=0.0)
        segments: dict[str, list[tuple[np.ndarray, np.ndarray]]] = {}
        n_recordings = 0
        for i, rec in enumerate(recordings):
            if not isinstance(rec, Recording):
                raise ValidationError(f"recording {i} is a {type(rec).__name__}, not a Recording")
            n_recordings += 1
            for name, a, b in rec.segments():
                if name.startswith(REVERT_PREFIX) or (kinds is not None and name not in kinds):
                    continue
                if b - a < 3:
                    raise ValidationError(
                        f"recording {i}: segment of {name!r} at rows {a}:{b} has {b - a} samples, "
                        "at least 3 are needed"
                    )
                segments.setdefault(name, []).append(trim_stationary(rec.t[a:b], rec.X[a:b, :7], trim_eps))
        if n_recordings == 0:
            raise ValidationError("no recordings given")
        if kinds is not None:
            missing = [n for n in kinds if n not in segments]
            if missing:
                raise ValidationError(f"no demonstration samples for node(s) {missing} in the recordings")
        motions: dict = {}
        for name, segs in segments.items():
            kind = "dmp" if kinds is None else kinds[name]
            Ts = [s[0] for s in segs]
            Ys = [s[1] for s in segs]
            if kind == "dmp":
                motions[name] = DMPMotion(**(dmp_params or {})).imitate(Ts, Ys)
            elif kind == "interpolated":
                duration = float(np.mean([t[-1] - t[0] for t in Ts]))
                motions[name] = InterpolatedMotion(duration=duration)
            else:
                raise ValidationError(f"node {name!r}: unknown motion kind {kind!r} (dmp or interpolated)")
        return cls(motions)

    # --- persistence (JSON, no pickle) -------------------------------------------------------------
    def save(self, path: str | Path) -> Path:
        """Write the library to one JSON file; returns its path."""
        path = Path(path)
        doc = {**header(_FORMAT, _VERSION),
               "motions": {name: m.to_dict() for name, m in self._motions.items()}}
        return atomic_write_json(path, doc)

    @classmethod
    def load(cls, path: str | Path) -> MotionLibrary:
        """Read a library written by `save`; errors name the file and the problem."""
        path = Path(path)
        doc = check_header(read_json(path, "a motion library file"), str(path), _FORMAT, _VERSION,
                           "a revertive motion library")
        return cls({name: motion_from_dict(d, f"{path}: motion {name!r}") for name, d in doc["motions"].items()})
