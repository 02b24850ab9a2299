"""The figures render to real PNG files from small hand-made inputs."""

from __future__ import annotations

import numpy as np
import pytest
from PIL import Image

from vlmgloc.eval.metrics import success_curve
from vlmgloc.eval.plots import (
    ProposalFrame,
    TrajectoryPanel,
    max_over_headings,
    plot_proposals,
    plot_success_curves,
    plot_trajectories,
)
from vlmgloc.maps.occupancy import OccupancyMap

pytest.importorskip("matplotlib")


def box_map() -> OccupancyMap:
    grid = np.zeros((100, 160), dtype=np.int8)
    grid[0, :] = grid[-1, :] = 100
    grid[:, 0] = grid[:, -1] = 100
    grid[30:70, 70:90] = 100
    return OccupancyMap.from_array(grid, 0.05, (-1.0, -0.5, 0.0))


class LineMap:
    """Pose cells on a lattice with 4 headings; a query's score peaks at its own x."""

    def __init__(self) -> None:
        xs, ys, th = np.meshgrid(np.arange(0.0, 6.5, 0.5), np.arange(0.0, 4.5, 0.5), np.arange(4) * np.pi / 2)
        self.poses = np.column_stack([xs.ravel(), ys.ravel(), th.ravel()])

    def scores(self, query: np.ndarray) -> np.ndarray:
        return np.cos(self.poses[:, 2]) * np.exp(-((self.poses[:, 0] - query[0]) ** 2)).astype(np.float32)

    def top_k(self, query: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
        s = self.scores(query)
        idx = np.argsort(-s, kind="stable")[:k]
        return idx, s[idx]


def is_png(path) -> tuple[int, int]:
    with Image.open(path) as image:
        assert image.format == "PNG"
        return image.size


def test_max_over_headings_keeps_the_best_heading() -> None:
    poses = np.array([[0, 0, 0], [0, 0, 1], [1, 0, 0], [1, 0, 2.0]])
    xy, best = max_over_headings(poses, np.array([0.1, 0.7, -0.2, -0.5]))
    assert xy.tolist() == [[0, 0], [1, 0]] and best.tolist() == [0.7, -0.2]


def test_figure4_proposals(tmp_path) -> None:
    frames = [
        ProposalFrame(
            "frame 3",
            "[Static] light-brown wooden door with glass panel; " * 4,
            np.array([2.0, 0, 0], dtype=np.float32),
            np.array([2.0, 1.0, 0.3]),
        ),
        ProposalFrame("frame 9", "", np.array([5.0, 0, 0], dtype=np.float32), np.array([5.0, 3.0, -1.0])),
    ]
    w, h = is_png(plot_proposals(box_map(), LineMap(), frames, tmp_path / "fig4.png"))
    assert w > 600 and h > 300


def test_figure5_trajectories_and_success_curves(tmp_path) -> None:
    t = np.linspace(0, 6, 50)
    gt = np.column_stack([t, 1.5 + np.sin(t), np.zeros_like(t)])
    est = gt + 0.1
    est[:10] = np.nan
    panels = [TrajectoryPanel(f"test_{i}", gt, est) for i in range(3)]
    is_png(plot_trajectories(box_map(), panels, tmp_path / "fig5.png"))
    curves = {"VLM-GLoc": success_curve([1.0, 2.0, None], 10.0), "AMCL": success_curve([None, None], 10.0)}
    is_png(plot_success_curves(curves, tmp_path / "curves.png", title="toy"))
