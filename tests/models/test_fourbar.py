"""The crossed four-bar TF model ``fourbar``: exact recovery, identifiability, closure, branch,
prior, leave-one-pose-out, models.json round trip."""

from __future__ import annotations

import json

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from kneepipe.geometry.transforms import apply_transform, invert_transform, make_transform
from kneepipe.kinematics.jcs import pose_from_tf_measures
from kneepipe.models import (
    TF_MODELS,
    ModelError,
    TFFourBar,
    build_tf_model,
    leave_one_out_model_ids,
    model_from_dict,
)
from kneepipe.models.base import CalibrationData
from kneepipe.models.fourbar import (
    DEFAULT_FOURBAR,
    FourBarGeometry,
    finite_centre_2d,
    fit_fourbar_attachments,
    fourbar_pose,
    fourbar_prior,
    fourbar_validity_residuals,
    tibia_points_in_knee_frame,
)
from kneepipe.models.synthetic import synthetic_subject
from kneepipe.models.tf import tf_flexion_deg_from_pose

#: A crossed four-bar (mm, femur ACS, at 0 deg): the default geometry x 1.05, moved a little.
TRUE_MM = FourBarGeometry(
    acl_femur=(-14.0, 6.0), pcl_femur=(3.0, -5.0), acl_tibia=(13.0, -27.0),
    pcl_tibia=(-17.0, -31.0),
)


def _points(geometry: FourBarGeometry, theta_deg, p_ref) -> np.ndarray:
    R, t = fourbar_pose(geometry, theta_deg)
    return np.einsum("nij,j->ni", R, p_ref) + t


def _fourbar_subject(seed: int, geometry: FourBarGeometry = TRUE_MM, flexions=None,
                     noise_mm: float = 0.0) -> tuple[CalibrationData, FourBarGeometry]:
    """A subject whose tibia moves EXACTLY as the four-bar ``geometry`` (femur ACS frame)."""
    rng = np.random.default_rng(seed)
    T_facs = make_transform(Rotation.random(random_state=rng).as_matrix(), rng.uniform(-50, 50, 3))
    T_tacs = make_transform(Rotation.random(random_state=rng).as_matrix(), rng.uniform(-50, 50, 3))
    th = np.array([2.0, 21.0, 44.0, 62.0, 88.0] if flexions is None else flexions)
    T0 = pose_from_tf_measures(np.array([[th[0], 1.5, -2.0, 1.0, 2.0, -27.0]]), np.eye(4),
                               T_facs, T_tacs)[0]
    # the linkage's reference configuration is EOS_0: attachments given at 0 deg, posed at th[0]
    R, t = fourbar_pose(geometry, [th[0]])
    A, B, C, D = geometry.points()
    g0 = FourBarGeometry(tuple(A), tuple(B), tuple(R[0] @ C + t[0]), tuple(R[0] @ D + t[0]))
    model = TFFourBar(g0, T_facs, T0, th[0])
    T = model.pose(th)
    if noise_mm:
        T = np.stack([make_transform(np.eye(3), rng.normal(0, noise_mm, 3)) @ Ti for Ti in T])
    names = tuple(f"EOS_{k}" for k in range(len(th)))
    lm = {"femur": {"medial_epicondyle": apply_transform(T_facs, np.array([[0.0, 0, -42.0]]))[0],
                    "lateral_epicondyle": apply_transform(T_facs, np.array([[0.0, 0, 42.0]]))[0]}}
    return CalibrationData(
        pose_names=names, tf_flexion_deg=th, T_femur_tibia=T,
        T_femur_patella=np.broadcast_to(np.eye(4), T.shape).copy(), extension_pose=names[0],
        flexion_pose=names[-1], T_femur_acs=T_facs, T_tibia_acs=T_tacs,
        T_patella_acs=np.eye(4), landmarks=lm, subject=f"FB{seed}",
    ), g0


