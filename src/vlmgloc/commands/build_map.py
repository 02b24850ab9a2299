"""`vlmgloc build-map DATASET`: build the offline semantic map and save it (optionally plot a query)."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import typer

if TYPE_CHECKING:
    import numpy as np
    from numpy.typing import NDArray

    from vlmgloc.config import Config
    from vlmgloc.data import Dataset
    from vlmgloc.maps import OccupancyMap
    from vlmgloc.semantic.encoder import TextEncoder
    from vlmgloc.semantic.semantic_map import SemanticMap

__all__ = ["register", "build_map", "plot_similarity", "query_embedding"]


def query_embedding(
    query: str, dataset: Dataset, config: Config, encoder: TextEncoder
) -> tuple[NDArray[np.float32], str]:
    """The embedding of ``--plot``'s argument: ``SEQUENCE:INDEX`` (that frame's annotation) or a text."""
    from vlmgloc.errors import DatasetError
    from vlmgloc.perception.parsing import annotation_from_dict
    from vlmgloc.perception.scene import scene_string_from_annotation

    name, sep, index = query.rpartition(":")
    if sep and index.isdigit() and name in dataset.mapping_names + dataset.test_names:
        frames = dataset.sequence(name).load()
        number = int(index)
        if number >= len(frames):
            raise DatasetError(
                f"sequence '{name}' has {len(frames)} frames, no frame {number}",
                path=dataset.sequence(name).frames_path,
            )
        frame = frames[number]
        if frame.annotation is None:
            raise DatasetError(
                f"frame {number} of '{name}' has no annotation to query with", path=dataset.sequence(name).frames_path
            )
        text = scene_string_from_annotation(
            annotation_from_dict(frame.annotation, dataset.domain), config.perception, dataset.camera
        )
    else:
        text = query
    return encoder.encode([text])[0], text


def plot_similarity(
    semantic_map: SemanticMap,
    occupancy_map: OccupancyMap,
    query: NDArray[np.float32],
    path: Path,
    title: str = "",
    top: int = 10,
) -> Path:
    """Occupancy map with the max-over-headings cosine heatmap of a query and its top cells (paper Figure 4)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    heat = semantic_map.xy_max_scores(query)
    grid = semantic_map.grid
    h, w = occupancy_map.height, occupancy_map.width
    corners = occupancy_map.cell_to_world(np.array([[-0.5, -0.5], [w - 0.5, h - 0.5]]))
    background = np.where(occupancy_map.occupied_mask, 0.0, np.where(occupancy_map.unknown_mask, 0.6, 1.0))
    fig, ax = plt.subplots(figsize=(10, 10 * h / max(w, 1) + 1))
    ax.imshow(
        background,
        origin="lower",
        cmap="gray",
        vmin=0,
        vmax=1,
        extent=(corners[0, 0], corners[1, 0], corners[0, 1], corners[1, 1]),
    )
    half = 0.5 * grid.spacing
    rows, cols = heat.shape
    extent = (
        grid.origin[0] - half,
        grid.origin[0] + (cols - 0.5) * grid.spacing,
        grid.origin[1] - half,
        grid.origin[1] + (rows - 0.5) * grid.spacing,
    )
    shown = ax.imshow(
        np.ma.masked_invalid(heat),
        origin="lower",
        cmap="viridis",
        alpha=0.75,
        extent=extent,
        vmin=min(0.0, float(np.nanmin(heat)) if np.isfinite(heat).any() else 0.0),
        vmax=1.0,
    )
    fig.colorbar(shown, ax=ax, fraction=0.03, label="cosine similarity (max over headings)")
    if semantic_map.landmarks:
        xy = np.array([[lm.x, lm.y] for lm in semantic_map.landmarks])
        ax.scatter(xy[:, 0], xy[:, 1], s=6, c="tab:orange", label="landmarks")
    idx, _ = semantic_map.top_k(query, top)
    poses = semantic_map.poses[idx]
    ax.quiver(
        poses[:, 0],
        poses[:, 1],
        np.cos(poses[:, 2]),
        np.sin(poses[:, 2]),
        color="red",
        scale=25,
        width=0.004,
        label=f"top-{top} cells",
    )
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_aspect("equal")
    ax.set_title(title[:120] + ("..." if len(title) > 120 else ""), fontsize=9)
    ax.legend(loc="upper right", fontsize=8)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=150, bbox_inches="tight")
    plt.close(fig)
    return path


def build_map(
    dataset: Path = typer.Argument(..., help="dataset folder (holding dataset.yaml)"),
    preset: str | None = typer.Option(
        None,
        "--preset",
        help="lab, grocery (recommended), paper-lab or paper-grocery (default: the dataset's domain's)",
    ),
    config_file: Path | None = typer.Option(None, "--config", help="YAML overriding the preset"),
    encoder_name: str = typer.Option(
        "minilm", "--encoder", help="minilm, hashing (tests), or the folder of a LoRA adapter"
    ),
    out: Path | None = typer.Option(None, "--out", help="output folder (default: DATASET/semantic_map)"),
    plot: str | None = typer.Option(
        None,
        "--plot",
        help="query text, or SEQUENCE:INDEX of an annotated frame, to draw as a similarity heatmap (similarity.png)",
    ),
    progress: bool = typer.Option(True, "--progress/--no-progress", help="show progress bars"),
) -> None:
    """Build the semantic map of a dataset's mapping sequences and save it as one folder."""
    import time

    from rich.console import Console

    from vlmgloc.config import load_config, save_config
    from vlmgloc.data import Dataset
    from vlmgloc.semantic.build import build_semantic_map
    from vlmgloc.semantic.encoder import load_encoder

    console = Console()
    data = Dataset.open(dataset)
    folder = data.check_output(out if out is not None else data.root / "semantic_map", folder=True)
    config = load_config(preset or data.domain, config_file)
    if encoder_name.lower() == "hashing":
        config.encoder.model = "hashing"
    elif encoder_name.lower() not in ("minilm", "all-minilm-l6-v2"):
        config.encoder.adapter = str(Path(encoder_name).expanduser())
    started = time.perf_counter()
    encoder = load_encoder(config.encoder)
    semantic_map = build_semantic_map(data, config, encoder, progress=progress)
    semantic_map.save(folder)
    save_config(config, folder / "config.yaml")
    visibility = semantic_map.visibility
    camera = (
        "unknown"
        if visibility is None
        else f"{visibility.fov_deg:.1f} deg / {visibility.max_range_m:.1f} m ({visibility.fov_source})"
    )
    console.print(
        f"[green]semantic map saved[/] to {folder}: {semantic_map.n_cells} cells "
        f"({semantic_map.grid.n_xy} positions x {semantic_map.grid.heading_bins} headings), "
        f"{len(semantic_map.landmarks)} landmarks, {len(semantic_map.strings) - 1} distinct scene strings, "
        f"encoder {semantic_map.encoder_fingerprint} in {semantic_map.encoder_precision}, camera {camera} "
        f"({time.perf_counter() - started:.1f} s)"
    )
    if plot is not None:
        embedding, text = query_embedding(plot, data, config, encoder)
        path = plot_similarity(semantic_map, data.map, embedding, folder / "similarity.png", title=text or "(empty)")
        console.print(f"similarity plot: {path}")


def register(app: typer.Typer) -> None:
    app.command("build-map")(build_map)
