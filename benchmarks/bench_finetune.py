"""Encoder fine-tuning on the simulated month-later lab: time and retrieval accuracy, frozen vs LoRA.

Simulates the lab with the month-later change (or uses ``--dataset``), builds the frozen semantic
map once, then runs ``vlmgloc.semantic.finetune.finetune`` with the paper's settings (capped by
``--max-triplets``) and prints: stage times, training steps/s, held-out mapping-pose retrieval and
month-later test-trajectory retrieval (top-1 / top-10 correct pose cell within 1 m and 45 deg),
frozen vs tuned. With ``--localize N`` it also runs the localization ablation (frozen MiniLM vs
LoRA, VLM-GLoc global success) on the first N test trajectories through ``vlmgloc.eval``.

    .venv/bin/python benchmarks/bench_finetune.py --out out/bench_finetune [--max-triplets 256] [--threads 1]
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out", type=Path, default=Path("out/bench_finetune"))
    parser.add_argument("--dataset", type=Path, default=None, help="existing lab dataset (default: simulate one)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--trajectories", type=int, default=20, help="test trajectories to simulate")
    parser.add_argument("--max-triplets", type=int, default=None)
    parser.add_argument("--epochs", type=int, default=None)
    parser.add_argument("--max-steps", type=int, default=None)
    parser.add_argument("--lr", type=float, default=None)
    parser.add_argument("--threads", type=int, default=None)
    parser.add_argument("--localize", type=int, default=0, help="test trajectories for the localization ablation")
    parser.add_argument("--runs", type=int, default=1, help="seeds per trajectory in the localization ablation")
    args = parser.parse_args()

    from vlmgloc.config import preset
    from vlmgloc.data import Dataset
    from vlmgloc.semantic.build import build_semantic_map
    from vlmgloc.semantic.encoder import load_encoder
    from vlmgloc.semantic.finetune import finetune
    from vlmgloc.semantic.semantic_map import SemanticMap

    args.out.mkdir(parents=True, exist_ok=True)
    timings: dict[str, float] = {}
    dataset_root = args.dataset
    if dataset_root is None:
        from vlmgloc.sim.simulate import simulate

        dataset_root = args.out / "lab_month"
        if not (dataset_root / "dataset.yaml").is_file():
            started = time.perf_counter()
            simulate(
                "lab", dataset_root, seed=args.seed, n_trajectories=args.trajectories, months_later=True, progress=False
            )
            timings["simulate_s"] = time.perf_counter() - started
    dataset = Dataset.open(dataset_root)
    overrides = {
        k: v
        for k, v in {
            "max_triplets": args.max_triplets,
            "epochs": args.epochs,
            "max_steps": args.max_steps,
            "learning_rate": args.lr,
            "torch_threads": args.threads,
            "seed": args.seed,
        }.items()
        if v is not None
    }
    config = preset("lab", finetune=overrides)
    frozen = load_encoder(config.encoder)
    map_folder = args.out / "map_frozen"
    started = time.perf_counter()
    if (map_folder / "meta.json").is_file():
        semantic_map = SemanticMap.load(map_folder, occupancy_map=dataset.map, encoder_fingerprint=frozen.fingerprint)
    else:
        semantic_map = build_semantic_map(dataset, config, frozen, progress=False)
        semantic_map.save(map_folder)
    timings["frozen_map_s"] = time.perf_counter() - started
    started = time.perf_counter()
    result = finetune(dataset_root, args.out / "lora", config, semantic_map=semantic_map, progress=False, report=print)
    timings["finetune_total_s"] = time.perf_counter() - started
    training = result.manifest["training"]
    timings["train_s"] = training["train_time_s"]
    print(
        f"\nmap: {semantic_map.n_cells} cells, {len(semantic_map.strings) - 1} strings; "
        f"triplets {result.manifest['triplets']['triplets']} ({result.manifest['triplets']['by_kind']})"
    )
    print(
        f"training: {training['steps']} steps in {training['train_time_s']:.0f} s "
        f"({training['steps'] / max(training['train_time_s'], 1e-9):.2f} steps/s), "
        f"loss {training['loss_before']:.4f} -> {training['loss_after']:.4f}"
    )
    for split, sides in result.metrics.items():
        f, t = sides["frozen"], sides["tuned"]
        print(
            f"{split:8s} retrieval n={int(f['n_queries'])}: top-1 {f['top1']:.3f} -> {t['top1']:.3f}   "
            f"top-10 {f['top10']:.3f} -> {t['top10']:.3f}   median rank {f['median_rank']:.0f} -> "
            f"{t['median_rank']:.0f}"
        )
    summary: dict[str, object] = {
        "timings": timings,
        "metrics": result.metrics,
        "training": training,
        "triplets": result.manifest["triplets"],
    }
    if args.localize > 0:
        from vlmgloc.eval.experiment import EvaluationRequest, evaluate

        started = time.perf_counter()
        evaluation = evaluate(
            EvaluationRequest(
                dataset=dataset_root,
                out_dir=args.out / "ablation",
                methods=("vlmgloc",),
                runs=args.runs,
                trajectories=args.localize,
                ablations=("frozen-minilm",),
                adapter=str(result.adapter),
                tune_fcs=False,
                plots=False,
                progress=False,
            )
        )
        timings["localization_s"] = time.perf_counter() - started
        summary["localization_results"] = str(evaluation.results_path)
        print(f"localization ablation written to {evaluation.report_path}")
    print("timings: " + ", ".join(f"{k} {v:.0f} s" for k, v in timings.items()))
    (args.out / "bench_finetune.json").write_text(json.dumps(summary, indent=2) + "\n")


if __name__ == "__main__":
    main()