# ---- the fit on exact four-bar motion ----------------------------------------------------------
def test_plain_least_squares_recovers_the_attachments_exactly_when_determined():
    # 8 poses besides the reference: 16 residuals, 8 unknowns; start 3 mm off
    th = np.array([-8.0, 10.0, 25.0, 40.0, 55.0, 70.0, 85.0, 100.0])
    p_ref = np.array([2.0, -26.0])
    p = _points(TRUE_MM, th, p_ref)
    rng = np.random.default_rng(1)
    start = FourBarGeometry.from_vector(TRUE_MM.as_vector() + rng.normal(0, 3.0, 8))
    fit = fit_fourbar_attachments(th, p_ref, p, start, 0.0)
    np.testing.assert_allclose(fit.geometry.as_vector(), TRUE_MM.as_vector(), atol=1e-6)
    assert fit.rms_mm < 1e-9 and fit.success
    assert np.all(fit.singular_values > 1e-4)  # 16 residuals: every direction determined


def test_four_poses_determine_the_attachments_but_three_leave_two_directions_free():
    th = np.array([20.0, 45.0, 60.0, 90.0])  # EOS poses from EOS_0 (the reference)
    p_ref = np.array([2.0, -26.0])
    start = FourBarGeometry.from_vector(TRUE_MM.as_vector() + np.array([1, -1, 1, 1, -1, 1, 1, -1]))
    fit = fit_fourbar_attachments(th, p_ref, _points(TRUE_MM, th, p_ref), start, 0.0)
    assert fit.rms_mm < 1e-9
    np.testing.assert_allclose(fit.geometry.as_vector(), TRUE_MM.as_vector(), atol=1e-5)
    assert np.count_nonzero(fit.singular_values > 0) == 8
    loo = fit_fourbar_attachments(th[:3], p_ref, _points(TRUE_MM, th[:3], p_ref), start, 0.0)
    assert loo.rms_mm < 1e-8  # a family of exact fits: 6 residuals for 8 unknowns
    assert np.all(loo.singular_values[6:] == 0.0) and np.all(loo.singular_values[:6] > 0)


def test_the_tf_model_recovers_a_four_bar_subject_exactly_with_weight_zero():
    data, g0 = _fourbar_subject(3)
    tf = TFFourBar.calibrate(data, fourbar_prior_weight=0.0)
    np.testing.assert_allclose(tf.geometry.as_vector(), g0.as_vector(), atol=1e-5)
    np.testing.assert_allclose(tf.pose(data.tf_flexion_deg), data.T_femur_tibia, atol=1e-7)


def test_the_model_reproduces_eos_0_and_the_driving_flexion_exactly():
    data, _ = synthetic_subject(2)
    tf = build_tf_model("fourbar", data)
    grid = np.arange(-10.0, 121.0, 1.0)
    T = tf.pose(grid)
    np.testing.assert_allclose(
        tf_flexion_deg_from_pose(T, data.T_femur_acs, data.T_tibia_acs), grid, atol=1e-9)
    i = data.i_ext
    np.testing.assert_allclose(tf.pose(data.tf_flexion_deg[i : i + 1])[0],
                               data.T_femur_tibia[i], atol=1e-9)


def test_the_cruciates_keep_their_length_and_cross_over_the_curve_range():
    data, _ = synthetic_subject(5)
    full = build_tf_model("fourbar", data).full
    g = full.geometry
    A, B, C, D = g.points()
    P = full.planar_pose(np.arange(-10.0, 121.0, 2.0))
    Cp = np.einsum("nij,j->ni", P[:, :2, :2], C) + P[:, :2, 3]
    Dp = np.einsum("nij,j->ni", P[:, :2, :2], D) + P[:, :2, 3]
    L = g.lengths()
    np.testing.assert_allclose(np.linalg.norm(Cp - A, axis=1), L["acl"], atol=1e-9)
    np.testing.assert_allclose(np.linalg.norm(Dp - B, axis=1), L["pcl"], atol=1e-9)
    # the planar motion is a rotation about the femur ACS z: z rows untouched
    np.testing.assert_allclose(P[:, 2], np.broadcast_to([0, 0, 1, 0], (P.shape[0], 4)))
    grid = np.arange(-10.0, 121.0, 10.0) - full.theta_ref_deg
    assert np.all(fourbar_validity_residuals(g.as_vector(), grid, margin=0.0) == 0.0)  # crossed
    # the 2 mm crossing margin is a penalty: kept to within 0.05 mm
    assert np.max(fourbar_validity_residuals(g.as_vector(), grid)) < 0.05


