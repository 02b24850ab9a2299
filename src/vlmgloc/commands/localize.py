"""`vlmgloc localize DATASET --sequence NAME --method vlmgloc|amcl|fcs --out EST.tum`."""

from __future__ import annotations

from pathlib import Path

import typer

from vlmgloc.categories import Method

__all__ = ["register", "localize"]


def localize(
    dataset: Path = typer.Argument(..., help="dataset folder (holding dataset.yaml)"),
    sequence: str = typer.Option(..., "--sequence", help="the sequence to localize in"),
    method: str = typer.Option("vlmgloc", "--method", help="vlmgloc, amcl or fcs"),
    out: Path = typer.Option(..., "--out", help="estimate trajectory (TUM); the resolved config goes beside it"),
    seed: int = typer.Option(0, "--seed", min=0, help="random seed of the particle filter (>= 0)"),
    preset: str | None = typer.Option(
        None,
        "--preset",
        help="lab, grocery (recommended), paper-lab or paper-grocery (default: the dataset's domain's)",
    ),
    config_file: Path | None = typer.Option(None, "--config", help="YAML overriding the preset"),
    semantic_map_dir: Path | None = typer.Option(
        None, "--semantic-map", help="semantic map folder (default: DATASET/semantic_map)"
    ),
    encoder_name: str | None = typer.Option(
        None,
        "--encoder",
        help="minilm, hashing, or a LoRA adapter folder (default: the encoder the semantic map was built with)",
    ),
    recovery: bool | None = typer.Option(
        None, "--recovery/--no-recovery", help="re-inject particles from a wrong mode (default: the config's)"
    ),
    tune_fcs: bool = typer.Option(
        False, "--tune-fcs", help="fcs: choose its likelihood parameters on the mapping sequences first"
    ),
    progress: bool = typer.Option(True, "--progress/--no-progress", help="show a progress bar"),
    foxglove: bool = typer.Option(False, "--foxglove", help="serve the live view to Foxglove on ws://127.0.0.1:PORT"),
    foxglove_port: int = typer.Option(8765, "--foxglove-port", help="port of the Foxglove live view"),
    foxglove_speed: float | None = typer.Option(
        None,
        "--foxglove-speed",
        help="play at this multiple of data time (default 1 with --foxglove, 0 = as fast as possible)",
    ),
    record: Path | None = typer.Option(None, "--record", help="write the live view's channels to this MCAP file"),
    save_particles: Path | None = typer.Option(
        None, "--save-particles", help="write per-frame particle clouds here (.npz, for replay)"
    ),
    particles_cap: int = typer.Option(
        1000, "--particles-cap", help="at most this many particles per saved frame (0: all)"
    ),
) -> None:
    """Localize one sequence through the live core and write the estimate trajectory (frames before the
    first estimate are absent), OUT.states.jsonl (state, pose and covariance of every frame) and the config."""
    import numpy as np
    from rich.console import Console
    from rich.markup import escape

    from vlmgloc import pipeline
    from vlmgloc.config import load_config
    from vlmgloc.data import Dataset
    from vlmgloc.data.states import claim_summary, states_path
    from vlmgloc.errors import LocalizationError
    from vlmgloc.localization import check_method, open_localization

    console = Console(stderr=True)
    check_method(method)
    data = Dataset.open(dataset)
    data.check_output(out)
    data.check_output(states_path(out))
    data.check_output(out.with_name(out.stem + ".config.yaml"))
    from vlmgloc.viz.observers import check_output_names, run_observers

    check_output_names(record, save_particles)
    for option, path in (("--record", record), ("--save-particles", save_particles)):
        if path is not None:
            data.check_output(path, option=option)
    overrides = {} if recovery is None else {"recovery": {"enabled": recovery}}
    config = load_config(preset or data.domain, config_file, overrides)
    frames = data.sequence(sequence).load()
    if not frames:
        raise LocalizationError(f"sequence '{sequence}' has no usable frames", path=data.root)
    setup = open_localization(
        data,
        method,
        config,
        semantic_map_dir=semantic_map_dir,
        encoder=encoder_name,
        warn=lambda text: console.print(f"[yellow]warning:[/] {escape(text)}"),
    )
    semantic_map = setup.semantic_map
    if semantic_map is not None:
        if method == Method.FCS and tune_fcs:
            from vlmgloc.eval.fcs_tuning import tune_fcs_on_mapping

            tuning = tune_fcs_on_mapping(data, semantic_map, config, np.random.default_rng(seed))
            config.fcs = tuning.best
            console.print(
                f"FCS-MCL tuned on {tuning.n_queries} mapping frames: "
                f"{tuning.best.model_dump()} (score {tuning.score:.3f})"
            )

    with run_observers(
        data.map,
        semantic_map.landmarks if semantic_map is not None else (),
        foxglove=foxglove,
        foxglove_port=foxglove_port,
        foxglove_speed=foxglove_speed,
        record=record,
        save_particles=save_particles,
        particles_cap=particles_cap,
        say=console.print,
    ) as observer:
        result = pipeline.run(
            data,
            sequence,
            method,
            config,
            seed=seed,
            out=out,
            frames=frames,
            localization=setup,
            progress=progress,
            observer=observer or None,
        )
    has_pose = result.has_pose
    first = f"first estimate at t = {result.run.t[has_pose][0]:.2f} s" if has_pose.any() else "no estimate"
    console.print(
        f"[green]{method}[/] on {sequence}: {len(frames)} frames, {result.run.updates} filter steps, "
        f"{int(has_pose.sum())} estimates ({first}), filter {result.run.hz:.0f} Hz; "
        f"wrote {out}, {result.states_path} and {result.config_path}"
    )
    console.print(claim_summary(result.run.states()).describe())


def register(app: typer.Typer) -> None:
    app.command("localize")(localize)
