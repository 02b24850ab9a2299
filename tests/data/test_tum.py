"""TUM trajectory files: round trips, yaw from 3D quaternions, bad lines."""

from __future__ import annotations

import math

import numpy as np
import pytest

from vlmgloc.data import read_tum, write_tum
from vlmgloc.errors import TrajectoryError
from vlmgloc.geometry import angle_diff


def test_round_trip(tmp_path, rng):
    t = np.cumsum(rng.uniform(0.05, 0.2, size=50))
    poses = np.column_stack([rng.normal(size=50) * 10, rng.normal(size=50) * 10, rng.uniform(-math.pi, math.pi, 50)])
    path = write_tum(tmp_path / "est.tum", t, poses)
    back = read_tum(path)
    np.testing.assert_allclose(back.t, t, atol=1e-9)
    np.testing.assert_allclose(back.poses[:, :2], poses[:, :2], atol=1e-6)
    assert np.abs(angle_diff(back.poses[:, 2], poses[:, 2])).max() < 1e-6


def test_reads_3d_tum_yaw(tmp_path):
    # yaw 90 deg about z, written by another tool with a non-unit quaternion and comments
    path = tmp_path / "gt.txt"
    path.write_text("# timestamp tx ty tz qx qy qz qw\n1.0 1 2 0.5 0 0 1.4142 1.4142\n\n2.0 0 0 0 0 0 0 1\n")
    traj = read_tum(path)
    np.testing.assert_allclose(traj.poses, [[1, 2, math.pi / 2], [0, 0, 0]], atol=1e-4)


@pytest.mark.parametrize(
    "text, message",
    [
        ("1.0 1 2 3\n", "expected 8 values"),
        ("1.0 a 2 0 0 0 0 1\n", "non-numeric"),
        ("1.0 nan 2 0 0 0 0 1\n", "NaN"),
        ("1.0 1 2 0 0 0 0 0\n", "zero quaternion"),
        ("2.0 1 2 0 0 0 0 1\n1.0 1 2 0 0 0 0 1\n", "not after"),
    ],
)
def test_bad_lines(tmp_path, text, message):
    path = tmp_path / "bad.tum"
    path.write_text(text)
    with pytest.raises(TrajectoryError, match=message) as info:
        read_tum(path)
    assert "bad.tum:" in str(info.value)


def test_empty_and_missing(tmp_path):
    path = write_tum(tmp_path / "empty.tum", [], np.zeros((0, 3)))
    assert len(read_tum(path)) == 0
    with pytest.raises(TrajectoryError, match="not found"):
        read_tum(tmp_path / "nope.tum")
