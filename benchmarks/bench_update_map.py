"""update-map on simulated change series: does refreshing the map from three update runs win back what change cost?

For each domain two worlds are simulated from one seed (so the mapping run and the map are the same):
``same`` (no change) and ``change`` (``--change`` of the quasi-static objects moved or removed; a grocery
restock). Both record ``--update-runs`` update runs (no gt) and ``--trajectories`` test runs with gt.
The map is built once from the mapping run; then VLM-GLoc localizes the test runs of

- ``same`` with the built map (the reference) and with the map updated from ``same``'s own update runs
  (no loss from updating),
- ``change`` with the built (stale) map and with the map updated from ``change``'s update runs
  (target: global and tracking success within 3 points of the reference).

The update runs are localized with the built map through ``vlmgloc.map_update`` (the localizer's own
confidence gates them). Also reported: the update's cost against the full build, and how well the
landmarks agree with the changed world (present objects within 1 m of a landmark; landmarks left within
1 m of a spot an object left, with no present object there).

    PYTHONPATH=src python benchmarks/bench_update_map.py --out /tmp/bench-update --domains lab grocery
"""

from __future__ import annotations

import argparse
import json
import shutil
import time
from pathlib import Path
from typing import Any

import numpy as np

from vlmgloc.config import load_config
from vlmgloc.data import Dataset
from vlmgloc.eval.metrics import trajectory_metrics
from vlmgloc.map_update import update_dataset_map
from vlmgloc.pipeline import run as localize
from vlmgloc.semantic.build import build_semantic_map
from vlmgloc.semantic.encoder import load_encoder
from vlmgloc.semantic.semantic_map import SemanticMap
from vlmgloc.sim.simulate import simulate


def _success(
    dataset: Dataset, semantic_map: SemanticMap, encoder: Any, config: Any, limit: int | None
) -> dict[str, Any]:
    """Global and tracking success (share of test runs) and the mean time to converge."""
    names = dataset.test_names[:limit] if limit else dataset.test_names
    runs = []
    for i, name in enumerate(names):
        frames = dataset.sequence(name).load()
        result = localize(
            dataset, name, "vlmgloc", config, seed=i, frames=frames, semantic_map=semantic_map, encoder=encoder
        )
        gt = np.array([f.gt for f in frames], dtype=np.float64)
        runs.append(trajectory_metrics(result.run.estimates, gt, result.run.t))
    return {
        "runs": len(runs),
        "global_success": float(np.mean([r.global_success for r in runs])),
        "tracking_success": float(np.mean([r.tracking_success for r in runs])),
        "per_run": [[bool(r.global_success), bool(r.tracking_success)] for r in runs],
    }


def _agreement(root: Path, semantic_map: SemanticMap, radius: float = 1.0) -> dict[str, int]:
    """Present objects of the test world with a landmark within ``radius``; landmarks left at vacated spots."""
    truth_path = root / "sim" / "world_test.json"
    if not truth_path.is_file():
        truth_path = root / "sim" / "world.json"
    truth = json.loads(truth_path.read_text())
    present = np.array([[o["x"], o["y"]] for o in truth["objects"] if o["perm"] != "D"], dtype=np.float64)
    changes = truth.get("changes", {})
    before = {o["id"]: (o["x"], o["y"]) for o in json.loads((root / "sim" / "world.json").read_text())["objects"]}
    vacated = [before[i] for i in changes.get("removed", [])] + [tuple(m["from"]) for m in changes.get("moved", [])]
    lm = np.array([[m.x, m.y] for m in semantic_map.landmarks], dtype=np.float64).reshape(-1, 2)
    d_obj = np.linalg.norm(present[:, None, :] - lm[None, :, :], axis=2)
    covered = int(np.sum(d_obj.min(axis=1) <= radius)) if lm.size else 0
    stale = 0
    if vacated and lm.size:
        spots = np.asarray(vacated, dtype=np.float64)
        near_spot = np.linalg.norm(lm[:, None, :] - spots[None, :, :], axis=2).min(axis=1) <= radius
        near_object = d_obj.min(axis=0) <= radius
        stale = int(np.sum(near_spot & ~near_object))
    return {"present_objects": len(present), "present_covered": covered, "stale_landmarks": stale}


def _timed_build(dataset: Dataset, config: Any, encoder: Any) -> tuple[SemanticMap, float]:
    started = time.perf_counter()
    semantic_map = build_semantic_map(dataset, config, encoder, progress=False)
    return semantic_map, time.perf_counter() - started


def bench_domain(domain: str, args: argparse.Namespace) -> dict[str, Any]:
    out = Path(args.out) / domain
    roots = {"same": out / "same", "change": out / "change"}
    for kind, root in roots.items():
        if not (root / "dataset.yaml").is_file():
            shutil.rmtree(root, ignore_errors=True)
            simulate(
                domain,
                root,
                seed=args.seed,
                n_trajectories=args.trajectories,
                change_fraction=args.change if kind == "change" else None,
                update_runs=args.update_runs,
                progress=False,
            )
    same, change = Dataset.open(roots["same"]), Dataset.open(roots["change"])
    config = load_config(domain)
    config.encoder.model = "hashing" if args.encoder == "hashing" else config.encoder.model
    encoder = load_encoder(config.encoder)
    built, build_s = _timed_build(same, config, encoder)
    for root in roots.values():
        shutil.rmtree(root / "semantic_map", ignore_errors=True)
        built.save(root / "semantic_map")
    result: dict[str, Any] = {"domain": domain, "encoder": encoder.fingerprint, "full_build_s": round(build_s, 2)}
    for kind, dataset in (("same", same), ("change", change)):
        folder = dataset.root / "semantic_map"
        updated_dir = dataset.root / "semantic_map_updated"
        shutil.rmtree(updated_dir, ignore_errors=True)
        update = update_dataset_map(dataset, built, folder, updated_dir, config, encoder, seed=args.seed)
        report = update.report
        entry: dict[str, Any] = {
            "report": {k: v for k, v in report.to_dict().items() if k not in ("added", "moved", "retired")},
            "update_s": round(report.evidence_s + report.rebuild_s, 2),
            "update_over_build": round((report.evidence_s + report.rebuild_s) / build_s, 3),
            "update_with_localization_over_build": round(
                (report.localize_s + report.evidence_s + report.rebuild_s) / build_s, 3
            ),
            "agreement_before": _agreement(dataset.root, built),
            "agreement_after": _agreement(dataset.root, update.semantic_map),
            "built_map": _success(dataset, built, encoder, config, args.trajectories),
            "updated_map": _success(dataset, update.semantic_map, encoder, config, args.trajectories),
        }
        result[kind] = entry
        print(json.dumps({domain: {kind: entry}}, indent=1), flush=True)
    return result


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out", required=True, help="work folder (simulated datasets are reused when present)")
    parser.add_argument("--domains", nargs="+", default=["lab", "grocery"])
    parser.add_argument("--trajectories", type=int, default=8)
    parser.add_argument("--update-runs", type=int, default=3)
    parser.add_argument("--change", type=float, default=0.6)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--encoder", choices=("hashing", "minilm"), default="hashing")
    args = parser.parse_args()
    results = [bench_domain(domain, args) for domain in args.domains]
    path = Path(args.out) / "bench_update_map.json"
    path.write_text(json.dumps(results, indent=1))
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
