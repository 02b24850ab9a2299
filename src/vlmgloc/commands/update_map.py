"""`vlmgloc update-map DATASET --out NEW_DIR`: refresh the semantic map from the robot's own update runs."""

from __future__ import annotations

from pathlib import Path

import typer

__all__ = ["register", "update_map_command"]


def update_map_command(
    dataset: Path = typer.Argument(..., help="dataset folder (holding dataset.yaml)"),
    out: Path = typer.Option(..., "--out", help="folder of the updated map (the original is never touched)"),
    sequence: list[str] | None = typer.Option(
        None, "--sequence", help="update run to learn from (repeat; default: the dataset's update sequences)"
    ),
    semantic_map_dir: Path | None = typer.Option(
        None, "--semantic-map", help="the map to update (default: DATASET/semantic_map)"
    ),
    estimates: Path | None = typer.Option(
        None,
        "--estimates",
        help="folder of NAME.states.jsonl (beside NAME.tum, as localize writes them): use these poses and "
        "states instead of localizing the runs",
    ),
    preset: str | None = typer.Option(
        None, "--preset", help="lab, grocery, paper-lab or paper-grocery (default: the dataset's domain's)"
    ),
    config_file: Path | None = typer.Option(None, "--config", help="YAML overriding the preset"),
    min_runs: int = typer.Option(2, "--min-runs", min=1, help="a change must be seen in this many update runs"),
    static_min_runs: int = typer.Option(
        3, "--static-min-runs", min=1, help="runs that must miss a static landmark before it is retired"
    ),
    min_agreement: float = typer.Option(
        0.3,
        "--min-agreement",
        min=0.0,
        max=1.0,
        help="reject a run whose confident sightings match fewer static landmarks than this share",
    ),
    seed: int = typer.Option(0, "--seed", min=0, help="random seed of the localizations (run i uses seed + i)"),
) -> None:
    """Localize each update run with the current map (or read its estimates), keep only confident frames,
    and add, move and retire landmarks that several runs agree on; prints and saves the change report."""
    from rich.console import Console
    from rich.markup import escape

    from vlmgloc.config import load_config
    from vlmgloc.data import Dataset
    from vlmgloc.localization import open_localization
    from vlmgloc.map_update import update_dataset_map
    from vlmgloc.semantic.update import UpdateRules

    console = Console()
    data = Dataset.open(dataset)
    folder = semantic_map_dir if semantic_map_dir is not None else data.root / "semantic_map"
    config = load_config(preset or data.domain, config_file)
    localization = open_localization(
        data,
        "vlmgloc",
        config,
        semantic_map_dir=folder,
        warn=lambda text: console.print(f"[yellow]warning:[/] {escape(text)}"),
    )
    rules = UpdateRules(min_runs=min_runs, static_min_runs=max(static_min_runs, min_runs), min_agreement=min_agreement)
    result = update_dataset_map(
        data,
        localization,
        folder,
        out,
        sequences=sequence or None,
        estimates=estimates,
        rules=rules,
        seed=seed,
        say=console.print,
    )
    for line in result.report.lines():
        console.print(escape(line))
    console.print(f"[green]updated semantic map saved[/] to {result.out} (report: {result.out / 'update_report.json'})")


def register(app: typer.Typer) -> None:
    app.command("update-map")(update_map_command)
