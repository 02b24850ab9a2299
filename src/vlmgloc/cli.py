"""The `vlmgloc` command line: a thin typer app over the library API.

Each command lives in ``vlmgloc.commands.<name>`` and registers itself with ``register(app)``;
heavy imports happen inside the command bodies so ``vlmgloc --help`` stays fast.
"""

from __future__ import annotations

import importlib
import logging
import sys

import typer
import typer.rich_utils
from rich.markup import escape

from vlmgloc import __version__
from vlmgloc.errors import VlmGlocError
from vlmgloc.terminal import output_console, piped_width

__all__ = ["app", "main"]

COMMAND_MODULES: tuple[str, ...] = (
    "vlmgloc.commands.validate",
    "vlmgloc.commands.import_carmen",
    "vlmgloc.commands.import_bag",
    "vlmgloc.commands.annotate",
    "vlmgloc.commands.build_map",
    "vlmgloc.commands.update_map",
    "vlmgloc.commands.simulate",
    "vlmgloc.commands.evaluate",
    "vlmgloc.commands.demo",
    "vlmgloc.commands.localize",
    "vlmgloc.commands.finetune",
    "vlmgloc.commands.ros1",
    "vlmgloc.commands.localize_bag",
    "vlmgloc.commands.replay",
    "vlmgloc.commands.show_map",
)

err_console = output_console(stderr=True)

app = typer.Typer(
    name="vlmgloc",
    help="Semantic global localization: VLM descriptions + MiniLM embeddings + Monte Carlo localization.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)


def _version_callback(value: bool) -> None:
    if value:
        typer.echo(f"vlmgloc {__version__}")
        raise typer.Exit()


@app.callback()
def _root(
    version: bool = typer.Option(
        False, "--version", callback=_version_callback, is_eager=True, help="Print the version and exit."
    ),
    verbose: bool = typer.Option(False, "--verbose", "-v", help="Log debug messages."),
) -> None:
    """vlmgloc: find where you are in a known building from what the camera sees."""
    logging.basicConfig(
        level=logging.DEBUG if verbose else logging.INFO,
        format="%(levelname)s %(name)s: %(message)s",
        stream=sys.stderr,
    )


for _module in COMMAND_MODULES:
    importlib.import_module(_module).register(app)


def main(argv: list[str] | None = None) -> int:
    """Run the CLI; a :class:`VlmGlocError` becomes one red line and exit code 1."""
    if typer.rich_utils.MAX_WIDTH is None:  # TERMINAL_WIDTH unset: help piped to a file is not cut at 80 columns
        typer.rich_utils.MAX_WIDTH = piped_width()
    try:
        result = app(args=argv, standalone_mode=False)
    except VlmGlocError as error:
        err_console.print(f"[bold red]error:[/] [red]{escape(str(error))}[/]", highlight=False, soft_wrap=True)
        return 1
    except typer.Exit as done:
        return done.exit_code
    except typer.Abort:
        err_console.print("[red]aborted[/]")
        return 1
    except KeyboardInterrupt:
        err_console.print("[red]interrupted[/]")
        return 130
    except Exception as usage_error:
        # usage errors (unknown command, bad option) come from the click bundled with typer
        show, exit_code = getattr(usage_error, "show", None), getattr(usage_error, "exit_code", None)
        if callable(show) and isinstance(exit_code, int):
            show()
            return exit_code
        raise
    return result if isinstance(result, int) else 0


if __name__ == "__main__":
    sys.exit(main())
