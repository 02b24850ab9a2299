"""Synthetic run records (hand-made trajectories) shared by the report and plot tests."""

from __future__ import annotations

import numpy as np

from vlmgloc.eval.metrics import threshold_sweep, trajectory_metrics


def straight(n: int = 101) -> tuple[np.ndarray, np.ndarray]:
    t = np.arange(n, dtype=float)
    return t, np.column_stack([0.1 * t, 0.05 * t, np.zeros(n)])


def record(
    method: str, variant: str, seed: int, converge_at: int | None, error: float = 0.2, sequence: str = "test_00"
) -> dict:
    """A finished-run record whose estimate converges at ``converge_at`` (None: never)."""
    t, gt = straight()
    est = gt.copy()
    est[:, 0] += 5.0
    if converge_at is not None:
        est[converge_at:, 0] = gt[converge_at:, 0] + error
    return {
        "method": method,
        "variant": variant,
        "sequence": sequence,
        "seed": seed,
        "metrics": trajectory_metrics(est, gt, t).to_dict(),
        "sweep": threshold_sweep(est, gt, t),
        "timing": {"steps": len(t), "step_s": 0.001 * len(t)},
    }


def records() -> list[dict]:
    out = []
    for seed in range(4):
        out.append(record("vlmgloc", "baseline", seed, 10 * seed))  # all succeed
        out.append(record("amcl", "baseline", seed, None))  # never converges
        out.append(record("fcs", "baseline", seed, 20 if seed < 2 else None, error=0.4))
        out.append(record("vlmgloc", "no-perm-tags", seed, 10 if seed < 3 else None))
    return out
