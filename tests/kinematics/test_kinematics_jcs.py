"""PF and TF joint coordinate systems: exact axes, round trips, invariances, signs, gimbal edge."""

from __future__ import annotations

import doctest
import re
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from kin_helpers import random_rigid
from numpy.testing import assert_allclose
from scipy.spatial.transform import Rotation

from kneepipe.geometry.transforms import invert_transform, make_transform, rot_x, rot_y, rot_z
from kneepipe.kinematics import jcs
from kneepipe.kinematics.acs import femur_acs, patella_acs
from kneepipe.kinematics.jcs import (
    PF_MEASURES,
    TF_MEASURES,
    cardan_zxy_from_matrix,
    jcs_translations,
    matrix_from_cardan_zxy,
    pf_measures_from_poses,
    pose_from_pf_measures,
    pose_from_tf_measures,
    relative_acs_from_jcs,
    tf_measures_from_poses,
)

RNG = np.random.default_rng(20190101)
T_WF = random_rigid(RNG)  # femur pose in the world
T_FA = random_rigid(RNG, scale_mm=50.0)  # femur ACS in the femur mesh frame
T_PA = random_rigid(RNG, scale_mm=50.0)  # patella ACS in the patella mesh frame


def _patella_pose(T_facs_pacs: np.ndarray) -> np.ndarray:
    """World patella pose realising a given patella-ACS-in-femur-ACS transform."""
    return T_WF @ T_FA @ T_facs_pacs @ invert_transform(T_PA)


def _pf(T_facs_pacs: np.ndarray) -> np.ndarray:
    return pf_measures_from_poses(T_WF, _patella_pose(T_facs_pacs), T_FA, T_PA)


def _documented_names(heading: str) -> dict[str, list[str]]:
    """Bullet label -> the backticked names of one section of docs/contributing.md."""
    text = (Path(__file__).parents[2] / "docs" / "contributing.md").read_text()
    section = text.split(f"## {heading}\n", 1)[1].split("\n## ", 1)[0]
    out: dict[str, list[str]] = {}
    for item in re.split(r"\n- ", "\n" + section)[1:]:
        label, _, rest = item.partition(":")
        out[label.split("(")[0].strip()] = re.findall(r"`([a-z_]+)`", rest.split("\n-")[0])
    return out


def test_measure_names_are_the_documented_contract() -> None:
    # the tidy tables' measure names are a file format (docs/contributing.md)
    doc = _documented_names("Kinematics measures (tidy tables)")
    assert tuple(doc["PF"]) == PF_MEASURES
    assert tuple(doc["TF"]) == TF_MEASURES


def test_docstring_examples() -> None:
    # The worked numeric examples in the docstrings (PF and TF) are part of the contract.
    result = doctest.testmod(jcs, raise_on_error=False)
    assert result.attempted >= 4
    assert result.failed == 0


def test_worked_example_values() -> None:
    T = make_transform(rot_z(np.radians(10.0)), [50.0, 8.0, 4.0])
    got = pf_measures_from_poses(np.eye(4), T, np.eye(4), np.eye(4))[0]
    c, s = np.cos(np.radians(10.0)), np.sin(np.radians(10.0))
    assert_allclose(got, [4.0, 50 * c + 8 * s, 8 * c - 50 * s, 10.0, 0.0, 0.0], atol=1e-12)


@pytest.mark.parametrize(
    ("rot", "column"), [(rot_z, "flexion"), (rot_x, "rotation"), (rot_y, "tilt")]
)
def test_pure_rotation_about_each_axis(rot, column) -> None:
    # From the neutral pose, e1 = z, e2 = x, e3 = y.
    for deg in (-70.0, -12.5, 0.3, 33.0, 80.0):
        got = _pf(make_transform(rot(np.radians(deg)), np.zeros(3)))[0]
        want = np.zeros(6)
        want[PF_MEASURES.index(column)] = deg
        assert_allclose(got, want, atol=1e-9)


