"""Silhouette outlines: sphere radius and EOS magnification, outer-only test, frame consistency."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest
import trimesh
from numpy.testing import assert_allclose
from scipy.spatial import cKDTree

from kneepipe.geometry.projection import Projection
from kneepipe.geometry.silhouette import (
    SilhouetteMesh,
    face_facing,
    outline_from_mesh,
    silhouette_edge_mask,
)

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "registration"))
from synthetic_bones import long_bone_mesh, raster_outline, true_pose

F = 987.0


@pytest.fixture(scope="module")
def sphere() -> SilhouetteMesh:
    m = trimesh.creation.icosphere(subdivisions=5, radius=20.0)
    return SilhouetteMesh.from_trimesh(m)


def _pose(t: tuple[float, float, float]) -> np.ndarray:
    T = np.eye(4)
    T[:3, 3] = t
    return T


@pytest.mark.parametrize("view", ["frontal", "lateral"])
def test_sphere_parallel_outline_is_circle(sphere: SilhouetteMesh, view: str) -> None:
    P = Projection(view, "parallel", F, 1300.0)
    T = _pose((15.0, -7.0, 300.0))
    ol = outline_from_mesh(sphere, T, P)
    centre = T[[P.horizontal_axis, 2], 3]
    r = np.linalg.norm(ol.uv_mm - centre, axis=1)
    # inscribed polygon: radius between 20 cos(half edge angle) and 20 (subdivision 5: ~0.05 %)
    assert r.max() <= 20.0 + 1e-9
    assert r.min() >= 20.0 * 0.998
    # the whole circle is covered (no gaps bigger than the sampling)
    ang = np.sort(np.arctan2(*(ol.uv_mm - centre).T[::-1]))
    assert np.max(np.diff(np.r_[ang, ang[0] + 2 * np.pi])) < 0.05


def test_sphere_eos_horizontal_magnification(sphere: SilhouetteMesh) -> None:
    """EOS: horizontal half-width f R / sqrt(L^2 - R^2) (tangent from the source), height 2R."""
    x0 = 150.0  # towards the detector: smaller magnification
    P = Projection("frontal", "eos", F, 1300.0)
    ol = outline_from_mesh(sphere, _pose((x0, 0.0, 0.0)), P)
    L, R = F + x0, 20.0
    half_width = F * R / np.sqrt(L**2 - R**2)
    assert_allclose(ol.uv_mm[:, 0].max(), half_width, rtol=2e-3)
    assert_allclose(-ol.uv_mm[:, 0].min(), half_width, rtol=2e-3)
    assert_allclose(np.ptp(ol.uv_mm[:, 1]), 2 * R, rtol=2e-3)  # no vertical magnification
    # pinhole magnifies vertically by f / L too
    Ph = Projection("frontal", "pinhole", F, 1300.0)
    olh = outline_from_mesh(sphere, _pose((x0, 0.0, 0.0)), Ph)
    assert_allclose(np.ptp(olh.uv_mm[:, 1]), 2 * half_width, rtol=3e-3)


def test_outer_only_drops_interior_silhouette() -> None:
    """A torus seen along its axis: the hole's silhouette is interior, only R + r remains."""
    m = trimesh.creation.torus(
        major_radius=30.0, minor_radius=8.0, major_sections=96, minor_sections=48
    )
    sm = SilhouetteMesh.from_trimesh(m)
    T = np.eye(4)
    T[:3, :3] = trimesh.transformations.rotation_matrix(np.pi / 2, [0, 1, 0])[:3, :3]  # axis -> x
    P = Projection("frontal", "parallel", F, 1300.0)
    every = outline_from_mesh(sm, T, P, outer_only=False)
    outer = outline_from_mesh(sm, T, P)
    r_all = np.linalg.norm(every.uv_mm, axis=1)
    r_out = np.linalg.norm(outer.uv_mm, axis=1)
    assert r_all.min() < 23.0  # the hole's rim (R - r = 22) is a silhouette
    assert r_out.min() > 37.5  # but not an outer outline point (R + r = 38)


def test_facing_in_bone_frame_equals_world_frame() -> None:
    m = long_bone_mesh("femur")
    sm = SilhouetteMesh.from_trimesh(m)
    T = true_pose("femur", 2)
    for view in ("frontal", "lateral"):
        for kind in ("eos", "pinhole", "parallel"):
            P = Projection(view, kind, F, 1300.0)
            c_w = sm.centroids @ T[:3, :3].T + T[:3, 3]
            n_w = sm.normals @ T[:3, :3].T
            expected = np.einsum("ij,ij->i", n_w, P.ray_directions(c_w))
            assert_allclose(face_facing(sm, T, P), expected, atol=1e-9 * np.abs(expected).max())


def test_triangle_soup_is_merged() -> None:
    m = long_bone_mesh("tibia")
    soup = trimesh.Trimesh(
        m.vertices[m.faces].reshape(-1, 3),
        np.arange(3 * len(m.faces)).reshape(-1, 3),
        process=False,
    )
    a, b = SilhouetteMesh.from_trimesh(m), SilhouetteMesh.from_trimesh(soup)
    assert len(b.vertices) == len(a.vertices)
    assert len(b.edges) == len(a.edges) == 3 * len(m.faces) // 2
    assert np.all(b.edge_faces[:, 1] >= 0)  # closed: every edge has two faces
    T = true_pose("tibia", 1)
    P = Projection("lateral", "eos", 918.0, 1300.0)
    assert silhouette_edge_mask(a, T, P).sum() == silhouette_edge_mask(b, T, P).sum()


@pytest.mark.parametrize("view", ["frontal", "lateral"])
def test_outer_outline_matches_rasterised_outline(view: str) -> None:
    """Against triangle rasterisation (0.04 mm pixels): measured max 0.2-0.3 mm, mean 0.015 mm."""
    m = long_bone_mesh("femur")
    sm = SilhouetteMesh.from_trimesh(m)
    T = true_pose("femur", 1)
    P = Projection(view, "eos", 987.0 if view == "frontal" else 918.0, 1300.0)
    ol = outline_from_mesh(sm, T, P)
    ref = raster_outline(m, T, P, px_mm=0.04)
    d_out, _ = cKDTree(ref).query(ol.uv_mm)  # outline samples lie on the true outline ...
    d_ref, _ = cKDTree(ol.uv_mm).query(ref)  # ... and cover all of it
    assert np.mean(d_out) < 0.05
    assert np.percentile(d_out, 99) < 0.3
    assert d_out.max() < 0.5  # interior samples kept within about one raster cell
    # coverage: the 4-neighbour outer test leaves short gaps where two outline edges meet at a
    # sharp angle (a wall cell with outside only diagonally); the residual is point-to-line, so
    # a gap never biases a match
    assert np.percentile(d_ref, 99) < 0.3  # measured 0.21-0.23
    assert d_ref.max() < 0.4  # measured 0.29-0.30
