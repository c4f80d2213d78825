"""Selection rules 2, 2b (kneepipe.trochlea.split): the groove and notch planes."""

from __future__ import annotations

import numpy as np
import pytest

from kneepipe.trochlea.split import groove_position, notch_position, profile_bin_mm

ML = np.array([0.0, 0.0, 1.0])


@pytest.fixture(scope="module")
def surfaces(knee_surfaces):
    return knee_surfaces


@pytest.fixture(scope="module")
def ml(knee_ml):
    return knee_ml


@pytest.fixture(scope="module")
def selections(knee_selections):
    return knee_selections


def test_groove_split_at_known_groove(knee, selections, ml):
    m = ml / np.linalg.norm(ml)
    s_origin = knee.T_femur_model[:3, 3] @ m  # model s = 0 in mesh-frame ML coordinates
    for info in selections["hinge_medial"].info.values():
        assert info["groove_s_mm"] == pytest.approx(s_origin, abs=0.6)


def test_groove_position_of_a_valley():
    # V-shaped valley along y, deepest at x = 2 (ml = x): height z = |x - 2| * 0.5
    rng = np.random.default_rng(0)
    x = rng.uniform(-15, 15, 3000)
    y = rng.uniform(-8, 8, 3000)
    z = 0.5 * np.abs(x - 2.0) + 0.01 * y**2
    pts = np.column_stack([x, y, z])
    normals = np.tile([0.0, 0.0, 1.0], (3000, 1))
    assert groove_position(pts, normals, [1.0, 0.0, 0.0]) == pytest.approx(2.0, abs=0.3)
    with pytest.raises(ValueError, match="too few"):
        groove_position(pts[:5], normals[:5], [1.0, 0.0, 0.0])


def test_groove_bins_follow_a_coarse_mesh():
    # rule 2 on a coarse sampling (3.5 mm apart): 1 mm bins are mostly empty by sampling
    # alone; the mesh-adapted bin width still finds the valley at s = 3
    from kneepipe.geometry.mesh import Surface

    s = np.arange(-24.0, 24.01, 3.5)
    t = np.arange(-10.0, 10.01, 3.5)
    S, Tg = np.meshgrid(s, t, indexing="ij")
    h = 0.2 * np.abs(S - 3.0)  # V-shaped valley, deepest at s = 3
    pts = np.column_stack([Tg.ravel(), h.ravel(), S.ravel()])  # x along groove, y up, z = ML
    nrm = np.tile([0.0, 1.0, 0.0], (len(pts), 1))
    ni, nj = S.shape
    idx = np.arange(ni * nj).reshape(ni, nj)
    a, b, c, d = idx[:-1, :-1], idx[1:, :-1], idx[:-1, 1:], idx[1:, 1:]
    faces = np.concatenate(
        [np.stack([a, b, c], -1).reshape(-1, 3), np.stack([b, d, c], -1).reshape(-1, 3)]
    )
    bin_mm = profile_bin_mm(Surface(pts, faces))
    assert bin_mm >= 3.5 - 1e-9
    got = groove_position(pts, nrm, [0.0, 0.0, 1.0], bin_mm=bin_mm)
    assert abs(got - 3.0) < 2.0


def test_condyles_exclude_the_notch_band(knee, ml, select_knee):
    # rule 2b: the notch band is the ML gap between the two tf_flexion patches (the tibia faces
    # the condyles at 4 <= |s| <= 15, the femoral facets start at |s| = 3); both condylar
    # surfaces keep out of it, at extension too
    m = ml / np.linalg.norm(ml)
    mid = 0.5 * (knee.landmarks["medial_epicondyle"] + knee.landmarks["lateral_epicondyle"])
    sel = select_knee(dense_spacing_mm=0.5, ml_midpoint=mid)
    s_mid = float(mid @ m)
    for key, pose in (("tf_extension", "EOS_0"), ("tf_flexion", "EOS_90")):
        lo, hi = sel[f"{key}_medial"].info[pose]["medial"]["notch_band_mm"]
        assert -7.0 < lo - s_mid < -2.0 and 2.0 < hi - s_mid < 7.0
        assert np.all(sel[f"{key}_medial"].dense_points @ m < lo)
        assert np.all(sel[f"{key}_lateral"].dense_points @ m >= hi)


def test_notch_position_finds_the_gap_between_condyles():
    rng = np.random.default_rng(0)
    s = np.concatenate([rng.uniform(-35, -9, 300), rng.uniform(7, 33, 300)])
    pts = np.column_stack([rng.normal(size=600), rng.normal(size=600), s])
    assert notch_position(pts, ML, 0.0) == pytest.approx(-1.0, abs=1.0)
    # no gap near the midline: the least-populated bin, or the midline for no points
    assert notch_position(pts[:5] * 0 + [0, 0, 100.0], ML, 0.0) == 0.0