def test_rotation_about_each_current_jcs_axis_changes_only_its_angle() -> None:
    a, b, g = np.radians([-35.0, 8.0, -6.0])
    q = np.array([3.0, 40.0, -12.0])
    base = relative_acs_from_jcs(q[None], np.array([[a, b, g]]))[0]
    ref = _pf(base)[0]
    delta = np.radians(7.0)
    # about e1 (femoral z): left-multiply; about e3 (patella y): right-multiply; about e2: b.
    cases = {
        "flexion": relative_acs_from_jcs(q[None], np.array([[a + delta, b, g]]))[0],
        "rotation": relative_acs_from_jcs(q[None], np.array([[a, b + delta, g]]))[0],
        "tilt": relative_acs_from_jcs(q[None], np.array([[a, b, g + delta]]))[0],
    }
    R_e1 = make_transform(rot_z(delta), np.zeros(3)) @ base
    assert_allclose(R_e1[:3, :3], cases["flexion"][:3, :3], atol=1e-12)
    R_e3 = base @ make_transform(rot_y(delta), np.zeros(3))
    assert_allclose(R_e3[:3, :3], cases["tilt"][:3, :3], atol=1e-12)
    for name, T in cases.items():
        diff = _pf(T)[0] - ref
        want = np.zeros(6)
        want[PF_MEASURES.index(name)] = 7.0
        assert_allclose(diff, want, atol=1e-9)


@pytest.mark.parametrize("k", [0, 1, 2])
def test_pure_translation_along_each_axis(k) -> None:
    # Along e1, e2, e3 of a rotated patella: only q_k changes.
    a, b, g = np.radians([-50.0, 12.0, 9.0])
    R = matrix_from_cardan_zxy(a, b, g)
    axes = [np.array([0.0, 0.0, 1.0]), np.array([np.cos(a), np.sin(a), 0.0]), R[:, 1]]
    for t in (-30.0, 5.0, 42.0):
        got = _pf(make_transform(R, t * axes[k]))[0]
        want = np.zeros(6)
        want[k] = t
        want[3:] = np.degrees([a, b, g])
        assert_allclose(got, want, atol=1e-9)


def test_jcs_translations_matches_closed_form() -> None:
    ang = RNG.uniform(-1.2, 1.2, size=(200, 3))
    d = RNG.uniform(-80, 80, size=(200, 3))
    R = matrix_from_cardan_zxy(ang[:, 0], ang[:, 1], ang[:, 2])
    e1 = np.broadcast_to([0.0, 0.0, 1.0], d.shape)
    e3 = R[:, :, 1]
    e2 = np.cross(e3, e1)
    e2 /= np.linalg.norm(e2, axis=1, keepdims=True)
    q = jcs_translations(d, e1, e2, e3)
    # d is reproduced by the decomposition
    assert_allclose(q[:, :1] * e1 + q[:, 1:2] * e2 + q[:, 2:] * e3, d, atol=1e-10)
    T = make_transform(R, d)
    raw = jcs.jcs_from_relative_acs(T)
    assert_allclose(raw[:, :3], q, atol=1e-10)


def test_cardan_matches_scipy_intrinsic_zxy() -> None:
    ang = RNG.uniform(-1.5, 1.5, size=(100, 3))
    R = matrix_from_cardan_zxy(ang[:, 0], ang[:, 1], ang[:, 2])
    assert_allclose(R, Rotation.from_euler("ZXY", ang).as_matrix(), atol=1e-12)
    a, b, g = cardan_zxy_from_matrix(R)
    assert_allclose(np.stack([a, b, g], axis=1), ang, atol=1e-12)


PHYSIOLOGICAL_PF = st.tuples(
    st.floats(-30, 30),  # ml
    st.floats(-10, 80),  # ap
    st.floats(-60, 40),  # si
    st.floats(-120, 40),  # flexion
    st.floats(-30, 30),  # rotation
    st.floats(-40, 40),  # tilt
)
PHYSIOLOGICAL_TF = st.tuples(
    st.floats(-15, 150),  # tf_flexion
    st.floats(-20, 20),  # tf_adduction
    st.floats(-45, 45),  # tf_internal_rotation
    st.floats(-30, 30),  # tf_medial
    st.floats(-40, 40),  # tf_anterior
    st.floats(-60, 10),  # tf_proximal
)


@settings(max_examples=200, deadline=None)
@given(q=PHYSIOLOGICAL_PF, seed=st.integers(0, 2**32 - 1))
def test_pf_forward_inverse_round_trip(q, seed) -> None:
    rng = np.random.default_rng(seed)
    Twf, Tfa, Tpa = (
        random_rigid(rng),
        random_rigid(rng, scale_mm=50),
        random_rigid(rng, scale_mm=50),
    )
    Twp = pose_from_pf_measures(q, Twf, Tfa, Tpa)
    assert Twp.shape == (1, 4, 4)
    assert_allclose(pf_measures_from_poses(Twf, Twp, Tfa, Tpa)[0], q, atol=1e-8)


