"""truth/trochlea.json: dense exact patches, the stage's fit, never short of points."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import trimesh
from scipy.spatial import cKDTree

from kneepipe.synth import truth

SURFACES = ("hinge", "efc", "ffc", "tf_extension", "tf_flexion")


def _sphere_field(radius: float):
    return lambda P: np.linalg.norm(P, axis=1) - radius


def _two_spheres() -> tuple[np.ndarray, np.ndarray, float, tuple[np.ndarray, np.ndarray]]:
    """Dense samples (points, normals, mm^2 per sample) of a 20 mm sphere about the origin, and
    (points, normals) of a 10 mm sphere about the origin (mm)."""
    big = trimesh.creation.icosphere(subdivisions=4, radius=20.0)
    p, n, area_pp = truth.dense_surface(big, np.ones(len(big.vertices), bool), _sphere_field(20.0))
    small = trimesh.creation.icosphere(subdivisions=4, radius=10.0)
    q, m, _ = truth.dense_surface(
        small, np.ones(len(small.vertices), bool), _sphere_field(10.0), spacing_mm=0.35
    )
    return p, n, area_pp, (q, m)


def test_dense_surface_lies_on_the_implicit_surface() -> None:
    mesh = trimesh.creation.icosphere(subdivisions=2, radius=20.0)  # coarse: 1.7 mm chords off
    mask = mesh.vertices[:, 2] > 10.0
    p, n, area_pp = truth.dense_surface(mesh, mask, _sphere_field(20.0), spacing_mm=0.5)
    assert len(p) > 1500
    assert np.abs(np.linalg.norm(p, axis=1) - 20.0).max() < 1e-6
    assert np.abs(np.einsum("ij,ij->i", n, p / 20.0) - 1.0).max() < 1e-6
    # even sampling: about one point per 0.5 mm cube crossing
    assert 0.1 < area_pp < 0.5


def test_contact_region_of_two_spheres() -> None:
    p, n, _, (q, m) = _two_spheres()
    T = np.eye(4)
    T[:3, 3] = [0.0, 0.0, 35.0]  # 5 mm gap along +z
    excess, gap = truth.contact_region(p, n, q, m, T)
    assert abs(gap - 5.0) < 0.02
    sel = excess <= 2.5
    assert sel.any() and np.all(p[sel, 2] > 15.0)  # the cap facing the small sphere
    assert np.isinf(excess[p[:, 2] < 0]).all()  # the far side does not face it


def test_trochlea_truth_patches_are_dense_and_fitted(subject: Path) -> None:
    doc = json.loads((subject / "truth" / "trochlea.json").read_text())
    assert set(doc["axes"]) == set(SURFACES)
    for name in SURFACES:
        sel = doc["selection"][name]
        assert truth.GAP_MARGINS_MM[0] <= sel["gap_margin_mm"] <= truth.GAP_MARGINS_MM[-1]
        assert isinstance(sel["fallback"], bool)
        for side in ("medial", "lateral"):
            s = doc["surfaces"][f"{name}_{side}"]
            assert s["n_points"] >= truth.MIN_DENSE_POINTS, (name, side)
            assert s["radius"] > 0 and s["rms_mm"] >= 0
            # the facet centre written with the fit is the axis end point
            assert np.allclose(s["centre"], doc["axes"][name][f"{side}_centre"])
            d = np.asarray(s["direction"])
            assert abs(np.linalg.norm(d) - 1.0) < 1e-5
            # every point of the entry is in the femur MESH frame: the sphere centre lies
            # within a few radii of the facet centre
            sph = s["sphere"]
            gap = np.linalg.norm(np.subtract(sph["centre"], s["centre"]))
            assert gap < 2.0 * sph["radius"] + s["radius"], (name, side)
    # the PF axes are close to the epicondylar (ML) direction on this anatomy
    lm = json.loads((subject / "truth" / "landmarks.json").read_text())["landmarks"]["femur"]
    ml = np.subtract(lm["lateral_epicondyle"], lm["medial_epicondyle"])
    ml /= np.linalg.norm(ml)
    for name in ("hinge", "ffc"):
        a = np.subtract(doc["axes"][name]["lateral_centre"], doc["axes"][name]["medial_centre"])
        assert np.degrees(np.arccos(a @ ml / np.linalg.norm(a))) < 20.0, name


def test_select_patch_uses_each_sides_own_gap() -> None:
    # a small sphere off the big sphere's z axis towards +x: the x < 0 ("medial") side is
    # farther away; it is still selected at the base margin, relative to its own gap
    p, n, area_pp, (q, m) = _two_spheres()
    T = np.eye(4)
    T[:3, 3] = 35.0 * np.array([0.1, 0.0, 1.0]) / np.linalg.norm([0.1, 0.0, 1.0])
    medial = p[:, 0] < 0
    mask, info = truth.select_patch(p, n, medial, (q, m, cKDTree(q)), [T], 0.0, area_pp)
    g = info["gap_mm"][0]
    g_med, g_lat = info["side_gap_mm"]["medial"][0], info["side_gap_mm"]["lateral"][0]
    assert abs(g - 5.0) < 0.05 and abs(g_lat - g) < 1e-9
    assert g_med > g + 0.2  # the x = 0 meridian is farther than the closest point
    assert (mask & medial).sum() >= truth.MIN_DENSE_POINTS
    assert not info["fallback"] and info["gap_margin_mm"] == truth.GAP_MARGINS_MM[0]
    # every selected point is within its side's gap + margin
    d = np.linalg.norm(p - T[:3, 3], axis=1) - 10.0
    margin = truth.GAP_MARGINS_MM[0]
    assert np.all(d[mask & medial] <= g_med + margin + 0.05)
    assert np.all(d[mask & ~medial] <= g_lat + margin + 0.05)
    # the larger area requirement widens the margin
    wmask, wide = truth.select_patch(p, n, medial, (q, m, cKDTree(q)), [T], 150.0, area_pp)
    assert wide["gap_margin_mm"] > margin
    # ... only as far as the area needs (rule 1c): not to the next margin step
    cut = 0
    for side, sm in (("medial", medial), ("lateral", ~medial)):
        area = (wmask & sm).sum() * area_pp
        if margin < wide["margin_mm"][side] < truth.GAP_MARGINS_MM[-1]:
            assert wide["margin_mm"][side] not in truth.GAP_MARGINS_MM
            assert 150.0 <= area < 150.0 + 2 * area_pp
            cut += 1
        else:  # not widened, or short of the area even at the widest margin
            assert area >= 150.0 or wide["margin_mm"][side] == truth.GAP_MARGINS_MM[-1]
    assert cut >= 1


def test_select_patch_tests_the_area_after_the_window() -> None:
    # the stage's rule 1c order: select at a margin, apply the condylar window, THEN test the
    # area. A window of +-10 deg about +z (sagittal angle about the x axis) cuts each side of
    # the 2.5 mm cap from ~70 to ~52 mm^2: with 60 mm^2 required the unwindowed cap would
    # stop at 2.5 mm, the windowed one must widen
    p, n, area_pp, (q, m) = _two_spheres()
    T = np.eye(4)
    T[:3, 3] = [0.0, 0.0, 35.0]
    medial = p[:, 0] < 0
    other = (q, m, cKDTree(q))
    base = truth.GAP_MARGINS_MM[0]
    _, plain = truth.select_patch(p, n, medial, other, [T], 60.0, area_pp)
    assert plain["margin_mm"] == {"medial": base, "lateral": base}
    window = (np.array([1.0, 0.0, 0.0]), np.zeros(3), 10.0)
    mask, info = truth.select_patch(p, n, medial, other, [T], 60.0, area_pp, window=window)
    assert not info["fallback"]
    for side in ("medial", "lateral"):
        assert info["margin_mm"][side] > base, side
        assert info["area_mm2"][side] >= 60.0, side
    # every selected point is inside the window (no exception for small patches; its centre,
    # minus the mean facing normal, is within a fraction of a degree of +z)
    ang = np.degrees(np.arctan2(p[mask, 1], p[mask, 2]))
    assert np.abs(ang).max() <= 10.5