def test_an_open_linkage_is_refused_and_the_fit_keeps_the_crossed_branch():
    A, B, C, D = DEFAULT_FOURBAR.points()
    open_ = FourBarGeometry(tuple(A), tuple(B), tuple(D), tuple(C))  # tibial ends swapped
    with pytest.raises(ValueError, match="not crossed"):
        fourbar_pose(open_, [0.0])  # already open at the reference
    assert np.any(fourbar_validity_residuals(open_.as_vector(), [0.0]) > 0)
    # data of an open-like motion (pure rotation about one point, a hinge) cannot make the fit
    # collapse the linkage: the result still closes and crosses over -10..120 deg
    data, _ = synthetic_subject(0)
    tf = build_tf_model("fourbar", data, fourbar_prior_weight=0.0).full
    fourbar_pose(tf.geometry, np.arange(-10.0, 121.0, 1.0) - tf.theta_ref_deg)


# ---- the prior -------------------------------------------------------------------------------
def test_the_prior_is_the_default_geometry_scaled_by_the_epicondylar_width():
    data, _ = _fourbar_subject(0)  # epicondyles 84 mm apart
    prior = fourbar_prior(data, "epicondyles")
    s = 84.0 / 80.0
    np.testing.assert_allclose(prior.acl_femur, 1e3 * s * np.asarray(DEFAULT_FOURBAR.acl_femur))
    np.testing.assert_allclose(prior.lengths()["acl"], 1e3 * s * DEFAULT_FOURBAR.lengths()["acl"])
    # placed at the subject's centre of rotation: the same linkage, translated
    placed = fourbar_prior(data)
    shift = placed.as_vector() - prior.as_vector()
    np.testing.assert_allclose(shift.reshape(4, 2), np.broadcast_to(shift[:2], (4, 2)), atol=1e-9)
    # a very large weight returns the prior itself
    tf = TFFourBar.calibrate(data, fourbar_prior_weight=1e6)
    np.testing.assert_allclose(tf.geometry.as_vector(), placed.as_vector(), atol=1e-3)
    with pytest.raises(ValueError, match="placement"):
        fourbar_prior(data, "knee")


def test_the_placed_prior_turns_about_the_subjects_centre_between_the_calibration_poses():
    data, _ = synthetic_subject(3)
    prior = fourbar_prior(data)
    pts = tibia_points_in_knee_frame(data)[:, :2]
    i0, i1 = data.i_ext, data.i_flex
    R, t = fourbar_pose(prior, data.tf_flexion_deg[[i0, i1]] - data.tf_flexion_deg[i0])
    moved = R[1] @ pts[i0] + t[1]  # the EOS_0 tibia origin carried by the prior to EOS_90
    c_subject = finite_centre_2d(R[1], pts[i0], pts[i1])
    c_prior = finite_centre_2d(R[1], pts[i0], moved)
    np.testing.assert_allclose(c_prior, c_subject, atol=1e-9)


def test_the_prior_weight_trades_data_fit_for_closeness_to_the_prior():
    data, _ = synthetic_subject(4)
    fits = [TFFourBar.calibrate(data, fourbar_prior_weight=w) for w in (0.01, 0.3, 3.0)]
    rms = [f.rms_mm for f in fits]
    dist = [np.linalg.norm(f.geometry.as_vector() - f.prior.as_vector()) for f in fits]
    assert rms[0] < rms[1] < rms[2]
    assert dist[0] > dist[1] > dist[2]
    with pytest.raises(ValueError, match="weight"):
        TFFourBar.calibrate(data, fourbar_prior_weight=-1.0)