@settings(max_examples=200, deadline=None)
@given(q=PHYSIOLOGICAL_TF, seed=st.integers(0, 2**32 - 1))
def test_tf_forward_inverse_round_trip(q, seed) -> None:
    rng = np.random.default_rng(seed)
    Twf, Tfa, Tta = (
        random_rigid(rng),
        random_rigid(rng, scale_mm=50),
        random_rigid(rng, scale_mm=50),
    )
    Twt = pose_from_tf_measures(q, Twf, Tfa, Tta)
    assert_allclose(tf_measures_from_poses(Twf, Twt, Tfa, Tta)[0], q, atol=1e-8)


def test_vectorised_and_broadcast() -> None:
    n = 500
    q = np.column_stack(
        [RNG.uniform(lo, hi, n) for lo, hi in [(-20, 20), (0, 60), (-40, 20), (-90, 20),
                                                (-20, 20), (-20, 20)]]
    )  # fmt: skip
    Twf = random_rigid(RNG, n)
    Twp = pose_from_pf_measures(q, Twf, T_FA, T_PA)
    assert Twp.shape == (n, 4, 4)
    out = pf_measures_from_poses(Twf, Twp, T_FA, T_PA)
    assert out.shape == (n, 6)
    assert_allclose(out, q, atol=1e-8)
    # one femur pose against many patella poses
    Twp1 = pose_from_pf_measures(q, T_WF, T_FA, T_PA)
    assert_allclose(pf_measures_from_poses(T_WF, Twp1, T_FA, T_PA), q, atol=1e-8)
    # stacks of ACS are accepted too
    Tfa_n = np.broadcast_to(T_FA, (n, 4, 4))
    assert_allclose(pf_measures_from_poses(Twf, Twp, Tfa_n, T_PA), q, atol=1e-8)
    # same values without validation
    assert_allclose(pf_measures_from_poses(Twf, Twp, T_FA, T_PA, check=False), out)


def test_invariance_to_world_motion_and_mri_frames() -> None:
    n = 50
    q = np.column_stack([RNG.uniform(-20, 20, n), RNG.uniform(20, 60, n),
                         RNG.uniform(-40, 10, n), RNG.uniform(-60, 15, n),
                         RNG.uniform(-10, 10, n), RNG.uniform(-10, 10, n)])  # fmt: skip
    # landmarks define the frames
    lm_f = [np.array([-38.0, 2.0, 5.0]), np.array([41.0, -1.0, 3.0]), np.array([4.0, 430.0, 9.0])]
    lm_p = [np.array([1.0, 22.0, 2.0]), np.array([0.0, -21.0, 1.0]),
            np.array([-2.0, 1.0, -23.0]), np.array([3.0, 0.0, 24.0])]  # fmt: skip
    Tfa, Tpa = femur_acs(*lm_f), patella_acs(*lm_p)
    Twf = random_rigid(RNG, n)
    Twp = pose_from_pf_measures(q, Twf, Tfa, Tpa)
    base = pf_measures_from_poses(Twf, Twp, Tfa, Tpa)
    # 1. one rigid motion of both bones (e.g. another EOS world frame)
    W = random_rigid(RNG)
    assert_allclose(pf_measures_from_poses(W @ Twf, W @ Twp, Tfa, Tpa), base, atol=1e-8)
    # 2. each mesh re-expressed in another MRI frame: landmarks and poses move consistently
    Gf, Gp = random_rigid(RNG), random_rigid(RNG)

    def move(G, pts):
        return [G[:3, :3] @ p + G[:3, 3] for p in pts]

    Tfa2, Tpa2 = femur_acs(*move(Gf, lm_f)), patella_acs(*move(Gp, lm_p))
    got = pf_measures_from_poses(Twf @ invert_transform(Gf), Twp @ invert_transform(Gp), Tfa2, Tpa2)
    assert_allclose(got, base, atol=1e-8)
    # TF likewise
    qt = np.column_stack(
        [RNG.uniform(0, 120, n), np.zeros(n), RNG.uniform(-20, 20, n),
         np.zeros(n), RNG.uniform(-10, 10, n), RNG.uniform(-40, -20, n)]
    )  # fmt: skip
    Twt = pose_from_tf_measures(qt, Twf, Tfa, Tpa)
    assert_allclose(tf_measures_from_poses(W @ Twf, W @ Twt, Tfa, Tpa), qt, atol=1e-8)


