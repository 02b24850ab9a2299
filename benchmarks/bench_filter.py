"""Cached particle-filter step rate (Appendix B's "cached PF Hz"), and how it scales.

"Cached" means the semantic observations (query embeddings) are precomputed, as in the paper's
table: a step is odometry motion + (every 5th frame) the semantic update + the range update +
resampling when ESS is low + the DBSCAN dominant-mode estimate. Scans arrive as prepared beam
subsets (``PreparedScan``), which the pipeline makes once per frame.

World: a 40 m x 30 m floor at 0.05 m/cell with random boxes, a real ``SemanticMap`` over it (0.5 m
grid, 24 heading bins, one distinct string per 2 m x 2 m block and 45-degree sector: ~2,400
strings), a 600-frame drive with 360-beam scans and noisy query embeddings.

Run:  .venv/bin/python benchmarks/bench_filter.py [--quick]
Timing is single-threaded (numba kernels are serial, BLAS pinned to one thread) and measured as CPU
time of the process, the best of several repeats; on an idle machine it equals wall time.
"""

from __future__ import annotations

import argparse
import os
import platform
import time

os.environ.setdefault("NUMBA_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # a threaded BLAS matvec is slower for one query
os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np  # noqa: E402

from vlmgloc.config import preset  # noqa: E402
from vlmgloc.filter.estimate import estimate_from_particles  # noqa: E402
from vlmgloc.filter.motion import sample_motion_model_odometry  # noqa: E402
from vlmgloc.filter.range_model import PreparedScan  # noqa: E402
from vlmgloc.filter.types import SemanticObservation  # noqa: E402
from vlmgloc.filter.vlm_gloc import make_localizer  # noqa: E402
from vlmgloc.geometry import se2_compose, se2_relative  # noqa: E402
from vlmgloc.maps import OccupancyMap  # noqa: E402
from vlmgloc.semantic.pose_grid import PoseGrid  # noqa: E402
from vlmgloc.semantic.semantic_map import SemanticMap  # noqa: E402

RES = 0.05
W, H = 40.0, 30.0


def build_world(rng: np.random.Generator) -> tuple[OccupancyMap, SemanticMap]:
    grid = np.zeros((int(H / RES), int(W / RES)), dtype=np.int8)
    grid[:4, :] = grid[-4:, :] = 100
    grid[:, :4] = grid[:, -4:] = 100
    for _ in range(40):  # boxes inside, a clear 3 m lane around the edge for the drive
        x, y = rng.uniform(4, W - 7), rng.uniform(4, H - 7)
        w, h = rng.uniform(0.4, 3.0), rng.uniform(0.4, 3.0)
        grid[int(y / RES) : int((y + h) / RES), int(x / RES) : int((x + w) / RES)] = 100
    occupancy = OccupancyMap.from_array(grid, RES)
    pose_grid = PoseGrid.over_free_space(occupancy, 0.5, 24, clearance_m=0.2)
    poses = pose_grid.poses()
    block = (np.floor(poses[:, 0] / 2.0) * 100 + np.floor(poses[:, 1] / 2.0)) * 8 + np.floor(
        np.mod(poses[:, 2], 2 * np.pi) / (np.pi / 4)
    )
    keys, index = np.unique(block, return_inverse=True)
    emb = rng.normal(size=(len(keys) + 1, 384)).astype(np.float32)
    emb[0] = 0.0
    strings = [""] + [f"scene {k}" for k in range(len(keys))]
    smap = SemanticMap(
        grid=pose_grid,
        string_index=index + 1,
        strings=strings,
        string_embeddings=emb,
        class_names=[f"c{i}" for i in range(20)],
        class_vectors=rng.integers(0, 3, size=(len(poses), 20, 3)).astype(np.float32),
        map_hash=occupancy.content_hash,
    )
    return occupancy, smap


def build_drive(occupancy: OccupancyMap, smap: SemanticMap, rng: np.random.Generator, frames: int, max_beams: int):
    corners = [(2.0, 2.0), (W - 2.0, 2.0), (W - 2.0, H - 2.0), (2.0, H - 2.0), (2.0, 2.0)]
    gt = []
    for a, b in zip(corners[:-1], corners[1:]):
        a, b = np.array(a), np.array(b)
        n = int(np.hypot(*(b - a)) / 0.1)
        heading = np.arctan2(*(b - a)[::-1])
        gt += [(a[0] + (b - a)[0] * k / n, a[1] + (b - a)[1] * k / n, heading) for k in range(n)]
    gt = np.array(gt[:frames])
    odom = [np.zeros(3)]
    for a, b in zip(gt[:-1], gt[1:]):
        odom.append(se2_compose(odom[-1], se2_relative(a, b) + rng.normal(0, [0.005, 0.002, 0.003])))
    angles = np.linspace(-np.pi, np.pi, 360, endpoint=False)
    ranges = occupancy.raycast(gt, angles, 12.0) + rng.normal(0, 0.02, (len(gt), 360))
    ranges[ranges >= 12.0 - 1e-6] = np.nan
    scans = [PreparedScan.from_arrays(r, angles, 12.0, max_beams=max_beams) for r in ranges]
    truth = smap.embedding_at(gt)
    observations = []
    for i in range(len(gt)):
        if i % 5:
            observations.append(None)
            continue
        q = truth[i] + rng.normal(0, 0.02, 384).astype(np.float32)
        q /= np.linalg.norm(q)
        observations.append(
            SemanticObservation(q, smap.class_vectors_at(gt[i : i + 1])[0].astype(np.float64), "", float(i))
        )
    return np.array(odom), scans, observations, gt


def clock() -> float:
    """CPU seconds of this process: on a shared machine, other jobs do not inflate it (one thread)."""
    return time.process_time()


def time_run(localizer, odom, scans, observations, start: int, stop: int) -> float:
    """CPU seconds per step over frames [start, stop) (frames before ``start`` run untimed)."""
    for i in range(start):
        localizer.step(odom[i], scans[i], observations[i])
    t0 = clock()
    for i in range(start, stop):
        localizer.step(odom[i], scans[i], observations[i])
    return (clock() - t0) / (stop - start)


def best_of(repeats: int, fn) -> float:
    return min(fn() for _ in range(repeats))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--quick", action="store_true", help="fewer repeats and sizes")
    args = parser.parse_args()
    repeats = 2 if args.quick else 3
    rng = np.random.default_rng(0)
    occupancy, smap = build_world(rng)
    frames = 600
    odom, scans, observations, gt = build_drive(occupancy, smap, np.random.default_rng(1), frames, 60)
    print(
        f"machine: {platform.processor() or platform.machine()}, python {platform.python_version()}, "
        f"numba threads {os.environ.get('NUMBA_NUM_THREADS')}"
    )
    print(
        f"world {W:.0f} x {H:.0f} m @ {RES} m, semantic map {smap.n_cells} cells / {len(smap.strings)} strings, "
        f"drive {len(gt)} frames, 60 of 360 beams, semantics every 5th frame\n"
    )

    print("cached filter step, whole sequence from a uniform start (KLD 200..1500 particles)")
    print(f"{'method':<22}{'Hz (all frames)':>16}{'Hz (converged, last 300)':>26}{'particles at end':>18}")
    for method, name in (("vlmgloc", "grocery"), ("vlmgloc", "lab"), ("amcl", "grocery"), ("fcs", "grocery")):
        cfg = preset(name)

        def whole() -> float:
            loc = make_localizer(method, occupancy, smap, cfg, np.random.default_rng(0))
            return time_run(loc, odom, scans, observations, 0, len(gt))

        def steady() -> float:
            loc = make_localizer(method, occupancy, smap, cfg, np.random.default_rng(0))
            return time_run(loc, odom, scans, observations, len(gt) - 300, len(gt))

        whole()  # compile / load numba caches
        all_s, steady_s = best_of(repeats, whole), best_of(repeats, steady)
        loc = make_localizer(method, occupancy, smap, cfg, np.random.default_rng(0))
        time_run(loc, odom, scans, observations, 0, len(gt))
        print(f"{method + ' (' + name + ')':<22}{1 / all_s:>16.0f}{1 / steady_s:>26.0f}{len(loc.particles):>18}")

    print("\nstep time vs particle count (fixed N, vlmgloc grocery, 60 beams; mean over frames 100..300)")
    print(f"{'particles':>10}{'ms/step':>10}{'Hz':>10}{'motion ms':>11}{'range ms':>10}{'estimate ms':>13}")
    sizes = (200, 1500, 10000, 50000) if args.quick else (200, 500, 1500, 5000, 10000, 20000, 50000)
    for n in sizes:
        cfg = preset("grocery", particles={"max_particles": n, "min_particles": n, "initial_particles": n})
        per_step = best_of(
            repeats,
            lambda: time_run(
                make_localizer("vlmgloc", occupancy, smap, cfg, np.random.default_rng(0)),
                odom,
                scans,
                observations,
                100,
                300,
            ),
        )
        loc = make_localizer("vlmgloc", occupancy, smap, cfg, np.random.default_rng(0))
        time_run(loc, odom, scans, observations, 0, 150)
        poses, weights = loc.particles.poses, loc.particles.weights()
        k = 20
        t0 = clock()
        for _ in range(k):
            sample_motion_model_odometry(poses, odom[150], odom[151], cfg.motion, np.random.default_rng(0))
        motion = (clock() - t0) / k
        t0 = clock()
        for _ in range(k):
            loc.field.evaluate(poses, scans[150])
        rng_s = (clock() - t0) / k
        t0 = clock()
        for _ in range(k):
            estimate_from_particles(poses, weights, cfg.estimate)
        est = (clock() - t0) / k
        print(
            f"{n:>10}{per_step * 1e3:>10.3f}{1 / per_step:>10.0f}{motion * 1e3:>11.3f}{rng_s * 1e3:>10.3f}{est * 1e3:>13.3f}"
        )

    print("\nstep time vs beams (fixed 1500 particles, vlmgloc grocery; mean over frames 100..300)")
    print(f"{'beams':>10}{'ms/step':>10}{'Hz':>10}{'range ms':>10}")
    cfg = preset("grocery", particles={"max_particles": 1500, "min_particles": 1500})
    for beams in (15, 60, 240) if args.quick else (15, 30, 60, 120, 240, 360):
        odom_b, scans_b, obs_b, _ = build_drive(occupancy, smap, np.random.default_rng(1), frames, beams)
        per_step = best_of(
            repeats,
            lambda: time_run(
                make_localizer("vlmgloc", occupancy, smap, cfg, np.random.default_rng(0)),
                odom_b,
                scans_b,
                obs_b,
                100,
                300,
            ),
        )
        loc = make_localizer("vlmgloc", occupancy, smap, cfg, np.random.default_rng(0))
        time_run(loc, odom_b, scans_b, obs_b, 0, 150)
        k = 20
        t0 = clock()
        for _ in range(k):
            loc.field.evaluate(loc.particles.poses, scans_b[150])
        print(
            f"{scans_b[150].n_beams:>10}{per_step * 1e3:>10.3f}{1 / per_step:>10.0f}{(clock() - t0) / k * 1e3:>10.3f}"
        )


if __name__ == "__main__":
    main()
