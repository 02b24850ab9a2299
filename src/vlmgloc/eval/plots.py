"""The paper's figures as PNG files (matplotlib, imported lazily; the ``viz`` extra).

* :func:`plot_proposals` — Figure 4: the query description beside the map, the semantic-similarity
  heatmap (max over headings), the top-10 inverse semantic proposals and the ground truth.
* :func:`plot_trajectories` — Figure 5: ground truth vs estimate, thin to thick as time goes on.
* :func:`plot_success_curves` — share of runs globally localized by each time since start, per method.
* :func:`evaluation_plots` — the three for one finished evaluation, as ``vlmgloc evaluate`` writes them.
"""

from __future__ import annotations

import textwrap
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, Protocol

import numpy as np
from numpy.typing import NDArray

from vlmgloc.errors import MissingDependencyError
from vlmgloc.maps.occupancy import OccupancyMap

if TYPE_CHECKING:
    from vlmgloc.data.dataset import Dataset

__all__ = [
    "evaluation_plots",
    "ProposalFrame",
    "TrajectoryPanel",
    "RetrievalMap",
    "max_over_headings",
    "plot_proposals",
    "plot_trajectories",
    "plot_success_curves",
]

_GT = "#1a9850"
_EST = "#f46d43"


class RetrievalMap(Protocol):
    """What Figure 4 needs from a semantic map."""

    @property
    def poses(self) -> NDArray[np.float64]: ...

    def scores(self, query: Any) -> NDArray[np.float32]: ...

    def top_k(self, query: Any, k: int) -> tuple[NDArray[np.int64], NDArray[np.float32]]: ...


@dataclass
class ProposalFrame:
    """One query of Figure 4: its description, its embedding and where the robot really was."""

    title: str
    text: str
    embedding: NDArray[np.float32]
    gt: NDArray[np.float64]


@dataclass
class TrajectoryPanel:
    """One panel of Figure 5 (``estimate`` rows NaN where there was no pose)."""

    title: str
    gt: NDArray[np.float64]
    estimate: NDArray[np.float64]
    label: str = "VLM-GLoc estimate"


def _pyplot() -> Any:
    try:
        import matplotlib
    except ImportError:
        raise MissingDependencyError.for_extra("matplotlib", "viz") from None
    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    return plt


def _draw_map(ax: Any, occupancy_map: OccupancyMap) -> None:
    """Occupied cells dark, free white, unknown grey; axes in metres (origin yaw ignored for drawing)."""
    image = np.full(occupancy_map.grid.shape, 0.85)
    image[occupancy_map.free_mask] = 1.0
    image[occupancy_map.occupied_mask] = 0.15
    ox, oy, _ = occupancy_map.origin
    w, h = occupancy_map.size_m
    ax.imshow(
        image, origin="lower", cmap="gray", vmin=0.0, vmax=1.0, extent=(ox, ox + w, oy, oy + h), interpolation="nearest"
    )
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")


