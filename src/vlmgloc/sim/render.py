"""A picture of a simulated world: the map, objects coloured by class, waypoints and trajectories.

matplotlib is imported inside :func:`render_world` (the ``viz`` extra), never at module import.
"""

from __future__ import annotations

import json
import logging
from pathlib import Path
from typing import Any

import numpy as np

from vlmgloc.categories import Domain
from vlmgloc.data import Dataset
from vlmgloc.errors import DatasetError, MissingDependencyError
from vlmgloc.maps import OccupancyMap
from vlmgloc.sim.world import World, WorldObject

__all__ = ["render_world", "load_world_objects"]

log = logging.getLogger(__name__)


def load_world_objects(dataset: Dataset, name: str = "world.json") -> list[WorldObject]:
    """The ground-truth objects a simulated dataset keeps in ``sim/world.json``."""
    path = dataset.root / "sim" / name
    if not path.is_file():
        raise DatasetError("not a simulated dataset (no sim/world.json)", path=dataset.root)
    try:
        data = json.loads(path.read_text())
        return [WorldObject.from_json(o) for o in data["objects"]]
    except (json.JSONDecodeError, KeyError, TypeError) as error:
        raise DatasetError(f"cannot read the simulator's ground truth: {error}", path=path) from None


def _class_colours(classes: list[str]) -> dict[str, Any]:
    import matplotlib

    cmap = matplotlib.colormaps["tab20"]
    return {c: cmap(i % 20) for i, c in enumerate(classes)}


def render_world(
    dataset_or_world: Dataset | World | str | Path, path: str | Path, max_test: int = 20, dpi: int = 130
) -> Path:
    """Draw the occupancy map, every object (coloured by class, or by category for products), the
    mapping traversal and the test trajectories; save a PNG to ``path``."""
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        raise MissingDependencyError.for_extra("matplotlib", "viz") from None

    trajectories: list[tuple[str, np.ndarray]] = []
    graph: tuple[np.ndarray, list[tuple[int, int]]] | None = None
    if isinstance(dataset_or_world, World):
        world = dataset_or_world
        occ: OccupancyMap = world.occupancy()
        objects = world.objects
        domain = world.domain
        graph = (world.nodes, world.edges)
        title = f"simulated {domain} world"
    else:
        dataset = dataset_or_world if isinstance(dataset_or_world, Dataset) else Dataset.open(dataset_or_world)
        occ = dataset.map
        objects = load_world_objects(dataset)
        domain = dataset.domain
        title = f"{dataset.name} ({domain})"
        for seq in dataset.mapping_sequences() + dataset.test_sequences()[:max_test]:
            poses = np.array([f.gt for f in seq.frames() if f.gt is not None], dtype=np.float64).reshape(-1, 3)
            trajectories.append((seq.name, poses))

    fig, ax = plt.subplots(figsize=(11, 11 * occ.height / max(occ.width, 1) + 1.2))
    shade = np.full(occ.grid.shape, 0.75)
    shade[occ.free_mask] = 1.0
    shade[occ.occupied_mask] = 0.15
    x0, y0 = occ.origin[0], occ.origin[1]
    extent = (x0, x0 + occ.width * occ.resolution, y0, y0 + occ.height * occ.resolution)
    ax.imshow(shade, origin="lower", cmap="gray", vmin=0, vmax=1, extent=extent, interpolation="nearest")

    key = "category" if domain == Domain.GROCERY else None
    labels = [str(o.attributes.get(key, o.cls)) if key else o.cls for o in objects]
    classes = sorted(set(labels))
    colours = _class_colours(classes)
    xy = np.array([[o.x, o.y] for o in objects]).reshape(-1, 2)
    for cls in classes:
        mask = np.array([lab == cls for lab in labels])
        ax.scatter(
            xy[mask, 0],
            xy[mask, 1],
            s=9 if domain == Domain.GROCERY else 22,
            color=colours[cls],
            label=f"{cls} ({int(mask.sum())})",
            edgecolors="none",
            zorder=3,
        )
    if graph is not None:
        nodes, edges = graph
        for a, b in edges:
            ax.plot(nodes[[a, b], 0], nodes[[a, b], 1], color="tab:blue", lw=0.8, alpha=0.6, zorder=2)
        ax.scatter(nodes[:, 0], nodes[:, 1], s=8, color="tab:blue", zorder=2)
    for name, poses in trajectories:
        if len(poses) == 0:
            continue
        mapping = not name.startswith("test")
        ax.plot(
            poses[:, 0],
            poses[:, 1],
            lw=1.6 if mapping else 0.9,
            alpha=0.35 if mapping else 0.8,
            color="black" if mapping else None,
            zorder=4,
            label="mapping traversal" if mapping else None,
        )
        if not mapping:
            ax.scatter(poses[0, 0], poses[0, 1], s=14, marker="o", color="black", zorder=5)
    ax.set_xlim(extent[0], extent[1])
    ax.set_ylim(extent[2], extent[3])
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_title(
        title + f": {len(objects)} objects" + (f", {len(trajectories) - 1} test trajectories" if trajectories else "")
    )
    ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=7, frameon=False, ncol=1)
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=dpi)
    plt.close(fig)
    log.info("wrote %s", path)
    return path
