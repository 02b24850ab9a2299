"""The preset tuning sweep of docs/localization.md: configurations x test trajectories x seeds.

Run on simulator seeds that no table uses (never the demo's), after one `vlmgloc evaluate` of the dataset
has built its semantic map and observation caches:

    python benchmarks/sweep_presets.py DATASET EVAL_OUT/maps/baseline OBS_DIR N_TRAJ N_SEEDS VARIANTS.json

VARIANTS.json maps a name to {"preset": ..., "overrides": {...}, "method": "vlmgloc"|"amcl"}. OBS_DIR holds
one ``obs-<sequence>.npz`` per test sequence (missing ones are computed with MiniLM). Prints global /
tracking success, T-ATE, W-ATE, coverage, time to converge and, for kidnap datasets, recovery figures.
"""

import json
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

from vlmgloc.config import Config, load_config
from vlmgloc.data import Dataset
from vlmgloc.eval.metrics import aggregate, aggregate_kidnap, kidnap_metrics, trajectory_metrics

_S = {}


def _setup(ds, mapdir, obsdir):
    from vlmgloc.semantic.semantic_map import SemanticMap

    d = Dataset.open(ds)
    sm = SemanticMap.load(mapdir, occupancy_map=d.map)
    _S.update(d=d, sm=sm, obsdir=obsdir, obs={}, frames={})


def _obs(seq):
    from vlmgloc.eval.observation_cache import ObservationTable

    if seq not in _S["obs"]:
        path = Path(_S["obsdir"]) / f"obs-{seq}.npz"
        if path.is_file():
            _S["obs"][seq] = ObservationTable.load(path).observations()
        else:
            from vlmgloc.semantic.encoder import load_encoder
            from vlmgloc.semantic.observations import SemanticObservationBuilder

            d = _S["d"]
            frames = _S["frames"].get(seq) or d.sequence(seq).load()
            cfg = load_config(d.domain)
            b = SemanticObservationBuilder(cfg, load_encoder(cfg.encoder), _S["sm"].class_names, d.camera, d.domain)
            o = b.build_observations(frames)
            t = ObservationTable.from_observations(o, [f.t for f in frames], _S["sm"].dim, len(_S["sm"].class_names))
            t.save(path, "k")
            _S["obs"][seq] = ObservationTable.load(path).observations()
    return _S["obs"][seq]


def _frames(seq):
    if seq not in _S["frames"]:
        _S["frames"][seq] = _S["d"].sequence(seq).load()
    return _S["frames"][seq]


def localize(cfg_dict, seq, seed, method):
    """One run of ``method`` on test sequence ``seq``: (the run, the ground-truth poses (N, 3))."""
    from vlmgloc.live import LiveLocalizer, LiveParams
    from vlmgloc.pipeline import replay_frames

    cfg = Config.model_validate(cfg_dict)
    fr = _frames(seq)
    obs = _obs(seq) if method != "amcl" else None
    live = LiveLocalizer(_S["d"].map, _S["sm"], cfg, params=LiveParams(method=method), seed=seed)
    return replay_frames(live, fr, obs), np.array([f.gt for f in fr])


def run_one(args):
    name, cfg_dict, seq, seed, method = args
    run, gt = localize(cfg_dict, seq, seed, method)
    t = run.t
    m = trajectory_metrics(run.estimates, gt, t)
    k = _S["d"].sequence(seq).event_times("kidnap")
    km = kidnap_metrics(run.estimates, gt, t, k[0]) if k else None
    return name, m, km


def main():
    ds, mapdir, obsdir, nseq, nseed = sys.argv[1], sys.argv[2], sys.argv[3], int(sys.argv[4]), int(sys.argv[5])
    variants = json.loads(Path(sys.argv[6]).read_text())
    d = Dataset.open(ds)
    Path(obsdir).mkdir(parents=True, exist_ok=True)
    seqs = d.test_names[:nseq]
    # precompute observations once (single process)
    _setup(ds, mapdir, obsdir)
    for s in seqs:
        _obs(s)
    jobs = []
    for name, spec in variants.items():
        cfg = load_config(spec.get("preset", d.domain), overrides=spec.get("overrides"))
        for s in seqs:
            for seed in range(nseed):
                jobs.append((name, cfg.to_dict(), s, seed, spec.get("method", "vlmgloc")))
    t0 = time.time()
    res = {}
    with ProcessPoolExecutor(2, initializer=_setup, initargs=(ds, mapdir, obsdir)) as ex:
        for name, m, km in ex.map(run_one, jobs, chunksize=2):
            res.setdefault(name, ([], []))[0].append(m)
            if km:
                res[name][1].append(km)
    for name, (ms, ks) in res.items():
        a = aggregate(ms)
        line = (
            f"{name:28s} glob {a.global_success:.2f} track {a.tracking_success:.2f} "
            f"tate {a.t_ate[0] if a.t_ate else float('nan'):.3f} wate {a.w_ate[0] if a.w_ate else float('nan'):.2f} "
            f"cov {a.coverage or float('nan'):.3f} ttc {a.time_to_converge_s or float('nan'):.1f}"
        )
        if ks:
            k = aggregate_kidnap(ks)
            line += f" | kid rec {k.recovered:.2f} med {k.median_time_to_recover_s or float('nan'):.1f}s trackafter {k.tracked_after:.2f} before {k.localized_before:.2f}"
        print(line, flush=True)
    print(f"{len(jobs)} runs in {time.time() - t0:.0f} s")


if __name__ == "__main__":
    main()
