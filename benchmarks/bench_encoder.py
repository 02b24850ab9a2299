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
import logging
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

os.environ.setdefault("HF_HUB_OFFLINE", "1")
os.environ.setdefault("TRANSFORMERS_OFFLINE", "1")
os.environ.setdefault("TOKENIZERS_PARALLELISM", "false")


def lab_strings(folder: Path, domain: str = "lab") -> list[str]:
    """The distinct scene strings the semantic map of ``folder`` would encode (simulating the demo's lab if
    needed); ``domain`` picks the preset (``grocery`` for a store)."""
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
    config = preset(domain)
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


class TokenBatches:
    """Texts tokenized once, sorted by token count, run in batches on ``workers`` threads and mean-pooled: the
    frame the candidate runtimes below share with ``OnnxEncoder`` (so only the runtime differs)."""

    def __init__(self, tokenizer: object, forward: object, workers: int, batch_size: int = 64, max_length: int = 256):
        self.tokenizer, self.forward, self.workers = tokenizer, forward, workers
        self.batch_size, self.max_length = batch_size, max_length

    def encode(self, texts: list[str]) -> np.ndarray:
        from concurrent.futures import ThreadPoolExecutor

        tokens = self.tokenizer(texts, truncation=True, max_length=self.max_length)["input_ids"]  # type: ignore[operator]
        order = sorted(range(len(texts)), key=lambda k: (len(tokens[k]), k))
        batches = [order[k : k + self.batch_size] for k in range(0, len(order), self.batch_size)]

        def run(batch: list[int]) -> np.ndarray:
            rows = [tokens[k] for k in batch]
            width = max(len(r) for r in rows)
            ids = np.zeros((len(rows), width), dtype=np.int64)
            mask = np.zeros((len(rows), width), dtype=np.int64)
            for i, r in enumerate(rows):
                ids[i, : len(r)], mask[i, : len(r)] = r, 1
            hidden = np.asarray(self.forward(ids, mask, rows), dtype=np.float32)  # type: ignore[operator]
            m = mask[:, :, None].astype(np.float32)
            return (hidden * m).sum(axis=1) / np.maximum(m.sum(axis=1), 1e-9)

        out = np.zeros((len(texts), 384), dtype=np.float32)
        with ThreadPoolExecutor(self.workers) as pool:
            for batch, vectors in zip(batches, pool.map(run, batches)):
                out[batch] = vectors
        return out / np.maximum(np.linalg.norm(out, axis=1, keepdims=True), 1e-12)


