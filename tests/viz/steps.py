"""A small occupancy map (walls, an unknown patch) and synthetic StepRecords for the live-view and recording tests."""

from __future__ import annotations

import numpy as np

from vlmgloc.maps import OccupancyMap
from vlmgloc.steps import StepRecord

JPEG = bytes.fromhex("ffd8ffe000104a46494600010100000100010000ffd9")  # a tiny JPEG byte string (header + EOI)


def small_map() -> OccupancyMap:
    grid = np.zeros((30, 40), dtype=np.int8)
    grid[0, :] = grid[-1, :] = grid[:, 0] = grid[:, -1] = 100
    grid[10:15, 20:25] = -1
    return OccupancyMap.from_array(grid, 0.1, (-1.0, 0.5, 0.0))


def record(i: int, t: float, text: str | None = "red fire extinguisher; office chair") -> StepRecord:
    rng = np.random.default_rng(i)
    particles = rng.normal([1.5, 1.5, 0.3], [0.2, 0.1, 0.05], size=(200, 3))
    return StepRecord(
        index=i,
        t=t,
        pose=np.array([1.5, 1.5, 0.3]),
        covariance=np.diag([0.04, 0.01, 0.0025]),
        converged=True,
        spread_m=0.2,
        particles=particles,
        weights=np.full(200, 1 / 200),
        scan_points=np.array([[1.0, 0.0], [0.0, 2.0]]),
        gt=np.array([1.6, 1.4, 0.25]),
        scene_text=text,
        vlm_latency_s=1.25,
        image=JPEG,
        image_format="jpeg",
    )
