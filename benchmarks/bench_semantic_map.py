"""Semantic map build and retrieval speed on a lab-size simulated world (24 heading bins).

Prints the seconds of each build stage (landmark fusion, visibility raycast + scene strings, encoding)
and of the whole build, the number of distinct scene strings encoded, and the query-side costs:
top-400 retrieval (numpy and faiss), ``similarity`` and ``cell_of`` for 1500 particles.

    .venv/bin/python benchmarks/bench_semantic_map.py [--encoder minilm|hashing] [--seed 0] [--data DIR]

The dataset comes from ``vlmgloc.sim.simulate("lab", ...)`` (cached in ``--data``); where the
simulator is not available, the landmarks are the objects of ``vlmgloc.sim.make_lab_world``
(no fusion stage), and where that is missing too the script says so and stops.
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
os.environ.setdefault("TOKENIZERS_PARALLELISM", "false")


def _timed(label: str, fn, *args, **kwargs):
    started = time.perf_counter()
    result = fn(*args, **kwargs)
    elapsed = time.perf_counter() - started
    print(f"  {label:<38s} {elapsed:8.2f} s")
    return result, elapsed


def _ms(fn, repeat: int = 20) -> float:
    fn()
    started = time.perf_counter()
    for _ in range(repeat):
        fn()
    return (time.perf_counter() - started) / repeat * 1e3


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--encoder", default="minilm", choices=["minilm", "hashing"])
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--data", type=Path, default=Path(tempfile.gettempdir()) / "vlmgloc-bench-lab")
    args = parser.parse_args()

    from vlmgloc.config import EncoderConfig, preset
    from vlmgloc.semantic.build import cell_scenes, class_vectors_of, encode_unique
    from vlmgloc.semantic.encoder import load_encoder
    from vlmgloc.semantic.landmarks import Landmark, build_landmarks
    from vlmgloc.semantic.pose_grid import PoseGrid
    from vlmgloc.semantic.semantic_map import SemanticMap
    from vlmgloc.semantic.visibility import visible_landmarks

    config = preset("lab")
    cfg = config.semantic_map
    dataset = None
    try:
        from vlmgloc.sim import simulate
    except ImportError:
        simulate = None
    if simulate is not None:
        folder = args.data / f"seed{args.seed}"
        if (folder / "dataset.yaml").is_file():
            from vlmgloc.data import Dataset

            dataset = Dataset.open(folder)
        else:
            print(f"simulating the lab world into {folder} (not timed) ...")
            dataset = simulate("lab", folder, seed=args.seed, n_trajectories=1, progress=False)
        occupancy = dataset.map
        source = f"simulated lab dataset {folder}"
    else:
        try:
            from vlmgloc.sim import make_lab_world
            from vlmgloc.sim.config import LabWorldConfig
        except ImportError:
            print("no simulator (vlmgloc.sim) available: nothing to benchmark", file=sys.stderr)
            return 1
        world = make_lab_world(LabWorldConfig(), np.random.default_rng(args.seed))
        occupancy = world.occupancy()
        source = "lab world objects (vlmgloc.sim.make_lab_world; no VLM, no fusion)"

    print(f"source: {source}")
    print(
        f"map: {occupancy.width}x{occupancy.height} cells at {occupancy.resolution} m; "
        f"grid {cfg.grid_spacing_m} m x {cfg.heading_bins} headings; encoder {args.encoder}"
    )
    total_started = time.perf_counter()
    encoder, t_load = _timed(
        "load encoder",
        load_encoder,
        EncoderConfig(model="hashing" if args.encoder == "hashing" else "all-MiniLM-L6-v2"),
    )
    if dataset is not None:
        landmarks, t_fuse = _timed("detections + landmark fusion", build_landmarks, dataset, config.perception, cfg)
    else:
        landmarks = [
            Landmark(i, o.x, o.y, o.description, o.perm, o.cls) for i, o in enumerate(world.objects) if o.perm != "D"
        ]
        t_fuse = 0.0
    grid = PoseGrid.over_free_space(occupancy, cfg.grid_spacing_m, cfg.heading_bins, cfg.clearance_m)
    xy = np.array([[lm.x, lm.y] for lm in landmarks])
    table, t_vis = _timed(
        "visibility (FOV + raycast)",
        visible_landmarks,
        grid.xy,
        grid.heading_bins,
        xy,
        occupancy,
        cfg.fov_deg,
        cfg.max_range_m,
    )
    p = config.perception
    scenes, t_str = _timed(
        "scene strings", cell_scenes, table, grid.n_cells, landmarks, p.include_perm_tags, p.max_scene_items
    )
    embeddings, t_enc = _timed("encoding distinct strings", encode_unique, scenes.strings, encoder, 256, False)
    from vlmgloc.perception.classes import class_vocabulary

    vectors, t_cls = _timed("class vectors", class_vectors_of, table, grid.n_cells, landmarks, class_vocabulary("lab"))
    semantic_map = SemanticMap(
        grid,
        scenes.string_index,
        scenes.strings,
        embeddings,
        class_vocabulary("lab"),
        vectors,
        landmarks,
        encoder.name,
        encoder.fingerprint,
        occupancy.content_hash,
    )
    total = time.perf_counter() - total_started
    n_strings = len(scenes.strings) - 1
    lengths = [len(s) for s in scenes.strings[1:]] or [0]
    print(
        f"cells: {semantic_map.n_cells} ({grid.n_xy} positions), landmarks: {len(landmarks)}, "
        f"visible entries: {len(table)}"
    )
    print(
        f"distinct scene strings encoded: {n_strings} (mean {np.mean(lengths):.0f} chars, "
        f"{n_strings / max(t_enc, 1e-9):.0f} strings/s)"
    )
    print(
        f"BUILD TOTAL: {total:.1f} s (encoder load {t_load:.1f}, fusion {t_fuse:.1f}, visibility {t_vis:.1f}, "
        f"strings {t_str:.1f}, encoding {t_enc:.1f}, class vectors {t_cls:.1f})"
    )

    rng = np.random.default_rng(1)
    query = embeddings[rng.integers(1, len(scenes.strings))] + 0.1 * rng.normal(size=embeddings.shape[1])
    particles = occupancy.sample_free(1500, rng)
    print(f"top-400 retrieval numpy: {_ms(lambda: semantic_map.top_k(query, 400)):.2f} ms")
    print(f"top-400 retrieval faiss: {_ms(lambda: semantic_map.top_k(query, 400, backend='faiss')):.2f} ms")
    print(f"similarity, 1500 particles: {_ms(lambda: semantic_map.similarity(query, particles), 200):.3f} ms")
    print(f"cell_of, 1500 particles: {_ms(lambda: semantic_map.cell_of(particles), 200):.3f} ms")
    return 0


if __name__ == "__main__":
    sys.exit(main())
