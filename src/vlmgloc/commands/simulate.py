"""`vlmgloc simulate`: write a simulated grocery or lab dataset (and optionally its picture)."""

from __future__ import annotations

import time
from pathlib import Path

import typer
from rich.console import Console

from vlmgloc.categories import Domain, choices

__all__ = ["register"]


def simulate_command(
    domain: str = typer.Option(..., "--domain", help="grocery or lab"),
    out: Path = typer.Option(..., "--out", help="dataset folder to write"),
    seed: int = typer.Option(0, "--seed", help="random seed (same seed, same dataset)"),
    trajectories: int = typer.Option(20, "--trajectories", min=0, help="number of test trajectories"),
    months_later: bool = typer.Option(False, "--months-later", help="record the tests after a month-later change"),
    kidnap: bool = typer.Option(
        False,
        "--kidnap",
        help="kidnapped-robot test trajectories: after 60-90 s the "
        "robot is carried >= 8 m away unseen by odometry, then drives 60 s more",
    ),
    change: float | None = typer.Option(
        None,
        "--change",
        min=0.0,
        max=1.0,
        help="change series: move or remove this share of the quasi-static objects (a grocery: restock) "
        "before the test and update runs",
    ),
    update_runs: int = typer.Option(
        0, "--update-runs", min=0, help="update runs (no gt) of the test world, for vlmgloc update-map"
    ),
    config: Path | None = typer.Option(None, "--config", help="YAML file of simulator settings to override"),
    scale: int = typer.Option(
        1, "--scale", min=1, help="grocery: a store of K x K default blocks (area about K^2 x 325 m2)"
    ),
    floorplan: Path | None = typer.Option(
        None,
        "--floorplan",
        help="ROS map_server YAML of a real building: its walls and racks are the structure, objects and "
        "waypoints are laid out on it",
    ),
    plot: bool = typer.Option(False, "--plot", help="also draw the world and trajectories to OUT/world.png"),
    quiet: bool = typer.Option(False, "--quiet", help="no progress bar"),
) -> None:
    """Simulate a dataset in the public contract: map, mapping traversal, test trajectories, VLM annotations."""
    from vlmgloc.errors import ConfigError
    from vlmgloc.sim import load_sim_config, render_world, simulate

    if domain not in tuple(Domain):
        raise ConfigError(f"--domain must be {choices(Domain)}, got '{domain}'")
    cfg = load_sim_config(domain, config)
    if scale > 1:
        if floorplan is not None:
            raise ConfigError("--scale grows the procedural store; a --floorplan map has its own size")
        if domain != Domain.GROCERY:
            raise ConfigError(f"--scale grows the grocery store only, not the {domain} world")
        from vlmgloc.sim.grocery import scaled_grocery_config

        cfg = cfg.model_copy(update={"grocery": scaled_grocery_config(cfg.grocery, scale)})
    console = Console()
    started = time.perf_counter()
    dataset = simulate(
        domain,
        out,
        seed=seed,
        n_trajectories=trajectories,
        months_later=months_later,
        config=cfg,
        progress=not quiet,
        kidnap=kidnap,
        change_fraction=change,
        update_runs=update_runs,
        floorplan=floorplan,
    )
    elapsed = time.perf_counter() - started
    size = sum(p.stat().st_size for p in Path(out).rglob("*") if p.is_file())
    where = "" if floorplan is None else f" on {floorplan.name}"
    console.print(
        f"[green]wrote[/] {dataset.root} ({domain}{where}, seed {seed}, "
        f"{len(dataset.test_names)} test trajectories{', month-later change' if months_later else ''}"
        f"{', kidnapped robot' if kidnap else ''}"
        f"{'' if change is None else f', {change:.0%} changed'}"
        f"{f', {update_runs} update runs' if update_runs else ''}) "
        f"in {elapsed:.1f} s, {size / 1e6:.1f} MB"
    )
    if plot:
        picture = render_world(dataset, Path(out) / "world.png")
        console.print(f"[green]picture[/] {picture}")


def register(app: typer.Typer) -> None:
    app.command("simulate")(simulate_command)
