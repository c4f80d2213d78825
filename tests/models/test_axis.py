"""The shared hinge / moving-axis formulation A(s) @ Rx(phi) @ C(s)."""

from __future__ import annotations

import json

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from kneepipe.geometry.transforms import make_transform
from kneepipe.models.axis import (
    AxisJoint,
    axis_frame_from_points,
    rx_transforms,
    solve_sinusoid,
    twist_about_x_rad,
)


def _rand_T(rng, spread=50.0):
    R = Rotation.random(random_state=rng).as_matrix()
    return make_transform(R, rng.uniform(-spread, spread, 3))


def test_solve_sinusoid_roots_satisfy_equation():
    rng = np.random.default_rng(1)
    M, N = rng.normal(size=50), rng.normal(size=50)
    K = rng.uniform(-1, 1, 50) * np.hypot(M, N)
    alpha, beta, valid = solve_sinusoid(M, N, K)
    assert valid.all()
    for root in (alpha + beta, alpha - beta):
        np.testing.assert_allclose(M * np.cos(root) + N * np.sin(root) + K, 0.0, atol=1e-12)


def test_solve_sinusoid_flags_no_root():
    _, _, valid = solve_sinusoid(np.array([1.0]), np.array([0.0]), np.array([1.5]))
    assert not valid[0]


def test_axis_frame_is_rigid_with_x_along_axis():
    T = axis_frame_from_points([0, 0, -40], [2, 1, 40], [0, 1, 0])
    np.testing.assert_allclose(T[:3, :3].T @ T[:3, :3], np.eye(3), atol=1e-12)
    assert np.linalg.det(T[:3, :3]) > 0
    np.testing.assert_allclose(T[:3, 0], np.array([2, 1, 80]) / np.linalg.norm([2, 1, 80]))
    np.testing.assert_allclose(T[:3, 3], [1, 0.5, 0])


def test_axis_frame_rejects_parallel_up():
    with pytest.raises(ValueError, match="parallel"):
        axis_frame_from_points([0, 0, 0], [0, 0, 1], [0, 0, 5])


def test_twist_recovers_rx():
    for a in (-2.5, -0.3, 0.0, 1.2, 3.0):
        assert twist_about_x_rad(rx_transforms([a])[0, :3, :3]) == pytest.approx(a, abs=1e-12)


@pytest.mark.parametrize("offset", ["interpolate", "fixed"])
def test_moving_axis_reproduces_calibration_and_is_fixed_outside(offset):
    rng = np.random.default_rng(3)
    A0, A1, T0, T1 = (_rand_T(rng) for _ in range(4))
    j = AxisJoint.moving_axis(A0, A1, T0, T1, 2.0, 88.0, offset=offset)
    A, C = j.frames(j.schedule([2.0, 88.0]))
    np.testing.assert_allclose(j.compose(A[:1], [j.phi0_rad], C[:1])[0], T0, atol=1e-12)
    if offset == "interpolate":
        np.testing.assert_allclose(j.compose(A[1:], [j.phi1_rad], C[1:])[0], T1, atol=1e-9)
    np.testing.assert_array_equal(j.schedule([-10, 0, 2, 45, 88, 100, 120]),
                                  [0, 0, 0, 43 / 86, 1, 1, 1])
    Alo, _ = j.frames(j.schedule([-10.0, 0.0, 2.0]))
    Ahi, _ = j.frames(j.schedule([88.0, 100.0, 120.0]))
    np.testing.assert_array_equal(Alo, np.broadcast_to(A0, Alo.shape))
    np.testing.assert_array_equal(Ahi, np.broadcast_to(A1, Ahi.shape))


def test_hinge_schedule_is_zero_and_json_round_trip():
    rng = np.random.default_rng(4)
    j = AxisJoint.hinge(_rand_T(rng), _rand_T(rng), 3.0)
    np.testing.assert_array_equal(j.schedule([-10, 50, 120]), 0.0)
    j2 = AxisJoint.from_dict(json.loads(json.dumps(j.to_dict())))
    for a, b in zip(j.frames([0.0]), j2.frames([0.0]), strict=True):
        np.testing.assert_array_equal(a, b)


def test_moving_axis_needs_distinct_flexions():
    rng = np.random.default_rng(5)
    A, T = _rand_T(rng), _rand_T(rng)
    with pytest.raises(ValueError, match="distinct TF flexions"):
        AxisJoint.moving_axis(A, A, T, T, 10.0, 10.2, offset="interpolate")
