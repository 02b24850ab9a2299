"""Pure numpy measures of a fine-tuning: top-k pose retrieval with ties, per-triplet losses, frozen vs tuned."""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
from numpy.typing import NDArray

from vlmgloc.errors import ConfigError

__all__ = [
    "retrieval_accuracy",
    "triplet_losses",
]


def retrieval_accuracy(
    query_embeddings: NDArray[np.floating],
    query_poses: NDArray[np.floating],
    string_embeddings: NDArray[np.floating],
    string_index: NDArray[np.integer],
    cell_poses: NDArray[np.floating],
    ks: Sequence[int] = (1, 10),
    distance_m: float = 1.0,
    angle_rad: float = math.radians(45.0),
    chunk: int = 64,
) -> dict[str, float]:
    """Top-k accuracy of retrieving a correct pose cell for each query (cosine, map cells ranked).

    A cell is correct within ``distance_m`` and ``angle_rad`` of the query's true pose. Many cells
    share one scene string, so scores tie; accuracy is the *expected* value under uniformly random
    tie-breaking: with ``g`` cells strictly better than the best correct cell and ``e`` cells tied
    with it, ``c`` of them correct, top-k succeeds with probability ``1 - C(e-c, r) / C(e, r)``,
    ``r = k - g`` (0 when ``g >= k``). Queries without any correct cell (pose off the grid) count as
    failures and are reported in ``no_correct_cell``.

    Returns:
        ``{"top1": .., "top10": .., "median_rank": .., "n_queries": .., "no_correct_cell": ..}``
        (one ``top{k}`` per k; ranks are 1-based, optimistic among ties).
    """
    q = np.asarray(query_embeddings, dtype=np.float32).reshape(-1, np.asarray(string_embeddings).shape[1])
    poses = np.asarray(query_poses, dtype=np.float64).reshape(-1, 3)
    emb = np.asarray(string_embeddings, dtype=np.float32)
    index = np.asarray(string_index, dtype=np.int64)
    cells = np.asarray(cell_poses, dtype=np.float64).reshape(-1, 3)
    if q.shape[0] != poses.shape[0]:
        raise ConfigError(f"{q.shape[0]} query embeddings but {poses.shape[0]} query poses")
    if index.shape[0] != cells.shape[0]:
        raise ConfigError(f"{index.shape[0]} cell string indices but {cells.shape[0]} cell poses")
    ks = sorted({int(k) for k in ks})
    if not ks or ks[0] < 1:
        raise ConfigError(f"k values must be >= 1, got {ks}")
    n = q.shape[0]
    hits = np.zeros((n, len(ks)), dtype=np.float64)
    ranks = np.full(n, np.inf)
    no_correct = 0
    for start in range(0, n, chunk):
        stop = min(start + chunk, n)
        scores = (q[start:stop] @ emb.T)[:, index]  # (b, M)
        dxy = np.hypot(cells[None, :, 0] - poses[start:stop, None, 0], cells[None, :, 1] - poses[start:stop, None, 1])
        dth = np.abs((cells[None, :, 2] - poses[start:stop, None, 2] + np.pi) % (2 * np.pi) - np.pi)
        correct = (dxy <= distance_m) & (dth <= angle_rad)
        for row in range(stop - start):
            mask = correct[row]
            if not mask.any():
                no_correct += 1
                continue
            s = scores[row]
            best = s[mask].max()
            better = int(np.count_nonzero(s > best))
            tied = s == best
            e = int(np.count_nonzero(tied))
            c = int(np.count_nonzero(tied & mask))
            ranks[start + row] = better + 1
            for j, k in enumerate(ks):
                if better >= k:
                    continue
                r = min(k - better, e)
                miss = 1.0
                for i in range(r):  # C(e-c, r) / C(e, r) as a product
                    miss *= max(e - c - i, 0) / (e - i)
                hits[start + row, j] = 1.0 - miss
    out: dict[str, float] = {f"top{k}": float(hits[:, j].mean()) if n else 0.0 for j, k in enumerate(ks)}
    finite = ranks[np.isfinite(ranks)]
    out["median_rank"] = float(np.median(finite)) if finite.size else float("nan")
    out["n_queries"] = float(n)
    out["no_correct_cell"] = float(no_correct)
    return out


def triplet_losses(
    anchor: NDArray[np.floating], positive: NDArray[np.floating], negative: NDArray[np.floating], margin: float = 0.5
) -> NDArray[np.float64]:
    """Per-triplet ``max(d(a, p) - d(a, n) + margin, 0)`` on unit rows with ``d = 1 - cos`` (the filter's similarity)."""
    a, p, n = (np.asarray(x, dtype=np.float64) for x in (anchor, positive, negative))
    d_pos, d_neg = 1.0 - np.sum(a * p, axis=1), 1.0 - np.sum(a * n, axis=1)
    return np.maximum(d_pos - d_neg + margin, 0.0)
