"""Fixtures of the live-core tests: the filter tests' simulated drive (built once per module)."""

from __future__ import annotations

import numpy as np
import pytest

from tests.filter import world


@pytest.fixture(scope="module")
def setting():
    """The occupancy map, its semantic map and a simulated drive through it (seed 1)."""
    occupancy = world.build_map()
    encoder = world.HashingEncoder()
    smap = world.build_semantic_map(occupancy, encoder)
    drive = world.simulate_drive(occupancy, encoder, np.random.default_rng(1))
    return occupancy, smap, drive
