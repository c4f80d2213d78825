"""Anatomical frames: definitions, degenerate landmarks, side checks, left-knee mirroring."""

from __future__ import annotations

import numpy as np
import pytest
from kin_helpers import random_rigid
from numpy.testing import assert_allclose

from kneepipe.geometry.transforms import apply_transform, check_transform, invert_transform
from kneepipe.kinematics import (
    acs_from_landmarks,
    check_patella_side,
    femur_acs,
    is_patella_side_consistent,
    mirror_landmarks,
    mirror_points,
    mirror_pose,
    patella_acs,
    pf_measures_from_poses,
    pose_from_pf_measures,
    pose_from_tf_measures,
    tf_measures_from_poses,
    tibia_acs,
)

RNG = np.random.default_rng(7)

# A right knee in "anatomical" mesh frames (x anterior, y superior, z lateral), mm.
FEMUR = {
    "medial_epicondyle": np.array([2.0, 1.0, -41.0]),
    "lateral_epicondyle": np.array([-1.0, -2.0, 39.0]),
    "hip_centre": np.array([10.0, 430.0, -30.0]),
}
PATELLA = {
    "superior": np.array([-2.0, 23.0, 1.0]),
    "inferior": np.array([3.0, -21.0, 0.0]),
    "medial": np.array([0.0, 1.0, -24.0]),
    "lateral": np.array([1.0, -1.0, 23.0]),
}
TIBIA = {
    "medial_condyle": np.array([0.0, 0.0, -38.0]),
    "lateral_condyle": np.array([2.0, 1.0, 37.0]),
    "medial_malleolus": np.array([5.0, -360.0, -25.0]),
    "lateral_malleolus": np.array([-15.0, -370.0, 35.0]),
    "tuberosity": np.array([35.0, -30.0, 5.0]),
}


def _check_frame(T: np.ndarray) -> None:
    check_transform(T)  # proper, orthonormal


def test_femur_acs_definition() -> None:
    T = femur_acs(**FEMUR)
    _check_frame(T)
    o = 0.5 * (FEMUR["medial_epicondyle"] + FEMUR["lateral_epicondyle"])
    assert_allclose(T[:3, 3], o)
    y = FEMUR["hip_centre"] - o
    assert_allclose(T[:3, 1], y / np.linalg.norm(y))
    assert T[:3, 2] @ (FEMUR["lateral_epicondyle"] - FEMUR["medial_epicondyle"]) > 0
    assert abs(T[:3, 2] @ T[:3, 1]) < 1e-12
    assert_allclose(np.cross(T[:3, 1], T[:3, 2]), T[:3, 0])
    assert T[0, 0] > 0.9  # x is anterior for this right knee


def test_patella_acs_definition() -> None:
    T = patella_acs(**PATELLA)
    _check_frame(T)
    assert_allclose(T[:3, 3], np.mean(list(PATELLA.values()), axis=0))
    y = PATELLA["superior"] - PATELLA["inferior"]
    assert_allclose(T[:3, 1], y / np.linalg.norm(y))
    ml = PATELLA["lateral"] - PATELLA["medial"]
    x = np.cross(T[:3, 1], ml)
    assert_allclose(T[:3, 0], x / np.linalg.norm(x))
    assert_allclose(T[:3, 2], np.cross(T[:3, 0], T[:3, 1]))


def test_tibia_acs_definition_and_landmark_variants() -> None:
    ankle = 0.5 * (TIBIA["medial_malleolus"] + TIBIA["lateral_malleolus"])
    T = tibia_acs(TIBIA["medial_condyle"], TIBIA["lateral_condyle"], ankle, TIBIA["tuberosity"])
    _check_frame(T)
    o = 0.5 * (TIBIA["medial_condyle"] + TIBIA["lateral_condyle"])
    assert_allclose(T[:3, 3], o)
    assert_allclose(T[:3, 1], (o - ankle) / np.linalg.norm(o - ankle))
    assert T[0, 0] > 0.9 and T[2, 2] > 0.9
    assert_allclose(acs_from_landmarks("tibia", TIBIA), T)
    # ankle_centre as the alternative to the malleoli
    alt = {k: v for k, v in TIBIA.items() if "malleolus" not in k} | {"ankle_centre": ankle}
    assert_allclose(acs_from_landmarks("tibia", alt), T)


def test_patches_are_averaged() -> None:
    patch = FEMUR["hip_centre"] + RNG.normal(0, 1.0, size=(20, 3))
    T = acs_from_landmarks("femur", FEMUR | {"hip_centre": patch})
    assert_allclose(T, femur_acs(FEMUR["medial_epicondyle"], FEMUR["lateral_epicondyle"],
                                 patch.mean(axis=0)))  # fmt: skip


@pytest.mark.parametrize(
    ("args", "match"),
    [
        ((FEMUR["medial_epicondyle"],) * 2 + (FEMUR["hip_centre"],), "coincide"),
        ((FEMUR["medial_epicondyle"], FEMUR["lateral_epicondyle"], [0.5, -0.5, -1.0]), "coincide"),
        (([0, 0, -40], [0, 0, 40], [0, 0, 400]), "collinear"),
        (([0, 0, -40], [0, 0, 40], [np.nan, 0, 400]), "NaN"),
        (([0, 0], [0, 0, 40], [0, 400, 0]), "shape"),
    ],
)
def test_femur_degenerate(args, match) -> None:
    with pytest.raises(ValueError, match=match):
        femur_acs(*args)