def test_noisy_four_bar_poses_are_predicted_within_the_noise():
    data, _ = _fourbar_subject(7, noise_mm=0.2)
    clean, _ = _fourbar_subject(7)
    tf = build_tf_model("fourbar", data)
    for p in data.evaluation_pose_names:
        i = data.index(p)
        T = tf.without_pose(p).pose(data.tf_flexion_deg[i : i + 1])[0]
        o = clean.T_tibia_acs[:, 3]
        assert np.linalg.norm((T @ o - clean.T_femur_tibia[i] @ o)[:3]) < 0.8, p  # noise 0.35


# ---- registry, leave-one-pose-out, models.json --------------------------------------------------
def test_fourbar_is_registered_and_evaluated_leave_one_pose_out():
    assert "fourbar" in TF_MODELS
    assert leave_one_out_model_ids(["fourbar-ma", "hinge-ma"]) == ["fourbar-ma"]
    data, _ = synthetic_subject(1)
    tf = build_tf_model("fourbar", data)
    assert set(tf.held_out_poses()) == set(data.evaluation_pose_names)
    for p in data.evaluation_pose_names:
        alone = TFFourBar.calibrate(data.without_pose(p))
        np.testing.assert_allclose(tf.without_pose(p).geometry.as_vector(),
                                   alone.geometry.as_vector(), atol=1e-12)
    th = data.tf_flexion_deg
    assert not np.allclose(tf.without_pose("EOS_45").pose(th), tf.pose(th), atol=1e-3)


def test_models_json_round_trip_gives_the_same_poses():
    data, _ = synthetic_subject(6)
    tf = build_tf_model("fourbar", data)
    doc = json.loads(json.dumps(tf.to_dict(), allow_nan=False))
    back = model_from_dict(doc)
    grid = np.arange(-10.0, 121.0, 5.0)
    np.testing.assert_array_equal(back.pose(grid), tf.pose(grid))
    for p in data.evaluation_pose_names:
        np.testing.assert_array_equal(back.without_pose(p).pose(grid),
                                      tf.without_pose(p).pose(grid))
    assert doc["params"]["all_poses"]["prior_weight"] == tf.full.weight


def test_a_linkage_that_cannot_cover_the_curve_range_is_a_model_error(monkeypatch):
    import kneepipe.models.fourbar as fb

    data, _ = synthetic_subject(1)
    monkeypatch.setattr(fb, "FOURBAR_CHECK_RANGE_DEG", (-10.0, 400.0))  # past the toggle
    with pytest.raises(ModelError, match="fourbar"):
        TFFourBar.calibrate(data)


def test_pose_is_relative_to_the_femur_mesh_frame():
    # moving the femur mesh frame moves nothing but the frame
    data, _ = _fourbar_subject(2)
    G = make_transform(Rotation.from_euler("xyz", [10, -20, 30], degrees=True).as_matrix(),
                       [5.0, -3.0, 8.0])
    moved = CalibrationData(
        pose_names=data.pose_names, tf_flexion_deg=data.tf_flexion_deg,
        T_femur_tibia=G @ data.T_femur_tibia, T_femur_patella=data.T_femur_patella,
        extension_pose=data.extension_pose, flexion_pose=data.flexion_pose,
        T_femur_acs=G @ data.T_femur_acs, T_tibia_acs=data.T_tibia_acs,
        T_patella_acs=data.T_patella_acs,
        landmarks={"femur": {k: apply_transform(G, v[None])[0]
                             for k, v in data.landmarks["femur"].items()}},
    )
    th = np.array([5.0, 50.0, 100.0])
    a = TFFourBar.calibrate(data).pose(th)
    b = TFFourBar.calibrate(moved).pose(th)
    np.testing.assert_allclose(invert_transform(G) @ b, a, atol=1e-6)


def test_calibration_poses_too_close_in_flexion_cannot_place_the_prior():
    data, _ = _fourbar_subject(4, flexions=[2.0, 21.0, 44.0, 62.0, 5.0])
    with pytest.raises(ModelError, match="too little"):
        fourbar_prior(data)
    fourbar_prior(data, "epicondyles")  # the unplaced prior needs no centre
