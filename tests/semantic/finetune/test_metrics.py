"""Fine-tuning measures worked out by hand: top-k retrieval with ties, triplet losses."""

from __future__ import annotations

import math

import numpy as np
import pytest

from vlmgloc.errors import ConfigError
from vlmgloc.semantic.finetune.metrics import retrieval_accuracy, triplet_losses


def unit(rows):
    rows = np.asarray(rows, dtype=np.float32)
    return rows / np.linalg.norm(rows, axis=1, keepdims=True)


def test_retrieval_accuracy_hand_worked_with_ties():
    # 4 cells: strings 0, 0, 1, 2; the query is at cell 1's pose; string 0 scores best and covers cells 0 and 1
    strings = unit([[1, 0], [0.6, 0.8], [0, 1]])
    index = np.array([0, 0, 1, 2])
    cells = np.array([[10.0, 0, 0], [0.0, 0, 0], [0.5, 0, 0], [0.0, 0, math.pi]])
    query = unit([[1, 0]])
    out = retrieval_accuracy(query, np.array([[0.0, 0, 0]]), strings, index, cells, ks=(1, 2, 3))
    # cell 1 ties with cell 0 (wrong, 10 m away): top-1 is a coin flip, top-2 certain
    assert out["top1"] == pytest.approx(0.5)
    assert out["top2"] == pytest.approx(1.0)
    assert out["median_rank"] == 1.0
    # heading off by pi at cell 3 is never correct; a query only cell 3 could match has no correct cell
    far = retrieval_accuracy(query, np.array([[30.0, 0, 0]]), strings, index, cells, ks=(1,))
    assert far["top1"] == 0.0 and far["no_correct_cell"] == 1.0
    # the correct cell (2) behind two strictly better cells: top-1 and top-2 fail, top-3 succeeds
    behind = retrieval_accuracy(
        query,
        np.array([[0.5, 3.0, 0]]),
        strings,
        index,
        np.array([[10.0, 0, 0], [9.0, 0, 0], [0.5, 3.0, 0], [0.0, 0, 0]]),
        ks=(1, 2, 3),
    )
    assert (behind["top1"], behind["top2"], behind["top3"]) == (0.0, 0.0, 1.0)
    with pytest.raises(ConfigError):
        retrieval_accuracy(query, np.zeros((2, 3)), strings, index, cells)


def test_triplet_losses_on_cosine_distance():
    a = unit([[1, 0], [1, 0]])
    p = unit([[1, 0], [0, 1]])
    n = unit([[0, 1], [1, 0]])
    assert triplet_losses(a, p, n, 0.5) == pytest.approx([0.0, 1.5])  # 0 - 1 + .5 -> 0 ; 1 - 0 + .5
    assert triplet_losses(a, p, n, 0.0) == pytest.approx([0.0, 1.0])
