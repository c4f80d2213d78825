"""TF models: calibration reproduction, driving flexion, moving axis fixed outside 0..90."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import GRID

from kneepipe.kinematics.jcs import tf_measures_from_poses
from kneepipe.models import MissingCalibrationData, TFHinge, TFInterpolated, TFMovingAxis
from kneepipe.models.base import CalibrationData
from kneepipe.models.tf import tf_flexion_deg_from_pose

TOL = 1e-6  # mm and (via the rotation block, rad ~ deg/57) deg


def _tf_flexion(data, T_ft):
    eye = np.broadcast_to(np.eye(4), T_ft.shape)
    return tf_measures_from_poses(eye, T_ft, data.T_femur_acs, data.T_tibia_acs)[:, 0]


def test_flexion_helper_matches_jcs(subject):
    data, _ = subject
    np.testing.assert_allclose(
        tf_flexion_deg_from_pose(data.T_femur_tibia, data.T_femur_acs, data.T_tibia_acs),
        _tf_flexion(data, data.T_femur_tibia), atol=1e-10,
    )


def test_hinge_reproduces_eos0(subject):
    data, _ = subject
    m = TFHinge.calibrate(data)
    np.testing.assert_allclose(m.pose(data.tf_flexion_deg[[data.i_ext]])[0],
                               data.T_femur_tibia[data.i_ext], atol=TOL)


@pytest.mark.parametrize("offset", ["interpolate", "fixed"])
def test_moving_axis_reproduces_calibration_poses(subject, offset):
    data, _ = subject
    m = TFMovingAxis.calibrate(data, moving_axis_offset=offset)
    T = m.pose(data.tf_flexion_deg[[data.i_ext, data.i_flex]])
    np.testing.assert_allclose(T[0], data.T_femur_tibia[data.i_ext], atol=TOL)
    if offset == "interpolate":
        np.testing.assert_allclose(T[1], data.T_femur_tibia[data.i_flex], atol=TOL)
    else:  # Option A: 90 deg is a prediction
        assert np.abs(T[1] - data.T_femur_tibia[data.i_flex]).max() > 1e-3


def test_interpolated_reproduces_all_poses_and_clamps(subject):
    data, _ = subject
    m = TFInterpolated.calibrate(data)
    np.testing.assert_allclose(m.pose(data.tf_flexion_deg), data.T_femur_tibia, atol=1e-12)
    lo, hi = data.tf_flexion_deg.min(), data.tf_flexion_deg.max()
    T = m.pose([lo - 20, lo - 1, hi + 1, hi + 30])
    np.testing.assert_allclose(T[0], T[1], atol=1e-12)
    np.testing.assert_allclose(T[2], T[3], atol=1e-12)


@pytest.mark.parametrize("cls", [TFHinge, TFMovingAxis])
def test_axis_models_hit_the_driving_flexion(subject, cls):
    data, _ = subject
    T = cls.calibrate(data).pose(GRID)
    np.testing.assert_allclose(_tf_flexion(data, T), GRID, atol=1e-9)


@pytest.mark.parametrize("cls", [TFHinge, TFMovingAxis, TFInterpolated])
def test_tf_curves_continuous(subject, cls):
    data, _ = subject
    T = cls.calibrate(data).pose(GRID)
    origin = (T @ data.T_tibia_acs)[:, :3, 3]  # tibia ACS origin, femur mesh frame
    step_mm = np.linalg.norm(np.diff(origin, axis=0), axis=1)
    assert step_mm.max() < 2.0  # 1 deg steps: a continuous path moves ~0.5 mm per degree
    step_rot = np.arccos(np.clip((np.einsum("nij,nij->n", T[1:, :3, :3], T[:-1, :3, :3]) - 1) / 2,
                                 -1, 1))
    assert np.rad2deg(step_rot).max() < 2.0


def test_moving_axis_fixed_outside_calibration_range(subject):
    data, _ = subject
    m = TFMovingAxis.calibrate(data)
    th0, th1 = data.tf_flexion_deg[data.i_ext], data.tf_flexion_deg[data.i_flex]
    below = np.linspace(th0 - 15, th0, 6)
    above = np.linspace(th1, th1 + 30, 6)
    for th, s in ((below, 0.0), (above, 1.0)):
        np.testing.assert_array_equal(m.joint.schedule(th), s)
        A, _ = m.joint.frames(m.joint.schedule(th))
        np.testing.assert_array_equal(A, np.broadcast_to(A[0], A.shape))
    # ... and it does move inside.
    A, _ = m.joint.frames(m.joint.schedule([th0 + 10, th1 - 10]))
    assert np.abs(A[0] - A[1]).max() > 0.1


def test_moving_axis_missing_fits_is_a_clear_error(subject):
    data, _ = subject
    axes = {k: v for k, v in data.axes.items() if k != "tf_flexion"}
    bad = CalibrationData(**{**data.__dict__, "axes": axes})
    with pytest.raises(MissingCalibrationData, match="tf_flexion") as exc:
        TFMovingAxis.calibrate(bad)
    assert data.subject in str(exc.value)


def test_interpolated_rejects_duplicate_flexions(subject):
    data, _ = subject
    th = data.tf_flexion_deg.copy()
    th[1] = th[0]
    bad = CalibrationData(**{**data.__dict__, "tf_flexion_deg": th})
    with pytest.raises(ValueError, match="distinct"):
        TFInterpolated.calibrate(bad)
