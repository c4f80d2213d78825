"""Facet fits and axes on the synthetic knee: exact recovery of the known axis and centres."""

from __future__ import annotations

import numpy as np
import pytest

from kneepipe.trochlea import (
    AXIS_SURFACES,
    axes_from_facets,
    axis_direction,
    fit_facet,
)


@pytest.fixture(scope="module")
def fitted(knee_surfaces, knee_selections, knee_ml):
    F = knee_surfaces[0]
    facets = {
        n: fit_facet(F.vertices[s.vertex_ids], F.vertex_normals[s.vertex_ids], knee_ml)
        for n, s in knee_selections.items()
    }
    return F, knee_selections, facets, knee_ml


def test_facet_cylinders_exact(knee, fitted):
    _, _, facets, _ = fitted
    for name, f in facets.items():
        cyl = f.cylinder
        expected_r = 20.0 if name.endswith("medial") else 24.0
        assert abs(cyl.radius - expected_r) < 1e-6, name
        # direction points laterally and equals the true axis
        assert np.linalg.norm(cyl.direction - knee.axis_dir) < 1e-6, name
        assert f.angle_to_ml_deg < 1e-4
        assert cyl.rms_mm < 1e-6 and cyl.converged


def test_axes_exact(knee, fitted):
    F, sel, facets, _ = fitted
    axes = axes_from_facets(facets)
    assert set(axes) == set(AXIS_SURFACES)
    for axis, (med, lat) in AXIS_SURFACES.items():
        d = axis_direction(axes[axis])
        assert np.degrees(np.arccos(min(1.0, d @ knee.axis_dir))) < 1e-4
        for side, name in (("medial_centre", med), ("lateral_centre", lat)):
            c_model = knee.model_points(np.array([axes[axis][side]]))[0]
            patch_model = knee.model_points(F.vertices[sel[name].vertex_ids])
            # on the true axis (x = y = 0), at the patch centroid's ML position
            np.testing.assert_allclose(c_model[:2], 0.0, atol=1e-6)
            assert c_model[2] == pytest.approx(patch_model[:, 2].mean(), abs=1e-6)


def test_fit_facet_errors(fitted):
    F, sel, _, ml = fitted
    ids = sel["efc_medial"].vertex_ids[:10]
    with pytest.raises(ValueError, match="too few points"):
        fit_facet(F.vertices[ids], F.vertex_normals[ids], ml, min_points=30)
    with pytest.raises(ValueError, match="ml_dir"):
        fit_facet(F.vertices[ids], F.vertex_normals[ids], [0, 0, 0], min_points=5)
