"""At each claim of dumped runs, does the map hold a look-alike place? (docs/localization.md, "Look-alike places")

Reads the per-frame records that ``confidence_analysis.py --dump`` writes (runs made *without* the look-alike
check), and at each claim onset (a frame that says ``converged`` after one that did not; the first three of a
run) searches the map with ``vlmgloc.filter.lookalike.LookalikeSearch`` for places where that frame's scan fits
within ``estimate.lookalike_fit_margin`` of the claimed pose, then applies VLM-GLoc's semantic step (the last
``lookalike_observations`` observations up to the frame, each where the place and the claimed pose stood at its
capture, median of ``alpha * tau * cos`` gaps against ``lookalike_semantic_margin``). Prints, for right and for
wrong claims (wrong: > 0.7 m or > pi/4 off), how often a look-alike is found and how often it survives the
semantic step, and for wrong claims whether the true pose was among the places and fit the scan better.

    python benchmarks/lookalike_claims.py DATASET SEMANTIC_MAP OBS_DIR DUMP.pkl

OBS_DIR holds the observation cache ``confidence_analysis.py`` made (``obs-<sequence>.npz``).
"""

import pickle
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import sweep_presets as sp
from vlmgloc.config import load_config
from vlmgloc.filter.lookalike import LookalikeSearch, median_semantic_gap
from vlmgloc.filter.range_model import LikelihoodField, PreparedScan
from vlmgloc.filter.semantic_model import SemanticQuery
from vlmgloc.geometry import angle_diff

ONSETS_PER_RUN = 3


def semantic_gaps(obs, odom, i, mode, places, cfg):
    """VLM-GLoc's median gap (``median_semantic_gap``) over the last observations up to frame ``i``, or None."""
    frames = [j for j in range(i, -1, -1) if obs[j] is not None and obs[j].embedding is not None]
    scale = cfg.semantic.alpha * cfg.semantic.temperature
    return median_semantic_gap(
        mode,
        places,
        [(obs[j], odom[j]) for j in frames[: cfg.estimate.lookalike_observations]],
        odom[i],
        lambda o, poses: scale * SemanticQuery(sp._S["sm"], o.embedding).cosine(poses),
    )


def main():
    dataset, semantic_map, obs_dir, dump = sys.argv[1:5]
    sp._setup(dataset, semantic_map, obs_dir)
    d = sp._S["d"]
    cfg = load_config(d.domain)
    search = LookalikeSearch(LikelihoodField(d.map, cfg.range_model), d.map, cfg.estimate.jump_m)
    records = next(iter(pickle.loads(Path(dump).read_bytes()).values()))
    found = {True: [], False: []}
    truth_found, truth_better = [], []
    for rec in records:
        frames, obs = sp._frames(rec["sequence"]), sp._obs(rec["sequence"])
        odom = np.array([f.odom for f in frames])
        claimed = np.asarray(rec["converged"], bool)
        onsets = np.flatnonzero(claimed & ~np.r_[False, claimed[:-1]])[:ONSETS_PER_RUN]
        for i in onsets:
            if frames[i].scan is None:
                continue
            pose, gt = np.asarray(rec["pose"][i], float), np.asarray(rec["gt"][i], float)
            right = bool(np.hypot(*(pose[:2] - gt[:2])) <= 0.7 and abs(float(angle_diff(pose[2], gt[2]))) <= np.pi / 4)
            places = search.search(pose, PreparedScan.from_scan(frames[i].scan, cfg.range_model.max_beams))
            close = places.within(cfg.estimate.lookalike_fit_margin)
            gaps = semantic_gaps(obs, odom, i, places.mode_pose, places.poses, cfg)
            kept = close if gaps is None else close & (gaps >= -cfg.estimate.lookalike_semantic_margin)
            found[right].append((bool(close.any()), bool(kept.any())))
            if not right:
                at_truth = np.hypot(places.poses[:, 0] - gt[0], places.poses[:, 1] - gt[1]) < 0.7
                truth_found.append(bool(at_truth.any()))
                truth_better.append(bool(at_truth.any() and places.fits[at_truth].max() > places.mode_fit))
    for right in (True, False):
        rows = np.array(found[right], dtype=bool).reshape(-1, 2)
        name = "right" if right else "wrong"
        if len(rows):
            print(
                f"{name} claims {len(rows)}: a place within the fit margin {rows[:, 0].mean():.0%}, "
                f"surviving the semantic step {rows[:, 1].mean():.0%}"
            )
    if truth_found:
        print(
            f"wrong claims: the true pose among the places {sum(truth_found)}/{len(truth_found)}, "
            f"fitting the scan better than the claim {sum(truth_better)}/{len(truth_found)}"
        )


if __name__ == "__main__":
    main()
