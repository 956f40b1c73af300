"""Choices of the command line as enums (typer lists them and shows the default in the help),
built from the library's own tuples so the two never disagree; a progress bar helper."""

from __future__ import annotations

import contextlib
import logging
from collections.abc import Iterator
from enum import Enum

from revertive.introspection.presets import PRESETS


def _choices(name: str, values: tuple[str, ...] | list[str]) -> type[Enum]:
    return Enum(name, {v.replace("-", "_"): v for v in values}, type=str)  # type: ignore[return-value]


def _policy_choices(key: str) -> tuple[str, ...]:
    from revertive.io.report import _CHOICES

    return _CHOICES[key]


ModelKind = _choices("ModelKind", ("shdp", "hmm"))
DetectorKind = _choices("DetectorKind", ("f2", "f1", "gradient", "envelope"))
FrameKind = _choices("FrameKind", ("world", "goal", "path"))
PresetName = _choices("PresetName", tuple(PRESETS))
Stale = _choices("Stale", _policy_choices("stale"))
NonFinite = _choices("NonFinite", _policy_choices("nan"))
DuplicateStamps = _choices("DuplicateStamps", _policy_choices("duplicate_stamps"))
NonMonotonic = _choices("NonMonotonic", _policy_choices("non_monotonic"))
UnknownLabel = _choices("UnknownLabel", _policy_choices("unknown_label"))


def value(choice: Enum | None) -> str | None:
    """The text of an enum choice (None stays None)."""
    return None if choice is None else str(choice.value)


@contextlib.contextmanager
def progress_bar(description: str, total: int) -> Iterator:
    """A rich progress bar on stderr, hidden when logging is quieter than warnings (`-q`);
    yields a function advancing it by one step with an optional note."""
    from rich.console import Console
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

    quiet = logging.getLogger().getEffectiveLevel() > logging.WARNING
    with Progress(TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(),
                  TimeElapsedColumn(), TextColumn("{task.fields[note]}"),
                  console=Console(stderr=True), disable=quiet, transient=False) as bar:
        task = bar.add_task(description, total=total, note="")

        def advance(note: str = "") -> None:
            bar.update(task, advance=1, note=note)

        yield advance
