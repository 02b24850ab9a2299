"""FCS-MCL tuned on the mapping sequence: the best of the grid, and better than most of it."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from vlmgloc.config import load_config
from vlmgloc.data import Dataset
from vlmgloc.eval.fcs_tuning import tune_fcs_on_mapping


def test_fcs_tuning_on_the_mapping_sequence(tiny_lab: Path):
    from vlmgloc.semantic.semantic_map import SemanticMap

    dataset = Dataset.open(tiny_lab)
    smap = SemanticMap.load(tiny_lab / "semantic_map", occupancy_map=dataset.map)
    tuning = tune_fcs_on_mapping(dataset, smap, load_config("lab"), np.random.default_rng(0), max_queries=40)
    scores = [row["score"] for row in tuning.table]
    assert tuning.score == max(scores) and len(scores) == 162 and tuning.n_queries > 10
    assert tuning.score > np.median(scores)
    assert {k: getattr(tuning.best, k) for k in tuning.table[0] if k != "score"} == {
        k: v for k, v in max(tuning.table, key=lambda r: r["score"]).items() if k != "score"
    }
