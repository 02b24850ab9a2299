"""update-map on simulated change series: does refreshing the map from three update runs win back what change cost?

For each domain two worlds are simulated from one seed (so the mapping run and the map are the same):
``same`` (no change) and ``change`` (``--change`` of the quasi-static objects moved or removed; a grocery
restock). Both record ``--update-runs`` update runs (no gt) and ``--trajectories`` test runs with gt.
The map is built once from the mapping run; then VLM-GLoc localizes the test runs of

- ``same`` with the built map (the reference) and with the map updated from ``same``'s own update runs
  (no loss from updating),
- ``change`` with the built (stale) map and with the map updated from ``change``'s update runs
  (target: global and tracking success within 3 points of the reference).

The update runs are localized once with the built map through ``vlmgloc.map_update`` (the localizer's
own confidence gates them; their states and parsed sightings are kept in ``DATASET/update_estimates``),
then the update is timed from those (CPU seconds of this process, the same measure as the full build's),
and once more from the states alone (the runs' frames parsed again: states that came from elsewhere).
The full build (``build-map``'s work: landmarks, raycast, encoding, saving) runs first from an empty
embedding cache (``DOMAIN/embeddings-K.sqlite``), then again with every string cached; each timed update
starts from a copy of the cache as the builds left it (the localizing update's new strings are not in it,
so an update encodes what it would meet first on a robot). With ``--repeats N``
(hashing only) each cold build and each update is timed N times and the least CPU is kept. Also
reported: the update's cost against both builds, and how well the landmarks agree with the changed
world (present objects within 1 m of a landmark; landmarks left within 1 m of a spot an object left,
with no present object there).

    PYTHONPATH=src python benchmarks/bench_update_map.py --out /tmp/bench-update --domains lab grocery
"""

from __future__ import annotations

import argparse
import dataclasses
import itertools
import json
import shutil
import sqlite3
import time
from pathlib import Path
from typing import Any

import numpy as np
from scipy.spatial import cKDTree

from vlmgloc.config import load_config
from vlmgloc.data import Dataset
from vlmgloc.data.states import StateTrack
from vlmgloc.eval.metrics import trajectory_metrics, trust_metrics
from vlmgloc.localization import open_localization
from vlmgloc.map_update import RUNS_DIR, update_dataset_map
from vlmgloc.pipeline import run as localize
from vlmgloc.semantic.build import build_semantic_map
from vlmgloc.semantic.encoder import CachedEncoder, EmbeddingCache, load_encoder
from vlmgloc.semantic.landmarks import label_similarity
from vlmgloc.semantic.semantic_map import SemanticMap
from vlmgloc.sim.simulate import simulate


def _success(
    dataset: Dataset, semantic_map: SemanticMap, encoder: Any, config: Any, limit: int | None
) -> dict[str, Any]:
    """Global and tracking success (share of test runs) and the mean time to converge."""
    names = dataset.test_names[:limit] if limit else dataset.test_names
    runs, held = [], []
    for i, name in enumerate(names):
        frames = dataset.sequence(name).load()
        setup = open_localization(dataset, "vlmgloc", config, semantic_map=semantic_map, encoder=encoder)
        result = localize(dataset, name, "vlmgloc", config, seed=i, frames=frames, localization=setup)
        gt = np.array([f.gt for f in frames], dtype=np.float64)
        runs.append(trajectory_metrics(result.run.estimates, gt, result.run.t))
        track = StateTrack.from_states(result.run.states())
        trust = trust_metrics(track.t, track.poses, gt, track.converged, track.covariances)
        held.append((trust.held_right, trust.held_frames))
    return {
        "runs": len(runs),
        "global_success": float(np.mean([r.global_success for r in runs])),
        "tracking_success": float(np.mean([r.tracking_success for r in runs])),
        "held_share": sum(r for r, _ in held) / max(sum(f for _, f in held), 1),
        "per_run": [[bool(r.global_success), bool(r.tracking_success)] for r in runs],
    }


def _same_map(a: SemanticMap, b: SemanticMap) -> bool:
    """Whether two maps hold the same landmarks and scene strings (an update that changed nothing)."""
    return (
        [lm.to_dict() | {"id": 0} for lm in a.landmarks] == [lm.to_dict() | {"id": 0} for lm in b.landmarks]
        and a.strings == b.strings
        and np.array_equal(a.string_index, b.string_index)
    )


def _names(domain: str, obj: dict[str, Any]) -> str:
    return str(obj["attributes"].get("product_name", obj["description"])) if domain == "grocery" else obj["description"]