def max_over_headings(
    poses: NDArray[np.float64], scores: NDArray[np.floating]
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Collapse per-(x, y, heading) scores to the best heading at each (x, y): ``(xy (P, 2), score (P,))``."""
    xy = np.round(np.asarray(poses)[:, :2], 6)
    unique, inverse = np.unique(xy, axis=0, return_inverse=True)
    best = np.full(len(unique), -np.inf)
    np.maximum.at(best, inverse.reshape(-1), np.asarray(scores, dtype=np.float64))
    return unique, best


def _cell_marker_size(ax: Any, xy: NDArray[np.float64]) -> float:
    """Scatter marker area (points^2) that makes square markers about one lattice spacing wide."""
    if len(xy) < 2:
        return 20.0
    d = np.abs(np.diff(np.unique(xy[:, 0])))
    spacing = float(np.min(d[d > 1e-6])) if np.any(d > 1e-6) else 0.5
    fig = ax.figure
    bbox = ax.get_window_extent().transformed(fig.dpi_scale_trans.inverted())
    x0, x1 = ax.get_xlim()
    points_per_m = bbox.width * 72.0 / max(x1 - x0, 1e-9)
    return float((spacing * points_per_m) ** 2)


def _arrows(ax: Any, poses: NDArray[np.float64], color: str, length: float, **kwargs: Any) -> None:
    ax.quiver(
        poses[:, 0],
        poses[:, 1],
        np.cos(poses[:, 2]),
        np.sin(poses[:, 2]),
        color=color,
        angles="xy",
        scale_units="xy",
        scale=1.0 / length,
        width=0.006,
        **kwargs,
    )


def plot_proposals(
    occupancy_map: OccupancyMap,
    semantic_map: RetrievalMap,
    frames: Sequence[ProposalFrame],
    path: str | Path,
    k: int = 10,
) -> Path:
    """Figure 4: per frame, the description (left) and the map with heatmap, top-k and ground truth (right)."""
    plt = _pyplot()
    path = Path(path)
    rows = max(1, len(frames))
    w, h = occupancy_map.size_m
    map_width = 6.0
    map_height = max(2.5, map_width * h / max(w, 1e-9))
    fig, axes = plt.subplots(
        rows,
        2,
        figsize=(map_width + 3.5, map_height * rows + 0.4),
        squeeze=False,
        gridspec_kw={"width_ratios": [3.5, map_width]},
    )
    poses = np.asarray(semantic_map.poses)
    for row, frame in zip(axes, frames):
        text_ax, map_ax = row
        text_ax.axis("off")
        wrapped = "\n".join(textwrap.wrap(frame.text or "(nothing visible)", width=44)[:34])
        text_ax.text(
            0.0,
            1.0,
            f"{frame.title}\n\n{wrapped}",
            va="top",
            ha="left",
            family="monospace",
            fontsize=7,
            transform=text_ax.transAxes,
        )
        _draw_map(map_ax, occupancy_map)
        scores = np.asarray(semantic_map.scores(frame.embedding), dtype=np.float64)
        xy, best = max_over_headings(poses, scores)
        low = float(np.percentile(best, 5)) if len(best) else 0.0  # contrast: most cells share a baseline score
        heat = map_ax.scatter(
            xy[:, 0],
            xy[:, 1],
            c=best,
            cmap="viridis",
            marker="s",
            s=_cell_marker_size(map_ax, xy),
            linewidths=0,
            alpha=0.85,
            vmin=low,
            vmax=max(float(best.max()), low + 1e-6),
        )
        idx, _ = semantic_map.top_k(frame.embedding, k)
        top = poses[np.asarray(idx, dtype=np.int64)]
        map_ax.scatter(
            top[:, 0], top[:, 1], color="orange", edgecolors="black", s=40, zorder=3, label=f"top-{k} proposals"
        )
        _arrows(map_ax, top, "orange", 0.8, zorder=3)
        gt = np.asarray(frame.gt, dtype=np.float64).reshape(1, 3)
        map_ax.scatter(
            gt[:, 0], gt[:, 1], color=_GT, marker="*", edgecolors="black", s=180, zorder=4, label="ground truth"
        )
        _arrows(map_ax, gt, _GT, 1.2, zorder=4)
        fig.colorbar(heat, ax=map_ax, fraction=0.03, pad=0.01, label="cosine (max over headings)")
        map_ax.legend(loc="upper right", fontsize=7)
    for row in axes[len(frames) :]:
        for ax in row:
            ax.axis("off")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def _thickening_line(ax: Any, xy: NDArray[np.float64], color: str, label: str, widths: tuple[float, float]) -> None:
    from matplotlib.collections import LineCollection

    finite = np.all(np.isfinite(xy), axis=1)
    segments, lw = [], []
    n = len(xy)
    for i in range(n - 1):
        if finite[i] and finite[i + 1]:
            segments.append(xy[i : i + 2])
            lw.append(widths[0] + (widths[1] - widths[0]) * i / max(n - 2, 1))
    if segments:
        ax.add_collection(LineCollection(segments, colors=color, linewidths=lw, label=label, capstyle="round"))


def plot_trajectories(
    occupancy_map: OccupancyMap, panels: Sequence[TrajectoryPanel], path: str | Path, columns: int = 2
) -> Path:
    """Figure 5: ground truth and estimate per panel, lines thickening with time."""
    plt = _pyplot()
    path = Path(path)
    n = max(1, len(panels))
    cols = min(columns, n)
    rows = int(np.ceil(n / cols))
    w, h = occupancy_map.size_m
    pw = 5.5
    ph = max(2.5, pw * h / max(w, 1e-9))
    fig, axes = plt.subplots(rows, cols, figsize=(pw * cols, ph * rows + 0.3), squeeze=False)
    for ax, panel in zip(axes.ravel(), panels):
        _draw_map(ax, occupancy_map)
        _thickening_line(ax, np.asarray(panel.gt)[:, :2], _GT, "ground truth", (0.6, 3.0))
        _thickening_line(ax, np.asarray(panel.estimate)[:, :2], _EST, panel.label, (0.4, 2.2))
        start = np.asarray(panel.gt)[0]
        ax.scatter([start[0]], [start[1]], color=_GT, marker="o", s=30, zorder=3)
        ax.set_title(panel.title, fontsize=9)
        ax.legend(loc="upper right", fontsize=7)
    for ax in axes.ravel()[len(panels) :]:
        ax.axis("off")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def plot_success_curves(
    curves: dict[str, tuple[NDArray[np.float64], NDArray[np.float64]]], path: str | Path, title: str = ""
) -> Path:
    """Share of runs globally localized (first convergence inside the cutoff) by time since start."""
    plt = _pyplot()
    path = Path(path)
    fig, ax = plt.subplots(figsize=(6.0, 3.8))
    for label, (grid, share) in curves.items():
        ax.step(grid, 100.0 * share, where="post", label=label, linewidth=1.8)
    ax.set_xlabel("time since start (s)")
    ax.set_ylabel("runs localized (%)")
    ax.set_ylim(-2, 102)
    ax.grid(alpha=0.3)
    ax.legend(loc="lower right")
    if title:
        ax.set_title(title)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def evaluation_plots(
    dataset: Dataset,
    out_dir: Path,
    records: list[dict[str, Any]],
    methods: list[str],
    sequences: list[str],
    seeds: list[int],
    map_folder: str | None,
    observations: dict[str, str],
) -> dict[str, Path]:
    """The evaluation's figures under ``OUT/plots``: success vs time, trajectories (Figure 5), proposals (Figure 4)."""
    from vlmgloc.data.tum import read_tum
    from vlmgloc.eval.ablations import BASELINE
    from vlmgloc.eval.metrics import TrajectoryMetrics, success_curve
    from vlmgloc.eval.observation_cache import ObservationTable
    from vlmgloc.eval.preparation import estimate_path, ground_truth
    from vlmgloc.eval.report import METHOD_LABELS, select_runs

    plots: dict[str, Path] = {}
    plot_dir = out_dir / "plots"
    baseline = [r for r in records if r["variant"] == BASELINE]
    horizon = max((TrajectoryMetrics.from_dict(r["metrics"]).duration_s for r in baseline), default=1.0)
    curves = {}
    for method in methods:
        ttc = [
            TrajectoryMetrics.from_dict(r["metrics"]).time_to_converge_s for r in select_runs(records, BASELINE, method)
        ]
        curves[METHOD_LABELS.get(method, method)] = success_curve(ttc, horizon)
    plots["Global localization success vs time since start"] = plot_success_curves(
        curves, plot_dir / "success_vs_time.png", title=f"{dataset.name} ({dataset.domain})"
    )

    shown = "vlmgloc" if "vlmgloc" in methods else methods[0]
    panels = []
    for sequence in sequences[:4]:
        frames = dataset.sequence(sequence).load()
        t, gt = ground_truth(frames, sequence, str(dataset.root))
        est_file = estimate_path(out_dir, shown, BASELINE, sequence, seeds[0])
        if not est_file.is_file():
            continue
        estimate = np.full_like(gt, np.nan)
        if est_file.stat().st_size:
            traj = read_tum(est_file)
            index = np.searchsorted(t, traj.t)
            ok = (index < len(t)) & (np.abs(t[np.minimum(index, len(t) - 1)] - traj.t) < 1e-6)
            estimate[index[ok]] = traj.poses[ok]
        panels.append(
            TrajectoryPanel(
                f"{sequence}, seed {seeds[0]}", gt, estimate, label=f"{METHOD_LABELS.get(shown, shown)} estimate"
            )
        )
    if panels:
        plots["Trajectories: ground truth vs estimate (Figure 5)"] = plot_trajectories(
            dataset.map, panels, plot_dir / "trajectories.png"
        )

    if map_folder is not None and sequences:
        from vlmgloc.semantic.semantic_map import SemanticMap

        semantic_map = SemanticMap.load(map_folder)
        sequence = sequences[0]
        table = ObservationTable.load(observations[sequence])
        frames = dataset.sequence(sequence).load()
        usable = np.flatnonzero(table.has_embedding & np.any(table.embeddings != 0, axis=1))
        if len(usable):
            # The most detailed description in each third of the sequence: what the figure is about.
            picks = [
                int(max(part, key=lambda i: len(table.texts[i])))
                for part in np.array_split(usable, min(3, len(usable)))
                if len(part)
            ]
            chosen = [
                ProposalFrame(
                    f"{sequence} frame {i} (t = {frames[i].t:.1f} s)",
                    table.texts[i],
                    table.embeddings[i],
                    np.asarray(frames[i].gt, dtype=np.float64),
                )
                for i in picks
            ]
            plots["Top-10 inverse semantic proposals (Figure 4)"] = plot_proposals(
                dataset.map, semantic_map, chosen, plot_dir / "proposals.png"
            )
    return plots
