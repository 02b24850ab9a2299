"""`vlmgloc replay DATASET --sequence S --est EST.tum [--particles RUN.npz] --out run.gif|mp4`."""

from __future__ import annotations

from pathlib import Path

import typer

__all__ = ["register", "replay"]


def replay(
    dataset: Path = typer.Argument(..., help="dataset folder (holding dataset.yaml)"),
    sequence: str = typer.Option(..., "--sequence", help="the sequence that was localized"),
    est: Path = typer.Option(..., "--est", help="estimate trajectory (TUM) written by `vlmgloc localize`"),
    particles: Path | None = typer.Option(
        None, "--particles", help="particle recording from `vlmgloc localize --save-particles`"
    ),
    out: Path = typer.Option(..., "--out", help="the animation: .gif or .mp4 (mp4 needs ffmpeg)"),
    fps: float = typer.Option(10.0, "--fps", help="animation frames per second"),
    stride: int = typer.Option(1, "--stride", help="draw every N-th frame"),
    max_frames: int | None = typer.Option(None, "--max-frames", help="thin evenly to at most this many frames"),
    start: int = typer.Option(0, "--start", help="first frame to draw"),
    stop: int | None = typer.Option(None, "--stop", help="draw frames before this one"),
    width: int = typer.Option(960, "--width", help="animation width in pixels"),
    config_file: Path | None = typer.Option(
        None,
        "--config",
        help="configuration the run used (default: EST.config.yaml beside the estimate, else the domain preset)",
    ),
) -> None:
    """Animate a run: map, particles, estimate vs ground truth and the last VLM description."""
    import numpy as np
    from rich.console import Console

    from vlmgloc.config import load_config
    from vlmgloc.data import Dataset, read_tum
    from vlmgloc.errors import VisualizationError
    from vlmgloc.semantic.observations import SemanticObservationBuilder
    from vlmgloc.viz.particle_run import load_particle_run
    from vlmgloc.viz.replay import REPLAY_SUFFIXES, render_replay, replay_inputs

    console = Console(stderr=True)
    if out.suffix.lower() not in REPLAY_SUFFIXES:
        raise VisualizationError(f"--out must end in {' or '.join(REPLAY_SUFFIXES)}", path=out)
    data = Dataset.open(dataset)
    data.check_output(out)
    frames = data.sequence(sequence).load()
    trajectory = read_tum(est)
    run = load_particle_run(particles) if particles is not None else None
    texts: list[str | None]
    if run is not None:
        texts = list(run.scene_text)
    else:
        beside = est.with_name(est.stem + ".config.yaml")
        path = config_file if config_file is not None else (beside if beside.is_file() else None)
        config = load_config(None if path is not None else data.domain, path)
        builder = SemanticObservationBuilder(config, None, [], data.camera, data.domain)
        texts = [None if o is None else o.text for o in builder.build_observations(frames)]
    gt = np.array([f.gt if f.gt is not None else (np.nan, np.nan, np.nan) for f in frames], dtype=np.float64)
    inputs = replay_inputs(
        data.map,
        np.array([f.t for f in frames]),
        gt,
        trajectory.t,
        trajectory.poses,
        texts,
        run,
        title=f"{data.name} / {sequence}",
        est_source=est,
    )
    result = render_replay(
        inputs, out, fps=fps, stride=stride, max_frames=max_frames, start=start, stop=stop, width_px=width
    )
    console.print(f"[green]replay[/] of {sequence}: {result.frames} frames at {fps:g} fps; wrote {result.path}")


def register(app: typer.Typer) -> None:
    app.command("replay")(replay)