def _agreement(root: Path, semantic_map: SemanticMap, radius: float = 1.0) -> dict[str, int]:
    """How many present objects of the test world a landmark within ``radius`` names (label similarity >=
    0.5 to its label or a frequent variant), and how many landmarks within ``radius`` of a spot an object
    left (removed or moved away) still name that object with no such object present there."""
    domain = json.loads((root / "sim" / "world.json").read_text())["domain"]
    truth_path = root / "sim" / "world_test.json"
    if not truth_path.is_file():
        truth_path = root / "sim" / "world.json"
    truth = json.loads(truth_path.read_text())
    present = [o for o in truth["objects"] if o["perm"] != "D"]
    before = {o["id"]: o for o in json.loads((root / "sim" / "world.json").read_text())["objects"]}
    changes = truth.get("changes", {})
    vacated = [(before[i], tuple(before[i][k] for k in ("x", "y"))) for i in changes.get("removed", [])]
    vacated += [(before[m["id"]], tuple(m["from"])) for m in changes.get("moved", [])]
    landmarks = semantic_map.landmarks
    lm_xy = np.array([[m.x, m.y] for m in landmarks], dtype=np.float64).reshape(-1, 2)
    texts = [[t.split(", ")[0] if domain == "grocery" else t for t in [m.label, *m.variants[:12]]] for m in landmarks]
    tree = cKDTree(lm_xy)

    def named_near(name: str, xy: tuple[float, float]) -> list[int]:
        return [j for j in tree.query_ball_point(xy, radius) if max(label_similarity(name, t) for t in texts[j]) >= 0.5]

    covered = sum(bool(named_near(_names(domain, o), (o["x"], o["y"]))) for o in present)
    present_xy = np.array([[o["x"], o["y"]] for o in present], dtype=np.float64)
    present_names = [_names(domain, o) for o in present]
    stale: set[int] = set()
    for obj, spot in vacated:
        name = _names(domain, obj)
        still_there = any(
            label_similarity(name, present_names[k]) >= 0.5
            for k in np.flatnonzero(np.linalg.norm(present_xy - np.asarray(spot), axis=1) <= radius)
        )
        if not still_there:
            stale.update(named_near(name, spot))
    return {
        "present_objects": len(present),
        "present_named": covered,
        "vacated_spots": len(vacated),
        "stale_landmarks": len(stale),
    }


def _timed_build(dataset: Dataset, config: Any, encoder: Any, folder: Path) -> tuple[SemanticMap, float, float]:
    """The full build of the map from the mapping run, saved in ``folder`` as ``build-map`` does: the map,
    wall seconds, CPU seconds of this process."""
    wall, cpu = time.perf_counter(), time.process_time()
    semantic_map = build_semantic_map(dataset, config, encoder, progress=False)
    shutil.rmtree(folder, ignore_errors=True)
    semantic_map.save(folder)
    return semantic_map, time.perf_counter() - wall, time.process_time() - cpu


def _cache_snapshot(encoder: Any, path: Path) -> Path | None:
    """A copy of the encoder's embedding cache as it is now (None: the encoder caches nothing)."""
    if not isinstance(encoder, CachedEncoder):
        return None
    path.unlink(missing_ok=True)
    with sqlite3.connect(str(encoder.cache.path)) as source, sqlite3.connect(str(path)) as target:
        source.backup(target)
    return path


_cache_copies = itertools.count()


def _with_cache(setup: Any, snapshot: Path | None) -> Any:
    """``setup`` whose encoder starts from a copy of the cache ``snapshot`` (as the builds left it), so a
    timed update encodes every string it meets first, not finding those an earlier update of the same
    runs already cached; ``setup`` itself when the encoder caches nothing. Each copy is a new file (an
    earlier copy may still be open)."""
    if snapshot is None:
        return setup
    path = snapshot.with_name(f"{snapshot.stem}-copy{next(_cache_copies)}.sqlite")
    shutil.copyfile(snapshot, path)
    return dataclasses.replace(setup, encoder=CachedEncoder(setup.encoder.inner, EmbeddingCache(path)))


