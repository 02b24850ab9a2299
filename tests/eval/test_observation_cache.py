"""The per-sequence observation cache round-trips exactly and refuses files made for other inputs."""

from __future__ import annotations

import numpy as np
import pytest

from vlmgloc.errors import VlmGlocError
from vlmgloc.eval.observation_cache import ObservationTable
from vlmgloc.filter.types import SemanticObservation


def test_round_trip_keeps_every_field(tmp_path) -> None:
    rng = np.random.default_rng(0)
    emb = rng.normal(size=384).astype(np.float32)
    emb /= np.linalg.norm(emb)
    cv = rng.normal(size=(7, 3))
    observations = [
        None,
        SemanticObservation(emb, cv, "[Static] light-brown door; tea — ünïcode", 0.5),
        SemanticObservation(np.zeros(384, dtype=np.float32), None, "", 1.0),
        SemanticObservation(None, cv, "cabinet", 1.5),
    ]
    table = ObservationTable.from_observations(observations, [0.0, 0.5, 1.0, 1.5], 384, 7)
    path = table.save(tmp_path / "obs.npz", key="abc")
    assert ObservationTable.key_of(path) == "abc"
    back = ObservationTable.load(path, key="abc").observations()
    assert back[0] is None
    assert back[1].text == observations[1].text and back[1].stamp == 0.5
    np.testing.assert_array_equal(back[1].embedding, emb)
    np.testing.assert_array_equal(back[1].class_vector, cv)
    assert back[2].embedding is not None and not back[2].has_embedding and back[2].class_vector is None
    assert back[3].embedding is None and back[3].class_vector is not None
    with pytest.raises(VlmGlocError, match="other inputs"):
        ObservationTable.load(path, key="other")
    (tmp_path / "bad.npz").write_bytes(b"junk")
    assert ObservationTable.key_of(tmp_path / "bad.npz") is None
    with pytest.raises(VlmGlocError, match="bad.npz"):
        ObservationTable.load(tmp_path / "bad.npz")
