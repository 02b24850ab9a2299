"""Where a localizer's error lies: along-track / cross-track / heading while converged, and how often it is lost.

The sweep of ``sweep_presets.py`` (same arguments, same cached map and observations) with, per configuration,
the signed mean and median |.| of the along-track and cross-track error over converged frames (converged:
< 0.7 m and < pi/4, from the first convergence on), the median heading error, and the share of frames after
the first convergence that are not converged (translation or heading only). This is how the classic
likelihood field's forward bias with a forward depth camera was found (docs/localization.md, "Which
distance field"):

    python benchmarks/error_decomposition.py DATASET EVAL_OUT/maps/baseline OBS_DIR N_TRAJ N_SEEDS VARIANTS.json [WORKERS]
"""

import json
import sys
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import sweep_presets as sp
from vlmgloc.config import load_config
from vlmgloc.eval.metrics import aggregate, pose_errors, trajectory_metrics


def one(args):
    name, cfg_dict, seq, seed = args
    run, gt = sp.localize(cfg_dict, seq, seed, "vlmgloc")
    est = run.estimates
    m = trajectory_metrics(est, gt, run.t)
    d = est[:, :2] - gt[:, :2]
    c, s = np.cos(gt[:, 2]), np.sin(gt[:, 2])
    along = d[:, 0] * c + d[:, 1] * s
    cross = -d[:, 0] * s + d[:, 1] * c
    e, r = pose_errors(est, gt)
    return name, m, along, cross, r, e


if __name__ == "__main__":
    ds, mapdir, obsdir, nseq, nseed = sys.argv[1:6]
    variants = json.loads(open(sys.argv[6]).read())
    d = sp.Dataset.open(ds)
    sp._setup(ds, mapdir, obsdir)
    jobs = []
    for name, spec in variants.items():
        cfg = load_config(spec.get("preset", d.domain), overrides=spec.get("overrides"))
        for sq in d.test_names[: int(nseq)]:
            for seed in range(int(nseed)):
                jobs.append((name, cfg.to_dict(), sq, seed))
    res = {}
    with ProcessPoolExecutor(
        int(sys.argv[7]) if len(sys.argv) > 7 else 1, initializer=sp._setup, initargs=(ds, mapdir, obsdir)
    ) as ex:
        for name, m, al, cr, r, e in ex.map(one, jobs):
            res.setdefault(name, []).append((m, al, cr, r, e))
    for name, rows in res.items():
        a = aggregate([x[0] for x in rows])
        conv_al, conv_cr, conv_r, lost_t, lost_r = [], [], [], 0, 0
        nafter = 0
        for m, al, cr, r, e in rows:
            if m.first_converged is None:
                continue
            sl = slice(m.first_converged, None)
            ok = (e[sl] < 0.7) & (r[sl] < np.pi / 4)
            conv_al += list(al[sl][ok])
            conv_cr += list(cr[sl][ok])
            conv_r += list(r[sl][ok])
            bad = ~ok & np.isfinite(e[sl])
            nafter += np.isfinite(e[sl]).sum()
            lost_t += int(np.sum(bad & (e[sl] >= 0.7)))
            lost_r += int(np.sum(bad & (e[sl] < 0.7)))
        print(
            f"{name:24s} glob {a.global_success:.2f} track {a.tracking_success:.2f} tate {a.t_ate[0] if a.t_ate else float('nan'):.3f} "
            f"| conv along mean {np.mean(conv_al):+.3f} med|.| {np.median(np.abs(conv_al)):.3f} cross mean {np.mean(conv_cr):+.3f} med|.| {np.median(np.abs(conv_cr)):.3f} head med {np.degrees(np.median(conv_r)):.1f}deg "
            f"| lost share {(lost_t + lost_r) / max(nafter, 1):.3f} (trans {lost_t / max(nafter, 1):.3f}, heading-only {lost_r / max(nafter, 1):.3f})",
            flush=True,
        )
