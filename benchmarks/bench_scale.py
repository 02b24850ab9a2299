"""Building scale: cost and accuracy of vlmgloc on grocery stores of K x K default blocks.

For each K: the simulated store (``vlmgloc simulate --domain grocery --scale K``, simulated into
``--data`` once, not timed), then in a fresh process per K: semantic-map build time and peak memory
(``ru_maxrss``), the map's size (cells, distinct strings, MB in memory and on disk), proposal time
for the filter's top-K query (numpy over all cells, faiss exact over the distinct strings, faiss HNSW
and IVF with their top-K recall against exact), and an evaluation of the vlmgloc localizer on the first
``--trajectories`` test trajectories (global / tracking success, cached particle-filter Hz), which
reuses the map just built (``EvaluationRequest.semantic_map``) and runs only the recommended
``vlmgloc`` row (no paper operating point).

    .venv/bin/python benchmarks/bench_scale.py [--scales 1,2,4] [--trajectories 4] [--runs 1]
        [--encoder hashing|minilm] [--data DIR] [--plot docs/img/scale.png] [--json rows.json]
        [--no-evaluation]

Besides wall seconds, each row has the build's CPU seconds (``time.process_time``, all threads) and the
1-minute load average when the K began and ended: on a shared machine the wall time is mostly waiting
for a core, the CPU seconds are what the work costs. ``--json`` keeps every finished row (written after
each K, so a run stopped at a larger K keeps the smaller ones) and skips the K already in it on a rerun;
the table and the plot are made from all of its rows.

The default encoder is the hashing test encoder, because MiniLM at K = 4 means about 15x the default
store's strings (minutes to hours on a busy 2-core CPU: see benchmarks/bench_encoder.py for strings/s);
the map build time printed is then visibility + strings + hashing; the table also prints the distinct
string count, from which a MiniLM build time follows at the measured strings/s.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

os.environ.setdefault("HF_HUB_OFFLINE", "1")
os.environ.setdefault("TRANSFORMERS_OFFLINE", "1")
os.environ.setdefault("TOKENIZERS_PARALLELISM", "false")

SEED = 1  # the demo's grocery seed


def simulated(data: Path, k: int, trajectories: int) -> Path:
    folder = data / f"grocery-k{k}"
    if not (folder / "dataset.yaml").is_file():
        from vlmgloc.sim import default_sim_config, simulate
        from vlmgloc.sim.grocery import scaled_grocery_config

        cfg = default_sim_config("grocery")
        cfg = cfg.model_copy(update={"grocery": scaled_grocery_config(cfg.grocery, k)})
        print(f"simulating the K = {k} store into {folder} (not timed) ...", flush=True)
        simulate("grocery", folder, seed=SEED, n_trajectories=trajectories, config=cfg, progress=False)
    return folder


def _median_ms(fn, queries: list[np.ndarray]) -> float:
    fn(queries[0])
    times = []
    for q in queries:
        started = time.perf_counter()
        fn(q)
        times.append(time.perf_counter() - started)
    return 1e3 * statistics.median(times)


def proposal_times(semantic_map, queries: list[np.ndarray], k: int) -> dict[str, float]:
    """Median ms of the filter's top-k cells per query, per back end, and the approximate indexes' recall.

    ``hnsw`` is the map's own index (``SemanticMap.top_k(backend="hnsw")``, what ``semantic.retrieval:
    hnsw`` uses; its one-off build time too); IVF is a faiss ``IndexIVFFlat`` for comparison only.
    """
    import faiss

    from vlmgloc.semantic.retrieval import canonical_top_k

    out = {
        "numpy ms": _median_ms(lambda q: semantic_map.top_k(q, k), queries),
        "faiss exact ms": _median_ms(lambda q: semantic_map.top_k(q, k, backend="faiss"), queries),
    }
    started = time.perf_counter()
    semantic_map.string_index_of("hnsw")
    out["faiss hnsw build s"] = time.perf_counter() - started
    emb = np.ascontiguousarray(semantic_map.string_embeddings, dtype=np.float32)
    string_index = semantic_map.string_index
    order = np.argsort(string_index, kind="stable")
    counts = np.bincount(string_index, minlength=emb.shape[0])
    starts = np.concatenate([[0], np.cumsum(counts)])
    n_strings = min(emb.shape[0], 4 * k)

    def ivf_cells(index):
        def run(q):
            scores, ids = index.search(q[None, :].astype(np.float32), n_strings)
            ids, scores = ids[0][ids[0] >= 0], scores[0][ids[0] >= 0]
            cells = np.concatenate([order[starts[i] : starts[i + 1]] for i in ids]) if len(ids) else np.zeros(0, int)
            cell_scores = np.repeat(scores, counts[ids])
            return canonical_top_k(cell_scores, k, candidates=cells)

        return run

    n_lists = max(1, int(np.sqrt(emb.shape[0])))
    quantizer = faiss.IndexFlatIP(emb.shape[1])
    ivf = faiss.IndexIVFFlat(quantizer, emb.shape[1], n_lists, faiss.METRIC_INNER_PRODUCT)
    ivf.train(emb)
    ivf.add(emb)
    ivf.nprobe = max(1, n_lists // 8)
    for name, run in (("hnsw", lambda q: semantic_map.top_k(q, k, backend="hnsw")), ("ivf", ivf_cells(ivf))):
        out[f"faiss {name} ms"] = _median_ms(run, queries)
        recall = []
        for q in queries:
            exact = set(semantic_map.top_k(q, k)[0].tolist())
            recall.append(len(exact & set(run(q)[0].tolist())) / max(len(exact), 1))
        out[f"faiss {name} recall"] = float(np.mean(recall))
    return out


def measure_one(
    folder: Path,
    encoder_name: str,
    trajectories: int,
    runs: int,
    out: Path,
    evaluation: bool = True,
    retrieval: str | None = None,
) -> dict:
    """Everything for one store, in this (fresh) process (``evaluation=False``: map build and proposal only)."""
    from vlmgloc.config import preset
    from vlmgloc.data import Dataset
    from vlmgloc.eval.experiment import EvaluationRequest, evaluate
    from vlmgloc.semantic.build import build_semantic_map
    from vlmgloc.semantic.encoder import load_encoder
    from vlmgloc.semantic.observations import SemanticObservationBuilder

    dataset = Dataset.open(folder)
    config = preset("grocery")
    if encoder_name == "hashing":
        config.encoder.model = "hashing"
    if retrieval is not None:
        config.semantic.retrieval = retrieval
    encoder = load_encoder(config.encoder)
    base_rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    load_start = os.getloadavg()[0]
    started, cpu_started = time.perf_counter(), time.process_time()
    semantic_map = build_semantic_map(dataset, config, encoder, progress=False)
    build_s, build_cpu_s = time.perf_counter() - started, time.process_time() - cpu_started
    peak_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    map_dir = semantic_map.save(out / "semantic_map")
    disk_mb = sum(p.stat().st_size for p in map_dir.iterdir()) / 1e6
    memory_mb = (
        semantic_map.string_embeddings.nbytes
        + semantic_map.string_index.nbytes
        + semantic_map.class_vectors.nbytes
        + semantic_map.grid.xy_index.nbytes
    ) / 1e6
    occ = dataset.map
    free_m2 = float(occ.free_mask.sum()) * occ.resolution**2
    builder = SemanticObservationBuilder(config, encoder, semantic_map.class_names, dataset.camera, dataset.domain)
    frames = list(dataset.sequence(dataset.test_names[0]).frames())
    queries = [
        o.embedding
        for o in builder.build_observations(frames)
        if o is not None and o.embedding is not None and np.any(o.embedding)
    ][:30]
    proposal = proposal_times(semantic_map, queries, config.semantic.top_k)
    used = semantic_map.with_retrieval(
        config.semantic.retrieval, config.semantic.hnsw_min_strings, config.semantic.hnsw_ef_search
    ).retrieval
    row = {
        "free m2": round(free_m2),
        "cells": semantic_map.n_cells,
        "landmarks": len(semantic_map.landmarks),
        "strings": len(semantic_map.strings) - 1,
        "build s": round(build_s, 1),
        "build cpu s": round(build_cpu_s, 1),
        "peak MB": round(peak_mb),
        "baseline MB": round(base_rss / 1024.0),
        "map MB (memory)": round(memory_mb, 1),
        "map MB (disk)": round(disk_mb, 1),
        **{key: round(value, 3) for key, value in proposal.items()},
        "retrieval": used,
    }
    if not evaluation:
        return {**row, "load start": round(load_start, 1), "load end": round(os.getloadavg()[0], 1)}
    started = time.perf_counter()
    result = evaluate(
        EvaluationRequest(
            dataset=folder,
            out_dir=out / "evaluation",
            methods=("vlmgloc",),
            runs=runs,
            trajectories=trajectories,
            config=config,
            paper=False,
            workers=1,
            tune_fcs=False,
            plots=False,
            progress=False,
            semantic_map=map_dir,
        )
    )
    evaluation_s = time.perf_counter() - started
    hz = result.results["runtime"].get("pf_hz_by_method", {}).get("vlmgloc")
    method = result.results["methods"]["vlmgloc"]
    return {
        **row,
        "filter Hz": None if hz is None else round(hz, 1),
        "global success": method["global_success"],
        "tracking success": method["tracking_success"],
        "runs": method.get("runs"),
        "evaluation s": round(evaluation_s, 1),
        "peak MB (whole run)": round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0),
        "load start": round(load_start, 1),
        "load end": round(os.getloadavg()[0], 1),
    }


def read_rows(path: Path | None) -> dict[int, dict]:
    """The rows kept in ``path`` by K (none when there is no such file)."""
    if path is None or not path.is_file():
        return {}
    try:
        return {int(k): row for k, row in json.loads(path.read_text()).items()}
    except (ValueError, AttributeError) as error:
        raise SystemExit(f"{path}: not a bench_scale rows file ({error})") from None


def write_rows(path: Path | None, rows: dict[int, dict]) -> None:
    """Replace ``path`` with all rows (through a temporary file: a kill never leaves half a file)."""
    if path is None:
        return
    path.parent.mkdir(parents=True, exist_ok=True)
    partial = path.with_name(path.name + ".partial")
    partial.write_text(json.dumps({str(k): rows[k] for k in sorted(rows)}, indent=1) + "\n")
    partial.replace(path)


def markdown_table(rows: dict[int, dict]) -> str:
    """Every column of every row, in K order; a column a row lacks (an older rows file) reads "-"."""
    keys: list[str] = []
    for k in sorted(rows):
        keys += [key for key in rows[k] if key not in keys]
    lines = ["| " + " | ".join(["K"] + keys) + " |", "|" + "---|" * (len(keys) + 1)]
    lines += ["| " + " | ".join([str(k)] + [str(rows[k].get(key, "-")) for key in keys]) + " |" for k in sorted(rows)]
    return "\n".join(lines)


def plot(rows: dict[int, dict], path: Path) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    ks = sorted(rows)
    area = [rows[k]["free m2"] for k in ks]
    fig, axes = plt.subplots(1, 4, figsize=(16, 3.8))
    axes[0].plot(area, [rows[k]["build s"] for k in ks], "o-", label="wall")
    if all("build cpu s" in rows[k] for k in ks):
        axes[0].plot(area, [rows[k]["build cpu s"] for k in ks], "^-", label="CPU")
    axes[0].set_ylabel("semantic-map build (s)")
    axes[1].plot(area, [rows[k]["peak MB"] / 1000 for k in ks], "s-", label="peak RSS of the build")
    axes[1].set_ylabel("memory (GB)")
    for key in ("numpy ms", "faiss exact ms", "faiss hnsw ms", "faiss ivf ms"):
        axes[2].plot(area, [rows[k][key] for k in ks], "o-", label=key.replace(" ms", ""))
    axes[2].set_ylabel("top-K proposal query (ms)")
    evaluated = [k for k in ks if rows[k].get("global success") is not None]
    evaluated_area = [rows[k]["free m2"] for k in evaluated]
    axes[3].plot(
        evaluated_area, [100 * rows[k]["global success"] for k in evaluated], "o", ms=9, label="global success %"
    )
    axes[3].plot(
        evaluated_area, [100 * (rows[k]["tracking success"] or 0) for k in evaluated], "s", label="tracking success %"
    )
    axes[3].set_ylim(0, 105)
    for ax in axes:
        ax.set_xlabel("free floor area (m²)")
        ax.set_xlim(0, 1.1 * max(area))
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    return path


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--scales", default="1,2,4")
    parser.add_argument("--trajectories", type=int, default=4)
    parser.add_argument("--runs", type=int, default=1)
    parser.add_argument("--encoder", default="hashing", choices=["hashing", "minilm"])
    parser.add_argument("--data", type=Path, default=Path(tempfile.gettempdir()) / "vlmgloc-bench-scale")
    parser.add_argument("--plot", type=Path, default=None, help="write the cost-vs-area figure here")
    parser.add_argument(
        "--json",
        type=Path,
        default=None,
        help="keep the rows here (written after each K; K already in it are not rerun)",
    )
    parser.add_argument(
        "--no-evaluation",
        action="store_true",
        help="map build and proposal only (no localization runs: no filter Hz or success)",
    )
    parser.add_argument(
        "--retrieval",
        choices=["auto", "exact", "hnsw"],
        default=None,
        help="the filter's retrieval (semantic.retrieval; default: the grocery preset's)",
    )
    parser.add_argument("--one", type=int, default=None, help=argparse.SUPPRESS)
    args = parser.parse_args()

    if args.one is not None:
        folder = simulated(args.data, args.one, args.trajectories)
        out = Path(tempfile.mkdtemp(prefix=f"bench-scale-k{args.one}-"))
        print(
            json.dumps(
                measure_one(
                    folder,
                    args.encoder,
                    args.trajectories,
                    args.runs,
                    out,
                    evaluation=not args.no_evaluation,
                    retrieval=args.retrieval,
                )
            )
        )
        return 0
    rows = read_rows(args.json)
    failed = False
    for k in [int(s) for s in args.scales.split(",") if s.strip()]:
        if k in rows:
            print(f"K = {k}: kept from {args.json}", flush=True)
            continue
        simulated(args.data, k, args.trajectories)  # in this process: its memory is not the build's
        command = [
            sys.executable,
            __file__,
            "--one",
            str(k),
            "--trajectories",
            str(args.trajectories),
            "--runs",
            str(args.runs),
            "--encoder",
            args.encoder,
            "--data",
            str(args.data),
        ]
        command += ["--no-evaluation"] if args.no_evaluation else []
        command += ["--retrieval", args.retrieval] if args.retrieval else []
        started = time.perf_counter()
        done = subprocess.run(command, capture_output=True, text=True)
        if done.returncode != 0:
            print(f"K = {k} failed:\n{done.stderr[-3000:]}")
            failed = True
            break
        rows[k] = json.loads(done.stdout.strip().splitlines()[-1])
        write_rows(args.json, rows)
        print(f"K = {k}: {rows[k]} ({time.perf_counter() - started:.0f} s)", flush=True)
    if rows:
        print(f"\nencoder {args.encoder}; load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores\n")
        print(markdown_table(rows))
        if args.plot is not None:
            print(f"plot: {plot(rows, args.plot)}")
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
