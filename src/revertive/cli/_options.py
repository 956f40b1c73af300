"""Choices of the command line as enums (typer lists them and shows the default in the help),
built from the library's own tuples so the two never disagree; a progress bar helper."""

from __future__ import annotations

import contextlib
import logging
import math
from collections.abc import Iterator
from enum import Enum
from typing import Annotated

import typer

from revertive.exceptions import ValidationError
from revertive.introspection.presets import PRESETS
from revertive.task.executor import STILL_FOR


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


#: The executor's options of the commands that run episodes (`executor_settings`); their defaults
#: are the simulated campaigns' validated settings, not the executor's own (the paper's).
MonitorReverts = Annotated[bool, typer.Option(
    help="Introspect the revert motions too (with the library's models of them).")]
StillSpeed = Annotated[float, typer.Option(
    help="With revert monitoring, start each revert only once the hand is still: moving slower "
         "than this (m/s) over 0.1 s, after the hold (validated in the simulated campaigns; 0: "
         "when the hold ends).")]
StillFor = Annotated[float | None, typer.Option(
    help="With revert monitoring and a still speed: every 0.1 s window ending in the latest "
         "this many seconds must be still before a revert starts (default 0.2, validated in the "
         "simulated campaigns; 0: the first still window).", show_default=False)]
EscalateAfter = Annotated[int, typer.Option(
    help="Revert one chart step further per anomaly after this many in a row in one node "
         "(validated in the simulated campaigns; 0: never, the paper's behaviour).")]


def executor_settings(monitor_reverts: bool, still_speed: float, escalate_after: int,
                      still_for: float | None = None) -> dict:
    """`Executor` keyword arguments of those options: 0 is None (off); the still speed and time
    act only with revert monitoring, as in the campaigns that validated them; the still time
    (None: `STILL_FOR`) only with a still speed."""
    for option, number in (("--still-speed", still_speed), ("--still-for", still_for)):
        if number is not None and (not math.isfinite(number) or number < 0):
            raise ValidationError(f"{option} must be a finite number >= 0 (0: off), got "
                                  f"{number:g}")
    if still_for and not still_speed:
        raise ValidationError("--still-for prolongs the still check: it needs a --still-speed "
                              "above 0")
    if still_for is None:
        still_for = STILL_FOR
    if escalate_after < 0:
        raise ValidationError(f"--escalate-after must be >= 0 (0: never), got {escalate_after}")
    return {"monitor_reverts": monitor_reverts,
            "still_speed": (still_speed or None) if monitor_reverts else None,
            "still_for": still_for if monitor_reverts and still_speed else 0.0,
            "escalate_after": escalate_after or None}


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
