"""`vlmgloc show-map DIR --out map.html`: the semantic map as a self-contained interactive page."""

from __future__ import annotations

from pathlib import Path

import typer

__all__ = ["register", "show_map"]


def show_map(
    folder: Path = typer.Argument(..., help="a dataset folder (its semantic_map/ is shown) or a semantic map folder"),
    out: Path = typer.Option(..., "--out", help="the page to write (.html; opens in any browser, offline)"),
    map_yaml: Path | None = typer.Option(
        None,
        "--map",
        help="occupancy map YAML (default: the dataset's map; needed for a semantic map folder outside a dataset)",
    ),
) -> None:
    """Occupancy map, every landmark and per-cell 'what is visible from here', in one HTML page."""
    from rich.console import Console

    from vlmgloc.data import Dataset
    from vlmgloc.data.dataset import DATASET_FILE
    from vlmgloc.errors import VisualizationError
    from vlmgloc.maps import load_map
    from vlmgloc.semantic.semantic_map import SemanticMap
    from vlmgloc.viz.map_page import write_map_page

    console = Console(stderr=True)
    folder = folder.expanduser()
    if (folder / DATASET_FILE).is_file():
        dataset_root, map_folder = folder, folder / "semantic_map"
    elif (folder.parent / DATASET_FILE).is_file():
        dataset_root, map_folder = folder.parent, folder
    else:
        dataset_root, map_folder = None, folder
    if map_yaml is not None:
        occupancy_map, title = load_map(map_yaml), map_folder.name
    elif dataset_root is not None:
        data = Dataset.open(dataset_root)
        occupancy_map, title = data.map, data.name
    else:
        raise VisualizationError(
            "not a dataset folder and not inside one: pass the occupancy map with --map MAP.yaml", path=folder
        )
    semantic_map = SemanticMap.load(map_folder)
    page = write_map_page(occupancy_map, semantic_map, out, title=title)
    console.print(
        f"[green]show-map[/]: {len(semantic_map.landmarks)} landmarks, {semantic_map.grid.n_xy} grid points; "
        f"wrote {page} ({page.stat().st_size / 1e6:.1f} MB)"
    )


def register(app: typer.Typer) -> None:
    app.command("show-map")(show_map)
