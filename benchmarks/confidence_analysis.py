"""Does a localizer stay on the pose once found, and is its confidence right? (docs/robot.md, "What converged means")

The sweep of ``sweep_presets.py`` (same arguments, same cached map and observations), each run through the live
core exactly as ``vlmgloc evaluate`` runs it, keeping what it published and what the filter said at every frame. Per configuration it prints, over all runs (held, false-confident, ellipse and confident - right from
``vlmgloc.eval.metrics.trust_metrics``, the shares pooled over the runs' frames):

* held: share of the frames from the first right one (< 0.7 m and < pi/4) on that are right (no pose: not right);
* W-ATE (m), global and tracking success (``vlmgloc.eval.metrics``);
* false-confident: share of the frames from the first confident or first right one on (whichever comes first)
  whose published state is ``converged`` while the pose is wrong;
* ellipse: share of the confident frames whose x-y error lies inside their own 95 % covariance ellipse;
* confident - right: mean seconds from the first right frame to the first confident one (runs with both);
  beside it the claim's wait on a right pose (``TrustMetrics.claim_wait_s``: from the start of the unbroken
  right stretch that runs into the first claim, runs whose first claim is right) and how many runs touched
  the right pose and left it before that stretch;
* left: how often a run leaves a right pose for a wrong one (per run), and how many of those leaves
  follow a recovery injection within 10 frames;
* withheld: over the filter steps from the first right frame to the first confident one, and over the
  right but unclaimed steps after it, which check kept ``converged`` back (``LivePose.withheld``: the
  filter's first check that said no, or ``recovered``, a step that re-injected particles), as shares of
  those steps;
* on a kidnap dataset (``simulate --kidnap``): the share of runs that recover and the median time to;
* beside held and false-confident, a 90 % interval from resampling the runs (``RUN_DRAWS`` draws with
  replacement, seed 0): one run in eight can move a kidnap set by several points, so a change whose
  figure stays inside the other's interval has not been shown to differ.

    python benchmarks/confidence_analysis.py DATASET EVAL_OUT/maps/baseline OBS_DIR N_TRAJ N_SEEDS VARIANTS.json [WORKERS]

``--dump FILE.pkl`` also writes the per-frame records; ``--encoder hashing`` computes missing observations
with the hashing test encoder (for a map built with ``vlmgloc build-map --encoder hashing``).
"""

import json
import pickle
import sys
from collections import Counter
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import sweep_presets as sp
from vlmgloc.config import Config, load_config
from vlmgloc.eval.metrics import (
    aggregate,
    aggregate_kidnap,
    convergence_mask,
    kidnap_metrics,
    trajectory_metrics,
    trust_metrics,
)

RUN_DRAWS = 1000


def pooled_share(counts):
    """sum(numerators) / sum(denominators) of per-run ``(numerator, denominator)`` pairs (0 when empty)."""
    num, den = np.asarray(counts, dtype=float).reshape(-1, 2).sum(axis=0)
    return num / max(den, 1.0)


def run_interval(counts, draws=RUN_DRAWS, seed=0):
    """5th and 95th percentile of :func:`pooled_share` over the runs drawn with replacement."""
    pairs = np.asarray(counts, dtype=float).reshape(-1, 2)
    if len(pairs) == 0:
        return float("nan"), float("nan")
    picks = np.random.default_rng(seed).integers(0, len(pairs), size=(draws, len(pairs)))
    shares = pairs[picks, 0].sum(axis=1) / np.maximum(pairs[picks, 1].sum(axis=1), 1.0)
    low, high = np.percentile(shares, [5, 95])
    return float(low), float(high)


def _observations(seq, encoder_model):
    """The cached observations of ``seq`` (computed with ``encoder_model`` when missing)."""
    if encoder_model is None:
        return sp._obs(seq)
    path = Path(sp._S["obsdir"]) / f"obs-{seq}.npz"
    if not path.is_file():
        from vlmgloc.eval.observation_cache import ObservationTable
        from vlmgloc.semantic.encoder import load_encoder
        from vlmgloc.semantic.observations import SemanticObservationBuilder

        d, sm = sp._S["d"], sp._S["sm"]
        cfg = load_config(d.domain, overrides={"encoder": {"model": encoder_model}})
        builder = SemanticObservationBuilder(cfg, load_encoder(cfg.encoder), sm.class_names, d.camera, d.domain)
        frames = sp._frames(seq)
        table = ObservationTable.from_observations(
            builder.build_observations(frames), [f.t for f in frames], sm.dim, len(sm.class_names)
        )
        table.save(path, encoder_model)
    return sp._obs(seq)


