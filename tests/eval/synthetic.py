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


def trust_run() -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """10 frames at 1 s along x. Per frame: error (m, x/y), heading error, state, x-y covariance.

    frame  error            state      covariance xy        right  Mahalanobis^2 (covered if < 5.991)
      0    no pose          searching  none                 no     -
      1    3.0 x            converged  diag(.01, .01)       no     9 / .01 = 900        no
      2    2.0 x            searching  diag(.01, .01)       no     -
      3    0.3 x            searching  diag(.04, .04)       yes    -
      4    0.5 x            converged  diag(.04, .04)       yes    .25 / .04 = 6.25     no
      5    0.2 x            converged  diag(.04, .04)       yes    .04 / .04 = 1        yes
      6    no pose          converged  none                 no     no pose              no
      7    0.1 x, 1.0 rad   converged  diag(.04, .04)       no     .01 / .04 = .25      yes (x-y only)
      8    0.4 y            converged  [[.04, 0], [0, 0]]   yes    singular             no
      9    0.3 x, 0.4 y     converged  [[.09, .03],         yes    (.04*.09 - 2*.03*.3*.4 + .09*.16)
                                        [.03, .04]]                / (.09*.04 - .03^2) = .0108/.0027 = 4   yes
    """
    t = np.arange(10, dtype=float)
    gt = np.column_stack([t, np.zeros(10), np.zeros(10)])
    err = np.array(
        [[0, 0, 0], [3, 0, 0], [2, 0, 0], [0.3, 0, 0], [0.5, 0, 0], [0.2, 0, 0], [0, 0, 0], [0.1, 0, 1.0],
         [0, 0.4, 0], [0.3, 0.4, 0]]
    )  # fmt: skip
    est = gt + err
    est[[0, 6]] = np.nan
    converged = np.array([False, True, False, False, True, True, True, True, True, True])
    cov = np.full((10, 3, 3), np.nan)
    for i, xy in {1: 0.01, 2: 0.01, 3: 0.04, 4: 0.04, 5: 0.04, 7: 0.04}.items():
        cov[i] = np.diag([xy, xy, 0.1])
    cov[8] = np.diag([0.04, 0.0, 0.1])
    cov[9] = [[0.09, 0.03, 0.0], [0.03, 0.04, 0.0], [0.0, 0.0, 0.1]]
    return t, est, gt, converged, cov
