"""MiniLM encoding speed per precision and thread layout, and bf16/fp16 parity with fp32.

Prints strings/s for each ``encoder.precision`` (fp32, bf16, and fp16 where asked) and, for fp32,
for three thread layouts: one torch thread, two intra-op torch threads, and the encoder's sharding
(``encode_workers`` Python threads with one torch thread each). All layouts run in the same process,
interleaved round by round, so a busy shared machine slows them alike; the best and the median round
are printed, with the load average. Parity: cosine of each low-precision embedding to fp32 and the
share of queries whose top-10 map strings are the same set.

    .venv/bin/python benchmarks/bench_encoder.py [--n 256] [--queries 100] [--rounds 3]
        [--precisions fp32,bf16] [--data DIR]

The strings are the distinct scene strings of the demo's simulated lab (seed 2, month-later change;
simulated into ``--data`` once, not timed); queries are map strings with their last item dropped.
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

os.environ.setdefault("HF_HUB_OFFLINE", "1")
os.environ.setdefault("TRANSFORMERS_OFFLINE", "1")
os.environ.setdefault("TOKENIZERS_PARALLELISM", "false")


def lab_strings(folder: Path) -> list[str]:
    """The distinct scene strings the lab's semantic map would encode (simulating the lab if needed)."""
    from vlmgloc.config import preset
    from vlmgloc.data import Dataset
    from vlmgloc.semantic.build import cell_scenes
    from vlmgloc.semantic.landmarks import build_landmarks, camera_mount_of
    from vlmgloc.semantic.semantic_map import PoseGrid
    from vlmgloc.semantic.visibility import resolve_camera_visibility, visible_landmarks

    if not (folder / "dataset.yaml").is_file():
        from vlmgloc.sim import simulate

        print(f"simulating the demo lab world (seed 2, month later) into {folder} (not timed) ...")
        simulate("lab", folder, seed=2, n_trajectories=1, months_later=True, progress=False)
    dataset = Dataset.open(folder)
    config = preset("lab")
    cfg, p = config.semantic_map, config.perception
    landmarks = build_landmarks(dataset, p, cfg, progress=False)
    grid = PoseGrid.over_free_space(dataset.map, cfg.grid_spacing_m, cfg.heading_bins, cfg.clearance_m)
    xy = np.array([[lm.x, lm.y] for lm in landmarks], dtype=np.float64).reshape(-1, 2)
    view = resolve_camera_visibility(cfg, dataset.camera)
    table = visible_landmarks(
        grid.xy, grid.heading_bins, xy, dataset.map, view.fov_deg, view.max_range_m, mount=camera_mount_of(dataset)
    )
    scenes = cell_scenes(table, grid.n_cells, landmarks, p.include_perm_tags, p.max_scene_items)
    return [s for s in scenes.strings if s]


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--n", type=int, default=256, help="strings encoded per layout and round")
    parser.add_argument("--queries", type=int, default=100, help="queries of the top-10 parity check")
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--precisions", default="fp32,bf16", help="comma-separated; fp16 on a CPU is slow")
    parser.add_argument("--data", type=Path, default=Path(tempfile.gettempdir()) / "vlmgloc-bench-lab-demo")
    parser.add_argument("--seed", type=int, default=0, help="which strings are sampled")
    args = parser.parse_args()

    import torch

    from vlmgloc.semantic.encoder import SentenceTransformerEncoder, minilm_model_path, native_bf16_cpu

    strings = lab_strings(args.data)
    rng = np.random.default_rng(args.seed)
    sample = sorted((strings[i] for i in rng.choice(len(strings), min(args.n, len(strings)), replace=False)), key=len)
    lengths = [len(s) for s in sample]
    print(
        f"{len(strings)} distinct lab scene strings; sample of {len(sample)} (median {int(np.median(lengths))} "
        f"characters); torch {torch.__version__}, {os.cpu_count()} cores, native bf16: {native_bf16_cpu()}"
    )

    path = minilm_model_path()
    precisions = [p.strip() for p in args.precisions.split(",") if p.strip()]
    layouts: dict[str, tuple[SentenceTransformerEncoder, int]] = {}
    for precision in precisions:
        layouts[f"{precision} 1 thread"] = (
            SentenceTransformerEncoder(path, "all-MiniLM-L6-v2", precision=precision, encode_workers=1),
            1,
        )
    layouts["fp32 2 intra-op threads"] = (
        SentenceTransformerEncoder(path, "all-MiniLM-L6-v2", precision="fp32", encode_workers=1),
        2,
    )
    layouts["fp32 2 shards x 1 thread"] = (
        SentenceTransformerEncoder(path, "all-MiniLM-L6-v2", precision="fp32", encode_workers=2),
        1,
    )
    if "bf16" in precisions:
        layouts["bf16 2 shards x 1 thread"] = (
            SentenceTransformerEncoder(path, "all-MiniLM-L6-v2", precision="bf16", encode_workers=2),
            1,
        )
    for encoder, _ in layouts.values():
        encoder.encode(sample[:4])  # warm-up: kernels, autocast caches
    rates: dict[str, list[float]] = {name: [] for name in layouts}
    loads: list[float] = []
    embeddings: dict[str, np.ndarray] = {}
    for round_ in range(args.rounds):
        for name, (encoder, threads) in layouts.items():
            torch.set_num_threads(threads)
            started = time.perf_counter()
            vectors = encoder.encode(sample)
            rates[name].append(len(sample) / (time.perf_counter() - started))
            embeddings.setdefault(name.split()[0], vectors)
        loads.append(os.getloadavg()[0])
        print(f"round {round_ + 1}/{args.rounds} done (load average {loads[-1]:.1f})", flush=True)
    torch.set_num_threads(2)
    print(
        f"\nstrings/s over {args.rounds} interleaved rounds, load average {min(loads):.1f}-{max(loads):.1f} "
        f"on {os.cpu_count()} cores:"
    )
    print(f"  {'layout':<28s} {'best':>7s} {'median':>7s}")
    for name, values in rates.items():
        print(f"  {name:<28s} {max(values):7.1f} {statistics.median(values):7.1f}")

    reference = embeddings["fp32"]
    queries = [s.rsplit(", ", 1)[0] for s in rng.choice(sample, min(args.queries, len(sample)), replace=False)]
    fp32_encoder = layouts["fp32 1 thread"][0]
    torch.set_num_threads(1)
    ref_queries = fp32_encoder.encode(queries)
    ref_top = np.argsort(-(ref_queries @ reference.T), axis=1, kind="stable")[:, :10]
    print(f"\nparity with fp32 ({len(sample)} map strings, {len(queries)} queries = a map string minus its last item):")
    for precision in precisions:
        if precision == "fp32":
            continue
        low = embeddings[precision]
        cosine = np.sum(low * reference, axis=1)
        low_queries = layouts[f"{precision} 1 thread"][0].encode(queries)
        low_top = np.argsort(-(low_queries @ low.T), axis=1, kind="stable")[:, :10]
        same = np.mean([set(a) == set(b) for a, b in zip(ref_top, low_top)])
        print(
            f"  {precision}: cosine min {cosine.min():.6f} mean {cosine.mean():.6f}; "
            f"top-10 set identical on {100 * same:.1f}% of queries"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
