"""Sphere and cylinder fits: exact recovery, robustness, uncertainty and clear errors."""

from __future__ import annotations

import warnings

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from kneepipe.geometry.fits import (
    CylinderFit,
    FitWarning,
    axis_from_normals,
    cylinder_from_points,
    cylinder_residuals,
    facet_centre,
    sphere_from_points,
)

AXIS = Rotation.from_rotvec([0.3, -0.5, 0.2]).as_matrix()
X0 = np.array([10.0, -5.0, 3.0])


def cylinder_patch(arc_deg, *, n=600, radius=22.0, length=15.0, noise=0.0, seed=0):
    """Random points on a cylinder patch of ``arc_deg`` about a tilted axis; true normals."""
    rng = np.random.default_rng(seed)
    half = np.radians(arc_deg) / 2
    th = rng.uniform(-half, half, n)
    z = rng.uniform(-length / 2, length / 2, n)
    local = np.column_stack([radius * np.cos(th), radius * np.sin(th), z])
    normals = np.column_stack([np.cos(th), np.sin(th), np.zeros(n)]) @ AXIS.T
    pts = local @ AXIS.T + X0 + noise * rng.standard_normal((n, 3))
    return pts, normals


def angle_rad(a, b):
    return np.arctan2(np.linalg.norm(np.cross(a, b)), abs(a @ b))


def axis_offset(fit: CylinderFit):
    """Distance of the true axis point from the fitted axis line (mm)."""
    return np.linalg.norm(np.cross(X0 - fit.point, fit.direction))


@pytest.mark.parametrize("arc_deg", [30, 60, 90, 120])
@pytest.mark.parametrize("robust", [False, True])
@pytest.mark.parametrize("init", ["normals", "estimated_normals", "direction"])
def test_cylinder_exact_recovery(arc_deg, robust, init):
    pts, nrm = cylinder_patch(arc_deg)
    kwargs = {
        "normals": {"normals": nrm},
        "estimated_normals": {},
        "direction": {"initial_direction": AXIS[:, 2] + [0.1, -0.05, 0.0]},
    }[init]
    fit = cylinder_from_points(pts, robust=robust, **kwargs)
    assert fit.converged
    assert angle_rad(fit.direction, AXIS[:, 2]) < 1e-6
    assert abs(fit.radius - 22.0) < 1e-6
    assert axis_offset(fit) < 1e-6
    assert fit.rms_mm < 1e-6
    assert fit.n_points == 600
    assert np.isclose(np.linalg.norm(fit.direction), 1.0)
    np.testing.assert_allclose(cylinder_residuals(fit, pts), 0.0, atol=1e-6)


def test_direction_sign_follows_initial_direction():
    pts, _ = cylinder_patch(60)
    fit = cylinder_from_points(pts, initial_direction=-AXIS[:, 2])
    assert fit.direction @ AXIS[:, 2] < 0


def test_axis_point_lies_in_centroid_plane_and_facet_centre():
    pts, nrm = cylinder_patch(60)
    fit = cylinder_from_points(pts, nrm)
    c = pts.mean(axis=0)
    assert abs((c - fit.point) @ fit.direction) < 1e-9
    centre = facet_centre(fit, pts)
    # The facet centre is on the axis, nearest the centroid: centroid - centre is normal to it.
    assert abs((c - centre) @ fit.direction) < 1e-9
    assert np.linalg.norm(np.cross(centre - X0, AXIS[:, 2])) < 1e-6
    # a sub-patch centroid projects to a different point of the same axis
    sub = pts[pts @ AXIS[:, 2] > (X0 @ AXIS[:, 2])]
    c2 = facet_centre(fit, sub)
    assert np.linalg.norm(np.cross(c2 - X0, AXIS[:, 2])) < 1e-6
    assert np.isclose((c2 - X0) @ AXIS[:, 2], (sub.mean(0) - X0) @ AXIS[:, 2])


def test_outlier_robustness():
    rng = np.random.default_rng(5)
    pts, nrm = cylinder_patch(60, n=1000, noise=0.05, seed=3)
    bad = rng.choice(len(pts), 100, replace=False)  # 10 % gross outliers
    pts[bad] += rng.uniform(-8.0, 8.0, (100, 3))
    plain = cylinder_from_points(pts, nrm, robust=False)
    robust = cylinder_from_points(pts, nrm, robust=True)
    assert np.degrees(angle_rad(robust.direction, AXIS[:, 2])) < 0.5
    assert abs(robust.radius - 22.0) < 0.1
    assert axis_offset(robust) < 0.2
    # least squares is visibly pulled by the outliers
    assert np.degrees(angle_rad(plain.direction, AXIS[:, 2])) > 2.0


