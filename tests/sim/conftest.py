"""Small simulated worlds and datasets shared by the simulator tests (built once per session)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest

from vlmgloc.sim import SimConfig, World, default_sim_config, make_grocery_world, make_lab_world, simulate
from vlmgloc.sim.config import GroceryWorldConfig, LabWorldConfig

SMALL: dict[str, dict[str, Any]] = {
    "lab": {
        "lab": {"width_m": 12.0, "height_m": 13.0, "n_rooms": 2, "n_cubicle_blocks": 2},
        "test_duration_s": [12.0, 16.0],
    },
    "grocery": {"grocery": {"width_m": 12.0, "height_m": 10.0, "n_gondolas": 3}, "test_duration_s": [12.0, 16.0]},
}


def small_config(domain: str, **overrides: Any) -> SimConfig:
    from vlmgloc.config import deep_merge

    return default_sim_config(domain, **deep_merge(SMALL[domain], overrides))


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
