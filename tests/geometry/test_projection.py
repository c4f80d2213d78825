"""Projection models against hand-computed points (frontal / lateral; eos, pinhole, parallel)."""

from __future__ import annotations

import numpy as np
import pytest
from numpy.testing import assert_allclose

from kneepipe.geometry.projection import Projection

F = 1000.0  # source-isocentre (mm), D = 1300


@pytest.mark.parametrize(
    ("view", "kind", "expected"),
    [
        # point (x, y, z) = (100, 50, 30): frontal depth x = 100, horizontal y = 50
        ("frontal", "eos", (50 * F / 1100, 30.0)),
        ("frontal", "pinhole", (50 * F / 1100, 30 * F / 1100)),
        ("frontal", "parallel", (50.0, 30.0)),
        # lateral depth y = 50, horizontal x = 100
        ("lateral", "eos", (100 * F / 1050, 30.0)),
        ("lateral", "pinhole", (100 * F / 1050, 30 * F / 1050)),
        ("lateral", "parallel", (100.0, 30.0)),
    ],
)
def test_project_hand_computed(view: str, kind: str, expected: tuple[float, float]) -> None:
    P = Projection(view, kind, F, 1300.0)
    assert_allclose(P.project([[100.0, 50.0, 30.0]])[0], expected, rtol=1e-12)


@pytest.mark.parametrize("kind", ["eos", "pinhole", "parallel"])
@pytest.mark.parametrize("view", ["frontal", "lateral"])
def test_isocentre_plane_projects_onto_itself(view: str, kind: str) -> None:
    P = Projection(view, kind, F, 1300.0)
    pts = np.zeros((3, 3))
    pts[:, P.horizontal_axis] = [-40.0, 0.0, 75.0]
    pts[:, 2] = [10.0, -20.0, 300.0]
    assert_allclose(P.project(pts), pts[:, [P.horizontal_axis, 2]])


@pytest.mark.parametrize("kind", ["eos", "pinhole", "parallel"])
@pytest.mark.parametrize("view", ["frontal", "lateral"])
def test_jacobian_matches_finite_differences(view: str, kind: str) -> None:
    P = Projection(view, kind, F, 1300.0)
    rng = np.random.default_rng(0)
    X = rng.uniform(-80, 80, (5, 3))
    _, J = P.project_with_jacobian(X)
    h = 1e-5
    for k in range(3):
        dX = np.zeros(3)
        dX[k] = h
        num = (P.project(X + dX) - P.project(X - dX)) / (2 * h)
        assert_allclose(J[:, :, k], num, atol=1e-8)


@pytest.mark.parametrize("kind", ["eos", "pinhole", "parallel"])
@pytest.mark.parametrize("view", ["frontal", "lateral"])
def test_back_project_consistency(view: str, kind: str) -> None:
    """Every point of a back-projected ray projects onto the detector point it came from."""
    P = Projection(view, kind, F, 1300.0)
    uv = np.array([[12.0, -30.0], [-55.5, 140.0]])
    origin, direction = P.back_project(uv)
    assert_allclose(np.linalg.norm(direction, axis=1), 1.0)
    for t in (300.0, 1000.0, 1150.0):
        assert_allclose(P.project(origin + t * direction), uv, atol=1e-9)
    if kind == "eos":  # the source is on the vertical line through (-f along the beam)
        assert_allclose(origin[:, P.depth_axis], -F)
        assert_allclose(direction[:, 2], 0.0, atol=1e-15)


@pytest.mark.parametrize("kind", ["eos", "pinhole", "parallel"])
def test_ray_directions_pass_through_source(kind: str) -> None:
    P = Projection("lateral", kind, F, 1300.0)
    X = np.array([[30.0, 20.0, 50.0], [-10.0, -40.0, -25.0]])
    d = P.ray_directions(X)
    uv = P.project(X)
    _, u = P.back_project(uv)
    cross = np.cross(d, u)
    assert_allclose(cross, 0.0, atol=1e-9 * np.abs(d).max())
    assert np.all(np.einsum("ij,ij->i", d, u) > 0)  # source -> point