def test_gimbal_edge_behaviour() -> None:
    # b = +90 deg: patella long axis along the femoral z axis. Only a + g is defined.
    for b_deg, combo in ((90.0, 1.0), (-90.0, -1.0)):
        R = matrix_from_cardan_zxy(np.radians(20.0), np.radians(b_deg), np.radians(15.0))
        out = _pf(make_transform(R, [1.0, 2.0, 3.0]))[0]
        assert np.all(np.isnan(out[:3])), "translations are undefined at the gimbal edge"
        assert_allclose(out[4], b_deg, atol=1e-6)
        assert_allclose(out[5], 0.0, atol=1e-12)  # documented split: tilt = 0
        assert_allclose(out[3], 20.0 + combo * 15.0, atol=1e-6)  # flexion carries a +- g
        # the returned angles reproduce the rotation
        R2 = matrix_from_cardan_zxy(*np.radians(out[3:]))
        assert_allclose(R2, R, atol=1e-9)
    # just inside the edge everything is finite and round-trips
    q = [2.0, 30.0, -10.0, -30.0, 89.9, 12.0]
    Twp = pose_from_pf_measures(q, T_WF, T_FA, T_PA)
    assert_allclose(pf_measures_from_poses(T_WF, Twp, T_FA, T_PA)[0], q, atol=1e-6)
    # the inverse rejects a floating-axis angle beyond +-90 deg
    with pytest.raises(ValueError, match="rotation"):
        pose_from_pf_measures([0, 0, 0, 0, 91.0, 0], T_WF, T_FA, T_PA)
    with pytest.raises(ValueError, match="tf_adduction"):
        pose_from_tf_measures([0, 91.0, 0, 0, 0, 0], T_WF, T_FA, T_PA)


def test_input_errors() -> None:
    good = np.eye(4)
    with pytest.raises(ValueError, match="shape"):
        pf_measures_from_poses(np.eye(3), good, good, good)
    with pytest.raises(ValueError, match="different lengths"):
        pf_measures_from_poses(random_rigid(RNG, 3), random_rigid(RNG, 4), good, good)
    bad = np.eye(4)
    bad[0, 0] = 2.0
    with pytest.raises(ValueError, match="T_world_patella"):
        pf_measures_from_poses(good, np.stack([good, bad]), good, good)
    reflect = np.diag([1.0, 1.0, -1.0, 1.0])
    with pytest.raises(ValueError, match="T_world_femur"):
        pf_measures_from_poses(reflect, good, good, good)
    nan = np.eye(4)
    nan[1, 3] = np.nan
    with pytest.raises(ValueError, match="NaN"):
        tf_measures_from_poses(good, nan, good, good)
    row = np.eye(4)
    row[3, 0] = 1e-3
    with pytest.raises(ValueError, match="last row"):
        pf_measures_from_poses(row, good, good, good)
    with pytest.raises(ValueError, match="T_femur_acs"):
        pf_measures_from_poses(good, good, reflect, good)
    with pytest.raises(ValueError, match="measures"):
        pose_from_pf_measures([1.0, 2.0], good, good, good)
    with pytest.raises(ValueError, match="NaN"):
        pose_from_pf_measures([np.nan] * 6, good, good, good)


# --------------------------------------------------------------------------------------------
# Signs against the paper (Supplementary Table 2, EOS means) from explicit anatomy
# --------------------------------------------------------------------------------------------
FEMUR_LM = dict(  # femur mesh frame: x anterior, y superior, z lateral (right knee)
    medial_epicondyle=np.array([0.0, 0.0, -40.0]),
    lateral_epicondyle=np.array([0.0, 0.0, 40.0]),
    hip_centre=np.array([0.0, 420.0, 0.0]),
)
PATELLA_LM = dict(  # patella mesh frame, same orientation
    superior=np.array([0.0, 22.0, 0.0]),
    inferior=np.array([0.0, -22.0, 0.0]),
    medial=np.array([0.0, 0.0, -22.0]),
    lateral=np.array([0.0, 0.0, 22.0]),
)


