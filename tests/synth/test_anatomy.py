"""Synthetic femur anatomy: the sagittal profile of the trochlea and condyles is anatomical."""

from __future__ import annotations

import numpy as np
import pytest

from kneepipe.synth import anatomy

# Polar angle about the epicondylar midpoint (deg): the patella's contact with the trochlea runs
# from about +20 (EOS_0) to about -75 (the distal end of the EOS_90 patch). Proximally the
# trochlea flattens into the anterior femoral cortex, so its radius may grow there.
DISTAL_PATH_DEG = np.arange(-75.0, -9.5, 0.5)
PROXIMAL_PATH_DEG = np.arange(-10.0, 10.5, 0.5)


def sagittal_curvature_radius(
    phi_deg: np.ndarray, z: float, shape: anatomy.BoneShape
) -> np.ndarray:
    """Radius of curvature (mm) of the polar curve ``r(phi)`` of the articular surface at ``z``.

    ``R = (r^2 + r'^2)^(3/2) / (r^2 + 2 r'^2 - r r'')``; negative where the profile is concave.
    """
    t = np.radians(phi_deg)
    r = anatomy.articular_radius(phi_deg, np.full_like(phi_deg, z), shape)
    r1 = np.gradient(r, t)
    r2 = np.gradient(r1, t)
    return (r * r + r1 * r1) ** 1.5 / (r * r + 2 * r1 * r1 - r * r2)


def _facet_lines(shape: anatomy.BoneShape) -> list[float]:
    """ML positions (mm, unit scale) across both trochlear facets and the sulcus."""
    lat = [shape.groove_z + f * shape.troch_lat_w for f in (0.0, 0.2, 0.35, 0.5, 0.65)]
    med = [shape.groove_z - f * shape.troch_med_w for f in (0.2, 0.35, 0.5, 0.65)]
    return lat + med


def test_mean_trochlea_is_convex_with_anatomical_sagittal_radii() -> None:
    # Real trochlear and condylar sagittal radii are about 20-45 mm; the distal trochlea, where
    # the patella sits at 90 deg, must be neither flat nor concave.
    shape = anatomy.BoneShape()
    for z in _facet_lines(shape):
        R = sagittal_curvature_radius(DISTAL_PATH_DEG, z, shape)
        assert np.all((R > 15.0) & (R < 45.0)), (z, DISTAL_PATH_DEG[np.argmax(R)], R.max())
        R = sagittal_curvature_radius(PROXIMAL_PATH_DEG, z, shape)
        assert np.all((R > 15.0) & (R < 60.0)), (z, R.min(), R.max())


def test_condyles_have_no_flat_or_concave_stretch_from_posterior_to_distal() -> None:
    shape = anatomy.BoneShape()
    phi = np.arange(-150.0, -40.0, 0.5)
    for z in (-shape.condyle_z, shape.condyle_z):
        R = sagittal_curvature_radius(phi, z, shape)
        assert np.all((R > 15.0) & (R < 50.0)), (z, R.min(), R.max())


@pytest.mark.parametrize("seed", [11, 2019])
def test_sampled_trochleae_stay_convex(seed: int) -> None:
    # Subject variation (facet heights, widths, sulcus depth, groove offset and slope) must not
    # flatten the distal trochlea: 99 % of facet lines below 50 mm, none flat (> 80 mm).
    rng = np.random.default_rng(seed)
    worst = []
    for _ in range(100):
        shape = anatomy.sample_shape(rng)
        for z in _facet_lines(shape):
            R = sagittal_curvature_radius(DISTAL_PATH_DEG, z, shape)
            assert np.all(R > 12.0), (shape, z, R.min())
            worst.append(R.max())
    worst = np.asarray(worst)
    assert np.percentile(worst, 99) < 50.0, np.percentile(worst, 99)
    assert worst.max() < 80.0, worst.max()
