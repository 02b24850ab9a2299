"""Small simulated worlds and datasets shared by the simulator tests (built once per session)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from tests.fixtures.worlds import small_config
from vlmgloc.sim import World, make_grocery_world, make_lab_world, simulate
from vlmgloc.sim.config import GroceryWorldConfig, LabWorldConfig


@pytest.fixture(scope="session")
def grocery() -> World:
    """The default grocery store (seed 0)."""
    return make_grocery_world(GroceryWorldConfig(), np.random.default_rng(0))


@pytest.fixture(scope="session")
def lab() -> World:
    """The default lab (seed 0)."""
    return make_lab_world(LabWorldConfig(), np.random.default_rng(0))


@pytest.fixture(scope="session")
def small_lab(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("sim") / "lab"
    simulate("lab", out, seed=3, n_trajectories=2, months_later=True, config=small_config("lab"), progress=False)
    return out


@pytest.fixture(scope="session")
def small_grocery(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("sim") / "grocery"
    simulate("grocery", out, seed=3, n_trajectories=2, config=small_config("grocery"), progress=False)
    return out
