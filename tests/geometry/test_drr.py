"""Path-length images against analytic path lengths: a rotated box (exact), a sphere and a
cylinder (within their tessellation), nested bodies, every projection model."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh
from scipy.spatial.transform import Rotation

from kneepipe.geometry.drr import DetectorGrid, path_length_image
from kneepipe.geometry.projection import Projection

PROJECTIONS = [Projection("frontal", "eos"), Projection("lateral", "eos"),
               Projection("frontal", "pinhole"), Projection("lateral", "parallel")]


def _rays(projection: Projection, grid: DetectorGrid) -> tuple[np.ndarray, np.ndarray]:
    uu, vv = np.meshgrid(grid.u_mm, grid.v_mm)
    return projection.back_project(np.stack([uu, vv], axis=-1))


def _slab_lengths(origin, direction, T_world_box, extents) -> np.ndarray:
    """Kay-Kajiya slabs: the chord of each ray through an oriented box (independent method)."""
    R, c = T_world_box[:3, :3], T_world_box[:3, 3]
    o = (origin - c) @ R
    d = direction @ R
    half = np.asarray(extents) / 2.0
    with np.errstate(divide="ignore", invalid="ignore"):
        t1, t2 = (-half - o) / d, (half - o) / d
    t_in = np.nanmax(np.minimum(t1, t2), axis=-1)
    t_out = np.nanmin(np.maximum(t1, t2), axis=-1)
    return np.clip(t_out - t_in, 0.0, None)


@pytest.mark.parametrize("projection", PROJECTIONS, ids=lambda p: f"{p.view}-{p.kind}")
def test_a_rotated_box_gives_its_exact_chords(projection: Projection) -> None:
    T = np.eye(4)
    T[:3, :3] = Rotation.from_euler("xyz", [17.0, -31.0, 52.0], degrees=True).as_matrix()
    T[:3, 3] = [4.0, -7.0, 12.0]
    extents = (30.0, 22.0, 41.0)
    box = trimesh.creation.box(extents=extents, transform=T)
    grid = DetectorGrid.covering((-45.0, 45.0), (-30.0, 55.0), 0.7)
    got = path_length_image(box.vertices, box.faces, projection, grid)
    want = _slab_lengths(*_rays(projection, grid), T, extents)
    assert want.max() > 25.0 and (want == 0).mean() > 0.2  # the box and the background
    np.testing.assert_allclose(got, want, atol=1e-9)


def test_a_sphere_gives_twice_the_half_chord_within_its_tessellation() -> None:
    projection = Projection("frontal", "eos")
    radius, centre = 20.0, np.array([10.0, -5.0, 3.0])
    sphere = trimesh.creation.icosphere(subdivisions=6, radius=radius)
    grid = DetectorGrid.covering((-30.0, 20.0), (-22.0, 28.0), 0.5)
    got = path_length_image(sphere.vertices + centre, sphere.faces, projection, grid)
    origin, direction = _rays(projection, grid)
    to_centre = centre - origin
    along = np.einsum("...i,...i->...", to_centre, direction)
    b2 = np.einsum("...i,...i->...", to_centre, to_centre) - along**2
    want = 2.0 * np.sqrt(np.clip(radius**2 - b2, 0.0, None))
    inside = want > 4.0  # away from the rim, where a tessellated chord is ill-conditioned
    # the inscribed polyhedron lies within r (1 - cos(edge / 2r)) ~ 0.004 mm of the sphere
    np.testing.assert_allclose(got[inside], want[inside], atol=0.02)
    assert np.abs(got - want).max() < 1.5  # the rim: chords of a polyhedron vs a sphere
    # the image integrates to the volume, shrunk horizontally by f / (f + depth) in EOS
    magnified = sphere.volume * 987.0 / (987.0 + centre[0])
    assert got.sum() * grid.pixel_mm**2 == pytest.approx(magnified, rel=0.01)


def test_nested_and_separate_bodies_add_and_a_cavity_subtracts() -> None:
    projection = Projection("lateral", "eos")
    outer = trimesh.creation.cylinder(radius=15.0, height=40.0, sections=256)
    inner = trimesh.creation.cylinder(radius=9.0, height=30.0, sections=256)
    inner.invert()  # a cavity: its normals point into it
    far = trimesh.creation.cylinder(radius=15.0, height=40.0, sections=256)
    far.apply_translation([0.0, 0.0, 60.0])
    body = trimesh.util.concatenate([outer, inner, far])
    grid = DetectorGrid.covering((-20.0, 20.0), (-25.0, 85.0), 0.5)
    got = path_length_image(body.vertices, body.faces, projection, grid)
    # the lateral beam runs along +y, the cylinders' axes are vertical: a central ray crosses
    # the full diameter, minus the cavity's at mid-height, and only the far body at z = 60
    col = round(grid.c0)
    row = lambda z: round(grid.r0 - z / grid.pixel_mm)  # noqa: E731
    assert got[row(0.0), col] == pytest.approx(30.0 - 18.0, abs=0.01)
    assert got[row(18.0), col] == pytest.approx(30.0, abs=0.01)
    assert got[row(60.0), col] == pytest.approx(30.0, abs=0.01)
    assert got[row(30.0), col] == 0.0 and got[row(-24.0), col] == 0.0


def test_the_grid_maps_pixels_as_the_outline_reader_does() -> None:
    grid = DetectorGrid.covering((-10.0, 10.0), (-4.0, 6.0), 0.5)
    assert grid.n_cols == 41 and grid.n_rows == 21
    assert grid.u_mm[0] == pytest.approx(-10.0) and grid.u_mm[-1] == pytest.approx(10.0)
    assert grid.v_mm[0] == pytest.approx(6.0) and grid.v_mm[-1] == pytest.approx(-4.0)
    with pytest.raises(ValueError):
        DetectorGrid(0.0, 1, 1, 0.0, 0.0)
