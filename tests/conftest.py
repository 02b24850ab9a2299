"""Shared fixtures: the real data in ../shared, small hand-built maps, offline model loading."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, settings

os.environ.setdefault("HF_HUB_OFFLINE", "1")
os.environ.setdefault("TRANSFORMERS_OFFLINE", "1")
os.environ.setdefault("TOKENIZERS_PARALLELISM", "false")
# pytest -n 2 runs two workers on two cores: one math thread each, not two that fight
os.environ.setdefault("OMP_NUM_THREADS", "1")
# embeddings computed by tests stay out of the user's cache
os.environ["VLMGLOC_EMBEDDING_CACHE"] = "off"

# Property tests check behaviour, never speed: on a loaded 2-core CI machine hypothesis's timing checks
# (a slow first example, slow input generation) failed a correct test (tests/test_geometry.py, 2026-12-16).
settings.register_profile("vlmgloc", deadline=None, suppress_health_check=[HealthCheck.too_slow])
settings.load_profile("vlmgloc")

REPO = Path(__file__).resolve().parents[1]
SHARED = REPO.parent / "shared"
REAL_DATA = SHARED / "data" / "real"


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(12345)


@pytest.fixture(scope="session")
def real_maps_dir() -> Path:
    path = REAL_DATA / "maps"
    if not path.is_dir():
        pytest.skip(f"real maps not found at {path}")
    return path


@pytest.fixture(scope="session")
def carmen_dir() -> Path:
    path = REAL_DATA / "carmen"
    if not path.is_dir():
        pytest.skip(f"CARMEN logs not found at {path}")
    return path


@pytest.fixture(scope="session")
def tiny_lab(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A one-room simulated lab with one test sequence and a hashing-encoder semantic map."""
    from vlmgloc.cli import main
    from vlmgloc.sim.config import default_sim_config
    from vlmgloc.sim.simulate import simulate

    cfg = default_sim_config(
        "lab",
        test_duration_s=(20.0, 24.0),
        lab={
            "width_m": 12.0,
            "height_m": 12.0,
            "n_rooms": 1,
            "n_cubicle_blocks": 1,
            "corridor_y_m": 6.0,
            "cubicles_per_column": 2,
        },
    )
    root = tmp_path_factory.mktemp("tiny-lab")
    simulate("lab", root, seed=3, n_trajectories=1, config=cfg, progress=False)
    assert main(["build-map", str(root), "--encoder", "hashing", "--no-progress"]) == 0
    return root
