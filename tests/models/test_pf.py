"""PF models: calibration reproduction through every TF model, rigid tendon, roots, continuity."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import GRID, PAPER_IDS

from kneepipe.models import NoTendonRootError, PFHinge, PFMovingAxis, build_models
from kneepipe.models.pf import tendon_length_from_poses

TOL = 1e-6


def _tendon(data, T_fp, T_ft):
    return tendon_length_from_poses(
        T_fp, T_ft, data.landmark("patella", "tendon_origin"), data.landmark("tibia", "tuberosity")
    )


@pytest.mark.parametrize("model_id", PAPER_IDS)
def test_every_pf_model_reproduces_eos0(subject, models, model_id):
    data, _ = subject
    T_ft, T_fp = models[model_id].pose(data.tf_flexion_deg[[data.i_ext]])
    np.testing.assert_allclose(T_ft[0], data.T_femur_tibia[data.i_ext], atol=TOL)
    np.testing.assert_allclose(T_fp[0], data.T_femur_patella[data.i_ext], atol=TOL)


@pytest.mark.parametrize("model_id", ["ma-ma", "int-ma"])
def test_pf_moving_axis_reproduces_eos90_with_ma_or_int_tf(subject, models, model_id):
    data, _ = subject
    _, T_fp = models[model_id].pose(data.tf_flexion_deg[[data.i_flex]])
    np.testing.assert_allclose(T_fp[0], data.T_femur_patella[data.i_flex], atol=TOL)


def test_int_ma_exact_at_both_calibration_poses_only(subject, models):
    data, _ = subject
    _, T_fp = models["int-ma"].pose(data.tf_flexion_deg)
    err = np.abs(T_fp - data.T_femur_patella).max(axis=(1, 2))
    evaluation = [i for i in range(len(data.pose_names)) if i not in (data.i_ext, data.i_flex)]
    assert err[[data.i_ext, data.i_flex]].max() < TOL
    assert err[evaluation].min() > 1e-3  # the evaluation poses are genuine predictions


@pytest.mark.parametrize("model_id", PAPER_IDS)
def test_tendon_length_is_what_the_model_says(subject, models, model_id):
    data, _ = subject
    km = models[model_id]
    T_ft, T_fp = km.pose(GRID)
    L = _tendon(data, T_fp, T_ft)
    np.testing.assert_allclose(L, km.pf.tendon_length_mm(GRID), atol=TOL)
    if km.pf.name == "hinge":  # rigid: one length along the whole curve
        np.testing.assert_allclose(L, L[0], atol=TOL)
    else:  # constant outside the calibration range, where the axis is fixed
        th0, th1 = data.tf_flexion_deg[data.i_ext], data.tf_flexion_deg[data.i_flex]
        np.testing.assert_allclose(L[GRID <= th0], L[GRID <= th0][0], atol=TOL)
        np.testing.assert_allclose(L[GRID >= th1], L[GRID >= th1][0], atol=TOL)


def test_tendon_lengths_are_the_measured_ones(subject):
    data, _ = subject
    L = _tendon(data, data.T_femur_patella, data.T_femur_tibia)
    hinge, ma = PFHinge.calibrate(data), PFMovingAxis.calibrate(data)
    assert hinge.length0_mm == hinge.length1_mm == pytest.approx(L[data.i_ext])
    assert ma.length0_mm == pytest.approx(L[data.i_ext])
    assert ma.length1_mm == pytest.approx(L[data.i_flex])
    fixed = PFMovingAxis.calibrate(data, moving_axis_offset="fixed")
    assert fixed.length1_mm == fixed.length0_mm


@pytest.mark.parametrize("model_id", PAPER_IDS)
def test_patella_curves_continuous_and_not_flipped(subject, models, model_id):
    data, _ = subject
    _, T_fp = models[model_id].pose(GRID)
    origin = (T_fp @ data.T_patella_acs)[:, :3, 3]
    assert np.linalg.norm(np.diff(origin, axis=0), axis=1).max() < 2.5
    cos = (np.einsum("nij,nij->n", T_fp[1:, :3, :3], T_fp[:-1, :3, :3]) - 1) / 2
    assert np.rad2deg(np.arccos(np.clip(cos, -1, 1))).max() < 2.5
    # Never flipped: over the calibrated range the patella's anterior axis keeps facing anteriorly
    # (femur ACS x); a flipped root would turn it to face the femur.
    inside = (GRID >= 0) & (GRID <= 90)
    x_pat = T_fp[inside, :3, :3] @ data.T_patella_acs[:3, 0]
    assert (x_pat @ data.T_femur_acs[:3, 0]).min() > 0.0


def test_pf_moving_axis_fixed_outside(subject):
    data, _ = subject
    m = PFMovingAxis.calibrate(data)
    th0, th1 = data.tf_flexion_deg[data.i_ext], data.tf_flexion_deg[data.i_flex]
    A_lo, C_lo = m.joint.frames(m.joint.schedule([-10.0, th0 - 1.0, th0]))
    A_hi, C_hi = m.joint.frames(m.joint.schedule([th1, th1 + 5.0, 120.0]))
    for F in (A_lo, C_lo, A_hi, C_hi):
        np.testing.assert_array_equal(F, np.broadcast_to(F[0], F.shape))


def test_no_tendon_root_is_a_clear_error(subject):
    data, _ = subject
    models = build_models(["int-hinge"], data)
    pf = models["int-hinge"].pf
    pf.length0_mm = pf.length1_mm = 500.0  # a tendon far longer than the knee allows
    T_ft = models["int-hinge"].tf.pose(np.array([30.0, 60.0]))
    with pytest.raises(NoTendonRootError, match=r"TF flexion 30\.0, 60\.0 deg") as exc:
        pf.pose(np.array([30.0, 60.0]), T_ft)
    assert isinstance(exc.value, ValueError)
    assert "SYN" in str(exc.value.with_subject(data.subject))
    out = pf.pose(np.array([30.0, 60.0]), T_ft, on_no_root="nan")
    assert np.isnan(out).all()


def test_flipped_eos90_patella_is_refused(subject):
    data, _ = subject
    from kneepipe.models import ModelError
    from kneepipe.models.axis import rx_transforms
    from kneepipe.models.base import CalibrationData

    # Mirror the EOS_90 patella to the other tendon root: rotate it about the FFC axis by the
    # angle between the two roots.
    m = PFMovingAxis.calibrate(data)
    i1 = data.i_flex
    A, C, alpha, beta, _ = m._sinusoid(data.tf_flexion_deg[[i1]], data.T_femur_tibia[[i1]])
    other = alpha - m.branch * beta
    T_fp = data.T_femur_patella.copy()
    T_fp[i1] = (A @ rx_transforms(other) @ C)[0]
    bad = CalibrationData(**{**data.__dict__, "T_femur_patella": T_fp})
    with pytest.raises(ModelError, match="other rigid-tendon branch") as exc:
        PFMovingAxis.calibrate(bad)
    # the message reports how far apart the two roots are at each calibration pose (2 beta,
    # folded into 0-180 deg): the diagnosis of a nearly tangent tendon
    sep = np.degrees(2.0 * beta[0]) % 360.0
    sep = min(sep, 360.0 - sep)
    assert f"{sep:.0f} deg at {data.flexion_pose}" in str(exc.value)


def test_many_subjects_reproduce_calibration_and_close_the_tendon():
    """A wider sweep of synthetic subjects (fast): no missing root on the grid, exact poses."""
    from kneepipe.models.synthetic import synthetic_subject

    for seed in range(100, 140):
        data, _ = synthetic_subject(seed)
        models = build_models(PAPER_IDS, data)
        for model_id, km in models.items():
            _, T_fp = km.pose(GRID)
            assert np.isfinite(T_fp).all(), (seed, model_id)
            _, T_cal = km.pose(data.tf_flexion_deg[[data.i_ext, data.i_flex]])
            np.testing.assert_allclose(T_cal[0], data.T_femur_patella[data.i_ext], atol=TOL)
            if model_id in ("ma-ma", "int-ma"):
                np.testing.assert_allclose(T_cal[1], data.T_femur_patella[data.i_flex], atol=TOL)
