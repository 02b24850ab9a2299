"""Where vlmgloc prints: a terminal's own width, or a wide one when the output goes to a file or a pipe.

rich (and typer's help, which uses rich) falls back to 80 columns when the stream is not a terminal,
and then squeezes tables and help panels until cells are cut with an ellipsis. Piped output (logs, CI,
``| tee``) gets :data:`PIPED_WIDTH` instead; a ``COLUMNS`` setting still wins.
"""

from __future__ import annotations

import os
import sys
from typing import TextIO

from rich.console import Console

__all__ = ["PIPED_WIDTH", "piped_width", "output_console"]

PIPED_WIDTH = 200
"""Wide enough for the widest table (the method table, about 170 columns) and every help panel."""


def piped_width(stream: TextIO | None = None) -> int | None:
    """:data:`PIPED_WIDTH` when ``stream`` (default stdout) is not a terminal and ``COLUMNS`` is unset;
    None (let rich measure) otherwise."""
    stream = sys.stdout if stream is None else stream
    if os.environ.get("COLUMNS"):
        return None
    try:
        interactive = stream.isatty()
    except (AttributeError, ValueError):  # a closed or unusual stream
        interactive = False
    return None if interactive else PIPED_WIDTH


def output_console(stderr: bool = False) -> Console:
    """A rich console for tables and messages that are not cut at 80 columns when piped."""
    return Console(stderr=stderr, width=piped_width(sys.stderr if stderr else sys.stdout))
