"""What watching costs: Foxglove publishing per step, particle recording per step, replay per frame.

World: a 40 m x 30 m map at 0.05 m/cell (800 x 600 cells, the grid sent every 50 steps), 120
landmarks, 1,500 or 5,000 particles, 360-beam scans, a scene text every 5th step. The publisher
runs with a live server (no client connected) and an MCAP recording, as ``localize --foxglove
--record`` does. Times are CPU seconds of this process (best of 3); on an idle machine they equal wall
time.

Run:  .venv/bin/python benchmarks/bench_viz.py [--quick]
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np

from vlmgloc.maps import OccupancyMap
from vlmgloc.semantic.landmarks import Landmark
from vlmgloc.steps import StepRecord


def world(rng: np.random.Generator) -> tuple[OccupancyMap, list[Landmark]]:
    grid = np.zeros((600, 800), dtype=np.int8)
    grid[0, :] = grid[-1, :] = grid[:, 0] = grid[:, -1] = 100
    for _ in range(60):
        r, c = rng.integers(20, 560), rng.integers(20, 760)
        grid[r : r + 30, c : c + 30] = 100
    landmarks = [
        Landmark(i, float(rng.uniform(1, 39)), float(rng.uniform(1, 29)), f"object {i}", "S", None, 3)
        for i in range(120)
    ]
    return OccupancyMap.from_array(grid, 0.05, (0.0, 0.0, 0.0)), landmarks


def records(n: int, particles: int, rng: np.random.Generator) -> list[StepRecord]:
    angles = np.linspace(-np.pi, np.pi, 360, endpoint=False)
    scan = np.column_stack([5 * np.cos(angles), 5 * np.sin(angles)])
    out = []
    for i in range(n):
        cloud = rng.normal([20, 15, 0], [3, 2, 0.5], size=(particles, 3))
        out.append(
            StepRecord(
                i,
                0.1 * i,
                pose=np.array([20.0, 15.0, 0.0]),
                covariance=np.diag([0.1, 0.05, 0.01]),
                particles=cloud,
                weights=np.full(particles, 1 / particles),
                scan_points=scan,
                gt=np.array([20.1, 15.0, 0.0]),
                scene_text="a red chair; a desk" if i % 5 == 0 else None,
            )
        )
    return out


def cpu(fn) -> float:
    best = np.inf
    for _ in range(3):
        started = time.process_time()
        fn()
        best = min(best, time.process_time() - started)
    return best


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--quick", action="store_true", help="fewer steps")
    args = parser.parse_args()
    from vlmgloc.viz.foxglove_live import FoxglovePublisher
    from vlmgloc.viz.particle_run import ParticleRecorder
    from vlmgloc.viz.replay import render_replay, replay_inputs

    rng = np.random.default_rng(0)
    occupancy_map, landmarks = world(rng)
    steps = 50 if args.quick else 200
    with tempfile.TemporaryDirectory() as tmp:
        for particles in (1500, 5000):
            recs = records(steps, particles, rng)

            def publish() -> None:
                with FoxglovePublisher(occupancy_map, landmarks, port=0, record=Path(tmp) / "b.mcap") as view:
                    for r in recs:
                        view.on_step(r)

            def record() -> None:
                recorder = ParticleRecorder(Path(tmp) / "b.npz", cap=1000)
                for r in recs:
                    recorder.on_step(r)
                recorder.close()

            print(
                f"{particles} particles: Foxglove publish + MCAP {1e3 * cpu(publish) / steps:.2f} ms/step, "
                f"particle recording (cap 1000) {1e3 * cpu(record) / steps:.2f} ms/step"
            )
        recs = records(40, 1500, rng)
        recorder = ParticleRecorder(None, cap=1000)
        for r in recs:
            recorder.on_step(r)
        t = np.array([r.t for r in recs])
        gt = np.array([r.gt for r in recs])
        inputs = replay_inputs(occupancy_map, t, gt, t, gt, [r.scene_text for r in recs], recorder.run())
        seconds = cpu(lambda: render_replay(inputs, Path(tmp) / "b.gif", width_px=720))
        print(f"replay GIF at 720 px: {1e3 * seconds / len(recs):.0f} ms/frame ({len(recs)} frames)")


if __name__ == "__main__":
    main()