def _timed_update(dataset: Dataset, setup: Any, folder: Path, out: Path, estimates: Path) -> tuple[Any, float, float]:
    """``update-map --estimates``: the result, wall seconds, CPU seconds of this process."""
    shutil.rmtree(out, ignore_errors=True)
    wall, cpu = time.perf_counter(), time.process_time()
    update = update_dataset_map(dataset, setup, folder, out, estimates=estimates)
    return update, time.perf_counter() - wall, time.process_time() - cpu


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
    for stale in out.glob("embeddings*.sqlite*"):
        stale.unlink()
    builds = []
    for repeat in range(args.repeats):  # each from an empty embedding cache: the build encodes every string
        config.encoder.embedding_cache = str(out / f"embeddings-{repeat}.sqlite")
        encoder = load_encoder(config.encoder)
        builds.append(_timed_build(same, config, encoder, out / "built_map"))
    built = builds[0][0]
    build_s, build_cpu = min(b[1] for b in builds), min(b[2] for b in builds)
    _, warm_build_s, warm_build_cpu = _timed_build(same, config, encoder, out / "built_map")  # all strings cached
    snapshot = _cache_snapshot(encoder, out / "embeddings-built.sqlite")
    for root in roots.values():
        shutil.rmtree(root / "semantic_map", ignore_errors=True)
        built.save(root / "semantic_map")
    result: dict[str, Any] = {
        "domain": domain,
        "encoder": encoder.fingerprint,
        "full_build_s": round(build_s, 2),
        "full_build_cpu_s": round(build_cpu, 2),
        "warm_cache_build_cpu_s": round(warm_build_cpu, 2),
        "map_strings": len(built.strings) - 1,
        "map_cells": built.n_cells,
    }
    for kind, dataset in (("same", same), ("change", change)):
        folder = dataset.root / "semantic_map"
        setup = open_localization(dataset, "vlmgloc", config, semantic_map=built, encoder=encoder)
        updated_dir = dataset.root / "semantic_map_updated"
        estimates = dataset.root / "update_estimates"
        if not estimates.is_dir():  # localize the update runs once with the built map, keep their states
            shutil.rmtree(updated_dir, ignore_errors=True)
            first = update_dataset_map(dataset, setup, folder, updated_dir, seed=args.seed)
            shutil.copytree(updated_dir / RUNS_DIR, estimates)
            result[f"{kind}_localize_update_runs_s"] = round(first.report.localize_s, 2)
        updates = [
            _timed_update(dataset, _with_cache(setup, snapshot), folder, updated_dir, estimates)
            for _ in range(args.repeats)
        ]
        update, update_s, update_cpu = updates[0][0], min(u[1] for u in updates), min(u[2] for u in updates)
        states_only = out / f"{kind}_states_only"
        shutil.rmtree(states_only, ignore_errors=True)
        states_only.mkdir()
        for states in estimates.glob("*.states.jsonl"):
            shutil.copy(states, states_only / states.name)
        parsings = [
            _timed_update(dataset, _with_cache(setup, snapshot), folder, out / f"{kind}_parsing", states_only)
            for _ in range(args.repeats)
        ]
        parsing, parsing_cpu = parsings[0][0], min(p[2] for p in parsings)
        if not _same_map(parsing.semantic_map, update.semantic_map):
            raise RuntimeError(
                f"{domain}/{kind}: the update from the saved sightings differs from one parsing the runs"
            )
        report = update.report
        entry: dict[str, Any] = {
            "report": {k: v for k, v in report.to_dict().items() if k not in ("added", "moved", "retired")},
            "update_s": round(update_s, 2),
            "update_cpu_s": round(update_cpu, 2),
            "update_over_build_cpu": round(update_cpu / build_cpu, 3),
            "update_over_warm_cache_build_cpu": round(update_cpu / warm_build_cpu, 3),
            "update_parsing_runs_cpu_s": round(parsing_cpu, 2),
            "update_parsing_runs_over_build_cpu": round(parsing_cpu / build_cpu, 3),
            "agreement_before": _agreement(dataset.root, built),
            "agreement_after": _agreement(dataset.root, update.semantic_map),
        }
        if args.success:
            limit = args.test_runs or args.trajectories
            entry["built_map"] = _success(dataset, built, encoder, config, limit)
            entry["updated_map"] = (
                dict(entry["built_map"], same_map_as_built=True)
                if _same_map(built, update.semantic_map)  # nothing changed: the same seeds give the same runs
                else _success(dataset, update.semantic_map, encoder, config, limit)
            )
        result[kind] = entry
        print(json.dumps({domain: {kind: entry}}, indent=1), flush=True)
    return result


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out", required=True, help="work folder (simulated datasets are reused when present)")
    parser.add_argument("--domains", nargs="+", default=["lab", "grocery"])
    parser.add_argument("--trajectories", type=int, default=8)
    parser.add_argument("--test-runs", type=int, default=0, help="test runs to localize (0: --trajectories)")
    parser.add_argument("--update-runs", type=int, default=3)
    parser.add_argument("--change", type=float, default=0.6)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--encoder", choices=("hashing", "minilm"), default="hashing")
    parser.add_argument(
        "--repeats",
        type=int,
        default=1,
        help="time each build and update this many times and keep the least CPU (a shared machine's noise)",
    )
    parser.add_argument(
        "--no-success",
        dest="success",
        action="store_false",
        help="skip localizing the test runs (cost, landmarks only)",
    )
    args = parser.parse_args()
    if args.repeats < 1 or (args.repeats > 1 and args.encoder != "hashing"):
        parser.error("--repeats must be >= 1, and 1 with --encoder minilm (a repeated update finds its strings cached)")
    results = [bench_domain(domain, args) for domain in args.domains]
    path = Path(args.out) / "bench_update_map.json"
    path.write_text(json.dumps(results, indent=1))
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
