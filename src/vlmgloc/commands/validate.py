"""`vlmgloc validate DATASET`: check a dataset against the contract and summarise it."""

from __future__ import annotations

from pathlib import Path

import typer
from rich.console import Console
from rich.table import Table

__all__ = ["register"]


def validate(
    dataset: Path = typer.Argument(..., help="dataset folder (holding dataset.yaml)"),
    max_problems: int = typer.Option(200, help="stop listing problems after this many"),
) -> None:
    """Check a dataset (dataset.yaml, map, every frame) and print a summary or every problem."""
    from vlmgloc.data.validation import validate_dataset

    report = validate_dataset(dataset, max_problems=max_problems)
    console = Console()
    if report.name is not None:
        size = (
            f"{report.map_size[0]}x{report.map_size[1]} cells @ {report.resolution} m"
            if report.map_size
            else "unreadable"
        )
        console.print(f"[bold]{report.name}[/] ({report.domain}), map {size}")
    if report.sequences:
        table = Table("sequence", "kind", "frames", "skipped", "scan beams", "annotated", "gt", "images", "time span")
        for s in report.sequences:
            span = f"{s.t_start:.2f}-{s.t_end:.2f} s ({s.duration_s:.1f} s)" if s.t_start is not None else "-"
            table.add_row(
                s.name,
                s.kind,
                str(s.frames),
                str(s.skipped),
                str(s.scan_beams or "-"),
                str(s.annotated),
                str(s.with_gt),
                str(s.images),
                span,
            )
        console.print(table)
    for warning in report.warnings:
        Console(stderr=True, soft_wrap=True).print(
            f"warning: {warning}", style="bold yellow", highlight=False, markup=False
        )
    if report.ok:
        console.print("[green]dataset is valid[/]")
        return
    err = Console(stderr=True, soft_wrap=True)
    for problem in report.problems[:max_problems]:
        err.print(str(problem), style="red", highlight=False, markup=False)
    err.print(f"[bold red]{len(report.problems)} problem(s) found[/]")
    raise typer.Exit(1)


def register(app: typer.Typer) -> None:
    app.command("validate")(validate)
