"""A short replay GIF of one evaluated run, for the demo's output folder (and the README's first picture).

:func:`write_demo_replay` localizes one test sequence again with VLM-GLoc, exactly as the evaluation
did (its ``config.yaml``, its baseline semantic map, the encoder the map was built with, the same
loop: ``vlmgloc.pipeline.run``), records the particle clouds in memory and renders a thinned GIF of
the run.
"""

from __future__ import annotations

import logging
import time
from pathlib import Path

import numpy as np

from vlmgloc.errors import VisualizationError

__all__ = ["write_demo_replay"]

log = logging.getLogger(__name__)


def write_demo_replay(
    dataset: str | Path,
    evaluation_dir: str | Path,
    out: str | Path,
    sequence: str | None = None,
    seed: int = 0,
    max_frames: int = 90,
    fps: float = 8.0,
    width_px: int = 720,
    particles_cap: int = 800,
) -> Path:
    """Localize ``sequence`` (default: the first test sequence) and write its replay GIF to ``out``.

    Args:
        dataset: the evaluated dataset folder.
        evaluation_dir: the folder ``vlmgloc evaluate`` wrote (``config.yaml``, ``maps/baseline``).
        out: the ``.gif`` (or ``.mp4``) to write.
        seed: the particle filter's seed (the evaluation's first seed is 0).
        max_frames: the run is thinned evenly to this many animation frames.
    """
    from vlmgloc import pipeline
    from vlmgloc.config import load_config
    from vlmgloc.data import Dataset
    from vlmgloc.localization import open_localization
    from vlmgloc.viz.particle_run import ParticleRecorder
    from vlmgloc.viz.replay import render_replay, replay_inputs

    started = time.perf_counter()
    data = Dataset.open(dataset)
    evaluation_dir = Path(evaluation_dir)
    config = load_config(path=evaluation_dir / "config.yaml")
    setup = open_localization(data, "vlmgloc", config, semantic_map_dir=evaluation_dir / "maps" / "baseline")
    names = [s.name for s in data.test_sequences()]
    if sequence is None:
        if not names:
            raise VisualizationError("the dataset has no test sequence to replay", path=data.root)
        sequence = names[0]
    frames = data.sequence(sequence).load()
    recorder = ParticleRecorder(None, cap=particles_cap)
    result = pipeline.run(
        data, sequence, "vlmgloc", config, seed=seed, frames=frames, localization=setup, observer=recorder
    ).run
    run = recorder.run()
    has_pose = np.all(np.isfinite(result.estimates), axis=1)
    gt = np.array([f.gt if f.gt is not None else (np.nan,) * 3 for f in frames], dtype=np.float64)
    inputs = replay_inputs(
        data.map,
        result.t,
        gt,
        result.t[has_pose],
        result.estimates[has_pose],
        run.scene_text,
        run,
        title=f"VLM-GLoc on {data.name} / {sequence} (seed {seed})",
    )
    replay = render_replay(inputs, out, fps=fps, max_frames=max_frames, width_px=width_px)
    log.info(
        "replay of %s/%s: %d frames -> %s (%.1f s)",
        data.name,
        sequence,
        replay.frames,
        replay.path,
        time.perf_counter() - started,
    )
    return replay.path
