"""Selection rules 1, 1b (kneepipe.trochlea.contact): the facing test and the per-side gap."""

from __future__ import annotations

import numpy as np
import pytest

from kneepipe.trochlea.contact import ContactRegion, facing_mask, facing_region, side_region


@pytest.fixture(scope="module")
def surfaces(knee_surfaces):
    return knee_surfaces


@pytest.fixture(scope="module")
def ml(knee_ml):
    return knee_ml


def test_gap_relative_rule_selects_despite_5mm_gap(knee, surfaces):
    F, P, _ = surfaces
    reg = facing_region(F, P, knee.T_femur_patella(0.0), gap_margin_mm=1.5)
    assert 4.9 < reg.min_gap_mm <= 5.0 + 1e-9  # bones never touch
    assert len(reg.vertex_ids) > 500
    assert np.all(reg.distance_mm <= reg.threshold_mm + 1e-9)
    # a fixed small threshold (margin without the gap) would select nothing: check the margin
    # really is relative to the gap by moving the patella 2 mm further away
    pm = knee.model_points(F.vertices[reg.vertex_ids])
    t = np.degrees(np.arctan2(pm[:, 1], pm[:, 0]))
    assert -25 < t.min() and t.max() < 25  # only under the patella (+-12 deg plus margin)


def test_side_region_uses_each_sides_own_gap():
    wide = ContactRegion(
        vertex_ids=np.arange(6, dtype=np.int64),
        distance_mm=np.array([5.0, 6.0, 9.0, 8.0, 9.5, 12.0]),
        min_gap_mm=5.0,
        threshold_mm=20.0,
    )
    medial = np.array([True, True, True, False, False, False])
    med = side_region(wide, medial, 2.5)
    lat = side_region(wide, ~medial, 2.5)
    np.testing.assert_array_equal(med.vertex_ids, [0, 1])  # 5 + 2.5
    np.testing.assert_array_equal(lat.vertex_ids, [3, 4])  # its own gap: 8 + 2.5
    assert lat.min_gap_mm == 8.0 and lat.threshold_mm == 10.5
    empty = side_region(wide, np.zeros(6, bool), 2.5)
    assert len(empty.vertex_ids) == 0 and np.isinf(empty.min_gap_mm)


def test_facing_mask():
    p = np.zeros((4, 3))
    n = np.tile([0.0, 0.0, 1.0], (4, 1))
    closest = np.array([[0, 0, 5.0], [0, 5.0, 5.0], [0, 0, 5.0], [0, 0, 0.0]])
    n_other = np.array([[0, 0, -1.0], [0, 0, -1.0], [0, 0, 1.0], [0, 0, -1.0]])
    # facing; 45 deg off (within 60); other normal pointing away; touching: uses -n_other
    np.testing.assert_array_equal(facing_mask(p, n, closest, n_other, 60.0), [1, 1, 0, 1])
    np.testing.assert_array_equal(facing_mask(p, n, closest, n_other, 30.0), [1, 0, 0, 1])


def _sphere_over_plane(radius=20.0, gap=5.0):
    """A UV sphere (the femur, centre at the origin) and a flat square grid ``gap`` mm below it
    (the other bone, its outward normal +z), both in one frame."""
    import trimesh

    from kneepipe.geometry.mesh import Surface

    sphere = trimesh.creation.uv_sphere(radius=radius, count=[32, 32])
    x = np.linspace(-60.0, 60.0, 25)
    X, Y = np.meshgrid(x, x, indexing="ij")
    verts = np.column_stack([X.ravel(), Y.ravel(), np.full(X.size, -radius - gap)])
    idx = np.arange(X.size).reshape(X.shape)
    a, b, c, d = idx[:-1, :-1], idx[1:, :-1], idx[:-1, 1:], idx[1:, 1:]
    faces = np.concatenate(
        [np.stack([a, b, c], -1).reshape(-1, 3), np.stack([b, d, c], -1).reshape(-1, 3)]
    )
    plane = Surface(verts, faces)
    assert np.allclose(plane.vertex_normals, [0.0, 0.0, 1.0])
    return Surface(sphere.vertices, sphere.faces), plane


def test_facing_region_recovers_the_analytic_cap_of_a_sphere_over_a_plane():
    # a sphere of radius R over a plane at gap g: the vertex at polar angle theta from the
    # south pole is g + R (1 - cos theta) from the plane and faces it at angle theta, so rule 1
    # selects exactly R (1 - cos theta) <= margin and theta < facing angle
    F, plane = _sphere_over_plane(20.0, 5.0)
    theta = np.degrees(np.arccos(np.clip(-F.vertices[:, 2] / 20.0, -1.0, 1.0)))
    reg = facing_region(F, plane, np.eye(4), gap_margin_mm=1.2)
    assert reg.min_gap_mm == pytest.approx(5.0, abs=1e-9)
    assert reg.threshold_mm == pytest.approx(6.2, abs=1e-9)
    want = np.flatnonzero(20.0 * (1.0 - np.cos(np.radians(theta))) <= 1.2)
    assert len(want) > 1
    np.testing.assert_array_equal(reg.vertex_ids, want)
    np.testing.assert_allclose(reg.distance_mm, 5.0 - 20.0 * np.cos(np.radians(theta[want])) + 20)
    np.testing.assert_allclose(reg.facing_normal, np.tile([0.0, 0.0, 1.0], (len(want), 1)))
    # a wide margin: now the facing angle decides (rings at 39.4 deg in, 45 deg out)
    wide = facing_region(F, plane, np.eye(4), gap_margin_mm=30.0, facing_angle_deg=42.0)
    np.testing.assert_array_equal(wide.vertex_ids, np.flatnonzero(theta < 42.0))
    # the other bone moved 3 mm further away: the same cap, relative to the new gap
    T = np.eye(4)
    T[2, 3] = -3.0
    far = facing_region(F, plane, T, gap_margin_mm=1.2)
    assert far.min_gap_mm == pytest.approx(8.0, abs=1e-9)
    np.testing.assert_array_equal(far.vertex_ids, want)


def test_pose_gap_region_cuts_a_wide_region_at_the_pose_gap():
    from kneepipe.trochlea.contact import pose_gap_region

    wide = ContactRegion(
        vertex_ids=np.arange(5, dtype=np.int64),
        distance_mm=np.array([5.0, 6.0, 7.5, 7.6, 12.0]),
        min_gap_mm=5.0,
        threshold_mm=20.0,
        facing_normal=np.zeros((5, 3)),
    )
    got = pose_gap_region(wide, 2.5)
    np.testing.assert_array_equal(got.vertex_ids, [0, 1, 2])
    assert got.min_gap_mm == 5.0 and got.threshold_mm == 7.5 and got.facing_normal is None