class _FilterRecorder:
    """A step observer of ``replay_frames`` that keeps, per frame, what the live core's filter said."""

    def __init__(self, live, n):
        self.live = live
        self.rec = {
            "converged": np.zeros(n, bool),
            "filter_converged": np.zeros(n, bool),
            "spread": np.full(n, np.inf),
            "mode_weight": np.zeros(n),
            "competing": np.zeros(n),
            "health": np.full(n, np.nan),
            "recovered": np.zeros(n, bool),
            "measured": np.zeros(n, bool),
            "semantic_low": np.zeros(n, bool),
            "challenged": np.zeros(n, bool),
            "semantic_gap": np.full(n, np.nan),
            "withheld": np.full(n, "", dtype=object),
        }

    def on_step(self, record):
        i, rec, live = record.index, self.rec, self.live
        pose = live.last_pose
        rec["converged"][i] = pose is not None and pose.state.value == "converged"
        loc, e = live.filter, live.filter.last_estimate
        if pose is None or not pose.updated or e is None:  # e None: the live core has just restarted the search
            return
        rec["filter_converged"][i] = e.converged
        rec["withheld"][i] = pose.withheld or "claimed"
        rec["spread"][i] = e.spread_m
        rec["mode_weight"][i] = e.mode_weight
        rec["competing"][i] = e.competing_weight
        rec["health"][i] = loc.info.extra.get("range_health", np.nan)
        rec["recovered"][i] = loc.info.recovered
        rec["measured"][i] = loc.info.semantic_update or loc.info.range_beta > 0
        monitor = getattr(loc, "monitor", None)
        rec["semantic_low"][i] = bool(getattr(monitor, "semantic_low", False))
        rec["challenged"][i] = "challenge_started" in loc.info.extra
        gaps = getattr(monitor, "_gaps", None)
        if gaps:
            rec["semantic_gap"][i] = float(np.median(gaps))

    def close(self):
        pass


def run(args):
    """One run through the live core, as ``vlmgloc evaluate`` runs it (``open_localization`` ->
    ``LiveLocalizer(seed=...)`` with default ``LiveParams`` -> ``replay_frames``): per-frame arrays of
    the published pose, covariance and state (``converged``: the live state) and the filter's own view."""
    from vlmgloc.localization import open_localization
    from vlmgloc.pipeline import replay_frames

    name, cfg_dict, seq, seed, method, encoder_model = args
    cfg = Config.model_validate(cfg_dict)
    frames = sp._frames(seq)
    obs = _observations(seq, encoder_model) if method != "amcl" else None
    setup = open_localization(sp._S["d"], method, cfg, semantic_map=sp._S["sm"], observations_ready=True)
    live = setup.live(None, seed=seed)
    recorder = _FilterRecorder(live, len(frames))
    try:
        result = replay_frames(live, frames, obs, observer=recorder)
    finally:
        live.close()
    cov = np.full((len(frames), 3, 3), np.nan)
    for i, pose in enumerate(result.poses):
        if pose is not None and pose.pose is not None and pose.covariance is not None:
            cov[i] = pose.covariance
    kidnap = sp._S["d"].sequence(seq).event_times("kidnap")
    rec = {
        "kidnap_t": kidnap[0] if kidnap else None,
        "t": result.t,
        "gt": np.array([f.gt for f in frames]),
        "odom": np.array([f.odom_array() for f in frames]),
        "pose": result.estimates,
        "cov": cov,
        **recorder.rec,
    }
    return name, seq, seed, rec


def withheld_shares(recs, trust):
    """(before the first claim, right but unclaimed after it): each check's share of the filter steps
    whose claim it withheld, heaviest first (``_FilterRecorder``'s ``withheld``)."""
    before, after = Counter(), Counter()
    for r, m in zip(recs, trust):
        if m.first_right is None:
            continue
        first = len(r["t"]) if m.first_confident is None else m.first_confident
        right = convergence_mask(r["pose"], r["gt"])
        steps = np.arange(len(r["t"]))
        said = r["withheld"]
        before.update(said[(steps >= m.first_right) & (steps < first) & (said != "")])
        after.update(said[(steps > first) & right & ~r["converged"] & (said != "")])
    return tuple(
        [(name, count / max(sum(tally.values()), 1)) for name, count in tally.most_common()]
        for tally in (before, after)
    )


