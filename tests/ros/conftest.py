"""Fixtures of the ROS tests: a running ROS 1 master and the lab with frame images (the lab itself,
`tiny_lab_dataset`, is in tests/conftest.py)."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from tests.ros.harness import ros_master, ros_missing, with_frame_images


@pytest.fixture(scope="module")
def ros_env(tmp_path_factory: pytest.TempPathFactory):
    """A rosmaster on a free loopback port; skips without ROS 1, fails in CI (where it must be installed)."""
    why = ros_missing()
    if why is not None:
        message = f"ROS 1 is not available ({why}): run `make system-deps`"
        if os.environ.get("CI"):
            pytest.fail(message + " (CI must run the ROS tests)")
        pytest.skip(message)
    with ros_master(tmp_path_factory.mktemp("roshome")) as env:
        yield env


@pytest.fixture(scope="module")
def lab_with_images(tiny_lab_dataset: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The tiny lab with a PNG per test frame, so the replay VLM can match bag images to stored answers."""
    return with_frame_images(tiny_lab_dataset, tmp_path_factory.mktemp("bag") / "lab")
