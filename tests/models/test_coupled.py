"""The Yamaguchi-Zajac / Delp coupled-translation TF knee ('delp'), its FMM spline and the
OpenSim knee reader. No OpenSim model data is stored here: the gait2392 checks read the user's
file (../shared/opensim-models) and skip without it; the other tests use made-up curves."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from conftest import GRID

from kneepipe.config import config_from_dict
from kneepipe.errors import ConfigError, InputError
from kneepipe.io.opensim_knee import read_knee_translation_splines
from kneepipe.kinematics.jcs import tf_measures_from_poses
from kneepipe.models import build_model, model_from_dict
from kneepipe.models.axis import AxisJoint, axis_frame_from_points
from kneepipe.models.base import KneeModel, MissingCalibrationData
from kneepipe.models.coupled import FmmSpline, fmm_spline_coefficients
from kneepipe.models.tf import TFHinge

GAIT2392 = (Path(__file__).resolve().parents[3] / "shared" / "opensim-models" / "models"
            / "gait2392_thelen2003muscle.osim")
#: made-up curves of the knee angle (rad, negative in flexion), m: a roll-back and a drop
SPLINES = {
    "tx": ([-2.0, -1.5, -1.0, -0.5, 0.0, 0.2], [0.006, 0.008, 0.007, 0.002, -0.004, -0.005]),
    "ty": ([-2.0, -1.0, -0.5, 0.0, 0.2], [-0.42, -0.41, -0.40, -0.396, -0.395]),
}

OSIM = """<?xml version="1.0" encoding="UTF-8" ?>
<OpenSimDocument Version="40000"><Model name="toy"><JointSet><objects>
<CustomJoint name="knee_r"><SpatialTransform>
<TransformAxis name="rotation1"><coordinates>knee_angle_r</coordinates><axis>0 0 1</axis>
<LinearFunction name="function"><coefficients> 1 0</coefficients></LinearFunction></TransformAxis>
<TransformAxis name="rotation2"><coordinates></coordinates><axis>0 1 0</axis>
<Constant name="function"><value>0</value></Constant></TransformAxis>
<TransformAxis name="translation1"><coordinates>knee_angle_r</coordinates><axis>1 0 0</axis>
<SimmSpline name="function"><x>{tx_x}</x><y>{tx_y}</y></SimmSpline></TransformAxis>
<TransformAxis name="translation2"><coordinates>knee_angle_r</coordinates><axis>0 1 0</axis>
<SimmSpline name="function"><x>{ty_x}</x><y>{ty_y}</y></SimmSpline></TransformAxis>
</SpatialTransform></CustomJoint></objects></JointSet></Model></OpenSimDocument>
"""


def write_osim(path: Path, splines=SPLINES) -> Path:
    def fmt(v):
        return " ".join(f"{x:.10g}" for x in v)

    path.write_text(OSIM.format(tx_x=fmt(splines["tx"][0]), tx_y=fmt(splines["tx"][1]),
                                ty_x=fmt(splines["ty"][0]), ty_y=fmt(splines["ty"][1])))
    return path


# ---- FMM spline --------------------------------------------------------------------------------
def test_fmm_spline_reproduces_a_cubic_exactly_and_extrapolates_with_the_end_slope():
    x = np.array([-2.0, -1.3, -0.2, 0.4, 1.1, 2.5])
    f = np.polynomial.Polynomial([0.3, -1.2, 0.5, 0.25])
    s = FmmSpline(x, f(x))
    t = np.linspace(-2.0, 2.5, 301)
    np.testing.assert_allclose(s(t), f(t), atol=1e-12)  # FMM end conditions are exact for cubics
    df = f.deriv()
    np.testing.assert_allclose(s([-3.0, 4.0]), [f(-2.0) - df(-2.0), f(2.5) + 1.5 * df(2.5)],
                               atol=1e-11)


def test_fmm_spline_two_knots_is_the_line_and_bad_knots_are_refused():
    np.testing.assert_allclose(FmmSpline([0.0, 2.0], [1.0, 5.0])([-1.0, 1.0, 3.0]), [-1, 3, 7])
    with pytest.raises(ValueError, match="increasing"):
        fmm_spline_coefficients([0.0, 0.0, 1.0], [1.0, 2.0, 3.0])


@pytest.mark.skipif(not GAIT2392.is_file(), reason="../shared/opensim-models not available")
def test_gait2392_curves_match_the_published_fmm_values():
    # research/joint-models.md 4.1: tx(0) = -4.50 mm, tx(45) = 2.73, tx(90) = 3.26,
    # ty(0) = -395.82, ty(90) = -413.99 (knee flexion in deg; knee_angle_r = -flexion)
    sp = read_knee_translation_splines(GAIT2392)
    q = -np.deg2rad([0.0, 45.0, 90.0])
    np.testing.assert_allclose(1e3 * FmmSpline(*sp["tx"])(q), [-4.50, 2.73, 3.26], atol=0.005)
    np.testing.assert_allclose(1e3 * FmmSpline(*sp["ty"])(q[[0, 2]]), [-395.82, -413.99],
                               atol=0.005)


# ---- the reader ------------------------------------------------------------------------------
def test_reader_returns_the_curves_and_names_what_is_wrong(tmp_path):
    sp = read_knee_translation_splines(write_osim(tmp_path / "toy.osim"))
    for key in ("tx", "ty"):
        np.testing.assert_allclose(sp[key][0], SPLINES[key][0])
        np.testing.assert_allclose(sp[key][1], SPLINES[key][1])
    with pytest.raises(InputError, match="no CustomJoint named knee_l"):
        read_knee_translation_splines(tmp_path / "toy.osim", joint="knee_l")
    with pytest.raises(InputError, match="not found"):
        read_knee_translation_splines(tmp_path / "missing.osim")
    bad = tmp_path / "bad.osim"
    bad.write_text((tmp_path / "toy.osim").read_text().replace("<axis>0 0 1</axis>",
                                                                "<axis>1 0 0</axis>"))
    with pytest.raises(InputError, match="planar gait2392 form"):
        read_knee_translation_splines(bad)


# ---- the model -------------------------------------------------------------------------------
def test_delp_reproduces_the_extension_pose_and_the_driving_flexion(subject):
    data, _ = subject
    km = build_model("delp-ma", data, knee_splines=SPLINES)
    T = km.tf.pose(GRID)
    i = data.i_ext
    assert np.abs(km.tf.pose(data.tf_flexion_deg[[i]])[0] - data.T_femur_tibia[i]).max() < 1e-9
    eye = np.broadcast_to(np.eye(4), T.shape)
    tf = tf_measures_from_poses(eye, T, data.T_femur_acs, data.T_tibia_acs, check=False)
    np.testing.assert_allclose(tf[:, 0], GRID, atol=1e-9)  # JCS flexion = driving flexion
    np.testing.assert_allclose(tf[:, 1:3], np.broadcast_to(tf[0, 1:3], (len(GRID), 2)),
                               atol=1e-9)  # adduction and rotation frozen (a planar knee)
    hip = data.landmark("femur", "hip_centre")
    mid = 0.5 * (data.landmark("femur", "medial_epicondyle")
                 + data.landmark("femur", "lateral_epicondyle"))
    L_generic = 1e3 * np.hypot(SPLINES["tx"][1][4], SPLINES["ty"][1][3])
    assert km.tf.scale == pytest.approx(np.linalg.norm(hip - mid) / L_generic, rel=1e-12)


def test_delp_with_constant_curves_is_a_hinge_about_the_femoral_ml_axis(subject):
    data, _ = subject
    flat = {"tx": ([-2.0, 0.2], [0.0, 0.0]), "ty": ([-2.0, 0.2], [-0.4, -0.4])}
    delp = build_model("delp-hinge", data, knee_splines=flat).tf
    # the tibia origin of the generic model stays put: a pure rotation about the femur ACS z
    # through hip + s * (0, -400 mm, 0) in the femur ACS
    F = delp.F
    centre = F[:3, 3] + F[:3, :3] @ np.array([0.0, -400.0 * delp.scale, 0.0])
    z = data.T_femur_acs[:3, 2]
    A = axis_frame_from_points(centre - z, centre + z, data.T_femur_acs[:3, 1])
    joint = AxisJoint.hinge(A, data.T_femur_tibia[data.i_ext], data.tf_flexion_deg[data.i_ext])
    hinge = TFHinge(joint, data.T_femur_acs, data.T_tibia_acs)
    np.testing.assert_allclose(delp.pose(GRID), hinge.pose(GRID), atol=1e-9)


def test_delp_json_round_trip_and_missing_curves(subject):
    data, _ = subject
    tf = build_model("delp-ma", data, knee_splines=SPLINES).tf
    again = model_from_dict(json.loads(json.dumps(tf.to_dict())))
    np.testing.assert_array_equal(tf.pose(GRID), again.pose(GRID))
    assert isinstance(KneeModel(again, build_model("int-ma", data).pf).pose(GRID[:3])[0],
                      np.ndarray)
    with pytest.raises(MissingCalibrationData, match="opensim_knee"):
        build_model("delp-ma", data)


def test_config_needs_and_resolves_the_opensim_model(tmp_path):
    raw = {"study": "t", "subjects": {"root": str(tmp_path)}, "output": str(tmp_path / "o"),
           "models": {"ids": ["delp-ma"]}}
    with pytest.raises(ConfigError, match=r"models\.opensim_knee"):
        config_from_dict(raw, tmp_path / "study.yaml", check_files=False)
    raw["models"]["opensim_knee"] = "models/gait.osim"
    cfg = config_from_dict(raw, tmp_path / "study.yaml", check_files=False)
    assert cfg.models.opensim_knee == str((tmp_path / "models" / "gait.osim").resolve())


# ---- the +/-k SD variant of the coupling curves -------------------------------------------------
def test_the_k_sd_variant_scales_the_curves_excursion_and_keeps_eos_0_and_flexion(subject):
    from kneepipe.models.coupled import COUPLING_SD_FRACTION, TFCoupledTranslation

    data, _ = subject
    base = TFCoupledTranslation.calibrate(data, knee_splines=SPLINES)
    G0 = base.generic_pose(GRID)
    for k in (-2.0, -0.5, 1.0, 2.0):
        var = TFCoupledTranslation.calibrate(data, knee_splines=SPLINES, coupling_sd=k)
        G = var.generic_pose(GRID)
        g = 1.0 + k * COUPLING_SD_FRACTION
        for row, name in ((0, "tx"), (1, "ty")):
            c0 = 1e3 * base.scale * FmmSpline(*SPLINES[name])(0.0)[0]
            np.testing.assert_allclose(G[:, row, 3] - c0, g * (G0[:, row, 3] - c0), atol=1e-9)
        np.testing.assert_array_equal(G[:, :3, :3], G0[:, :3, :3])
        T = var.pose(GRID)
        i = data.i_ext
        np.testing.assert_allclose(var.pose(data.tf_flexion_deg[i : i + 1])[0],
                                   data.T_femur_tibia[i], atol=1e-9)
        eye = np.broadcast_to(np.eye(4), T.shape)
        flex = tf_measures_from_poses(eye, T, data.T_femur_acs, data.T_tibia_acs)[:, 0]
        np.testing.assert_allclose(flex, GRID, atol=1e-9)
        assert not np.allclose(T, base.pose(GRID), atol=1e-3)
    # linear in k: the +k and -k variants lie symmetrically about the model as given
    plus = TFCoupledTranslation.calibrate(data, knee_splines=SPLINES, coupling_sd=2.0).pose(GRID)
    minus = TFCoupledTranslation.calibrate(data, knee_splines=SPLINES, coupling_sd=-2.0).pose(GRID)
    np.testing.assert_allclose(0.5 * (plus + minus)[:, :3, 3], base.pose(GRID)[:, :3, 3],
                               atol=1e-9)
    zero = TFCoupledTranslation.calibrate(data, knee_splines=SPLINES, coupling_sd=0.0)
    np.testing.assert_array_equal(zero.pose(GRID), base.pose(GRID))


def test_the_k_sd_variant_round_trips_through_models_json(subject):
    from kneepipe.models.coupled import TFCoupledTranslation

    data, _ = subject
    var = TFCoupledTranslation.calibrate(data, knee_splines=SPLINES, coupling_sd=-1.5)
    back = model_from_dict(json.loads(json.dumps(var.to_dict())))
    np.testing.assert_array_equal(back.pose(GRID), var.pose(GRID))
    assert back.coupling_sd == -1.5
    old = var.to_dict()
    del old["params"]["coupling_sd"], old["params"]["sd_fraction"]  # a models.json of before
    np.testing.assert_array_equal(model_from_dict(old).pose(GRID),
                                  TFCoupledTranslation.calibrate(
                                      data, knee_splines=SPLINES).pose(GRID))
    with pytest.raises(ValueError, match="coupling_sd"):
        TFCoupledTranslation.calibrate(data, knee_splines=SPLINES, coupling_sd=float("nan"))


@pytest.mark.skipif(not GAIT2392.is_file(), reason="../shared/opensim-models not available")
def test_two_sd_move_the_generic_gait2392_tibia_origin_by_the_papers_7_9_mm():
    # 001: the +/-2 SD contact-knee variants moved the tibia origin by 7.9 mm RMS; the SD
    # fraction is sized for that over 0-120 deg (docs/method.md)
    from kneepipe.models.coupled import COUPLING_SD_FRACTION

    sp = read_knee_translation_splines(GAIT2392)
    th = np.arange(0.0, 120.001, 1.0)
    q = -np.deg2rad(th)
    e = 1e3 * np.stack([FmmSpline(*sp[c])(q) - FmmSpline(*sp[c])(0.0) for c in ("tx", "ty")], 1)
    rms = 2.0 * COUPLING_SD_FRACTION * np.sqrt(np.mean(np.sum(e**2, axis=1)))
    assert abs(rms - 7.9) < 0.05


def test_config_passes_coupling_sd_to_the_delp_model(tmp_path):
    osim = write_osim(tmp_path / "knee.osim")
    cfg = config_from_dict(
        {"study": "t", "subjects": {"root": str(tmp_path)}, "output": str(tmp_path / "o"),
         "models": {"ids": ["delp-ma"], "opensim_knee": str(osim), "coupling_sd": 2.0}},
        tmp_path / "study.yaml", check_files=False,
    )
    assert cfg.models.coupling_sd == 2.0
    from kneepipe.stages.calibrate import READS

    assert "models.coupling_sd" in READS
