"""`revertive plot`: a library's curves on a dataset (argument parsing only)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from revertive.cli import app
from revertive.exceptions import RevertiveError


@app.command()
def plot(
    library: Annotated[Path, typer.Argument(help="Library folder (from `revertive train`).")],
    dataset: Annotated[Path, typer.Argument(help="Dataset folder.")],
    out: Annotated[Path, typer.Option("--out", help="Folder for the PNGs and curves.html.")],
    trial: Annotated[
        list[str] | None, typer.Option(help="Plot these trials only (repeatable).")
    ] = None,
    debounce: Annotated[int | None, typer.Option(
        help="Consecutive samples over threshold to flag (default: the library's).")] = None,
    warmup: Annotated[int | None, typer.Option(
        help="Samples after a skill starts that never flag (default: the library's).")] = None,
) -> None:
    """Draw L(t) and the detector's metric against its threshold, per skill and trial: one PNG
    per skill and an HTML page (curves.html) with all of them and a table of the executions."""
    from revertive.introspection import SkillLibrary
    from revertive.introspection.curves import curves_html, library_curves
    from revertive.io import Dataset

    try:
        lib = SkillLibrary.load(library)
        curves = library_curves(lib, Dataset.open(dataset), list(trial) if trial else None,
                                debounce=debounce, warmup=warmup)
        page = curves_html(curves, out, metric_names=metric_names(lib),
                           title=f"revertive curves: {library.name} on {dataset.name}")
    except (RevertiveError, OSError, KeyError) as exc:  # KeyError: a trial the dataset lacks
        typer.echo(f"error: {exc.args[0] if isinstance(exc, KeyError) else exc}", err=True)
        raise typer.Exit(code=1) from None
    skills = sorted({c.skill for c in curves})
    typer.echo(f"{len(curves)} executions of {len(skills)} skills -> {page} "
               f"(PNGs: {', '.join(s + '.png' for s in skills)})")


def metric_names(lib) -> dict[str, str]:
    """What each skill's detector metric is (for axis labels)."""
    return {s: lib.detectors_[s].metric_name for s in lib.skills}
