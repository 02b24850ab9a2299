"""A scan's odom -> base lookup waits for a late transform on the wall clock, not the ROS clock: under
use_sim_time a stopped clock (a bag that ended) must not hold the scan callback forever."""

from __future__ import annotations

import threading
import time

import pytest

from vlmgloc.ros.ros1 import lookup_within_wall_time


class NotYet(Exception):
    pass


class LateBuffer:
    """A transform buffer whose transform arrives ``after_s`` wall seconds from now (never: None)."""

    def __init__(self, after_s: float | None):
        self.ready_at = None if after_s is None else time.monotonic() + after_s
        self.calls = 0

    def lookup_transform(self, target, source, stamp):
        self.calls += 1
        if self.ready_at is None or time.monotonic() < self.ready_at:
            raise NotYet(f"{target} -> {source} at {stamp}: not yet")
        return (target, source, stamp)


def test_a_transform_that_arrives_late_is_waited_for() -> None:
    buffer = LateBuffer(after_s=0.05)
    assert lookup_within_wall_time(buffer, "odom", "base_link", 12.5, 1.0, (NotYet,)) == ("odom", "base_link", 12.5)
    assert buffer.calls > 1


def test_the_wait_is_bounded_by_the_wall_clock() -> None:
    buffer = LateBuffer(after_s=None)
    started = time.monotonic()
    with pytest.raises(NotYet):
        lookup_within_wall_time(buffer, "odom", "base_link", 12.5, 0.1, (NotYet,))
    assert 0.1 <= time.monotonic() - started < 1.0


def test_other_errors_are_not_waited_on() -> None:
    class Broken:
        def lookup_transform(self, *args):
            raise ValueError("a malformed frame id")

    started = time.monotonic()
    with pytest.raises(ValueError):
        lookup_within_wall_time(Broken(), "odom", "base_link", 0.0, 5.0, (NotYet,))
    assert time.monotonic() - started < 0.5


def test_a_real_tf2_buffer_whose_transform_comes_after_the_scan() -> None:
    """tf2_ros.Buffer with no node and no clock at all (as a stopped sim clock): the transform at the scan's
    stamp is set 50 ms after the lookup began."""
    tf2_ros = pytest.importorskip("tf2_ros")
    rospy = pytest.importorskip("rospy")
    from geometry_msgs.msg import TransformStamped

    buffer = tf2_ros.Buffer(rospy.Duration(30.0), debug=False)  # debug: a service on the master

    def transform_at(t: float) -> TransformStamped:
        message = TransformStamped()
        message.header.frame_id, message.child_frame_id = "odom", "base_link"
        message.header.stamp = rospy.Time.from_sec(t)
        message.transform.rotation.w = 1.0
        message.transform.translation.x = t - 1000.0
        return message

    buffer.set_transform(transform_at(1000.0), "test")
    late = threading.Timer(0.05, lambda: buffer.set_transform(transform_at(1001.0), "test"))
    late.start()
    try:
        waitable = (tf2_ros.LookupException, tf2_ros.ExtrapolationException, tf2_ros.ConnectivityException)
        found = lookup_within_wall_time(buffer, "odom", "base_link", rospy.Time.from_sec(1001.0), 2.0, waitable)
    finally:
        late.join()
    assert found.transform.translation.x == pytest.approx(1.0)
