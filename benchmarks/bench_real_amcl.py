"""AMCL global localization on the four real Radish CARMEN logs (Intel, Freiburg 079, CSAIL, ACES).

For each log: import it (``vlmgloc.data.carmen.import_carmen``: the map built from the corrected
scans, drifting odometry synthesized from the corrected poses, test chunks at random start times),
then run AMCL from a uniform start on every chunk with several seeds, with recovery (Augmented MCL
injection) off and on, and with two beam combinations: ROS amcl's ``1 + sum p^3`` and the plain
product of beam likelihoods. The paper's metrics (``vlmgloc.eval.metrics``) are printed as a markdown
table, with the wall time; ``--figures`` also renders each built map beside the log's reference map.

    .venv/bin/python benchmarks/bench_real_amcl.py --figures docs/img
"""

from __future__ import annotations

import argparse
import json
import os
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

LOGS = {"intel": 1, "freiburg-079": 4, "csail": 1, "aces": 1}
"""Log name -> keep every Nth scan (Freiburg's 0.22 s scan period is thinned to about 0.9 s)."""

VARIANTS = {
    "amcl": {"amcl": {"aggregation": "cubed_sum"}, "recovery": {"enabled": False}},
    "amcl + recovery": {"amcl": {"aggregation": "cubed_sum"}, "recovery": {"enabled": True}},
    "amcl-product": {"amcl": {"aggregation": "product"}, "recovery": {"enabled": False}},
    "amcl-product + recovery": {"amcl": {"aggregation": "product"}, "recovery": {"enabled": True}},
}

_WORKER: dict = {}


def _init_worker(dataset_roots: dict[str, str]) -> None:
    os.environ.setdefault("NUMBA_NUM_THREADS", "1")
    from vlmgloc.data import Dataset

    for name, root in dataset_roots.items():
        dataset = Dataset.open(root)
        _WORKER[name] = (dataset.map, {s.name: s.load() for s in dataset.test_sequences()})


def _run(task: tuple[str, str, str, int, dict]) -> tuple[str, str, str, int, dict, float]:
    from vlmgloc.config import preset
    from vlmgloc.eval.metrics import trajectory_metrics
    from vlmgloc.live import LiveLocalizer, LiveParams
    from vlmgloc.pipeline import replay_frames

    log, variant, sequence, seed, overrides = task
    occupancy, sequences = _WORKER[log]
    frames = sequences[sequence]
    config = preset("lab", **overrides)
    started = time.perf_counter()
    live = LiveLocalizer(occupancy, None, config, params=LiveParams(method="amcl"), seed=seed)
    estimates = replay_frames(live, frames).estimates  # the live core's loop: nav2's update_min_d / _a gate
    elapsed = time.perf_counter() - started
    gt = np.array([f.gt for f in frames], dtype=np.float64)
    t = np.array([f.t for f in frames], dtype=np.float64)
    return log, variant, sequence, seed, trajectory_metrics(estimates, gt, t).to_dict(), elapsed


