"""Malformed ROS messages are one warning, not a traceback or a silent wrong answer: a zero quaternion, a
LaserScan whose ranges count disagrees with its angle span, a LaserScan that is no scan at all."""

from __future__ import annotations

import logging
import math
from types import SimpleNamespace

import numpy as np
import pytest

from vlmgloc.data.rosbag.decode import laserscan_to_scan, scan_span_disagreement
from vlmgloc.ros.messages import pose_of, scan_of_laserscan, yaw_of


def laserscan(n: int, angle_min: float, angle_max: float, increment: float) -> SimpleNamespace:
    return SimpleNamespace(
        angle_min=angle_min,
        angle_max=angle_max,
        angle_increment=increment,
        range_min=0.1,
        range_max=10.0,
        ranges=np.full(n, 2.0, dtype=np.float32),
    )


def test_a_zero_quaternion_is_a_value_error_naming_it():
    zero = SimpleNamespace(x=0.0, y=0.0, z=0.0, w=0.0)
    with pytest.raises(ValueError, match=r"quaternion \[0.0, 0.0, 0.0, 0.0\] is not a rotation"):
        yaw_of(zero)
    with pytest.raises(ValueError):
        pose_of(SimpleNamespace(position=SimpleNamespace(x=1.0, y=2.0, z=0.0), orientation=zero))
    assert yaw_of(SimpleNamespace(x=0.0, y=0.0, z=2.0, w=0.0)) == pytest.approx(math.pi)  # any norm but zero


def test_a_laserscan_whose_ranges_disagree_with_its_angles_is_warned_once(caplog):
    caplog.set_level(logging.WARNING)
    bad = laserscan(5, -math.pi / 2, math.pi / 2, math.radians(1.0))  # 5 ranges, angles for 181
    assert "has 5 ranges" in scan_span_disagreement(bad) and "is 181 beams" in scan_span_disagreement(bad)
    for _ in range(3):
        scan_of_laserscan(bad)
        laserscan_to_scan(bad)
    assert sum("has 5 ranges" in r.getMessage() for r in caplog.records) == 1
    good = [
        laserscan(181, -math.pi / 2, math.pi / 2, math.radians(1.0)),
        laserscan(180, -math.pi / 2, math.pi / 2 - math.radians(1.0), math.radians(1.0)),
        laserscan(360, -math.pi, math.pi, 2 * math.pi / 360),  # n = span / increment: one beam short, accepted
        laserscan(5, 1.0, -1.0, -0.5),  # a clockwise scanner
    ]
    assert [scan_span_disagreement(s) for s in good] == [None] * 4


@pytest.mark.parametrize(
    ("field", "value", "reason"),
    [
        ("range_max", 0.0, "laser scan has range_min 0.1 and range_max 0.0"),
        ("range_max", math.inf, "laser scan has range_min 0.1 and range_max inf"),
        ("angle_increment", 0.0, "laser scan has angle_increment 0.0"),
        ("angle_min", math.nan, "laser scan has angle_min nan"),
    ],
)
def test_a_malformed_laserscan_is_the_same_plain_error_live_and_in_a_bag(field, value, reason):
    """The live node's converter is the importer's: the same ValueError text, not a pydantic dump."""
    bad = laserscan(5, -0.2, 0.2, 0.1)
    setattr(bad, field, value)
    for convert in (scan_of_laserscan, laserscan_to_scan):
        with pytest.raises(ValueError) as raised:
            convert(bad)
        assert str(raised.value) == reason
