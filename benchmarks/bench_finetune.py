"""Encoder fine-tuning on the simulated month-later lab: time and retrieval accuracy, frozen vs LoRA.

Simulates the lab with the month-later change (or uses ``--dataset``), builds the frozen semantic
map once, then runs ``vlmgloc.semantic.finetune.finetune`` with the paper's settings (capped by
``--max-triplets``) and prints: stage times, training steps/s, held-out mapping-pose retrieval and
month-later test-trajectory retrieval (top-1 / top-10 correct pose cell within 1 m and 45 deg),
frozen vs tuned. With ``--localize N`` it also runs the localization ablation (frozen MiniLM vs
LoRA, VLM-GLoc global success) on the first N test trajectories through ``vlmgloc.eval``.

    .venv/bin/python benchmarks/bench_finetune.py --out out/bench_finetune [--max-triplets 256] [--threads 1]

``--compare-steps N`` instead times training steps only, as a ratio in one run: the triplets are mined
from the dataset's mapping run as ``finetune`` mines them, but ranked by the hashing encoder (so no
MiniLM map is built; the texts and their lengths are the real ones), and the same seed's first N steps
run with one padded forward per column (``length_chunk: null``) and with length-sorted chunks
(``length_chunk`` 16) and as two batch shards trained side by side on threads (``train_workers``,
the defaults), interleaved over ``--rounds``. It prints seconds per step, the padding share, the
ratio and the loss curves side by side (``--anatomy``: where one step's time goes).

    .venv/bin/python benchmarks/bench_finetune.py --compare-steps 4 --dataset LAB [--rounds 2] [--variants 0,1,2]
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
    parser.add_argument("--compare-steps", type=int, default=0, help="time this many steps, today's vs new padding")
    parser.add_argument("--rounds", type=int, default=2, help="interleaved rounds of --compare-steps")
    parser.add_argument("--variants", default="", help="which layouts (0: today's, 1: chunks only, 2: new); 0,2")
    parser.add_argument("--anatomy", action="store_true", help="also time one step's parts per layout")
    parser.add_argument("--lora-dropout", type=float, default=None, help="0 makes both loss curves the same numbers")
    args = parser.parse_args()
    if args.compare_steps > 0:
        compare_steps(args)
        return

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


def step_anatomy(triplets: list, cfg: object, label: str) -> None:
    """CPU and wall seconds of one training step's parts (second of two steps on the first batch)."""
    import torch

    from vlmgloc.config import EncoderConfig
    from vlmgloc.semantic.finetune.training import _load_base, _triplet_loss, add_lora

    torch.set_num_threads(1)
    model = _load_base(EncoderConfig())
    add_lora(model, cfg)
    model.max_seq_length = cfg.max_seq_length  # type: ignore[attr-defined]
    loss = _triplet_loss(model, cfg)
    optimizer = torch.optim.AdamW([p for p in model.parameters() if p.requires_grad], lr=2e-5)
    model.train()
    batch = triplets[: cfg.batch_size]  # type: ignore[attr-defined]
    for _ in range(2):
        marks = [(time.perf_counter(), time.process_time())]
        features = [model.tokenize([getattr(t, c) for t in batch]) for c in ("anchor", "positive", "negative")]
        marks.append((time.perf_counter(), time.process_time()))
        value = loss(features, None)
        marks.append((time.perf_counter(), time.process_time()))
        value.backward()
        marks.append((time.perf_counter(), time.process_time()))
        optimizer.step()
        optimizer.zero_grad()
        marks.append((time.perf_counter(), time.process_time()))
    parts = ("tokenize", "forward", "backward", "optimizer")
    print(
        f"  {label:<34s} "
        + "  ".join(
            f"{name} {b[0] - a[0]:.2f} s ({b[1] - a[1]:.2f} CPU-s)" for name, a, b in zip(parts, marks, marks[1:])
        )
    )


