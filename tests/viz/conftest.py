"""A tiny simulated lab with its semantic map and one localized run (particles recorded), shared by the viz tests."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import pytest

from vlmgloc.cli import main


@dataclass(frozen=True)
class LocalizedRun:
    dataset: Path
    estimate: Path
    particles: Path
    mcap: Path


@pytest.fixture(scope="session")
def viz_lab(tmp_path_factory: pytest.TempPathFactory) -> Path:
    from vlmgloc.sim.config import default_sim_config
    from vlmgloc.sim.simulate import simulate

    cfg = default_sim_config(
        "lab",
        test_duration_s=(12.0, 14.0),
        lab={
            "width_m": 12.0,
            "height_m": 12.0,
            "n_rooms": 1,
            "n_cubicle_blocks": 1,
            "corridor_y_m": 6.0,
            "cubicles_per_column": 2,
        },
    )
    root = tmp_path_factory.mktemp("viz-lab")
    simulate("lab", root, seed=3, n_trajectories=1, config=cfg, progress=False)
    assert main(["build-map", str(root), "--encoder", "hashing", "--no-progress"]) == 0
    return root


@pytest.fixture(scope="session")
def localized_run(viz_lab: Path, tmp_path_factory: pytest.TempPathFactory) -> LocalizedRun:
    out = tmp_path_factory.mktemp("viz-run")
    run = LocalizedRun(viz_lab, out / "est.tum", out / "run.npz", out / "run.mcap")
    assert (
        main(
            [
                "localize",
                str(viz_lab),
                "--sequence",
                "test_00",
                "--out",
                str(run.estimate),
                "--no-progress",
                "--save-particles",
                str(run.particles),
                "--particles-cap",
                "300",
                "--record",
                str(run.mcap),
            ]
        )
        == 0
    )
    return run
