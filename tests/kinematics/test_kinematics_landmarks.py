"""Landmark points, sphere fit and the automatic estimation rules on synthetic bones."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest
from kin_helpers import random_rigid
from numpy.testing import assert_allclose

from kneepipe.errors import InputError
from kneepipe.geometry.transforms import apply_transform
from kneepipe.kinematics import LANDMARKS, estimate_landmarks, landmark_point
from kneepipe.kinematics.landmarks import _algebraic_sphere

RNG = np.random.default_rng(3)
FACES = np.array([[0, 1, 2]])  # the rules read vertices only; faces are validated


def _sphere(c, r, n=4000) -> np.ndarray:
    # Fibonacci sphere: near-uniform vertices
    i = np.arange(n) + 0.5
    phi = np.arccos(1 - 2 * i / n)
    th = np.pi * (1 + 5**0.5) * i
    p = np.column_stack([np.cos(th) * np.sin(phi), np.cos(phi), np.sin(th) * np.sin(phi)])
    return np.asarray(c, float) + np.asarray(r, float) * p


def _tube(radius, y0, y1, step=2.0) -> np.ndarray:
    ys = np.arange(y0, y1 + 1e-9, step)
    th = np.linspace(0, 2 * np.pi, 48, endpoint=False)
    Y, TH = np.meshgrid(ys, th)
    return np.column_stack([radius * np.cos(TH).ravel(), Y.ravel(), radius * np.sin(TH).ravel()])


def _disc(radius, y0, y1) -> np.ndarray:
    rr, th = np.meshgrid(np.linspace(0, radius, 20), np.linspace(0, 2 * np.pi, 72))
    caps = [np.column_stack([(rr * np.cos(th)).ravel(), np.full(rr.size, y),
                             (rr * np.sin(th)).ravel()]) for y in (y0, y1)]  # fmt: skip
    return np.vstack([*caps, _tube(radius, y0, y1, step=1.0)])


# Synthetic right femur in an anatomical frame (x anterior, y superior, z lateral): two condyle
# spheres, a shaft and a femoral head (radius 23 mm) at (5, 430, -40).
HEAD = np.array([5.0, 430.0, -40.0])
FEMUR_FULL = np.vstack([
    _sphere([0, 0, -20], 22), _sphere([0, 0, 20], 22), _tube(13, 30, 390), _sphere(HEAD, 23),
])  # fmt: skip
FEMUR_DISTAL = FEMUR_FULL[FEMUR_FULL[:, 1] < 120]
EPI = {"medial_epicondyle": np.array([0, 0, -42.0]), "lateral_epicondyle": np.array([0, 0, 42.0])}

PATELLA = _sphere([0, 0, 0], [11.0, 21.0, 24.0])  # AP 11, SI 21, ML 24 semi-axes
PATELLA_TRUE = {
    "superior": [0, 21, 0], "inferior": [0, -21, 0], "medial": [0, 0, -24], "lateral": [0, 0, 24],
    "tendon_origin": [0, -21, 0],
}  # fmt: skip

TIBIA = np.vstack([_disc(38, -12, 0), _tube(15, -150, -10), _sphere([30, -30, 5], 6, 600)])


def _move(G, pts):
    return apply_transform(G, np.atleast_2d(pts))


def test_landmark_point() -> None:
    assert_allclose(landmark_point([1, 2, 3]), [1, 2, 3])
    assert_allclose(landmark_point([[0, 0, 0], [2, 2, 2]]), [1, 1, 1])
    for bad in ([1, 2], [[1, 2, 3, 4]], [], [[]], [1, np.inf, 2], "abc", [[1, 2, "x"]]):
        with pytest.raises(ValueError):
            landmark_point(bad)


def test_landmark_names_are_the_documented_contract() -> None:
    # the canonical landmark names are a file format (docs/contributing.md "Landmarks")
    text = (Path(__file__).parents[2] / "docs" / "contributing.md").read_text()
    section = text.split("## Landmarks", 1)[1].split("\n## ", 1)[0]
    documented = {
        bone: tuple(re.findall(r"`([a-z_]+)`", section.split(f"- {bone}:", 1)[1].split("\n- ")[0]))
        for bone in LANDMARKS
    }
    assert documented == LANDMARKS


def test_sphere_fit_recovers_centre_and_radius() -> None:
    pts = _sphere([3, -4, 5], 21.0, 500)
    pts = pts[pts[:, 1] > -4 + 10]  # a cap only
    c, r, rms = _algebraic_sphere(pts + RNG.normal(0, 1e-3, pts.shape))
    assert_allclose(c, [3, -4, 5], atol=0.01)
    assert r == pytest.approx(21.0, abs=0.01)
    assert rms < 0.01


@pytest.mark.parametrize("moved", [False, True])
def test_femur_estimates_with_frame_hint(moved) -> None:
    G = random_rigid(RNG) if moved else np.eye(4)
    lm, src = estimate_landmarks("femur", _move(G, FEMUR_FULL), FACES, hint_T_mesh_acs=G)
    assert src == dict.fromkeys(LANDMARKS["femur"], "auto")
    assert_allclose(lm["hip_centre"], _move(G, HEAD)[0], atol=0.05)
    for name, truth in EPI.items():
        assert_allclose(lm[name], _move(G, truth)[0], atol=1.0)


def test_femur_hip_from_known_epicondyles_without_hint() -> None:
    G = random_rigid(RNG)
    known = {k: _move(G, v)[0] for k, v in EPI.items()}
    lm, src = estimate_landmarks("femur", _move(G, FEMUR_FULL), FACES, known)
    assert src == {"medial_epicondyle": "file", "lateral_epicondyle": "file", "hip_centre": "auto"}
    assert_allclose(lm["hip_centre"], _move(G, HEAD)[0], atol=0.05)
    assert_allclose(lm["medial_epicondyle"], known["medial_epicondyle"])


def test_femur_without_head_or_orientation_raises_input_error() -> None:
    with pytest.raises(InputError, match="hip_centre is required from file"):
        estimate_landmarks("femur", FEMUR_DISTAL, FACES, hint_T_mesh_acs=np.eye(4))
    with pytest.raises(InputError, match=r"add femur\.medial_epicondyle") as err:
        estimate_landmarks("femur", FEMUR_FULL, FACES)
    assert "hint_T_mesh_acs" not in str(err.value)  # no internal parameter in a user's message
    assert "medial_epicondyle, lateral_epicondyle, hip_centre" in err.value.fix
    # with the hip known, the distal femur's epicondyles are found from the hint
    lm, src = estimate_landmarks(
        "femur", FEMUR_DISTAL, FACES, {"hip_centre": HEAD}, hint_T_mesh_acs=np.eye(4)
    )
    assert src["hip_centre"] == "file" and src["lateral_epicondyle"] == "auto"
    assert_allclose(lm["lateral_epicondyle"], EPI["lateral_epicondyle"], atol=1.0)


@pytest.mark.parametrize("moved", [False, True])
def test_patella_estimates(moved) -> None:
    G = random_rigid(RNG) if moved else np.eye(4)
    # a rough hint (15 deg off) is enough: the principal axes do the rest
    from kneepipe.geometry.transforms import make_transform, rot_x

    hint = G @ make_transform(rot_x(np.radians(15.0)), np.zeros(3))
    lm, src = estimate_landmarks("patella", _move(G, PATELLA), FACES, hint_T_mesh_acs=hint)
    assert set(src.values()) == {"auto"}
    for name, truth in PATELLA_TRUE.items():
        assert_allclose(lm[name], _move(G, truth)[0], atol=1.5, err_msg=name)


def test_patella_from_known_landmarks_only_estimates_missing() -> None:
    known = {k: np.asarray(v, float) for k, v in PATELLA_TRUE.items() if k != "tendon_origin"}
    lm, src = estimate_landmarks("patella", PATELLA, FACES, known)
    assert src["tendon_origin"] == "auto" and src["superior"] == "file"
    assert_allclose(lm["tendon_origin"], [0, -21, 0], atol=1.5)


@pytest.mark.parametrize("moved", [False, True])
def test_tibia_estimates_proximal_only(moved) -> None:
    G = random_rigid(RNG) if moved else np.eye(4)
    lm, src = estimate_landmarks("tibia", _move(G, TIBIA), FACES, hint_T_mesh_acs=G)
    assert "medial_malleolus" not in lm  # never estimated
    assert src["ankle_centre"] == "auto"
    assert_allclose(lm["medial_condyle"], _move(G, [0, -6, -38])[0], atol=1.5)
    assert_allclose(lm["lateral_condyle"], _move(G, [0, -6, 38])[0], atol=1.5)
    assert_allclose(lm["tuberosity"], _move(G, [36, -30, 5])[0], atol=1.0)
    assert_allclose(lm["ankle_centre"], _move(G, [0, -150, 0])[0], atol=1.5)


def test_tibia_with_malleoli_skips_ankle_centre() -> None:
    known = {"medial_malleolus": [0, -360, -25], "lateral_malleolus": [-10, -370, 30]}
    lm, src = estimate_landmarks("tibia", TIBIA, FACES, known, hint_T_mesh_acs=np.eye(4))
    assert "ankle_centre" not in lm
    assert src["medial_malleolus"] == "file"


def test_bad_arguments() -> None:
    with pytest.raises(ValueError, match="bone"):
        estimate_landmarks("fibula", PATELLA, FACES)
    with pytest.raises(ValueError, match="vertices"):
        estimate_landmarks("patella", np.zeros((5, 3)), FACES)
    with pytest.raises(ValueError, match="faces"):
        estimate_landmarks("patella", PATELLA, np.array([[0, 1, len(PATELLA)]]))
    with pytest.raises(ValueError, match="unknown patella landmark"):
        estimate_landmarks("patella", PATELLA, FACES, {"apex": [0, 0, 0]})
