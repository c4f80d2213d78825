"""Mesh helpers: normals, exact gaps (python-fcl) and per-vertex distances."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from kneepipe.geometry.mesh import Surface, distances_to_posed_surface, min_gap, vertex_normals
from kneepipe.geometry.transforms import make_transform, rot_z


@pytest.fixture(scope="module")
def sphere():
    m = trimesh.creation.icosphere(subdivisions=3, radius=10.0)
    return Surface(m.vertices, m.faces)


def test_vertex_normals_outward(sphere):
    n = vertex_normals(sphere.vertices, sphere.faces)
    radial = sphere.vertices / np.linalg.norm(sphere.vertices, axis=1, keepdims=True)
    assert np.all(np.einsum("ij,ij->i", n, radial) > 0.99)
    np.testing.assert_allclose(np.linalg.norm(n, axis=1), 1.0)


def test_min_gap_and_collision(sphere):
    T = make_transform(rot_z(0.3), [25.0, 0.0, 0.0])
    gap, pa, pb = min_gap(sphere, sphere, T)
    assert 5.0 - 1e-9 <= gap < 5.2  # faceted spheres: inscribed, so a little more than 5
    assert np.isclose(np.linalg.norm(pb - pa), gap)
    gap, _, _ = min_gap(sphere, sphere, make_transform(np.eye(3), [15.0, 0.0, 0.0]))
    assert gap == 0.0


def test_distances_to_posed_surface_exact(sphere):
    T = make_transform(rot_z(1.0), [0.0, 0.0, 30.0])
    q = np.array([[0.0, 0.0, 0.0], [0.0, 0.0, 15.0], [3.0, 4.0, 30.0], [0.0, 0.0, 100.0]])
    d, closest, normal = distances_to_posed_surface(q, sphere, T, max_distance_mm=25.0)
    # faceted sphere radius <= 10: distances >= the smooth value, within the chord error
    assert 19.9 < d[0] < 20.1 and 4.9 < d[1] < 5.1 and 4.9 < d[2] < 5.1
    assert np.isinf(d[3]) and np.isnan(closest[3]).all()
    np.testing.assert_allclose(np.linalg.norm(closest[:3] - q[:3], axis=1), d[:3])
    # the normal at the closest point of the sphere above points back down (towards q[1])
    assert normal[1] @ [0.0, 0.0, -1.0] > 0.99
    d_all, _, _ = distances_to_posed_surface(q, sphere, T)
    np.testing.assert_allclose(d_all[:3], d[:3])
    assert 59.9 < d_all[3] < 60.1


def test_surface_input_checks():
    with pytest.raises(ValueError, match="vertices"):
        Surface(np.zeros((4, 2)), np.zeros((1, 3), int))
    with pytest.raises(ValueError, match="out of range"):
        Surface(np.zeros((3, 3)), np.array([[0, 1, 5]]))


def test_closest_points_on_triangles_matches_trimesh():
    from kneepipe.geometry.mesh import closest_points_on_triangles

    rng = np.random.default_rng(3)
    tri = rng.normal(0, 5, (2000, 3, 3))
    pts = rng.normal(0, 8, (2000, 3))
    ours = closest_points_on_triangles(pts, tri)
    ref = trimesh.triangles.closest_point(tri, pts)
    np.testing.assert_allclose(ours, ref, atol=1e-9)


def test_local_narrow_phase_equals_exact(sphere):
    rng = np.random.default_rng(4)
    q = rng.uniform(-20, 20, (500, 3))
    d_fast, cp_fast, _ = sphere.closest_points(q, max_distance_mm=8.0)
    d_exact, cp_exact, _ = sphere.closest_points(q, max_distance_mm=8.0, exact=True)
    np.testing.assert_array_equal(np.isfinite(d_fast), np.isfinite(d_exact))
    ok = np.isfinite(d_exact)
    np.testing.assert_allclose(d_fast[ok], d_exact[ok], atol=1e-9)
    np.testing.assert_allclose(cp_fast[ok], cp_exact[ok], atol=1e-6)


def test_first_occurrences_keeps_the_first_of_each_id_in_order():
    from kneepipe.geometry.mesh import first_occurrences

    ids = np.array([[5, 3, 5, 7, 3, 3], [2, 2, 2, 2, 2, 2], [9, 1, 4, 1, 9, 8]])
    np.testing.assert_array_equal(
        first_occurrences(ids), [[5, 3, 7, 5], [2, 2, 2, 2], [9, 1, 4, 8]]
    )


def test_narrow_phase_without_repeated_faces_is_bit_identical(sphere):
    # the narrow phase over every candidate face, repeats included (before first_occurrences),
    # and the deduplicated one pick the same face: the same closest point and distance, exactly
    from kneepipe.geometry.mesh import closest_points_on_triangles

    rng = np.random.default_rng(5)
    idx = rng.integers(0, len(sphere.vertices), 3000)
    q = (
        sphere.vertices[idx]
        + rng.normal(0, 1, (3000, 3)) * rng.choice([0, 1e-3, 0.3, 4], 3000)[:, None]
    )
    _, nv = sphere.kdtree.query(q, k=8)
    faces = sphere.incident_faces[nv].reshape(len(q), -1)
    cp = closest_points_on_triangles(q[:, None, :], sphere.vertices[sphere.faces[faces]])
    d2 = np.einsum("mci,mci->mc", cp - q[:, None, :], cp - q[:, None, :])
    j = np.argmin(d2, axis=1)
    rows = np.arange(len(q))
    got_cp, got_d, got_face = sphere._closest_local(q, 8)
    np.testing.assert_array_equal(got_face, faces[rows, j])
    np.testing.assert_array_equal(got_cp, cp[rows, j])
    np.testing.assert_array_equal(got_d, np.sqrt(d2[rows, j]))


def _closest_points_on_triangles_reference(p, tri):
    """The broadcast (..., 3) formulation closest_points_on_triangles had (reference)."""
    a, b, c = tri[..., 0, :], tri[..., 1, :], tri[..., 2, :]
    ab, ac = b - a, c - a
    ap, bp, cp = p - a, p - b, p - c
    dot = lambda x, y: np.einsum("...i,...i->...", x, y)  # noqa: E731
    d1, d2, d3, d4, d5, d6 = (
        dot(ab, ap),
        dot(ac, ap),
        dot(ab, bp),
        dot(ac, bp),
        dot(ab, cp),
        dot(ac, cp),
    )
    va, vb, vc = d3 * d6 - d5 * d4, d5 * d2 - d1 * d6, d1 * d4 - d3 * d2
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        denom = va + vb + vc
        v_in = np.where(denom != 0, vb / denom, 0.0)
        w_in = np.where(denom != 0, vc / denom, 0.0)
        out = a + ab * v_in[..., None] + ac * w_in[..., None]
        w_bc = (d4 - d3) / ((d4 - d3) + (d5 - d6))
        bc = (va <= 0) & (d4 - d3 >= 0) & (d5 - d6 >= 0)
        out = np.where(bc[..., None], b + (c - b) * np.nan_to_num(w_bc)[..., None], out)
        ac_r = (vb <= 0) & (d2 >= 0) & (d6 <= 0)
        out = np.where(ac_r[..., None], a + ac * np.nan_to_num(d2 / (d2 - d6))[..., None], out)
        out = np.where(((d6 >= 0) & (d5 <= d6))[..., None], c, out)
        ab_r = (vc <= 0) & (d1 >= 0) & (d3 <= 0)
        out = np.where(ab_r[..., None], a + ab * np.nan_to_num(d1 / (d1 - d3))[..., None], out)
        out = np.where(((d3 >= 0) & (d4 <= d3))[..., None], b, out)
        return np.where(((d1 <= 0) & (d2 <= 0))[..., None], a, out)


def test_closest_points_on_triangles_is_bit_identical_to_the_broadcast_formulation():
    from kneepipe.geometry.mesh import closest_points_on_triangles

    rng = np.random.default_rng(6)
    tri = rng.normal(0, 5, (500, 20, 3, 3))
    tri[:, :2, 2] = tri[:, :2, 1]  # degenerate triangles: two equal corners
    tri[:, 2:4, 2] = tri[:, 2:4, 0] + 1e-12
    pts = rng.normal(0, 8, (500, 1, 3))
    pts[:50, 0] = tri[:50, 5, 0]  # on a corner
    np.testing.assert_array_equal(
        closest_points_on_triangles(pts, tri), _closest_points_on_triangles_reference(pts, tri)
    )