def _place_patella(centre_femur_mm, long_axis_femur) -> np.ndarray:
    """Patella pose in the femur frame from its centre and the direction of its superior pole."""
    y = np.asarray(long_axis_femur, float)
    y /= np.linalg.norm(y)
    z = np.array([0.0, 0.0, 1.0])
    x = np.cross(y, z)
    return make_transform(np.stack([x, y, z], axis=1), centre_femur_mm)


def test_signs_reproduce_paper_at_0_and_90_deg() -> None:
    Tfa = femur_acs(**FEMUR_LM)
    Tpa = patella_acs(**PATELLA_LM)
    # EOS_0: patella 50 mm in front of the epicondylar midpoint, 10 mm up, 4 mm lateral, its
    # superior pole leaning BACK towards the femur by 10 deg (superior pole posterior).
    lean = np.radians(10.0)
    T0 = _place_patella([50.0, 10.0, 4.0], [-np.sin(lean), np.cos(lean), 0.0])
    # EOS_90: the patella has slid distally and back onto the condyles: centre 13 mm behind and
    # 38 mm below the midpoint, superior pole swung FORWARD by 47 deg.
    fwd = np.radians(47.0)
    T90 = _place_patella([-13.4, -38.4, 5.0], [np.sin(fwd), np.cos(fwd), 0.0])
    Twf = random_rigid(RNG)
    m0, m90 = pf_measures_from_poses(Twf, Twf @ np.stack([T0, T90]), Tfa, Tpa)
    assert m0[1] == pytest.approx(50.0 * np.cos(lean) + 10.0 * np.sin(lean))  # AP ~ +50 mm
    assert m0[3] == pytest.approx(10.0)  # PF flexion ~ +10 deg at 0 deg TF flexion
    assert m0[0] == pytest.approx(4.0)  # lateral shift positive
    assert m90[3] == pytest.approx(-47.0)  # PF flexion ~ -47 deg at 90 deg
    assert m90[2] == pytest.approx(-36.0, abs=0.5)  # SI ~ -36 mm
    assert m90[1] == pytest.approx(18.7, abs=0.5)  # AP ~ +19 mm
    assert abs(m0[4]) < 1e-9 and abs(m0[5]) < 1e-9


def test_tf_signs_in_words() -> None:
    Tfa = femur_acs(**FEMUR_LM)
    Tta = np.eye(4)  # tibia mesh frame: x anterior, y superior, z lateral
    # knee flexion: tibia's distal end swings POSTERIORLY -> tf_flexion positive
    flex = make_transform(rot_z(np.radians(-90.0)), [0.0, -25.0, 0.0])
    assert tf_measures_from_poses(np.eye(4), flex, Tfa, Tta)[0, 0] == pytest.approx(90.0)
    # varus: distal tibia moves MEDIALLY (-z): rotation about +x by +b tilts y towards +z
    varus = make_transform(rot_x(np.radians(5.0)), [0.0, -25.0, 0.0])
    y_t = varus[:3, 1]
    assert y_t[2] > 0  # superior end lateral, so the distal end is medial
    assert tf_measures_from_poses(np.eye(4), varus, Tfa, Tta)[0, 1] == pytest.approx(5.0)
    # internal rotation: the tibia's anterior axis turns MEDIALLY (-z)
    internal = make_transform(rot_y(np.radians(8.0)), [0.0, -25.0, 0.0])
    assert internal[:3, 0][2] < 0
    assert tf_measures_from_poses(np.eye(4), internal, Tfa, Tta)[0, 2] == pytest.approx(8.0)
    # translations: tibia origin 2 mm medial, 3 mm anterior, 25 mm distal of the femoral origin
    shift = make_transform(np.eye(3), [3.0, -25.0, -2.0])
    assert_allclose(tf_measures_from_poses(np.eye(4), shift, Tfa, Tta)[0, 3:], [2.0, 3.0, -25.0])


