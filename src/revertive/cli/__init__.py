"""Command-line interface: parses arguments and calls the library, nothing more.

Each area registers its commands from its own module in this package.
"""

from __future__ import annotations

import importlib

import typer

app = typer.Typer(
    add_completion=False,
    no_args_is_help=True,
    help="revertive: robot introspection and revertive recovery.",
)


@app.callback()
def _main(
    verbose: int = typer.Option(0, "--verbose", "-v", count=True,
                                help="More log output (-v: info, -vv: debug)."),
    quiet: bool = typer.Option(False, "--quiet", "-q",
                               help="Errors only: no warnings, no progress bars."),
) -> None:
    """revertive: robot introspection and revertive recovery."""
    import logging

    level = logging.ERROR if quiet else (logging.WARNING, logging.INFO, logging.DEBUG)[min(verbose, 2)]
    logging.basicConfig(level=level, format="%(levelname)s: %(message)s", force=True)


@app.command()
def version() -> None:
    """Print the installed version."""
    from revertive import __version__

    typer.echo(__version__)


def main() -> None:
    """The `revertive` command: the app, with a missing optional extra reported in one line."""
    from revertive._extras import MissingExtraError

    try:
        app()
    except MissingExtraError as exc:
        typer.echo(f"error: {exc}", err=True)
        raise SystemExit(1) from None


# Modules that define commands with `@app.command()` on the app above.
_COMMAND_MODULES = ("run", "data", "experiments", "view", "ros")
for _name in _COMMAND_MODULES:
    try:
        importlib.import_module(f"revertive.cli.{_name}")
    except ModuleNotFoundError as exc:  # a module not written yet, never a missing dependency
        if exc.name != f"revertive.cli.{_name}":
            raise