def test_noisy_fit_is_accurate_and_sd_is_calibrated():
    errors, sds = [], []
    for seed in range(20):
        pts, nrm = cylinder_patch(45, n=400, noise=0.1, seed=seed)
        fit = cylinder_from_points(pts, nrm)
        errors.append(np.degrees(angle_rad(fit.direction, AXIS[:, 2])))
        sds.append(fit.axis_sd_deg)
    # axis_sd_deg is the RMS angular error under the linearisation: compare with the spread.
    rms_err = np.sqrt(np.mean(np.square(errors)))
    assert 0.6 < rms_err / np.mean(sds) < 1.6


def test_axis_uncertainty_grows_as_arc_shrinks():
    sds = []
    for arc in (120, 60, 30, 15):
        pts, nrm = cylinder_patch(arc, noise=0.1, seed=1)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", FitWarning)
            fit = cylinder_from_points(pts, nrm)
        sds.append((fit.axis_sd_deg, fit.radius_sd_mm))
    axis_sd, radius_sd = np.array(sds).T
    assert np.all(np.diff(axis_sd) > 0)
    assert np.all(np.diff(radius_sd) > 0)


def test_shallow_patch_warns_and_reports():
    pts, nrm = cylinder_patch(8, noise=0.1, seed=2, length=6.0)
    with pytest.warns(FitWarning, match="axis poorly determined"):
        fit = cylinder_from_points(pts, nrm, axis_sd_warn_deg=2.0)
    assert fit.axis_sd_deg > 2.0
    assert any("poorly determined" in w for w in fit.warnings)
    # warn=False records without emitting
    with warnings.catch_warnings():
        warnings.simplefilter("error", FitWarning)
        quiet = cylinder_from_points(pts, nrm, axis_sd_warn_deg=2.0, warn=False)
    assert quiet.warnings


def test_too_few_points():
    pts, nrm = cylinder_patch(60, n=5)
    with pytest.raises(ValueError, match="too few points"):
        cylinder_from_points(pts, nrm)
    pts, nrm = cylinder_patch(60, n=20)
    with pytest.raises(ValueError, match=r"too few points.*got 20, need at least 30"):
        cylinder_from_points(pts, nrm, min_points=30)


def test_planar_patch_exact():
    rng = np.random.default_rng(0)
    uv = rng.uniform(-10, 10, (200, 2))
    pts = np.column_stack([uv, np.full(200, 3.0)]) @ AXIS.T
    with pytest.raises(ValueError, match="planar"):
        cylinder_from_points(pts)
    with pytest.raises(ValueError, match="planar"):
        cylinder_from_points(pts, np.tile(AXIS[:, 2], (200, 1)), initial_direction=[1, 0, 0])


def test_planar_patch_noisy():
    rng = np.random.default_rng(1)
    uv = rng.uniform(-10, 10, (400, 2))
    pts = np.column_stack([uv, 1e-3 * rng.standard_normal(400)])
    normals = np.tile([0.0, 0.0, 1.0], (400, 1)) + 1e-3 * rng.standard_normal((400, 3))
    with pytest.raises(ValueError, match="planar"):
        cylinder_from_points(pts, normals)


def test_bad_input_shapes():
    with pytest.raises(ValueError, match=r"shape \(n, 3\)"):
        cylinder_from_points(np.zeros((10, 2)))
    with pytest.raises(ValueError, match="NaN"):
        cylinder_from_points(np.full((10, 3), np.nan))
    pts, _ = cylinder_patch(60, n=50)
    with pytest.raises(ValueError, match="normals must have the shape"):
        cylinder_from_points(pts, np.zeros((3, 3)))
    with pytest.raises(ValueError, match="initial_direction"):
        cylinder_from_points(pts, initial_direction=[0, 0, 0])


def test_axis_from_normals_parallel_raises():
    with pytest.raises(ValueError, match="parallel"):
        axis_from_normals(np.tile([0.0, 1.0, 0.0], (10, 1)))


def test_to_dict_has_contract_keys():
    pts, nrm = cylinder_patch(60)
    d = cylinder_from_points(pts, nrm).to_dict()
    for key in ("point", "direction", "radius", "rms_mm", "n_points", "axis_sd_deg"):
        assert key in d
    assert isinstance(d["point"], list) and len(d["direction"]) == 3


