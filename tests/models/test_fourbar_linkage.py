"""The crossed four-bar knee (pure numpy): inextensible cruciates, instant centre, branch."""

from __future__ import annotations

import numpy as np
import pytest

from kneepipe.models.fourbar import (
    DEFAULT_FOURBAR,
    FourBarGeometry,
    fourbar_pose,
    instant_centre,
)

FLEXION = np.arange(-10.0, 140.0 + 1e-9, 5.0)


def _moved(R: np.ndarray, t: np.ndarray, p: np.ndarray) -> np.ndarray:
    return t + np.einsum("nij,j->ni", R, p)


def test_the_cruciates_keep_their_length_at_every_flexion() -> None:
    A, B, C, D = DEFAULT_FOURBAR.points()
    R, t = fourbar_pose(DEFAULT_FOURBAR, FLEXION)
    L = DEFAULT_FOURBAR.lengths()
    np.testing.assert_allclose(np.linalg.norm(_moved(R, t, C) - A, axis=1), L["acl"], atol=1e-12)
    np.testing.assert_allclose(np.linalg.norm(_moved(R, t, D) - B, axis=1), L["pcl"], atol=1e-12)


def test_extension_is_the_reference_pose_and_flexion_turns_the_tibia_backwards() -> None:
    R, t = fourbar_pose(DEFAULT_FOURBAR, [0.0, 90.0])
    np.testing.assert_allclose(t[0], 0.0, atol=1e-12)
    np.testing.assert_allclose(R[0], np.eye(2), atol=1e-12)
    # Rz(-90 deg): the tibia's long axis (-y) turns to point posteriorly (-x)
    np.testing.assert_allclose(R[1] @ np.array([0.0, -1.0]), [-1.0, 0.0], atol=1e-12)


def test_the_instant_centre_is_the_point_of_zero_velocity() -> None:
    # analytic property of a four-bar: the tibia's velocity vanishes at the cruciates' crossing
    h = 1e-4
    for th in (5.0, 30.0, 60.0, 90.0, 120.0):
        ic = instant_centre(DEFAULT_FOURBAR, [th])[0]
        R0, t0 = fourbar_pose(DEFAULT_FOURBAR, [th])
        Rp, tp = fourbar_pose(DEFAULT_FOURBAR, [th + h])
        Rm, tm = fourbar_pose(DEFAULT_FOURBAR, [th - h])
        local = R0[0].T @ (ic - t0[0])  # the tibial point at the IC
        v = (tp[0] + Rp[0] @ local - tm[0] - Rm[0] @ local) / (2 * h)  # m/deg
        off = local + np.array([0.01, 0.0])  # a tibial point 10 mm anterior of the IC
        moving = (tp[0] + Rp[0] @ off - tm[0] - Rm[0] @ off) / (2 * h)
        assert np.linalg.norm(v) < 1e-6 * np.linalg.norm(moving), th


def test_the_instant_centre_moves_posteriorly_with_flexion() -> None:
    ic = instant_centre(DEFAULT_FOURBAR, [0.0, 60.0, 120.0])
    assert ic[0, 0] > ic[1, 0] > ic[2, 0]  # femoral rollback of the contact


def test_a_linkage_that_cannot_close_is_refused() -> None:
    # the PCL longer than the other three links together cannot close
    bad = FourBarGeometry((0.0, 0.0), (0.01, 0.0), (0.0, -0.01), (0.2, -0.2))
    with pytest.raises(ValueError, match=r"cannot close|crossed"):
        fourbar_pose(bad, [0.0, 90.0])
