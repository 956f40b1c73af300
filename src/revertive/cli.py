"""Command-line interface: parses arguments and calls the library, nothing more."""

from __future__ import annotations

import typer

app = typer.Typer(add_completion=False, no_args_is_help=True, help="revertive: introspection and revertive recovery")


@app.command()
def version() -> None:
    """Print the installed version."""
    from revertive import __version__

    typer.echo(__version__)


if __name__ == "__main__":  # pragma: no cover
    app()
