"""Particle recordings: round trip, cap, renormalized weights, clear errors for other files."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from vlmgloc.errors import VisualizationError
from vlmgloc.steps import StepRecord
from vlmgloc.viz.particle_run import ParticleRecorder, load_particle_run


def test_round_trip_with_cap_and_renormalized_weights(tmp_path: Path) -> None:
    rng = np.random.default_rng(0)
    path = tmp_path / "run.npz"
    recorder = ParticleRecorder(path, cap=50)
    clouds = [rng.normal(size=(200, 3)), rng.normal(size=(20, 3)), None]
    for i, cloud in enumerate(clouds):
        weights = None if cloud is None else rng.random(len(cloud))
        recorder.on_step(
            StepRecord(
                i,
                0.5 * i,
                pose=np.array([1.0, 2.0, 0.1]) if i else None,
                particles=cloud,
                weights=weights,
                gt=np.array([1.1, 2.0, 0.0]),
                scene_text="a shelf" if i == 1 else None,
            )
        )
    assert not path.exists()
    recorder.close()
    run = load_particle_run(path)
    assert len(run) == 3 and run.cap == 50 and list(run.t) == [0.0, 0.5, 1.0]
    poses, weights = run.frame(0)
    assert poses.shape == (50, 3) and poses.dtype == np.float32 and weights.sum() == pytest.approx(1.0, abs=1e-6)
    assert np.allclose(poses, clouds[0][np.unique(np.linspace(0, 199, 50).round().astype(int))], atol=1e-6)
    assert run.frame(1)[0].shape == (20, 3) and run.frame(2)[0].shape == (0, 3)  # all kept / none to keep
    assert np.isnan(run.estimate[0]).all() and run.estimate[1] == pytest.approx([1.0, 2.0, 0.1])
    assert run.scene_text == [None, "a shelf", None]


def test_unreadable_files_are_clear_errors(tmp_path: Path) -> None:
    with pytest.raises(VisualizationError, match="not found"):
        load_particle_run(tmp_path / "missing.npz")
    (tmp_path / "junk.npz").write_text("not a zip")
    with pytest.raises(VisualizationError, match="not a particle recording"):
        load_particle_run(tmp_path / "junk.npz")
    np.savez(tmp_path / "other.npz", t=np.zeros(3))
    with pytest.raises(VisualizationError, match="--save-particles"):
        load_particle_run(tmp_path / "other.npz")
    with pytest.raises(VisualizationError, match="cap"):
        ParticleRecorder(tmp_path / "x.npz", cap=-1)


def test_localize_saves_one_capped_cloud_per_frame(localized_run) -> None:
    from vlmgloc.data import Dataset

    frames = Dataset.open(localized_run.dataset).sequence("test_00").load()
    run = load_particle_run(localized_run.particles)
    assert len(run) == len(frames) and np.allclose(run.t, [f.t for f in frames])
    sizes = np.diff(run.offsets)
    assert sizes.max() == 300 and sizes.min() > 0
    assert np.allclose(run.gt, [f.gt for f in frames])
    assert any(text is not None for text in run.scene_text)
