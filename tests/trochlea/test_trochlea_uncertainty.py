"""kneepipe.trochlea.uncertainty: sigma points, their covariance, axis errors, correlated fits."""

from __future__ import annotations

import warnings

import numpy as np
import pytest

from kneepipe.geometry.transforms import rotation_angle_rad
from kneepipe.trochlea import uncertainty as unc
from kneepipe.trochlea.axes import fit_facet, fit_policy

ML = np.array([1.0, 0.0, 0.0])


def _patch(n: int, rng, *, arc_deg=70.0, radius=22.0, half_len=8.0, centre=(2.0, -5.0, 30.0)):
    """Points and outward normals of an ML-parallel cylinder patch (axis along x through
    ``centre``), mm."""
    th = np.radians(rng.uniform(-arc_deg / 2, arc_deg / 2, n)) - np.pi / 2
    x = rng.uniform(-half_len, half_len, n)
    nrm = np.column_stack([np.zeros(n), np.cos(th), np.sin(th)])
    return np.asarray(centre) + np.column_stack([x, np.zeros(n), np.zeros(n)]) + radius * nrm, nrm


def test_sigma_point_poses_rotate_about_the_centre_and_translate_by_one_sd():
    T = np.eye(4)
    T[:3, 3] = [5.0, -2.0, 40.0]
    c_bone = np.array([1.0, 2.0, 3.0])
    S = unc.sigma_point_poses(T, c_bone, 2.0, 0.3)
    assert S.shape == (12, 4, 4)
    c = T[:3, :3] @ c_bone + T[:3, 3]
    for k in range(6):  # rotations: angle 2 deg, the centre stays
        np.testing.assert_allclose(np.degrees(rotation_angle_rad(S[k, :3, :3])), 2.0, atol=1e-9)
        np.testing.assert_allclose(S[k, :3, :3] @ c_bone + S[k, :3, 3], c, atol=1e-9)
    for k in range(6, 12):  # translations: +/- 0.3 mm along x, y, z
        np.testing.assert_allclose(S[k, :3, :3], T[:3, :3])
        step = np.zeros(3)
        step[(k - 6) // 2] = 0.3 if k % 2 == 0 else -0.3
        np.testing.assert_allclose(S[k, :3, 3] - T[:3, 3], step, atol=1e-12)
    with pytest.raises(ValueError, match="rotation_sd_deg"):
        unc.sigma_point_poses(T, c_bone, -1.0, 0.3)


def test_covariance_from_sigma_points_is_exact_for_a_linear_map():
    rng = np.random.default_rng(1)
    A = rng.normal(size=(6, 4))
    x = np.repeat(np.eye(4), 2, axis=0) * np.tile([1.0, -1.0], 4)[:, None]  # +/- unit steps
    values = x @ A.T + 3.0
    np.testing.assert_allclose(unc.covariance_from_sigma_points(values), A @ A.T, atol=1e-12)
    np.testing.assert_allclose(
        unc.covariance_from_sigma_points(values, pairs=2), A[:, :2] @ A[:, :2].T, atol=1e-12
    )


def test_sigma_points_through_a_refit_recover_the_analytic_centre_spread():
    """A rigid motion of a patch about its centroid g moves the facet centre c by
    omega x (c - g) + t: Cov = s_r^2 (|c-g|^2 I - (c-g)(c-g)^T) + s_t^2 I."""
    rng = np.random.default_rng(2)
    pts, nrm = _patch(800, rng)
    g = pts.mean(axis=0)
    s_r, s_t = 1.5, 0.2
    opts = dict(robust=False, min_points=30, **fit_policy("efc_medial"))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        c0 = fit_facet(pts, nrm, ML, **opts).centre
        # the patch as a bone (its own frame = the femur frame at the identity pose)
        centres = []
        for T in unc.sigma_point_poses(np.eye(4), g, s_r, s_t):
            p = pts @ T[:3, :3].T + T[:3, 3]
            centres.append(fit_facet(p, nrm @ T[:3, :3].T, ML, **opts).centre)
    C = unc.covariance_from_sigma_points(np.array(centres))
    r = c0 - g
    expect = np.radians(s_r) ** 2 * (r @ r * np.eye(3) - np.outer(r, r)) + s_t**2 * np.eye(3)
    np.testing.assert_allclose(C, expect, atol=2e-3 * np.trace(expect))


def test_axis_error_sd_of_independent_isotropic_centres():
    s, L = 0.3, 40.0
    sd = unc.axis_error_sd([0.0, 0.0, 0.0], [L, 0.0, 0.0], s**2 * np.eye(6))
    assert sd.direction_deg == pytest.approx(np.degrees(2 * s / L))  # 2 dof of 2 s^2 each
    assert sd.centre_mm == pytest.approx(np.sqrt(3) * s)
    assert sd.line_mm == pytest.approx(np.sqrt(2) * s)
    # fully correlated centres (a translation of the whole axis) leave the direction alone
    C = s**2 * np.block([[np.eye(3), np.eye(3)], [np.eye(3), np.eye(3)]])
    assert unc.axis_error_sd([0, 0, 0], [L, 0, 0], C).direction_deg == pytest.approx(0, abs=1e-9)
    # P(miss): a 2-D angle of RMS 2 deg exceeds 2 deg with exp(-1); a 3-D centre error of
    # RMS sqrt(3) * 0.5 mm (0.5 per axis) exceeds 1 mm with chi2_3.sf(4) = 0.2615
    p = unc.miss_probability(unc.AxisErrorSD(2.0, 0.0, 0.0))
    assert p == pytest.approx(np.exp(-1.0))
    p = unc.miss_probability(unc.AxisErrorSD(0.0, np.sqrt(3) * 0.5, 0.0))
    assert p == pytest.approx(0.26146, abs=1e-4)
    assert unc.axis_warning("efc", sd, p_warn=0.2) is None
    assert "efc" in unc.axis_warning("efc", unc.AxisErrorSD(2.0, 0.2, 0.1), p_warn=0.2)


def test_axis_error_from_sources_adds_the_scaled_covariances():
    rng = np.random.default_rng(4)
    sigma = rng.normal(scale=0.2, size=(6, 6))
    fit = (0.01 * np.eye(3), 0.04 * np.eye(3))
    m, lat = np.zeros(3), np.array([40.0, 1.0, 0.0])
    got = unc.axis_error_from_sources(
        m, lat, sigma_centres=sigma, fit_covariances=fit, k_registration=1.5, k_fit=0.5
    )
    C = 2.25 * unc.covariance_from_sigma_points(sigma)
    C[:3, :3] += 0.25 * fit[0]
    C[3:, 3:] += 0.25 * fit[1]
    assert got == unc.axis_error_sd(m, lat, C)
    assert unc.axis_error_from_sources(m, lat) == unc.AxisErrorSD(0.0, 0.0, 0.0)


def _correlated_noise(pts, ell, sd, rng, k=400):
    """Stationary Gaussian field with covariance sd^2 exp(-d^2 / (2 ell^2)) (random Fourier
    features: frequencies from the kernel's spectrum)."""
    w = rng.normal(scale=1.0 / ell, size=(k, 3))
    phase = rng.uniform(0, 2 * np.pi, k)
    return sd * np.sqrt(2.0 / k) * np.cos(pts @ w.T + phase).sum(axis=1)


@pytest.mark.parametrize("ell", [0.0, 2.5])
def test_correlated_fit_covariance_matches_monte_carlo(ell):
    """White residuals: f ~ 0 and the correlated covariance is the fit's own; residuals
    correlated over 2.5 mm: the independent SD is 8 times too small, the correlated one
    within a factor 2 of the Monte-Carlo spread, on the small side (the length is estimated
    about 25 % short, 1.9-2 mm: the fit absorbs the field's long wavelengths; the SD is then
    1.4-1.7 times small, which bench_axis_uncertainty's calibrated factor absorbs)."""
    rng = np.random.default_rng(3)
    pts0, nrm = _patch(900, rng)
    opts = dict(robust=True, min_points=30, **fit_policy("ffc_medial"))
    centres, predicted, independent, lengths = [], [], [], []
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        for _ in range(30):
            e = 0.05 * rng.standard_normal(len(pts0))
            if ell:
                e = _correlated_noise(pts0, ell, 0.1, rng)
            pts = pts0 + e[:, None] * nrm
            fit = fit_facet(pts, nrm, ML, **{**opts, "free_diagnostics": False})
            cov = unc.facet_centre_covariance(pts, nrm, ML, fit, robust=True)
            centres.append(fit.centre)
            predicted.append(np.trace(cov.correlated))
            independent.append(np.trace(cov.independent))
            lengths.append((cov.fraction, cov.length_mm))
    centres = np.array(centres)
    realised = np.trace(np.cov(centres.T))
    ratio = np.sqrt(realised / np.mean(predicted))
    assert 0.7 < ratio < (2.0 if ell else 1.3), ratio
    f, length = np.median(np.array(lengths), axis=0)
    if ell:
        assert f > 0.8 and 1.5 < length < 3.0, (f, length)
        assert np.mean(predicted) > 4 * np.mean(independent)
        assert realised > 16 * np.mean(independent)  # the fit's own SD: 4x too small or worse
    else:
        assert f < 0.2
        assert np.mean(predicted) == pytest.approx(np.mean(independent), rel=0.3)
