"""FCS-MCL on a store unlike the simulator's default: its likelihood, tuned on the mapping run, must rank
the true pose high for the test queries (a regression test for the count term that ranked it at the median)."""

from __future__ import annotations

import numpy as np
import pytest

from vlmgloc.config import load_config
from vlmgloc.data import Dataset
from vlmgloc.eval.fcs_tuning import fcs_queries_from_frames, tune_fcs_on_mapping
from vlmgloc.filter.semantic_model import class_vector_log_likelihood
from vlmgloc.semantic.observations import SemanticObservationBuilder


@pytest.fixture(scope="module")
def unseen_store(tmp_path_factory: pytest.TempPathFactory):
    """Two rows of short, densely stocked gondolas (the default store has one row of long sections)."""
    from vlmgloc.semantic.build import build_semantic_map
    from vlmgloc.semantic.encoder import HashingEncoder
    from vlmgloc.sim.config import default_sim_config
    from vlmgloc.sim.simulate import simulate

    sim = default_sim_config(
        "grocery",
        test_duration_s=(30.0, 40.0),
        grocery={
            "width_m": 12.0,
            "height_m": 14.0,
            "n_gondolas": 3,
            "gondola_rows": 2,
            "gondola_depth_m": 1.6,
            "back_aisle_m": 2.0,
            "front_zone_m": 2.5,
            "section_length_m": (1.2, 2.4),
        },
    )
    root = tmp_path_factory.mktemp("unseen-store")
    simulate("grocery", root, seed=11, n_trajectories=2, config=sim, progress=False)
    dataset = Dataset.open(root)
    config = load_config("grocery", overrides={"encoder": {"model": "hashing"}})
    return dataset, build_semantic_map(dataset, config, HashingEncoder(), progress=False)


def _share_above_truth(smap, fcs, queries: np.ndarray, truths: np.ndarray) -> np.ndarray:
    """Per query: the share of map cells whose likelihood beats the cell at the true pose."""
    cells = smap.class_vectors_at(smap.poses)
    at_truth = smap.class_vectors_at(truths)
    return np.array(
        [
            np.mean(class_vector_log_likelihood(q, cells, fcs) > class_vector_log_likelihood(q, t[None], fcs)[0])
            for q, t in zip(queries, at_truth)
        ]
    )


def test_tuned_fcs_likelihood_ranks_the_true_pose_high_on_test_queries(unseen_store):
    dataset, smap = unseen_store
    config = load_config("grocery", overrides={"encoder": {"model": "hashing"}})
    tuning = tune_fcs_on_mapping(dataset, smap, config, np.random.default_rng(0), max_queries=120)
    assert 0.1 < tuning.best.count_scale < 0.8  # a query reports a share of what a map cell sees
    builder = SemanticObservationBuilder(config, None, smap.class_names, dataset.camera, dataset.domain)
    frames = [frame for sequence in dataset.test_sequences() for frame in sequence.frames()]
    queries, truths = fcs_queries_from_frames(builder, frames, max_queries=150)
    assert len(queries) > 40
    share = _share_above_truth(smap, tuning.best, queries, truths)
    unscaled = _share_above_truth(smap, tuning.best.model_copy(update={"count_scale": 1.0}), queries, truths)
    print(f"median share of cells above the truth: {np.median(share):.3f} (count_scale 1: {np.median(unscaled):.3f})")
    assert np.median(share) < 0.1  # the raw-count likelihood put the truth near the median (about 0.45)
    assert np.median(unscaled) > 2 * np.median(share)
