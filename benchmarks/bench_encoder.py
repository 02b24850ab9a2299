"""MiniLM encoding speed of each backend and precision as a ratio to plain fp32 sentence-transformers.

The reference is plain ``SentenceTransformer.encode`` (its defaults, fp32, every core); against it, in the
same process and interleaved round by round (a busy shared machine slows all alike): the ``onnx`` backend
(what ``encoder.backend: auto`` picks for fp32 on a CPU), torch at each ``--precisions`` value (bf16 is
emulated, so slower, where the CPU has no native bf16) and torch on one thread. Each row prints strings/s,
its time as a ratio to the reference, the GFLOP/s it reaches (MiniLM-L6's dense and attention products for
the sample's token counts) and that as a share of this CPU's measured torch matmul throughput. Parity: cosine
to the reference and the share of queries whose top-10 map strings are the same set.

    .venv/bin/python benchmarks/bench_encoder.py [--n 256] [--queries 100] [--rounds 3]
        [--precisions fp32,bf16] [--data DIR]

The strings are the distinct scene strings of the demo's simulated lab (seed 2, month-later change;
simulated into ``--data`` once, not timed); queries are map strings with their last item dropped.
"""

from __future__ import annotations

import argparse
import os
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
    from vlmgloc.semantic.detections import camera_mount_of
    from vlmgloc.semantic.landmarks import build_landmarks
    from vlmgloc.semantic.pose_grid import PoseGrid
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


def matmul_gflops(threads: int, n: int = 768, seconds: float = 2.0) -> float:
    """This CPU's fp32 matrix-product throughput with ``threads`` torch threads (n x n @ n x n)."""
    import torch

    torch.set_num_threads(threads)
    a, b = torch.randn(n, n), torch.randn(n, n)
    torch.mm(a, b)
    count, started = 0, time.perf_counter()
    while time.perf_counter() - started < seconds:
        torch.mm(a, b)
        count += 1
    return 2 * n**3 * count / (time.perf_counter() - started) / 1e9


def minilm_gflop(token_counts: list[int], layers: int = 6, hidden: int = 384, ffn: int = 1536) -> float:
    """Forward GFLOP of MiniLM-L6 over sequences of these lengths (dense layers plus attention)."""
    dense = 2 * layers * (4 * hidden * hidden + 2 * hidden * ffn)
    return sum(dense * n + 4 * layers * n * n * hidden for n in token_counts) / 1e9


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
    from sentence_transformers import SentenceTransformer

    from vlmgloc.semantic.encoder import OnnxEncoder, SentenceTransformerEncoder, minilm_model_path, native_bf16_cpu

    strings = lab_strings(args.data)
    rng = np.random.default_rng(args.seed)
    sample = sorted((strings[i] for i in rng.choice(len(strings), min(args.n, len(strings)), replace=False)), key=len)
    path = minilm_model_path()
    plain = SentenceTransformer(str(path), device="cpu", local_files_only=True)
    tokens = [len(t) for t in plain.tokenizer(sample, truncation=True, max_length=plain.max_seq_length)["input_ids"]]
    full = [len(t) for t in plain.tokenizer(sample)["input_ids"]]
    gflop = minilm_gflop(tokens)
    print(
        f"{len(strings)} distinct lab scene strings; sample of {len(sample)}: {np.mean(full):.0f} tokens on average "
        f"(max {max(full)}; {100 * np.mean(np.array(full) > plain.max_seq_length):.1f}% beyond the "
        f"{plain.max_seq_length}-token cap), {gflop / len(sample):.2f} GFLOP per string; torch {torch.__version__}, "
        f"{os.cpu_count()} cores, native bf16: {native_bf16_cpu()}"
    )
    cores = min(2, os.cpu_count() or 1)
    precisions = [p.strip() for p in args.precisions.split(",") if p.strip()]
    layouts: dict[str, tuple[object, int]] = {
        "plain sentence-transformers fp32": (plain, cores),  # the reference: its defaults, every core
        "onnx fp32 (backend auto)": (OnnxEncoder(path, "all-MiniLM-L6-v2", workers=cores), 1),
    }
    for precision in precisions:
        layouts[f"torch {precision} {cores} threads"] = (
            SentenceTransformerEncoder(path, "all-MiniLM-L6-v2", precision=precision),
            cores,
        )
    layouts["torch fp32 1 thread"] = (SentenceTransformerEncoder(path, "all-MiniLM-L6-v2", precision="fp32"), 1)

    def run(encoder: object, texts: list[str]) -> np.ndarray:
        if isinstance(encoder, SentenceTransformer):
            return np.asarray(encoder.encode(texts, normalize_embeddings=True, show_progress_bar=False))
        return encoder.encode(texts)  # type: ignore[attr-defined]

    for encoder, threads in layouts.values():
        torch.set_num_threads(threads)
        run(encoder, sample[:4])  # warm-up: kernels, autocast caches
    seconds: dict[str, list[float]] = {name: [] for name in layouts}
    loads: list[float] = []
    embeddings: dict[str, np.ndarray] = {}
    for round_ in range(args.rounds):
        for name, (encoder, threads) in layouts.items():
            torch.set_num_threads(threads)
            started = time.perf_counter()
            embeddings[name] = run(encoder, sample)
            seconds[name].append(time.perf_counter() - started)
        loads.append(os.getloadavg()[0])
        print(f"round {round_ + 1}/{args.rounds} done (load average {loads[-1]:.1f})", flush=True)
    peak = max(matmul_gflops(cores), matmul_gflops(1))
    torch.set_num_threads(cores)
    reference = "plain sentence-transformers fp32"
    ref_best = min(seconds[reference])
    print(
        f"\n{len(sample)} strings, best of {args.rounds} interleaved rounds, load average "
        f"{min(loads):.1f}-{max(loads):.1f} on {os.cpu_count()} cores; matmul {peak:.0f} GFLOP/s:"
    )
    print(f"  {'layout':<36s} {'str/s':>7s} {'time ratio':>10s} {'GFLOP/s':>8s} {'of matmul':>9s}")
    for name, values in seconds.items():
        best = min(values)
        rate = gflop / best
        print(f"  {name:<36s} {len(sample) / best:7.1f} {best / ref_best:9.2f}x {rate:8.1f} {100 * rate / peak:8.0f}%")

    queries = [s.rsplit("; ", 1)[0] for s in rng.choice(sample, min(args.queries, len(sample)), replace=False)]
    ref_queries = run(plain, queries)
    ref_top = np.argsort(-(ref_queries @ embeddings[reference].T), axis=1, kind="stable")[:, :10]
    print(
        f"\nparity with plain fp32 ({len(sample)} map strings, {len(queries)} queries = a map string minus its last item):"
    )
    for name, (encoder, threads) in layouts.items():
        if name == reference:
            continue
        torch.set_num_threads(threads)
        vectors = embeddings[name]
        cosine = np.sum(vectors * embeddings[reference], axis=1)
        top = np.argsort(-(run(encoder, queries) @ vectors.T), axis=1, kind="stable")[:, :10]
        same = np.mean([set(a) == set(b) for a, b in zip(ref_top, top)])
        print(f"  {name:<36s} cosine min {cosine.min():.6f}; top-10 set identical on {100 * same:.1f}% of queries")
    return 0


if __name__ == "__main__":
    sys.exit(main())
