"""Landmark fusion against the simulator's ground-truth objects, and the scene strings it leads to.

Fuses the mapping detections of a simulated dataset twice, by centre distance only (the linkage split)
and with the merge by extent, and prints for each: landmarks, ground-truth objects represented, objects
split into several landmarks (and the extra landmarks that makes), objects absorbed into another
object's landmark, landmarks of no object (VLM hallucinations, far outliers), fusion seconds and the
number of distinct scene strings of the semantic map.

Each detection is attributed to the ground-truth object nearest to it (distance to the object's extent:
its width along its surface, or a disc for free-standing objects) among those within 1 m whose
description shares words with the detection's label (token Dice >= 0.25); a landmark stands for the
object most of its detections are attributed to.

    .venv/bin/python benchmarks/bench_landmarks.py [--data DIR] [--seed 2] [--no-months-later]

Defaults: the demo's lab (seed 2, month-later change), simulated into ``--data`` once (not timed).
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from collections import Counter
from pathlib import Path

import numpy as np

_MATCH_DISTANCE_M = 1.0
_MATCH_DICE = 0.25


def extent_distance(points: np.ndarray, obj: dict) -> np.ndarray:
    """Distance of points (N, 2) to an object's horizontal extent (segment along its surface, or disc)."""
    centre = np.array([obj["x"], obj["y"]], dtype=np.float64)
    half = 0.5 * float(obj["width_m"])
    offset = points - centre
    if obj.get("normal") is None:
        return np.maximum(np.linalg.norm(offset, axis=1) - half, 0.0)
    along = np.array([np.cos(obj["normal"] + np.pi / 2), np.sin(obj["normal"] + np.pi / 2)])
    t = np.clip(offset @ along, -half, half)
    return np.linalg.norm(offset - t[:, None] * along[None, :], axis=1)


def attribute(detections, objects: list[dict]) -> np.ndarray:
    """Ground-truth object index of each detection (-1: none near with a similar description)."""
    from vlmgloc.semantic.landmarks import label_similarity

    texts = sorted(set(detections.texts))
    code = {t: i for i, t in enumerate(texts)}
    dice = np.array([[label_similarity(t, o["description"]) for o in objects] for t in texts])
    text_id = np.array([code[t] for t in detections.texts])
    distance = np.column_stack([extent_distance(detections.xy, o) for o in objects])
    cost = np.where((distance <= _MATCH_DISTANCE_M) & (dice[text_id] >= _MATCH_DICE), distance - dice[text_id], np.inf)
    best = np.argmin(cost, axis=1)
    return np.where(np.isfinite(cost[np.arange(len(best)), best]), best, -1)


def score(member_of: np.ndarray, truth: np.ndarray, frames: np.ndarray, n_landmarks: int) -> dict[str, int]:
    """Objects represented, split, absorbed; landmarks of no object (see the module docstring)."""
    majority = np.full(n_landmarks, -1)
    for lm in range(n_landmarks):
        owners = truth[member_of == lm]
        owners = owners[owners >= 0]
        if owners.size and np.mean(truth[member_of == lm] >= 0) >= 0.5:
            majority[lm] = np.bincount(owners).argmax()
    counts = Counter(majority[majority >= 0].tolist())
    represented = set(counts)
    absorbed = set()
    for lm in range(n_landmarks):
        inside = (member_of == lm) & (truth >= 0) & (truth != majority[lm])
        for obj in np.unique(truth[inside]).tolist():
            if obj not in represented and np.unique(frames[inside & (truth == obj)]).size >= 3:
                absorbed.add(obj)
    return {
        "landmarks": n_landmarks,
        "objects represented": len(represented),
        "objects split": sum(v >= 2 for v in counts.values()),
        "extra landmarks": sum(v - 1 for v in counts.values()),
        "objects absorbed": len(absorbed),
        "landmarks of no object": int(np.sum(majority < 0)),
    }


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--data", type=Path, default=Path(tempfile.gettempdir()) / "vlmgloc-bench-lab-demo")
    parser.add_argument("--seed", type=int, default=2)
    parser.add_argument("--no-months-later", action="store_true")
    args = parser.parse_args()

    from vlmgloc.config import preset
    from vlmgloc.data import Dataset
    from vlmgloc.semantic.build import cell_scenes
    from vlmgloc.semantic.detections import camera_mount_of, detections_from_dataset
    from vlmgloc.semantic.landmarks import fuse_detections_with_members
    from vlmgloc.semantic.pose_grid import PoseGrid
    from vlmgloc.semantic.visibility import resolve_camera_visibility, visible_landmarks

    if not (args.data / "dataset.yaml").is_file():
        from vlmgloc.sim import simulate

        print(f"simulating the lab (seed {args.seed}) into {args.data} (not timed) ...")
        simulate(
            "lab", args.data, seed=args.seed, n_trajectories=1, months_later=not args.no_months_later, progress=False
        )
    dataset = Dataset.open(args.data)
    world = args.data / "sim" / "world.json"
    if not world.is_file():
        print(f"{world} is missing: this benchmark needs a dataset written by vlmgloc simulate")
        return 1
    objects = json.loads(world.read_text())["objects"]
    config = preset(dataset.domain)
    cfg, p = config.semantic_map, config.perception
    started = time.perf_counter()
    detections = detections_from_dataset(dataset, p)
    print(
        f"{dataset.root}: {len(objects)} ground-truth objects, {len(detections)} placed detections "
        f"({time.perf_counter() - started:.1f} s)"
    )
    truth = attribute(detections, objects)
    print(f"detections attributed to an object: {100 * np.mean(truth >= 0):.1f}%")
    grid = PoseGrid.over_free_space(dataset.map, cfg.grid_spacing_m, cfg.heading_bins, cfg.clearance_m)
    view = resolve_camera_visibility(cfg, dataset.camera)
    rows = {}
    for name, merge in (("centre distance only", False), ("merged by extent", True)):
        started = time.perf_counter()
        landmarks, member_of = fuse_detections_with_members(detections, cfg, merge_by_extent=merge)
        seconds = time.perf_counter() - started
        xy = np.array([[lm.x, lm.y] for lm in landmarks], dtype=np.float64).reshape(-1, 2)
        table = visible_landmarks(
            grid.xy, grid.heading_bins, xy, dataset.map, view.fov_deg, view.max_range_m, mount=camera_mount_of(dataset)
        )
        scenes = cell_scenes(table, grid.n_cells, landmarks, p.include_perm_tags, p.max_scene_items)
        rows[name] = {
            **score(member_of, truth, detections.frames, len(landmarks)),
            "distinct scene strings": len(scenes.strings) - 1,
            "fusion s": round(seconds, 1),
        }
    names = list(rows)
    print(f"\n{'':<26s}" + "".join(f"{n:>24s}" for n in names))
    for key in rows[names[0]]:
        print(f"{key:<26s}" + "".join(f"{rows[n][key]:>24}" for n in names))
    print(f"(pose cells: {grid.n_cells})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
