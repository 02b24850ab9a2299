"""Global localization vs VLM latency on the simulator: blocking, naive async, delay-corrected async.

For each simulated latency L (seconds of data time from image capture to description):

- blocking: the paper's loop. A semantic frame's step waits for its description; frames that arrive
  meanwhile are not processed (the next step takes the newest frame, odometry jumps) and the pose
  reported meanwhile is the last one available.
- async-naive: the filter steps every frame on odometry + range; a description arriving L s later
  is applied as if the image had just been taken.
- async-delayed: as async, but applied as a delayed measurement (what the live core does:
  ``SemanticObservation.capture_offset``): particles weighted at their capture-time poses ``x_t ⊕ Δ⁻¹``,
  proposal seeds carried forward ``x_c ⊕ Δ``.

Both async modes queue descriptions through the live core's bag-time queue
(``vlmgloc.live.queue.InlinePerception``: answers usable ``latency`` s after capture, newest wins).

Prints global success rate and median time to converge per mode and latency.

    .venv/bin/python benchmarks/bench_vlm_latency.py --domain lab --trajectories 4 --seeds 2
"""

from __future__ import annotations

import argparse
import logging
import math
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from vlmgloc.config import preset
from vlmgloc.data import Dataset
from vlmgloc.eval.metrics import trajectory_metrics
from vlmgloc.filter.types import SemanticObservation
from vlmgloc.filter.vlm_gloc import VlmGlocLocalizer
from vlmgloc.geometry import se2_relative
from vlmgloc.live.queue import InlinePerception
from vlmgloc.perception import annotation_from_dict, scene_string_from_annotation

MODES = ("blocking", "async-naive", "async-delayed")


def observations_for(dataset: Dataset, name: str, config, encoder) -> tuple[list, list[SemanticObservation]]:  # noqa: ANN001
    frames = dataset.sequence(name).load()
    texts = []
    for frame in frames:
        annotation = annotation_from_dict(frame.annotation, dataset.domain) if frame.annotation else None
        texts.append(
            "" if annotation is None else scene_string_from_annotation(annotation, config.perception, dataset.camera)
        )
    embeddings = encoder.encode(texts)
    return frames, [SemanticObservation(e, None, s, f.t) for e, s, f in zip(embeddings, texts, frames)]


def run(mode: str, latency: float, frames, observations, occ, semantic_map, config, seed: int) -> np.ndarray:  # noqa: ANN001
    """Estimates (N, 3) as available at each frame's time (NaN rows: none)."""
    localizer = VlmGlocLocalizer(occ, semantic_map, config, np.random.default_rng(seed))
    interval = config.semantic.semantic_interval
    n = len(frames)
    estimates = np.full((n, 3), np.nan)
    if mode == "blocking":
        available: np.ndarray | None = None
        i, processed = 0, 0
        while i < n:
            frame = frames[i]
            semantic = observations[i] if processed % interval == 0 else None
            if available is not None:
                estimates[i] = available
            estimate = localizer.step(frame.odom_array(), frame.scan, semantic)
            processed += 1
            wait = latency if semantic is not None else 0.0
            j = i + 1
            while j < n and frames[j].t < frame.t + wait - 1e-9:
                if available is not None:
                    estimates[j] = available
                j += 1
            available = estimate.pose
            if wait == 0.0 and available is not None:
                estimates[i] = available
            i = j
        return estimates
    queue = InlinePerception(period_s=0.0, max_age_s=math.inf, latency_s=latency)
    odom_at_capture: dict[float, np.ndarray] = {}
    for i, frame in enumerate(frames):
        odom = frame.odom_array()
        if i % interval == 0:
            odom_at_capture[frame.t] = odom
            queue.submit(frame.t, lambda k=i: observations[k])
        ready = queue.take(frame.t)
        semantic = None
        if ready is not None:
            semantic = ready.observation
            offset = se2_relative(odom_at_capture[ready.capture_stamp], odom)
            if mode == "async-delayed" and not np.allclose(offset, 0.0):
                semantic = replace(semantic, capture_offset=offset)
        estimate = localizer.step(odom, frame.scan, semantic)
        if estimate.pose is not None:
            estimates[i] = estimate.pose
    return estimates


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--domain", default="lab", choices=["lab", "grocery"])
    parser.add_argument("--trajectories", type=int, default=4)
    parser.add_argument("--seeds", type=int, default=2)
    parser.add_argument("--latencies", default="0,2.5,5,10,15,20,25")
    parser.add_argument("--encoder", default="minilm", choices=["minilm", "hashing"])
    parser.add_argument("--sim-seed", type=int, default=3)
    parser.add_argument("--workdir", type=Path, default=None)
    args = parser.parse_args()
    logging.basicConfig(level=logging.WARNING)

    from vlmgloc.semantic.build import build_semantic_map
    from vlmgloc.sim import simulate

    workdir = args.workdir or Path(tempfile.mkdtemp(prefix="bench_vlm_latency_"))
    folder = workdir / f"{args.domain}-{args.sim_seed}-{args.trajectories}"
    started = time.perf_counter()
    dataset = (
        Dataset.open(folder)
        if (folder / "dataset.yaml").is_file()
        else simulate(
            args.domain,
            folder,
            seed=args.sim_seed,
            n_trajectories=args.trajectories,
            months_later=args.domain == "lab",
            progress=False,
        )
    )
    config = preset(args.domain)
    if args.encoder == "hashing":
        from vlmgloc.semantic.encoder import HashingEncoder

        encoder = HashingEncoder()
    else:
        from vlmgloc.semantic.encoder import load_encoder

        encoder = load_encoder(config.encoder)
    semantic_map = build_semantic_map(dataset, config, encoder, progress=False)
    sequences = [observations_for(dataset, name, config, encoder) for name in dataset.test_names]
    print(
        f"# {args.domain}: {len(sequences)} test trajectories x {args.seeds} seeds, encoder {args.encoder}, "
        f"setup {time.perf_counter() - started:.0f} s"
    )
    latencies = [float(v) for v in args.latencies.split(",")]
    print(f"{'latency_s':>9} {'mode':>14} {'global_success':>14} {'median_ttc_s':>12} {'runs':>5}")
    for latency in latencies:
        for mode in MODES:
            successes, ttc = 0, []
            runs = 0
            for frames, observations in sequences:
                gt = np.array([f.gt for f in frames], dtype=np.float64)
                t = np.array([f.t for f in frames])
                for seed in range(args.seeds):
                    est = run(mode, latency, frames, observations, dataset.map, semantic_map, config, seed)
                    metrics = trajectory_metrics(est, gt, t)
                    runs += 1
                    successes += metrics.global_success
                    if metrics.global_success and metrics.time_to_converge_s is not None:
                        ttc.append(metrics.time_to_converge_s)
            median = float(np.median(ttc)) if ttc else math.nan
            print(f"{latency:9.1f} {mode:>14} {successes / runs:14.2f} {median:12.1f} {runs:5d}", flush=True)


if __name__ == "__main__":
    main()
