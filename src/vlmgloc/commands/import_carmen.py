"""`vlmgloc import-carmen LOG --out DATASET`: a CARMEN laser log -> map + mapping run + test chunks."""

from __future__ import annotations

from pathlib import Path
from typing import cast

import typer
from rich.console import Console

__all__ = ["register"]


def import_carmen_command(
    log: Path = typer.Argument(..., help="CARMEN log (.log or .log.gz), e.g. a Radish *-corrected.log.gz"),
    out: Path = typer.Option(..., "--out", help="dataset folder to write"),
    every: int = typer.Option(1, help="keep every Nth scan in the written sequences (the map uses all)"),
    seed: int = typer.Option(0, help="seed of the synthesized odometry and the chunk start times"),
    resolution: float = typer.Option(0.05, help="map resolution (m per cell)"),
    chunks: int = typer.Option(20, help="number of test sequences cut from the log"),
    chunk_length_s: float = typer.Option(90.0, "--chunk-length-s", help="duration of each test sequence (s)"),
    clock: str = typer.Option("auto", help="time source: auto, log (the log's timestamps) or motion"),
    max_range: float = typer.Option(50.0, "--max-range", help="ranges at or above this are no-returns (m)"),
    max_usable_range: float = typer.Option(
        30.0, "--max-usable-range", help="mapping: longer beams only clear free space"
    ),
    name: str | None = typer.Option(None, help="dataset name (default: the log's name)"),
) -> None:
    """Build an occupancy map from the log's corrected scans and write a dataset (odometry synthesized)."""
    from vlmgloc.data.carmen import Clock, import_carmen
    from vlmgloc.maps.gridmap import GridMappingConfig

    mapping = GridMappingConfig(resolution=resolution, max_usable_range_m=max_usable_range)
    summary = import_carmen(
        log,
        out,
        every=every,
        seed=seed,
        mapping=mapping,
        n_chunks=chunks,
        chunk_length_s=chunk_length_s,
        clock=cast(Clock, clock),  # import_carmen checks it
        max_range_m=max_range,
        name=name,
    )
    console = Console()
    for line in summary.lines():
        console.print(line, highlight=False, markup=False)
    console.print(f"[green]wrote {summary.dataset.root}[/]")


def register(app: typer.Typer) -> None:
    app.command("import-carmen")(import_carmen_command)
