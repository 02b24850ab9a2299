"""Shared fixtures: the real data in ../shared, small hand-built maps, offline model loading."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest

os.environ.setdefault("HF_HUB_OFFLINE", "1")
os.environ.setdefault("TRANSFORMERS_OFFLINE", "1")
os.environ.setdefault("TOKENIZERS_PARALLELISM", "false")
# pytest -n 2 runs two workers on two cores: one math thread each, not two that fight
os.environ.setdefault("OMP_NUM_THREADS", "1")
# embeddings computed by tests stay out of the user's cache
os.environ["VLMGLOC_EMBEDDING_CACHE"] = "off"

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
