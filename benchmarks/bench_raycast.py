"""Raycasting speed: 1500 poses x 60 beams (the range model's and lidar simulation's workload).

Run: .venv/bin/python benchmarks/bench_raycast.py
Prints milliseconds per call (median of repeated calls, after JIT warm-up) on the real nav2 maps
and on a grocery-like aliased map, for a few beam counts and ranges.
"""

from __future__ import annotations

import statistics
import time
from pathlib import Path

import numba
import numpy as np

from vlmgloc.maps import OccupancyMap, load_map

MAPS = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "real" / "maps"


def aisle_map() -> OccupancyMap:
    """25 m x 13 m store with 8 parallel shelving gondolas at 0.05 m."""
    grid = np.zeros((260, 500), np.int8)
    grid[:3, :] = grid[-3:, :] = grid[:, :3] = grid[:, -3:] = 100
    for k in range(8):
        col = 60 + k * 50
        grid[40:220, col : col + 20] = 100
    return OccupancyMap.from_array(grid, 0.05)


def time_call(fn, repeats: int = 30) -> float:
    fn()
    samples = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        samples.append(time.perf_counter() - start)
    return statistics.median(samples) * 1000.0


def main() -> None:
    rng = np.random.default_rng(0)
    maps = {"aisles (synthetic 25x13 m)": aisle_map()}
    for name in ("depot", "warehouse", "tb3_sandbox"):
        if (MAPS / f"{name}.yaml").is_file():
            maps[name] = load_map(MAPS / f"{name}.yaml")
    print(f"numba threads: {numba.get_num_threads()}")
    print(f"{'map':28s} {'poses':>6s} {'beams':>6s} {'range m':>8s} {'ms/call':>9s} {'Mrays/s':>8s}")
    for name, occ in maps.items():
        poses = occ.sample_free(1500, rng)
        for beams, max_range in ((60, 10.0), (60, 30.0), (360, 30.0)):
            bearings = np.linspace(-np.pi, np.pi, beams, endpoint=False)
            ms = time_call(lambda: occ.raycast(poses, bearings, max_range))
            rays = len(poses) * beams
            print(f"{name:28s} {len(poses):6d} {beams:6d} {max_range:8.1f} {ms:9.2f} {rays / ms / 1000:8.1f}")


if __name__ == "__main__":
    main()