def _reference_pf(Twf, Twp, Tfa, Tpa) -> np.ndarray:
    """Straightforward (slow-path) PF measures: relative ACS pose, Cardan angles, mixed products."""
    T = invert_transform(Twf @ Tfa) @ (Twp @ Tpa)
    a, b, g = cardan_zxy_from_matrix(T[..., :3, :3])
    e1 = np.broadcast_to([0.0, 0.0, 1.0], T[..., :3, 3].shape)
    e3 = T[..., :3, 1]
    e2 = np.cross(e3, e1)
    e2 /= np.linalg.norm(e2, axis=-1, keepdims=True)
    q = jcs_translations(T[..., :3, 3], e1, e2, e3)
    return np.column_stack([q, np.degrees(np.stack([a, b, g], axis=-1))])


def test_hot_path_matches_reference_across_chunks() -> None:
    n = jcs.CHUNK + 17  # crosses a block boundary
    Twf, Twp = random_rigid(RNG, n), random_rigid(RNG, n)
    ref = _reference_pf(Twf, Twp, T_FA, T_PA)
    assert_allclose(pf_measures_from_poses(Twf, Twp, T_FA, T_PA), ref, atol=1e-9)
    # stacks of ACS and a single femur pose broadcast over the blocks as well
    Tpa_n = random_rigid(RNG, n, scale_mm=50.0)
    ref2 = _reference_pf(np.broadcast_to(T_WF, (n, 4, 4)), Twp, T_FA, Tpa_n)
    assert_allclose(pf_measures_from_poses(T_WF, Twp, T_FA, Tpa_n), ref2, atol=1e-9)
    # the inverse across blocks
    back = pose_from_pf_measures(ref, Twf, T_FA, T_PA)
    assert_allclose(back, Twp, atol=1e-9)


# --------------------------------------------------------------------------------------------
# PF translations: the femur-axes reading (translations="femur") against the JCS reading
# --------------------------------------------------------------------------------------------
def _femur_frame_translation(Twf, Twp, Tfa, Tpa) -> np.ndarray:
    """By hand: patella ACS origin minus femur ACS origin, in femur ACS axes, as (z, x, y)."""
    F = Twf @ Tfa
    P = Twp @ Tpa
    d = np.einsum("...ki,...k->...i", F[..., :3, :3], P[..., :3, 3] - F[..., :3, 3])
    return d[..., [2, 0, 1]]


def test_femur_reading_of_a_constructed_pose() -> None:
    # Patella ACS 18.7 mm anterior, 35.6 mm inferior and 5.4 mm lateral of the femur ACS origin
    # (femur axes), flexed -46.6 deg with some rotation and tilt.
    R = matrix_from_cardan_zxy(*np.radians([-46.6, 1.3, -1.1]))
    T_rel = make_transform(R, [18.7, -35.6, 5.4])
    Twp = _patella_pose(T_rel)
    got = pf_measures_from_poses(T_WF, Twp, T_FA, T_PA, translations="femur")[0]
    assert_allclose(got, [5.4, 18.7, -35.6, -46.6, 1.3, -1.1], atol=1e-9)
    assert_allclose(got[:3], _femur_frame_translation(T_WF, Twp, T_FA, T_PA), atol=1e-9)
    # the angles are those of the JCS reading, bit for bit
    jcs_m = pf_measures_from_poses(T_WF, Twp, T_FA, T_PA)[0]
    np.testing.assert_array_equal(got[3:], jcs_m[3:])


def test_femur_reading_matches_hand_computation_across_chunks() -> None:
    n = jcs.CHUNK + 17
    Twf, Twp = random_rigid(RNG, n), random_rigid(RNG, n)
    Tpa_n = random_rigid(RNG, n, scale_mm=50.0)
    for tfa, tpa in ((T_FA, T_PA), (T_FA, Tpa_n)):
        got = pf_measures_from_poses(Twf, Twp, tfa, tpa, translations="femur")
        assert got.shape == (n, 6)
        assert_allclose(got[:, :3], _femur_frame_translation(Twf, Twp, tfa, tpa), atol=1e-9)
        ref = pf_measures_from_poses(Twf, Twp, tfa, tpa)
        np.testing.assert_array_equal(got[:, 3:], ref[:, 3:])
        unchecked = pf_measures_from_poses(Twf, Twp, tfa, tpa, check=False, translations="femur")
        np.testing.assert_array_equal(unchecked, got)
    # the inverse across blocks, and the relation between the readings: the JCS reading is the
    # dual-basis decomposition of the femur-axes vector d = (ap, si, ml)_femur
    back = pose_from_pf_measures(got, Twf, T_FA, Tpa_n, translations="femur")
    assert_allclose(back, Twp, atol=1e-9)
    R = matrix_from_cardan_zxy(*np.radians(got[:, 3:]).T)
    e1 = np.broadcast_to([0.0, 0.0, 1.0], (n, 3))
    e3 = R[:, :, 1]
    e2 = np.cross(e3, e1)
    e2 /= np.linalg.norm(e2, axis=1, keepdims=True)
    q = jcs_translations(got[:, [1, 2, 0]], e1, e2, e3)
    assert_allclose(ref[:, :3], q, atol=1e-8)


