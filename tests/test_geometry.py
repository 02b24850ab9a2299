"""SE(2) algebra: property tests (hypothesis) and hand-worked values."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from vlmgloc.geometry import (
    ELLIPSE_CHI2_95,
    angle_diff,
    circular_mean,
    ellipse_semi_major,
    largest_xy_std,
    quaternion_to_yaw,
    se2_apply,
    se2_compose,
    se2_inverse,
    se2_relative,
    wrap_angle,
    yaw_to_quaternion,
)

coord = st.floats(-100.0, 100.0, allow_nan=False)
angle = st.floats(-20.0, 20.0, allow_nan=False)
pose = st.tuples(coord, coord, angle).map(np.array)


def assert_pose_close(a, b, tol=1e-9):
    a, b = np.asarray(a), np.asarray(b)
    np.testing.assert_allclose(a[..., :2], b[..., :2], atol=tol)
    assert np.all(np.abs(angle_diff(a[..., 2], b[..., 2])) < tol)


@given(pose)
def test_compose_with_inverse_is_identity(a):
    assert_pose_close(se2_compose(se2_inverse(a), a), [0, 0, 0], tol=1e-7)
    assert_pose_close(se2_compose(a, se2_inverse(a)), [0, 0, 0], tol=1e-7)


@given(pose, pose, pose)
def test_compose_is_associative(a, b, c):
    assert_pose_close(se2_compose(se2_compose(a, b), c), se2_compose(a, se2_compose(b, c)), tol=1e-6)


@given(pose, pose)
def test_relative_recovers_b(a, b):
    assert_pose_close(se2_compose(a, se2_relative(a, b)), b, tol=1e-6)


@given(st.floats(-1e4, 1e4, allow_nan=False))
def test_wrap_stays_in_half_open_interval(x):
    w = float(wrap_angle(x))
    assert -math.pi < w <= math.pi
    assert abs(math.sin(w) - math.sin(x)) < 1e-6 and abs(math.cos(w) - math.cos(x)) < 1e-6


def test_wrap_boundaries():
    assert float(wrap_angle(math.pi)) == math.pi
    assert float(wrap_angle(-math.pi)) == math.pi
    assert abs(float(wrap_angle(3 * math.pi)) - math.pi) < 1e-12
    np.testing.assert_allclose(wrap_angle([0.0, 2 * math.pi, -0.5]), [0.0, 0.0, -0.5], atol=1e-12)


def test_compose_hand_worked():
    # a robot at (1, 2) facing +y moves 1 m forward and turns left 90 deg
    out = se2_compose([1.0, 2.0, math.pi / 2], [1.0, 0.0, math.pi / 2])
    np.testing.assert_allclose(out, [1.0, 3.0, math.pi], atol=1e-12)


def test_vectorized_shapes():
    rng = np.random.default_rng(0)
    a = rng.normal(size=(7, 3))
    b = rng.normal(size=(7, 3))
    assert se2_compose(a, b).shape == (7, 3)
    assert se2_compose(a, b[0]).shape == (7, 3)
    np.testing.assert_allclose(se2_compose(a, b)[3], se2_compose(a[3], b[3]))


def test_apply_points():
    pts = np.array([[1.0, 0.0], [0.0, 1.0]])
    out = se2_apply([2.0, 0.0, math.pi / 2], pts)
    np.testing.assert_allclose(out, [[2.0, 1.0], [1.0, 0.0]], atol=1e-12)
    many = se2_apply(np.array([[0, 0, 0], [1, 1, math.pi]]), pts)
    assert many.shape == (2, 2, 2)
    np.testing.assert_allclose(many[1], [[0.0, 1.0], [1.0, 0.0]], atol=1e-12)


def test_circular_mean_across_the_cut():
    assert abs(abs(float(circular_mean([math.pi - 0.1, -math.pi + 0.1]))) - math.pi) < 1e-9
    assert abs(float(circular_mean([0.0, math.pi / 2], weights=[1.0, 0.0]))) < 1e-12
    np.testing.assert_allclose(circular_mean(np.array([[0.1, 0.3], [1.0, 1.2]]), axis=1), [0.2, 1.1], atol=1e-9)


@settings(max_examples=50)
@given(angle)
def test_quaternion_round_trip(yaw):
    assert abs(float(angle_diff(quaternion_to_yaw(yaw_to_quaternion(yaw)), yaw))) < 1e-9


def test_the_95_percent_ellipse_semi_major_axis_worked_by_hand():
    """x-y standard deviations 0.3 and 0.2 m: sqrt(5.991 x 0.09) = 0.734 m, however the ellipse is
    turned, from a 3x3 pose covariance or its 2x2 x-y block."""
    assert ELLIPSE_CHI2_95 == pytest.approx(5.9915, abs=1e-4)
    diagonal = np.diag([0.09, 0.04, 0.01])
    assert ellipse_semi_major(diagonal) == pytest.approx(0.7343, abs=1e-4)
    turn = np.array([[np.cos(0.7), -np.sin(0.7)], [np.sin(0.7), np.cos(0.7)]])
    turned = turn @ np.diag([0.09, 0.04]) @ turn.T
    assert ellipse_semi_major(turned) == pytest.approx(0.7343, abs=1e-4)
    assert ellipse_semi_major(np.zeros((3, 3))) == 0.0
    stack = np.stack([diagonal, np.full((3, 3), np.nan), np.zeros((3, 3))])
    np.testing.assert_allclose(largest_xy_std(stack), [0.3, np.nan, 0.0])
