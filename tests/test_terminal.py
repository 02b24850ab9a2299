"""Piped output is wide: tables and --help are not cut at rich's 80-column fallback."""

from __future__ import annotations

import io
import os
import subprocess
import sys

from vlmgloc.terminal import PIPED_WIDTH, output_console, piped_width


class _Terminal(io.StringIO):
    def isatty(self) -> bool:
        return True


def test_piped_width(monkeypatch) -> None:
    monkeypatch.delenv("COLUMNS", raising=False)
    assert piped_width(io.StringIO()) == PIPED_WIDTH
    assert piped_width(_Terminal()) is None  # a terminal: rich measures it
    monkeypatch.setenv("COLUMNS", "100")
    assert piped_width(io.StringIO()) is None  # the user's setting wins (rich reads COLUMNS)


def test_a_wide_table_is_not_cut_when_piped(monkeypatch) -> None:
    from rich.table import Table

    monkeypatch.delenv("COLUMNS", raising=False)
    monkeypatch.setattr(sys, "stdout", io.StringIO())
    console = output_console()
    table = Table(*[f"column number {i}" for i in range(10)])
    table.add_row(*[f"value {i}" for i in range(10)])
    with console.capture() as captured:
        console.print(table)
    text = captured.get()
    assert "…" not in text and "column number 9" in text and max(map(len, text.splitlines())) > 80


def test_help_piped_to_a_file_is_not_cut() -> None:
    env = {k: v for k, v in os.environ.items() if k not in ("COLUMNS", "TERMINAL_WIDTH", "LINES")}
    out = subprocess.run(
        [sys.executable, "-m", "vlmgloc.cli", "localize", "--help"],
        capture_output=True,
        text=True,
        env=env,
        timeout=120,
    )
    assert out.returncode == 0, out.stderr
    assert "…" not in out.stdout and max(map(len, out.stdout.splitlines())) > 80
