"""Shared fixtures: the real data in ../shared, small hand-built maps, offline model loading."""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, settings

from tests.fixtures.worlds import one_room_lab, one_room_lab_with_map, ros_lab

os.environ.setdefault("HF_HUB_OFFLINE", "1")
os.environ.setdefault("TRANSFORMERS_OFFLINE", "1")
os.environ.setdefault("TOKENIZERS_PARALLELISM", "false")
# pytest -n 2 runs two workers on two cores: one math thread each, not two that fight
os.environ.setdefault("OMP_NUM_THREADS", "1")
# embeddings computed by tests stay out of the user's cache
os.environ["VLMGLOC_EMBEDDING_CACHE"] = "off"
# encoder.precision auto resolves alike on every CPU (fp32); the precision tests force bf16 on and off
os.environ["VLMGLOC_NATIVE_BF16"] = "0"
# models exported for the onnx encoder backend (keyed by content) stay out of the user's cache
os.environ["VLMGLOC_MODEL_CACHE"] = str(Path(tempfile.gettempdir()) / "vlmgloc-test-models")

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
    return one_room_lab_with_map(tmp_path_factory.mktemp("tiny-lab"))


@pytest.fixture(scope="module")
def tiny_lab_two_runs(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The one-room lab with two 12-16 s test runs and a months-later run, no semantic map."""
    return one_room_lab(tmp_path_factory.mktemp("tiny-lab"), (12.0, 16.0), n_trajectories=2, months_later=True)


@pytest.fixture(scope="session")
def tiny_lab_dataset(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The ROS tests' lab (one 26-30 s test run) with its hashing semantic map."""
    return ros_lab(tmp_path_factory.mktemp("ros") / "lab")