def test_jcs_default_is_unchanged_by_the_option() -> None:
    n = 300
    Twf, Twp = random_rigid(RNG, n), random_rigid(RNG, n)
    default = pf_measures_from_poses(Twf, Twp, T_FA, T_PA)
    np.testing.assert_array_equal(
        pf_measures_from_poses(Twf, Twp, T_FA, T_PA, translations="jcs"), default
    )
    np.testing.assert_array_equal(
        pose_from_pf_measures(default, Twf, T_FA, T_PA, translations="jcs"),
        pose_from_pf_measures(default, Twf, T_FA, T_PA),
    )


@settings(max_examples=200, deadline=None)
@given(q=PHYSIOLOGICAL_PF, seed=st.integers(0, 2**32 - 1))
def test_pf_femur_reading_round_trip(q, seed) -> None:
    rng = np.random.default_rng(seed)
    Twf, Tfa, Tpa = (
        random_rigid(rng),
        random_rigid(rng, scale_mm=50),
        random_rigid(rng, scale_mm=50),
    )
    Twp = pose_from_pf_measures(q, Twf, Tfa, Tpa, translations="femur")
    assert Twp.shape == (1, 4, 4)
    assert_allclose(
        pf_measures_from_poses(Twf, Twp, Tfa, Tpa, translations="femur")[0], q, atol=1e-8
    )
    # "d given directly": the femur-frame translation of the built pose is (ap, si, ml)
    assert_allclose(_femur_frame_translation(Twf, Twp[0], Tfa, Tpa), q[:3], atol=1e-8)


@settings(max_examples=100, deadline=None)
@given(
    ml=st.floats(-30, 30), ap=st.floats(-10, 80), si=st.floats(-60, 40),
    tilt=st.floats(-40, 40), seed=st.integers(0, 2**32 - 1),
)  # fmt: skip
def test_readings_agree_when_flexion_and_rotation_are_zero(ml, ap, si, tilt, seed) -> None:
    # a = b = 0: e1 = z_F, e2 = x_F, e3 = y_F, so q = (d.z, d.x, d.y) whatever the tilt.
    rng = np.random.default_rng(seed)
    Twf, Tfa, Tpa = (
        random_rigid(rng),
        random_rigid(rng, scale_mm=50),
        random_rigid(rng, scale_mm=50),
    )
    m = [ml, ap, si, 0.0, 0.0, tilt]
    Twp = pose_from_pf_measures(m, Twf, Tfa, Tpa, translations="femur")
    assert_allclose(pose_from_pf_measures(m, Twf, Tfa, Tpa), Twp, atol=1e-9)
    assert_allclose(
        pf_measures_from_poses(Twf, Twp, Tfa, Tpa),
        pf_measures_from_poses(Twf, Twp, Tfa, Tpa, translations="femur"),
        atol=1e-8,
    )


def test_readings_differ_once_the_patella_flexes() -> None:
    m = np.array([5.0, 40.0, -20.0, -30.0, 0.0, 0.0])
    Twp = pose_from_pf_measures(m, T_WF, T_FA, T_PA, translations="femur")
    jcs_m = pf_measures_from_poses(T_WF, Twp, T_FA, T_PA)[0]
    a = np.radians(-30.0)
    # b = 0: the JCS ap/si are the femur (x, y) rotated by -a; ml is unchanged.
    want_ap = np.cos(a) * 40.0 + np.sin(a) * -20.0
    want_si = -np.sin(a) * 40.0 + np.cos(a) * -20.0
    assert_allclose(jcs_m, [5.0, want_ap, want_si, -30.0, 0.0, 0.0], atol=1e-9)