def render_map_figure(dataset_root: Path, reference_png: Path, out_png: Path, title: str) -> None:
    """The built map (free white, occupied black, unknown grey) beside the log's reference map."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from PIL import Image

    from vlmgloc.data import Dataset

    occupancy = Dataset.open(dataset_root).map
    # Pool blocks of cells to about 450 pixels so one-cell walls survive the downsampling: a block is
    # occupied if any cell in it is, else free if any is, else unknown.
    block = max(1, int(np.ceil(max(occupancy.grid.shape) / 450)))
    h, w = (np.array(occupancy.grid.shape) + block - 1) // block * block
    occupied = np.zeros((h, w), bool)
    free = np.zeros((h, w), bool)
    occupied[: occupancy.height, : occupancy.width] = occupancy.occupied_mask
    free[: occupancy.height, : occupancy.width] = occupancy.free_mask
    occupied = occupied.reshape(h // block, block, w // block, block).any(axis=(1, 3))
    free = free.reshape(h // block, block, w // block, block).any(axis=(1, 3))
    shade = np.full(occupied.shape, 0.75)
    shade[free] = 1.0
    shade[occupied] = 0.0
    width, height = w * occupancy.resolution, h * occupancy.resolution
    fig, axes = plt.subplots(1, 2, figsize=(10, 4.6))
    x0, y0 = occupancy.origin[0], occupancy.origin[1]
    axes[0].imshow(
        np.flipud(shade), cmap="gray", vmin=0, vmax=1, extent=(x0, x0 + width, y0, y0 + height), interpolation="nearest"
    )
    axes[0].set_title(f"{title}: built here ({occupancy.resolution} m cells)")
    axes[0].set_xlabel("x (m)")
    axes[0].set_ylabel("y (m)")
    axes[1].imshow(Image.open(reference_png))
    axes[1].set_title("reference map shipped with the log")
    axes[1].axis("off")
    fig.tight_layout()
    out_png.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out_png, dpi=80)
    plt.close(fig)


def _fmt_pair(pair: list[float] | None) -> str:
    return "-" if pair is None else f"{pair[0]:.2f} / {pair[1]:.2f}"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--logs", type=Path, default=Path(__file__).resolve().parents[2] / "shared/data/real/carmen")
    parser.add_argument("--work", type=Path, default=Path("/tmp/vlmgloc-bench-real"))
    parser.add_argument("--chunks", type=int, default=20)
    parser.add_argument("--seeds", type=int, default=5)
    parser.add_argument("--chunk-length-s", type=float, default=120.0)
    parser.add_argument("--jobs", type=int, default=2)
    parser.add_argument("--only", nargs="*", default=list(LOGS), help="log names to run")
    parser.add_argument(
        "--field",
        choices=["auto", "surface", "obstacle"],
        default="auto",
        help="range_model.field of every variant (auto: the preset's)",
    )
    parser.add_argument("--variants", nargs="*", default=list(VARIANTS), help="variants to run")
    parser.add_argument("--figures", type=Path, default=None, help="write real-<log>.png map figures here")
    parser.add_argument("--no-runs", action="store_true", help="only import the logs (and draw the figures)")
    args = parser.parse_args()

    from vlmgloc.config import deep_merge
    from vlmgloc.data.carmen import import_carmen
    from vlmgloc.eval.metrics import TrajectoryMetrics, aggregate

    started = time.perf_counter()
    roots: dict[str, str] = {}
    for log in args.only:
        path = args.logs / f"{log}-corrected.log.gz"
        root = args.work / log
        t0 = time.perf_counter()
        summary = import_carmen(
            path, root, every=LOGS[log], seed=0, n_chunks=args.chunks, chunk_length_s=args.chunk_length_s
        )
        frames = [c[3] for c in summary.chunks]
        print(
            f"{log}: imported in {time.perf_counter() - t0:.1f} s; map {summary.map.width}x{summary.map.height}, "
            f"clock {summary.log.report.clock}, chunks of {min(frames)}-{max(frames)} frames"
        )
        roots[log] = str(root)
        if args.figures is not None:
            render_map_figure(root, args.logs / f"{log}-corrected.png", args.figures / f"real-{log}.png", log)
    import_s = time.perf_counter() - started
    if args.no_runs:
        return

    field = {"range_model": {"field": args.field}}
    tasks = [
        (log, variant, f"chunk_{c:02d}", seed, deep_merge(VARIANTS[variant], field))
        for log in args.only
        for variant in args.variants
        for c in range(args.chunks)
        for seed in range(args.seeds)
    ]
    results: dict[tuple[str, str], list[TrajectoryMetrics]] = {}
    step_time: dict[tuple[str, str], float] = {}
    t0 = time.perf_counter()
    with ProcessPoolExecutor(max_workers=args.jobs, initializer=_init_worker, initargs=(roots,)) as pool:
        for log, variant, _, _, metrics, elapsed in pool.map(_run, tasks, chunksize=8):
            results.setdefault((log, variant), []).append(TrajectoryMetrics.from_dict(metrics))
            step_time[(log, variant)] = step_time.get((log, variant), 0.0) + elapsed
    run_s = time.perf_counter() - t0

    rows = []
    print(
        "\n| log | method | runs | global success | G-error (m / rad) | W-ATE (m / rad) | tracking success "
        "| T-ATE (m / rad) | time to converge (s) | CPU s / run |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|")
    for (log, variant), runs in results.items():
        s = aggregate(runs)
        ttc = "-" if s.time_to_converge_s is None else f"{s.time_to_converge_s:.1f}"
        per_run = step_time[(log, variant)] / len(runs)
        print(
            f"| {log} | {variant} | {s.runs} | {100 * s.global_success:.0f} % | {_fmt_pair(s.g_error)} | "
            f"{_fmt_pair(s.w_ate)} | {100 * s.tracking_success:.0f} % | {_fmt_pair(s.t_ate)} | {ttc} | {per_run:.2f} |"
        )
        rows.append({"log": log, "method": variant, **s.to_dict(), "cpu_s_per_run": per_run})
    total = time.perf_counter() - started
    print(
        f"\nrange_model.field {args.field}; {len(tasks)} runs on {args.jobs} worker(s): import {import_s:.0f} s, runs {run_s:.0f} s, total {total:.0f} s"
    )
    args.work.mkdir(parents=True, exist_ok=True)
    (args.work / "results.json").write_text(
        json.dumps(
            {
                "rows": rows,
                "runs": len(tasks),
                "jobs": args.jobs,
                "import_s": import_s,
                "runs_s": run_s,
                "total_s": total,
                "chunk_length_s": args.chunk_length_s,
                "seeds": args.seeds,
                "chunks": args.chunks,
            },
            indent=2,
        )
    )


if __name__ == "__main__":
    main()