def summarize(recs):
    trust = [trust_metrics(r["t"], r["pose"], r["gt"], r["converged"], r["cov"]) for r in recs]
    delays = [m.confident_minus_right_s for m in trust if m.confident_minus_right_s is not None]
    waits = [m.claim_wait_s for m in trust if m.claim_wait_s is not None]
    touched = sum(
        1
        for m in trust
        if m.claim_wait_s is not None
        and m.confident_minus_right_s is not None
        and m.confident_minus_right_s > m.claim_wait_s
    )
    leaves = leaves_after_recovery = 0
    for r, m in zip(recs, trust):
        if m.first_right is None:
            continue
        was = convergence_mask(r["pose"], r["gt"])[m.first_right :]
        for k in np.flatnonzero(was[:-1] & ~was[1:]) + m.first_right + 1:
            leaves += 1
            leaves_after_recovery += int(r["recovered"][max(0, k - 10) : k + 1].any())
    a = aggregate(
        [trajectory_metrics(np.where(np.isfinite(r["pose"]), r["pose"], np.nan), r["gt"], r["t"]) for r in recs]
    )
    kidnaps = aggregate_kidnap(
        [kidnap_metrics(r["pose"], r["gt"], r["t"], r["kidnap_t"]) for r in recs if r.get("kidnap_t") is not None]
    )
    held = [(m.held_right, m.held_frames) for m in trust]
    false_confident = [(m.false_confident_frames, m.false_confident_window) for m in trust]
    confident_frames = sum(m.confident_frames for m in trust)
    return {
        "kidnap_recovered": kidnaps.recovered,
        "kidnap_median_s": kidnaps.median_time_to_recover_s,
        "runs": len(recs),
        "global": a.global_success,
        "tracking": a.tracking_success,
        "w_ate": a.w_ate[0] if a.w_ate else float("nan"),
        "held": pooled_share(held),
        "held_interval": run_interval(held),
        "false_confident": pooled_share(false_confident),
        "false_confident_interval": run_interval(false_confident),
        "ellipse": sum(m.ellipse_covered for m in trust) / max(confident_frames, 1),
        "confident_frames": confident_frames,
        "confident_minus_right_s": float(np.mean(delays)) if delays else float("nan"),
        "claim_wait_s": float(np.mean(waits)) if waits else float("nan"),
        "claim_waits": len(waits),
        "touched_first": touched,
        "leaves_per_run": leaves / max(len(recs), 1),
        "leaves_after_recovery": leaves_after_recovery,
        "leaves": leaves,
        "withheld": withheld_shares(recs, trust),
    }


def main():
    args = sys.argv[1:]
    options = {}
    for flag in ("--dump", "--encoder"):
        if flag in args:
            at = args.index(flag)
            options[flag] = args[at + 1]
            args = args[:at] + args[at + 2 :]
    dump, encoder_model = options.get("--dump"), options.get("--encoder")
    ds, mapdir, obsdir, nseq, nseed = args[:5]
    variants = json.loads(Path(args[5]).read_text())
    workers = int(args[6]) if len(args) > 6 else 1
    d = sp.Dataset.open(ds)
    sp._setup(ds, mapdir, obsdir)
    Path(obsdir).mkdir(parents=True, exist_ok=True)
    for seq in d.test_names[: int(nseq)]:
        _observations(seq, encoder_model)
    jobs = []
    for name, spec in variants.items():
        cfg = load_config(spec.get("preset", d.domain), overrides=spec.get("overrides"))
        for seq in d.test_names[: int(nseq)]:
            for seed in range(int(nseed)):
                jobs.append((name, cfg.to_dict(), seq, seed, spec.get("method", "vlmgloc"), encoder_model))
    out = {}
    with ProcessPoolExecutor(workers, initializer=sp._setup, initargs=(ds, mapdir, obsdir)) as ex:
        for name, seq, seed, rec in ex.map(run, jobs):
            out.setdefault(name, []).append({**rec, "sequence": seq, "seed": seed})
    for name, recs in out.items():
        s = summarize(recs)
        print(
            f"{name:26s} glob {s['global']:.2f} track {s['tracking']:.2f} wate {s['w_ate']:.2f} held {s['held']:.3f} "
            f"[{s['held_interval'][0]:.3f}, {s['held_interval'][1]:.3f}] "
            f"falseconf {s['false_confident']:.3f} "
            f"[{s['false_confident_interval'][0]:.3f}, {s['false_confident_interval'][1]:.3f}] ellipse {s['ellipse']:.3f} (n {s['confident_frames']}) "
            f"conf-right {s['confident_minus_right_s']:+.1f}s (waited {s['claim_wait_s']:.1f}s on a right pose, "
            f"{s['claim_waits']} runs; {s['touched_first']} touched it before) leaves/run {s['leaves_per_run']:.1f} "
            f"(after recovery {s['leaves_after_recovery']}/{s['leaves']})"
            + (
                f" kidnap recovered {s['kidnap_recovered']:.2f} median {s['kidnap_median_s'] or float('nan'):.1f}s"
                if s["kidnap_recovered"] is not None
                else ""
            ),
            flush=True,
        )
        for when, shares in zip(("before the first claim", "right, unclaimed after it"), s["withheld"]):
            print(f"    withheld {when}: " + ", ".join(f"{name} {share:.0%}" for name, share in shares), flush=True)
    if dump:
        Path(dump).write_bytes(pickle.dumps(out))


if __name__ == "__main__":
    main()