def test_paper_90_deg_mean_in_both_readings() -> None:
    """Supplementary Table 2, EOS mean at 90 deg TF flexion, built in the femur reading.

    Femur reading (ML, AP, SI) = (5.4, 18.7, -35.6) mm, PF (flexion, rotation, tilt) =
    (-46.6, 1.3, -1.1) deg. The same pose in the JCS reading: ML 5.647, AP 38.715, SI -10.876 mm
    (AP along the floating axis, which points 46.6 deg below femur x; SI along the patellar long
    axis, which leans 46.6 deg forward). Conversely the paper's numbers read as JCS components put
    the patella origin 13.0 mm BEHIND the epicondylar midpoint (d.x = -13.011 mm), which is
    anatomically impossible: the femur reading is the one the published numbers fit.
    """
    Tfa = femur_acs(**FEMUR_LM)
    Tpa = patella_acs(**PATELLA_LM)
    Twf = random_rigid(RNG)
    paper = np.array([5.4, 18.7, -35.6, -46.6, 1.3, -1.1])
    Twp = pose_from_pf_measures(paper, Twf, Tfa, Tpa, translations="femur")
    jcs_m = pf_measures_from_poses(Twf, Twp, Tfa, Tpa)[0]
    assert_allclose(jcs_m[3:], paper[3:], atol=1e-9)
    assert jcs_m[0] == pytest.approx(5.647, abs=1e-3)
    assert jcs_m[1] == pytest.approx(38.715, abs=1e-3)
    assert jcs_m[2] == pytest.approx(-10.876, abs=1e-3)
    # pin the relation itself: with b, g ~ 0 the JCS (ap, si) is the femur (x, y) turned by -a
    a = np.radians(paper[3])
    approx = [np.cos(a) * 18.7 + np.sin(a) * -35.6, -np.sin(a) * 18.7 + np.cos(a) * -35.6]
    assert_allclose(jcs_m[1:3], approx, atol=0.2)
    # the reverse reading: the paper's ap/si taken as JCS components
    Twp_j = pose_from_pf_measures(paper, Twf, Tfa, Tpa)
    d = _femur_frame_translation(Twf, Twp_j[0], Tfa, Tpa)  # (z, x, y)
    assert d[1] == pytest.approx(-13.011, abs=1e-3)  # behind the epicondylar midpoint
    assert d[2] == pytest.approx(-38.041, abs=1e-3)
    assert_allclose(
        pf_measures_from_poses(Twf, Twp_j, Tfa, Tpa, translations="femur")[0, :3], d, atol=1e-9
    )


def test_femur_reading_is_finite_at_the_gimbal_edge() -> None:
    R = matrix_from_cardan_zxy(np.radians(20.0), np.radians(90.0), np.radians(15.0))
    T_rel = make_transform(R, [1.0, 2.0, 3.0])
    out = pf_measures_from_poses(T_WF, _patella_pose(T_rel), T_FA, T_PA, translations="femur")[0]
    assert_allclose(out[:3], [3.0, 1.0, 2.0], atol=1e-9)
    assert_allclose(out[3:], [35.0, 90.0, 0.0], atol=1e-6)  # same angle split as the JCS reading
    with pytest.raises(ValueError, match="rotation"):
        pose_from_pf_measures([0, 0, 0, 0, 91.0, 0], T_WF, T_FA, T_PA, translations="femur")


@pytest.mark.parametrize("bad", ["JCS", "femoral", "", None, 1])
def test_invalid_translations_raise(bad) -> None:
    good = np.eye(4)
    with pytest.raises(ValueError, match="translations"):
        pf_measures_from_poses(good, good, good, good, translations=bad)
    with pytest.raises(ValueError, match="translations"):
        pose_from_pf_measures(np.zeros(6), good, good, good, translations=bad)


def test_the_config_accepts_exactly_the_readings_jcs_computes(tmp_path) -> None:
    from kneepipe.config import config_from_dict
    from kneepipe.errors import ConfigError

    def cfg(reading: str):
        raw = {"study": "t", "subjects": {"root": str(tmp_path)}, "output": str(tmp_path / "o"),
               "kinematics": {"pf_translations": reading}}  # fmt: skip
        return config_from_dict(raw, tmp_path / "study.yaml", check_files=False)

    for reading in jcs.PF_TRANSLATIONS:
        assert cfg(reading).kinematics.pf_translations == reading
    with pytest.raises(ConfigError, match="pf_translations"):
        cfg("acs")
