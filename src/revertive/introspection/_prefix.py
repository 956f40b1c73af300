"""Per-skill settings by skill name prefix ({"revert:": value}): the longest matching prefix wins.

Used by `SkillLibrary` (`skill_frames`, `skill_tare_samples`) and `OnlineMonitor`
(`skill_warmup`).
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from revertive.exceptions import ValidationError


def check_prefix_map(mapping: Any, name: str, what: str) -> Mapping[str, Any]:
    """`mapping` ({skill name prefix: value} or None) checked for its type and keys."""
    if mapping is None:
        return {}
    if not isinstance(mapping, Mapping):
        raise ValidationError(f"{name} must be a mapping {{skill name prefix: {what}}}, "
                              f"got {type(mapping).__name__}")
    for prefix in mapping:
        if not isinstance(prefix, str) or not prefix:
            raise ValidationError(f"{name}: keys are non-empty skill name prefixes, got {prefix!r}")
    return mapping


def by_prefix(mapping: Mapping[str, Any] | None, skill: str | None, default: Any) -> Any:
    """The value of `skill`'s longest matching prefix in `mapping`, else `default`."""
    if skill is not None:
        matches = [p for p in (mapping or {}) if skill.startswith(p)]
        if matches:
            return mapping[max(matches, key=len)]
    return default
