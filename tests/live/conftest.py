"""Fixtures of the live-core tests: the filter tests' simulated drive (built once per module)."""

from __future__ import annotations

import pytest

from tests.filter import world


@pytest.fixture(scope="module")
def setting():
    """The occupancy map, its semantic map and a simulated drive through it (seed 1)."""
    occupancy, _, smap, drive = world.drive_setting(1)
    return occupancy, smap, drive