@pytest.mark.parametrize("cap_deg", [40, 90, 180])
def test_sphere_exact_and_refined(cap_deg):
    rng = np.random.default_rng(2)
    d = rng.standard_normal((3000, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    d = d[d[:, 2] > np.cos(np.radians(cap_deg / 2))][:300]
    c = np.array([1.0, 2.0, 3.0])
    fit = sphere_from_points(c + 15.0 * d)
    np.testing.assert_allclose(fit.centre, c, atol=1e-6)
    assert abs(fit.radius - 15.0) < 1e-6
    assert fit.converged and fit.rms_mm < 1e-6
    # noisy small cap: the geometric refinement beats the (biased) algebraic estimate
    noisy = c + 15.0 * d + 0.2 * rng.standard_normal(d.shape)
    alg = sphere_from_points(noisy, refine=False)
    geo = sphere_from_points(noisy)
    res = lambda f: np.linalg.norm(noisy - f.centre, axis=1) - f.radius  # noqa: E731
    assert np.sum(res(geo) ** 2) <= np.sum(res(alg) ** 2) + 1e-12


def test_sphere_errors():
    with pytest.raises(ValueError, match="too few points"):
        sphere_from_points(np.eye(3))
    rng = np.random.default_rng(0)
    flat = np.column_stack([rng.uniform(size=(50, 2)), np.zeros(50)])
    with pytest.raises(ValueError, match=r"planar|coplanar"):
        sphere_from_points(flat)


@pytest.mark.parametrize("arc_deg", [20.0, 60.0])
def test_cylinder_with_axis_exact_and_robust(arc_deg):
    from kneepipe.geometry.fits import cylinder_with_axis

    rng = np.random.default_rng(4)
    a = np.array([0.2, -0.1, 1.0]) / np.linalg.norm([0.2, -0.1, 1.0])
    e1 = np.cross(a, [1.0, 0, 0])
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(a, e1)
    x0 = np.array([5.0, -3.0, 2.0])
    t = np.radians(rng.uniform(0, arc_deg, 300))
    s = rng.uniform(-10, 10, 300)
    pts = x0 + 18.0 * (np.cos(t)[:, None] * e1 + np.sin(t)[:, None] * e2) + s[:, None] * a
    fit = cylinder_with_axis(pts, a)
    assert fit.radius == pytest.approx(18.0, abs=1e-8)
    centre = facet_centre(fit, pts)
    expected = x0 + ((pts.mean(0) - x0) @ a) * a
    np.testing.assert_allclose(centre, expected, atol=1e-7)
    np.testing.assert_allclose(fit.point, centre, atol=1e-9)
    assert fit.axis_sd_deg == 0.0 and fit.point_sd_mm < 1e-6
    assert "point_sd_mm" in fit.to_dict()
    if arc_deg < 60.0:
        return  # a 20 deg arc (sagitta 0.3 mm) cannot tell 3 mm outliers from curvature
    # 10 % gross radial outliers (3 mm outward): the Huber fit stays close
    bad = pts.copy()
    q = bad[::10] - x0
    radial = q - (q @ a)[:, None] * a
    bad[::10] += 3.0 * radial / np.linalg.norm(radial, axis=1)[:, None]
    rob = cylinder_with_axis(bad, a, robust=True)
    assert abs(rob.radius - 18.0) < 0.5


def test_cylinder_with_axis_straight_profile_raises():
    from kneepipe.geometry.fits import cylinder_with_axis

    rng = np.random.default_rng(0)
    pts = np.column_stack([rng.uniform(-10, 10, 100), rng.uniform(-10, 10, 100), np.zeros(100)])
    pts[:, 2] += 1e-9 * pts[:, 0] ** 2  # a (numerically) flat sheet containing the axis
    with pytest.raises(ValueError, match=r"straight profile|planar|line"):
        cylinder_with_axis(pts, [1.0, 0, 0])


def _arc_points(radius: float, arc_deg: float, n: int = 400, seed: int = 5):
    """Points of a cylinder about the z axis through (5, -3, *): arc from -arc/2 to arc/2 about
    +y, 20 mm long (mm)."""
    rng = np.random.default_rng(seed)
    t = np.radians(rng.uniform(-arc_deg / 2, arc_deg / 2, n))
    z = rng.uniform(-10, 10, n)
    return np.column_stack([5.0 + radius * np.sin(t), -3.0 + radius * np.cos(t), z])


def test_circle_fixed_radius_recovers_the_centre_exactly():
    from kneepipe.geometry.fits import circle_from_points_2d

    uv = _arc_points(30.0, 40.0)[:, :2]
    centre, radius, cov, _, converged = circle_from_points_2d(uv, fixed_radius=30.0)
    assert converged and radius == pytest.approx(30.0, abs=1e-12)
    np.testing.assert_allclose(centre, [5.0, -3.0], atol=1e-8)
    assert cov[2, 2] == 0.0  # the radius is not estimated


def test_cylinder_with_axis_radius_bound():
    from kneepipe.geometry.fits import cylinder_with_axis

    # a bound above the true radius changes nothing
    pts = _arc_points(40.0, 40.0)
    free = cylinder_with_axis(pts, [0, 0, 1.0], radius_degree=2)
    loose = cylinder_with_axis(pts, [0, 0, 1.0], radius_degree=2, max_radius_mm=60.0)
    assert loose.radius == pytest.approx(40.0, abs=1e-8) and free.radius == loose.radius
    np.testing.assert_allclose(loose.point, free.point, atol=1e-12)
    assert not loose.warnings
    # a flat patch (radius 150 mm, a 12 deg arc): the radius is held at the bound, the centre
    # lies the bound's distance from the patch along its mean normal, and the fit says so
    pts = _arc_points(150.0, 12.0)
    fit = cylinder_with_axis(pts, [0, 0, 1.0], radius_degree=2, max_radius_mm=60.0)
    assert fit.radius == pytest.approx(60.0, abs=1e-9)
    assert any("held at its bound 60 mm" in w for w in fit.warnings)
    apex = np.array([5.0, 147.0])  # the patch's middle: (5, -3 + 150)
    assert np.linalg.norm(fit.point[:2] - apex) == pytest.approx(60.0, abs=0.5)
    assert abs(fit.point[0] - 5.0) < 0.5  # on the patch's mean normal, not sideways


def _basis_numpy(a):
    """The numpy formulation the LM's float arithmetic replaces (reference)."""
    i = int(np.argmin(np.abs(a)))
    ax, ay, az = a
    e1 = [np.array([0.0, az, -ay]), np.array([-az, 0.0, ax]), np.array([ay, -ax, 0.0])][i]
    e1 /= np.sqrt(e1 @ e1)
    return e1, np.array([ay * e1[2] - az * e1[1], az * e1[0] - ax * e1[2], ax * e1[1] - ay * e1[0]])


def test_lm_step_arithmetic_is_bit_identical_to_numpy():
    # _basis_floats / _apply_step use Python floats for speed; they must round exactly as the
    # numpy version (3-vector BLAS dot products and norms), or the fits would change
    from kneepipe.geometry.fits import _apply_step, _basis, _basis_floats

    rng = np.random.default_rng(11)
    for _ in range(3000):
        a = rng.normal(size=3)
        a /= np.linalg.norm(a)
        if rng.random() < 0.1:
            a[rng.integers(3)] = 0.0  # ties of the smallest component
        e1, e2 = _basis_numpy(a)
        np.testing.assert_array_equal(np.array(_basis_floats(a)), [e1, e2])
        np.testing.assert_array_equal(np.array(_basis(a)), [e1, e2])
        x0, c = rng.normal(0, 20, 3), rng.normal(0, 20, 3)
        step = rng.normal(0, 1, 5) * rng.choice([1e-9, 1e-3, 1.0])
        x_ref = x0 + step[0] * e1 + step[1] * e2
        a_ref = a + step[2] * e1 + step[3] * e2
        a_ref /= np.linalg.norm(a_ref)
        x_ref = x_ref + ((c - x_ref) @ a_ref) * a_ref
        x_new, a_new, r_new = _apply_step(x0, a, 20.0, step, tuple(c), _basis_floats(a))
        np.testing.assert_array_equal(x_new, x_ref)
        np.testing.assert_array_equal(a_new, a_ref)
        assert r_new == 20.0 + float(step[4])


def test_lm_trial_is_bit_identical_to_the_frame_and_jacobian():
    from kneepipe.geometry.fits import _Trial

    rng = np.random.default_rng(12)
    p = rng.normal(0, 15, (777, 3))
    x0, a = rng.normal(0, 5, 3), rng.normal(size=3)
    a /= np.linalg.norm(a)
    e1, e2 = _basis_numpy(a)
    q = p - x0
    x, y, z = q @ e1, q @ e2, q @ a
    rho = np.hypot(x, y)
    J = np.column_stack([-x / rho, -y / rho, -x * z / rho, -y * z / rho, -np.ones(len(x))])
    trial = _Trial(np.ascontiguousarray(p.T), x0, a)
    np.testing.assert_array_equal(trial.rho, rho)
    np.testing.assert_array_equal(trial.jacobian(), J)
