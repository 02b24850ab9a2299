"""A tiny simulated lab with its semantic map and one localized run (particles recorded), shared by the viz tests."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import pytest

from tests.fixtures.worlds import one_room_lab_with_map
from vlmgloc.cli import main


@dataclass(frozen=True)
class LocalizedRun:
    dataset: Path
    estimate: Path
    particles: Path
    mcap: Path


@pytest.fixture(scope="session")
def viz_lab(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The one-room lab with one 12-14 s test run and its hashing semantic map."""
    return one_room_lab_with_map(tmp_path_factory.mktemp("viz-lab"), (12.0, 14.0))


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
