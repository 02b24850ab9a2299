import numpy as np

from vlmgloc.live.odometry_buffer import OdometryBuffer


def test_interpolates_between_neighbours():
    odo = OdometryBuffer()
    odo.add(0.0, [0.0, 0.0, 0.0])
    odo.add(1.0, [1.0, 0.0, np.pi / 2])
    np.testing.assert_allclose(odo.at(0.0), [0.0, 0.0, 0.0])
    np.testing.assert_allclose(odo.at(1.0), [1.0, 0.0, np.pi / 2])
    half = odo.at(0.5)
    np.testing.assert_allclose(half, [0.5, 0.0, np.pi / 4])  # the relative motion scaled by one half


def test_tolerance_past_the_newest_and_nothing_outside():
    odo = OdometryBuffer()
    assert odo.at(0.0) is None
    odo.add(1.0, [2.0, 3.0, 0.1])
    assert odo.at(0.9) is None
    assert odo.at(1.05) is None
    np.testing.assert_allclose(odo.at(1.05, tolerance_s=0.1), [2.0, 3.0, 0.1])


def test_out_of_order_ignored_and_time_jump_clears():
    odo = OdometryBuffer()
    odo.add(10.0, [0.0, 0.0, 0.0])
    odo.add(11.0, [1.0, 0.0, 0.0])
    assert odo.add(10.5, [5.0, 5.0, 0.0]) is False and len(odo) == 2 and odo.out_of_order == 1
    assert odo.add(2.0, [7.0, 0.0, 0.0]) is True  # a bag loop or a simulator reset
    assert len(odo) == 1 and odo.latest[0] == 2.0


def test_keeps_only_the_horizon():
    odo = OdometryBuffer(horizon_s=1.0)
    for i in range(50):
        odo.add(0.1 * i, [0.1 * i, 0.0, 0.0])
    assert odo.at(0.5) is None and odo.at(4.5) is not None and len(odo) <= 12