def runtime_options(path: Path, workers: int, scratch: Path) -> dict[str, object]:
    """The runtimes the issue names that this environment has: ONNX Runtime graph levels on the plain export and
    the transformer optimizer's fusion levels, OpenVINO fp32, CTranslate2 int8 (each skipped with a note if absent)."""
    import onnxruntime as ort
    from onnxruntime.transformers import optimizer
    from transformers import AutoTokenizer

    from vlmgloc.semantic.encoder import _export_onnx

    tokenizer = AutoTokenizer.from_pretrained(str(path), local_files_only=True)
    raw = scratch / "plain.onnx"
    started = time.perf_counter()
    _export_onnx(path, None, raw, fusion_level=None)
    print(f"plain ONNX export {time.perf_counter() - started:.0f} s (not timed below)")
    options: dict[str, object] = {}

    def ort_session(file: Path, level: object) -> object:
        settings = ort.SessionOptions()
        settings.intra_op_num_threads, settings.inter_op_num_threads = 1, 1
        settings.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
        settings.graph_optimization_level = level
        session = ort.InferenceSession(str(file), settings, providers=["CPUExecutionProvider"])
        return lambda ids, mask, rows: session.run(None, {"input_ids": ids, "attention_mask": mask})[0]

    levels = ort.GraphOptimizationLevel
    for label, level in (
        ("basic", levels.ORT_ENABLE_BASIC),
        ("extended", levels.ORT_ENABLE_EXTENDED),
        ("all", levels.ORT_ENABLE_ALL),
    ):
        options[f"ort plain export, graph {label}"] = TokenBatches(tokenizer, ort_session(raw, level), workers)
    for fusion in (2, 99):
        fused = scratch / f"fused{fusion}.onnx"
        logging.disable(logging.INFO)
        try:
            model = optimizer.optimize_model(
                str(raw), model_type="bert", num_heads=12, hidden_size=384, opt_level=fusion, use_gpu=False
            )
            model.save_model_to_file(str(fused))
        finally:
            logging.disable(logging.NOTSET)
        options[f"ort fused (optimizer opt_level {fusion})"] = TokenBatches(
            tokenizer, ort_session(fused, levels.ORT_ENABLE_ALL), workers
        )
    try:
        import openvino as ov

        core = ov.Core()
        compiled = core.compile_model(
            core.read_model(str(raw)),
            "CPU",
            {"INFERENCE_PRECISION_HINT": "f32", "NUM_STREAMS": str(workers), "INFERENCE_NUM_THREADS": str(workers)},
        )
        requests = [compiled.create_infer_request() for _ in range(workers)]
        free = list(requests)
        import threading

        lock = threading.Lock()

        def ov_forward(ids: np.ndarray, mask: np.ndarray, rows: object) -> np.ndarray:
            with lock:
                request = free.pop()
            try:
                return np.array(request.infer({"input_ids": ids, "attention_mask": mask})[compiled.output(0)])
            finally:
                with lock:
                    free.append(request)

        options[f"openvino {ov.__version__.split('-')[0]} fp32"] = TokenBatches(tokenizer, ov_forward, workers)
    except ImportError:
        print("openvino not installed: skipped")
    try:
        import ctranslate2

        for compute in ("int8", "float32"):
            folder = scratch / f"ct2-{compute}"
            ctranslate2.converters.TransformersConverter(str(path)).convert(
                str(folder), quantization=compute, force=True
            )
            encoder = ctranslate2.Encoder(
                str(folder), device="cpu", compute_type=compute, inter_threads=workers, intra_threads=1
            )

            def ct2_forward(
                ids: np.ndarray, mask: np.ndarray, rows: list[list[int]], model: object = encoder
            ) -> np.ndarray:
                return np.array(model.forward_batch(rows).last_hidden_state)[:, : ids.shape[1]]  # type: ignore[attr-defined]

            options[f"ctranslate2 {ctranslate2.__version__} {compute}"] = TokenBatches(tokenizer, ct2_forward, workers)
    except ImportError:
        print("ctranslate2 not installed: skipped")
    return options


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--n", type=int, default=256, help="strings encoded per layout and round")
    parser.add_argument("--queries", type=int, default=100, help="queries of the top-10 parity check")
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--precisions", default="fp32,bf16", help="comma-separated; fp16 on a CPU is slow")
    parser.add_argument("--data", type=Path, default=Path(tempfile.gettempdir()) / "vlmgloc-bench-lab-demo")
    parser.add_argument("--seed", type=int, default=0, help="which strings are sampled")
    parser.add_argument("--domain", default="lab", choices=["lab", "grocery"], help="preset of --data's strings")
    parser.add_argument("--runtimes", action="store_true", help="also ONNX Runtime levels, OpenVINO, CTranslate2")
    parser.add_argument("--no-torch", action="store_true", help="skip the torch rows other than the reference")
    args = parser.parse_args()

    import torch
    from sentence_transformers import SentenceTransformer

    from vlmgloc.semantic.encoder import OnnxEncoder, SentenceTransformerEncoder, minilm_model_path, native_bf16_cpu

    strings = lab_strings(args.data, args.domain)
    rng = np.random.default_rng(args.seed)
    sample = sorted((strings[i] for i in rng.choice(len(strings), min(args.n, len(strings)), replace=False)), key=len)
    path = minilm_model_path()
    plain = SentenceTransformer(str(path), device="cpu", local_files_only=True)
    tokens = [len(t) for t in plain.tokenizer(sample, truncation=True, max_length=plain.max_seq_length)["input_ids"]]
    full = [len(t) for t in plain.tokenizer(sample)["input_ids"]]
    gflop = minilm_gflop(tokens)
    print(
        f"{len(strings)} distinct {args.domain} scene strings; sample of {len(sample)}: {np.mean(full):.0f} tokens on average "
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
    if not args.no_torch:
        for precision in precisions:
            layouts[f"torch {precision} {cores} threads"] = (
                SentenceTransformerEncoder(path, "all-MiniLM-L6-v2", precision=precision),
                cores,
            )
        layouts["torch fp32 1 thread"] = (SentenceTransformerEncoder(path, "all-MiniLM-L6-v2", precision="fp32"), 1)
    scratch = tempfile.TemporaryDirectory(prefix="vlmgloc-bench-runtimes-")
    if args.runtimes:
        for name, option in runtime_options(path, cores, Path(scratch.name)).items():
            layouts[name] = (option, 1)

    def run(encoder: object, texts: list[str]) -> np.ndarray:
        if isinstance(encoder, SentenceTransformer):
            return np.asarray(encoder.encode(texts, normalize_embeddings=True, show_progress_bar=False))
        return encoder.encode(texts)  # type: ignore[attr-defined]

    for encoder, threads in layouts.values():
        torch.set_num_threads(threads)
        run(encoder, sample[:4])  # warm-up: kernels, autocast caches
    seconds: dict[str, list[float]] = {name: [] for name in layouts}
    cpu_seconds: dict[str, list[float]] = {name: [] for name in layouts}
    loads: list[float] = []
    embeddings: dict[str, np.ndarray] = {}
    for round_ in range(args.rounds):
        for name, (encoder, threads) in layouts.items():
            torch.set_num_threads(threads)
            started, cpu_started = time.perf_counter(), time.process_time()
            embeddings[name] = run(encoder, sample)
            seconds[name].append(time.perf_counter() - started)
            cpu_seconds[name].append(time.process_time() - cpu_started)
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
    ref_cpu = min(cpu_seconds[reference])
    print(
        f"  {'layout':<40s} {'str/s':>7s} {'time ratio':>10s} {'GFLOP/s':>8s} {'of matmul':>9s} "
        f"{'str/CPU-s':>9s} {'CPU ratio':>9s}"
    )
    for name, values in seconds.items():
        best, cpu = min(values), min(cpu_seconds[name])
        rate = gflop / best
        print(
            f"  {name:<40s} {len(sample) / best:7.1f} {best / ref_best:9.2f}x {rate:8.1f} {100 * rate / peak:8.0f}% "
            f"{len(sample) / cpu:9.1f} {cpu / ref_cpu:8.2f}x"
        )
    print("  (CPU seconds count every thread, spin-waits included: the work, independent of the machine's load)")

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
        print(f"  {name:<40s} cosine min {cosine.min():.6f}; top-10 set identical on {100 * same:.1f}% of queries")
    return 0


if __name__ == "__main__":
    sys.exit(main())