def compare_steps(args: argparse.Namespace) -> None:
    """Today's padding (one padded forward per column) against length-sorted chunks: time per step and loss."""
    import os

    import numpy as np
    import torch

    from vlmgloc.config import preset
    from vlmgloc.data import Dataset
    from vlmgloc.semantic.build import build_semantic_map
    from vlmgloc.semantic.encoder import HashingEncoder
    from vlmgloc.semantic.finetune.preparation import frame_scenes, prepare_triplets
    from vlmgloc.semantic.finetune.training import train_lora

    if args.dataset is None:
        raise SystemExit("--compare-steps needs --dataset (a lab dataset with a mapping run)")
    dataset = Dataset.open(args.dataset)
    steps = args.compare_steps
    base = {"seed": args.seed, "max_steps": steps, "epochs": 1}
    if args.threads:
        base["torch_threads"] = args.threads
    if args.lora_dropout is not None:
        base["lora_dropout"] = args.lora_dropout
    config = preset("lab", finetune=base | {"max_triplets": steps * 32})
    hashing = HashingEncoder()
    started = time.perf_counter()
    semantic_map = build_semantic_map(dataset, config, hashing, progress=False)
    frames = []
    for sequence in dataset.mapping_sequences():
        frames += frame_scenes(sequence, dataset, config, semantic_map, len(frames))
    data = prepare_triplets(frames, semantic_map, config, hashing, dataset.domain, np.random.default_rng(args.seed))
    triplets = data.triplets
    print(
        f"{dataset.name}: {len(triplets)} triplets ({data.stats['by_kind']}) mined in "
        f"{time.perf_counter() - started:.0f} s (hashing-ranked negatives); torch {torch.__version__}, "
        f"{torch.get_num_threads()} threads, {os.cpu_count()} cores"
    )
    variants: dict[str, dict[str, object]] = {
        "per-column padding, 2 intra-op thr": {"length_chunk": None, "train_workers": 1},
        "length-sorted chunks, 2 intra-op thr": {"train_workers": 1},
        "chunks + 2 shards x 1 thread (new)": {},
    }
    chosen = [v.strip() for v in args.variants.split(",")] if args.variants else ["0", "2"]
    configs = {
        name: config.finetune.model_copy(update=update)
        for index, (name, update) in enumerate(variants.items())
        if str(index) in chosen
    }
    if args.anatomy:
        print("\nwhere a step's time goes (batch 1, second step, no trainer, one torch thread per shard):")
        for name, cfg in configs.items():
            step_anatomy(triplets, cfg, name)
    seconds: dict[str, list[float]] = {name: [] for name in configs}
    curves: dict[str, list[float]] = {}
    padding: dict[str, float] = {}
    loads: list[float] = []
    for round_ in range(args.rounds):
        for name, cfg in configs.items():
            trained = train_lora(triplets, cfg, config.encoder, progress=False, loss_triplets=triplets[:8])
            seconds[name] += trained.step_seconds
            curves[name] = trained.loss_history
            padding[name] = trained.padding_share
        loads.append(os.getloadavg()[0])
        print(f"round {round_ + 1}/{args.rounds} done (load average {loads[-1]:.1f})", flush=True)
    reference = next(iter(configs))
    ref_step = float(np.median(seconds[reference]))
    print(
        f"\n{steps} steps x {args.rounds} rounds, batch {config.finetune.batch_size}, load average "
        f"{min(loads):.1f}-{max(loads):.1f}:"
    )
    print(f"  {'layout':<34s} {'s/step (median)':>15s} {'ratio':>6s} {'padding':>8s}")
    for name in configs:
        step = float(np.median(seconds[name]))
        print(f"  {name:<34s} {step:15.2f} {step / ref_step:5.2f}x {100 * padding[name]:7.1f}%")
    print("\nloss per step (last round), same seed, same batches:")
    names = list(configs)
    print("  step " + " ".join(f"{n[:28]:>30s}" for n in names))
    for index in range(steps):
        print(f"  {index + 1:4d} " + " ".join(f"{curves[n][index]:30.5f}" for n in names))
    worst = max(abs(a - b) for n in names[1:] for a, b in zip(curves[reference], curves[n]))
    print(f"  max |loss difference| {worst:.2e} (LoRA dropout draws differ with the chunk shapes)")


if __name__ == "__main__":
    main()