def test_patella_and_tibia_degenerate() -> None:
    with pytest.raises(ValueError, match="collinear"):
        patella_acs([0, 20, 0], [0, -20, 0], [0, -10, 0], [0, 10, 0])
    with pytest.raises(ValueError, match="coincide"):
        patella_acs([0, 20, 0], [0, 20, 0], [0, 0, -20], [0, 0, 20])
    with pytest.raises(ValueError, match="POSTERIOR"):
        # condyles swapped: x flips, the tuberosity appears posterior
        tibia_acs(TIBIA["lateral_condyle"], TIBIA["medial_condyle"], [0, -360, 0],
                  TIBIA["tuberosity"])  # fmt: skip
    swapped = TIBIA | {
        "medial_malleolus": TIBIA["lateral_malleolus"],
        "lateral_malleolus": TIBIA["medial_malleolus"],
    }
    with pytest.raises(ValueError, match="malleolus"):
        acs_from_landmarks("tibia", swapped)
    with pytest.raises(ValueError, match="missing"):
        acs_from_landmarks("femur", {"hip_centre": [0, 400, 0]})
    with pytest.raises(ValueError, match="ankle_centre"):
        acs_from_landmarks("tibia", {"medial_condyle": [0, 0, -1], "lateral_condyle": [0, 0, 1]})
    with pytest.raises(ValueError, match="bone"):
        acs_from_landmarks("fibula", {})


def test_check_patella_side() -> None:
    Tfa, Tpa = femur_acs(**FEMUR), patella_acs(**PATELLA)
    T_fp = np.stack([np.eye(4), np.eye(4)])
    assert is_patella_side_consistent(Tfa, Tpa, T_fp).all()
    check_patella_side(Tfa, Tpa, T_fp)
    swapped = patella_acs(PATELLA["superior"], PATELLA["inferior"], PATELLA["lateral"],
                          PATELLA["medial"])  # fmt: skip
    assert not is_patella_side_consistent(Tfa, swapped, T_fp).any()
    with pytest.raises(ValueError, match="MEDIALLY"):
        check_patella_side(Tfa, swapped, T_fp)


def test_mirror_points_and_pose() -> None:
    p = RNG.normal(size=(10, 3))
    T = random_rigid(RNG)
    assert_allclose(mirror_points(mirror_points(p)), p)
    assert_allclose(mirror_pose(mirror_pose(T)), T)
    check_transform(mirror_pose(T))  # a proper rotation again
    # mirror(T p) == mirror_pose(T) mirror(p)
    assert_allclose(
        mirror_points(apply_transform(T, p)), apply_transform(mirror_pose(T), mirror_points(p))
    )
    assert mirror_points(p)[0, 2] == -p[0, 2]


def test_left_knee_mirrored_gives_the_right_knee_numbers() -> None:
    """A left knee (mirror image of a right knee, scanned in its own MRI frames and EOS world)
    gives, after the import mirroring, the same six PF and TF numbers as the right knee."""
    n = 5
    Tfa, Tpa, Tta = femur_acs(**FEMUR), patella_acs(**PATELLA), acs_from_landmarks("tibia", TIBIA)
    q_pf = np.column_stack([np.linspace(4, 5, n), np.linspace(50, 19, n),
                            np.linspace(8, -36, n), np.linspace(10, -47, n),
                            np.linspace(-1, 1.3, n), np.linspace(-2, -1, n)])  # fmt: skip
    q_tf = np.column_stack([np.linspace(0, 90, n), np.linspace(1, 3, n), np.linspace(-2, 10, n),
                            np.linspace(1, 2, n), np.linspace(2, -3, n),
                            np.linspace(-25, -28, n)])  # fmt: skip
    Twf = random_rigid(RNG, n)
    Twp = pose_from_pf_measures(q_pf, Twf, Tfa, Tpa)
    Twt = pose_from_tf_measures(q_tf, Twf, Tfa, Tta)

    # The physical left knee: mirror image of that right knee, each bone scanned in its own MRI
    # frame (G) and the X-rays in another world frame (W).
    G = {b: random_rigid(RNG) for b in ("femur", "patella", "tibia")}
    W = random_rigid(RNG)
    lms = {"femur": FEMUR, "patella": PATELLA, "tibia": TIBIA}
    left_lms = {
        b: {k: apply_transform(G[b], mirror_points(v)[None])[0] for k, v in d.items()}
        for b, d in lms.items()
    }
    left_pose = {
        b: W @ mirror_pose(T) @ invert_transform(G[b])
        for b, T in (("femur", Twf), ("patella", Twp), ("tibia", Twt))
    }
    # Import: mirror the left knee's meshes (landmarks) and poses back into a right knee.
    imp_lms = mirror_landmarks(left_lms)
    imp_pose = {b: mirror_pose(T) for b, T in left_pose.items()}
    acs = {b: acs_from_landmarks(b, imp_lms[b]) for b in lms}
    pf = pf_measures_from_poses(
        imp_pose["femur"], imp_pose["patella"], acs["femur"], acs["patella"]
    )
    tf = tf_measures_from_poses(imp_pose["femur"], imp_pose["tibia"], acs["femur"], acs["tibia"])
    assert_allclose(pf, q_pf, atol=1e-8)
    assert_allclose(tf, q_tf, atol=1e-8)
    # Without the mirroring the left knee's frames are not a right knee's: the tibia check fails.
    with pytest.raises(ValueError, match=r"POSTERIOR|MEDIAL"):
        acs_from_landmarks("tibia", left_lms["tibia"])
