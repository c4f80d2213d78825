"""Plausibility rules and the ML-constrained refit of ill-determined facet cylinders."""

from __future__ import annotations

import warnings

import numpy as np
import pytest

from kneepipe.geometry.fits import CylinderFit, FitWarning
from kneepipe.trochlea import fit_facet
from kneepipe.trochlea.axes import RADIUS_RANGE_MM, fit_policy, plausibility, sagittal_points

ML = np.array([0.0, 0.0, 1.0])


def _strip(arc_deg, width_mm, radius, noise, n=400, seed=0, phi0=-180.0):
    """Points of a cylinder about the z (ML) axis through (0, 0): a short sagittal arc."""
    rng = np.random.default_rng(seed)
    phi = np.radians(phi0 + rng.uniform(-arc_deg / 2, arc_deg / 2, n))
    z = rng.uniform(-width_mm / 2, width_mm / 2, n) + 20.0
    r = radius + rng.normal(0.0, noise, n)
    pts = np.column_stack([r * np.cos(phi), r * np.sin(phi), z])
    nrm = np.column_stack([np.cos(phi), np.sin(phi), np.zeros(n)])
    return pts, nrm


def _fit(points, normals, **kw):
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", FitWarning)
        f = fit_facet(points, normals, ML, **kw)
    return f, [str(w.message) for w in caught]


def _condyle(arc_deg, width_mm, radius, coronal_radius, noise, n=400, seed=0):
    """A nearly spherical condyle patch: surface of revolution about the z (ML) axis."""
    rng = np.random.default_rng(seed)
    phi = np.radians(-180.0 + rng.uniform(-arc_deg / 2, arc_deg / 2, n))
    z = rng.uniform(-width_mm / 2, width_mm / 2, n)
    r = radius - z**2 / (2 * coronal_radius) + rng.normal(0.0, noise, n)
    pts = np.column_stack([r * np.cos(phi), r * np.sin(phi), z + 20.0])
    nrm = np.column_stack([np.cos(phi), np.sin(phi), z / coronal_radius])
    return pts, nrm / np.linalg.norm(nrm, axis=1)[:, None]


@pytest.mark.parametrize("seed", [0, 2])
def test_ill_determined_patch_falls_back_and_recovers_the_centre(seed):
    # 40 deg of a 20 mm condyle whose coronal radius is also 20 mm, 0.2 mm noise: the free
    # cylinder axis swings to AP (~87 deg from ML); the ML-constrained circle is well posed
    pts, nrm = _condyle(40.0, 16.0, 20.0, 20.0, 0.2, seed=seed)
    free, _ = _fit(pts, nrm, fallback=False)
    assert plausibility(free.cylinder, free.angle_to_ml_deg)  # the free fit IS implausible
    f, msgs = _fit(pts, nrm)
    assert f.fit == "ml_constrained" and "from ML" in f.fit_reason
    assert any("refitted with the axis fixed to ML" in m for m in msgs)
    np.testing.assert_allclose(f.cylinder.direction, ML, atol=1e-12)
    # facet centre: near the true axis (x = y = 0), at the patch centroid's ML coordinate
    # (the coronal curvature smears the projected profile: a ~1-2 mm bias remains)
    assert np.hypot(*f.centre[:2]) < 2.5
    assert f.centre[2] == pytest.approx(pts[:, 2].mean(), abs=1e-9)
    assert abs(f.cylinder.radius - 20.0) < 2.0
    d = f.to_dict()
    assert d["fit"] == "ml_constrained" and "free_fit" in d and d["axis_sd_deg"] == 0.0


def test_well_determined_patch_keeps_the_free_fit():
    pts, nrm = _strip(120.0, 20.0, 22.0, 0.05, seed=1)
    f, _ = _fit(pts, nrm)
    assert f.fit == "free" and f.fit_reason == ""
    assert abs(f.cylinder.radius - 22.0) < 0.1
    assert f.to_dict()["fit"] == "free"


def _cyl(radius, sd):
    return CylinderFit(np.zeros(3), ML, radius, 0.1, 100, sd, 0.1, True, 5)


def test_plausibility_rules():
    lo, hi = RADIUS_RANGE_MM
    assert plausibility(_cyl(20.0, 1.0), 10.0) == []
    assert "radius" in plausibility(_cyl(hi + 1.0, 1.0), 0.0)[0]
    assert "radius" in plausibility(_cyl(lo - 1.0, 1.0), 0.0)[0]
    assert "from ML" in plausibility(_cyl(20.0, 1.0), 60.0)[0]
    assert "SD" in plausibility(_cyl(20.0, 25.0), 0.0)[0]
    assert len(plausibility(_cyl(120.0, 25.0), 80.0)) == 3
    assert plausibility(_cyl(20.0, 1.0), 10.0, convex_share=0.9) == []
    assert "concave" in plausibility(_cyl(20.0, 1.0), 10.0, convex_share=0.1)[0]


def test_fallback_can_be_disabled():
    pts, nrm = _condyle(40.0, 16.0, 20.0, 20.0, 0.2)
    f, _ = _fit(pts, nrm, fallback=False)
    assert f.fit == "free"


def _condyle_with_rim(n=3000, seed=0):
    """A condyle whose crown is a barrel (radius quadratic in ML) and whose notch-side rim
    falls away faster (radius cubic beyond z = 6 mm): surface of revolution about the z axis."""
    rng = np.random.default_rng(seed)
    phi = np.radians(-180.0 + rng.uniform(-25.0, 25.0, n))
    z = rng.uniform(-8.0, 12.0, n)
    rim = np.clip(z - 6.0, 0.0, None)
    r = 28.0 - z**2 / (2 * 25.0) - rim**3 / 12.0
    dr = -z / 25.0 - rim**2 / 4.0
    pts = np.column_stack([r * np.cos(phi), r * np.sin(phi), z])
    nrm = np.column_stack([np.cos(phi), np.sin(phi), -dr])
    return pts, nrm / np.linalg.norm(nrm, axis=1)[:, None], z


def test_condylar_rim_trim_recovers_the_crown_profile():
    # the crown's normals tilt up to atan(8 / 25) = 18 deg from the sagittal plane, the rim's
    # beyond 30 deg: trimmed, the degree-2 profile is exact and the axis (x = y = 0) recovered
    pts, nrm, z = _condyle_with_rim()
    trimmed = sagittal_points(pts, nrm, ML, 30.0, 30)
    assert len(trimmed) < len(pts) and trimmed[:, 2].max() > 6.0  # the rim starts, not cut at 6
    tilt = np.degrees(np.arcsin(np.abs(nrm[:, 2])))
    assert np.all(tilt[z < 6.0] < 30.0)  # the whole crown is kept
    kw = {"ml_constrained": True, "robust": False}
    full, _ = _fit(pts, nrm, **kw)
    rim_off, _ = _fit(pts, nrm, constrained_max_normal_tilt_deg=30.0, **kw)
    off_axis = lambda f: float(np.hypot(*f.cylinder.point[:2]))  # noqa: E731
    assert off_axis(full) > 0.5  # the rim biases the untrimmed profile
    assert off_axis(rim_off) < 0.15
    # the facet centre stays on the axis at the whole patch's centroid
    assert rim_off.centre[2] == pytest.approx(pts[:, 2].mean(), abs=1e-9)
    # a trim that would keep too little is not applied
    assert len(sagittal_points(pts, nrm, ML, 0.5, 30)) == len(pts)
    assert len(sagittal_points(pts, nrm, ML, None, 30)) == len(pts)


def test_condylar_policy_trims_and_trochlear_does_not():
    assert fit_policy("tf_flexion_lateral")["constrained_max_normal_tilt_deg"] == 30.0
    assert fit_policy("efc_medial")["constrained_max_normal_tilt_deg"] is None
    assert fit_policy("ffc_lateral")["constrained_max_normal_tilt_deg"] is None


def test_flexion_facets_and_condyles_are_ml_constrained_the_rest_free():
    constrained = {
        axis: fit_policy(f"{axis}_medial")["ml_constrained"]
        for axis in ("hinge", "efc", "ffc", "tf_extension", "tf_flexion")
    }
    assert constrained == {
        "hinge": False,
        "efc": False,
        "ffc": True,
        "tf_extension": True,
        "tf_flexion": True,
    }


@pytest.mark.parametrize(
    ("rule", "constrained", "bounded"),
    [
        ("free", {"ffc"}, set()),
        ("free-bounded", {"ffc"}, {"efc", "ffc"}),
        ("efc-constrained", {"efc", "ffc"}, set()),
        ("efc-constrained-bounded", {"efc", "ffc"}, {"efc", "ffc"}),
    ],
)
def test_facet_rules_change_only_the_trochlear_extension_and_flexion_fits(
    rule, constrained, bounded
):
    for axis in ("hinge", "efc", "ffc", "tf_extension", "tf_flexion"):
        policy = fit_policy(f"{axis}_lateral", rule)
        condylar = axis.startswith("tf_")
        assert policy["ml_constrained"] == (condylar or axis in constrained), (rule, axis)
        expected = RADIUS_RANGE_MM[1] if axis in bounded else None
        assert policy["constrained_max_radius_mm"] == expected, (rule, axis)
    assert fit_policy("efc_medial") == fit_policy("efc_medial", "free")  # the default


def test_config_facet_rules_are_the_fit_rules_and_a_typo_is_named():
    from kneepipe.config import FACET_RULES as CONFIG_RULES
    from kneepipe.config import config_from_dict
    from kneepipe.errors import ConfigError
    from kneepipe.trochlea.axes import DEFAULT_FACET_RULE, FACET_RULES

    assert set(CONFIG_RULES) == set(FACET_RULES)
    base = {"study": "t", "subjects": {"root": "s"}, "output": "o"}
    assert config_from_dict(base, check_files=False).trochlea.facet_rule == DEFAULT_FACET_RULE
    with pytest.raises(ConfigError, match=r"trochlea\.facet_rule.*did you mean 'efc-constrained'"):
        config_from_dict({**base, "trochlea": {"facet_rule": "efc-constraind"}}, check_files=False)
    with pytest.raises(ValueError, match="unknown facet rule"):
        fit_policy("efc_medial", "sphere")


def _profile_patch(curvature_change, n=1500, seed=3):
    """A sagittal strip about the z (ML) axis whose radius is 35 mm at the crown and changes
    by ``curvature_change`` mm per rad^2 away from it (0: a cylinder); exact normals, and the
    arc distance from the crown (mm) as the excess gap of each point."""
    rng = np.random.default_rng(seed)
    th = rng.uniform(-0.35, 0.35, n)
    z = rng.uniform(-8.0, 8.0, n) + 20.0
    r = 35.0 + curvature_change * th**2
    dr = 2.0 * curvature_change * th
    pts = np.column_stack([-r * np.cos(th), -r * np.sin(th), z])
    c, s = np.cos(th), np.sin(th)
    tangent = np.column_stack([-dr * c + r * s, -dr * s - r * c])  # d(x, y) / d(theta)
    nrm = np.column_stack([tangent[:, 1], -tangent[:, 0], np.zeros(n)])
    nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
    nrm *= np.sign(np.einsum("ij,ij->i", nrm[:, :2], pts[:, :2]))[:, None]  # outward
    return pts, nrm, 35.0 * np.abs(th)


def test_centre_sensitivity_is_zero_on_a_cylinder_and_measures_a_varying_profile():
    from kneepipe.trochlea.axes import centre_margin_sensitivity

    opts = dict(robust=True, **fit_policy("efc_medial"))
    pts, nrm, excess = _profile_patch(0.0)
    full = fit_facet(pts, nrm, ML, **opts)
    # on a cylinder only the centroid's shift along the axis (random sampling) moves the centre
    assert centre_margin_sensitivity(pts, nrm, excess, ML, full, **opts) < 0.05
    # the radius grows away from the crown: a narrower patch fits a smaller radius, and the
    # centre (on the axis, nearest the centroid) moves towards the surface with it. (So fast
    # that the strip bends outwards at the crown: its best cylinder is concave, which the
    # fallback would reject; the free fit is what is measured here.)
    opts["fallback"] = False
    pts, nrm, excess = _profile_patch(60.0)
    full = fit_facet(pts, nrm, ML, **opts)
    got = centre_margin_sensitivity(pts, nrm, excess, ML, full, step_mm=1.0, **opts)
    keep = excess <= excess.max() - 1.0
    shrunk = fit_facet(pts[keep], nrm[keep], ML, **opts)
    assert shrunk.cylinder.radius < full.cylinder.radius - 0.5
    assert got == pytest.approx(np.linalg.norm(shrunk.centre - full.centre), rel=1e-9)
    assert got > 0.5
    # nothing left to fit: not measured
    assert centre_margin_sensitivity(pts, nrm, excess, ML, full, step_mm=20.0, **opts) is None


def test_a_concave_free_cylinder_falls_back_and_a_convex_one_does_not():
    from kneepipe.trochlea.axes import convex_fraction

    # a trochlear-like strip (35 mm radius about an axis 25 deg from ML), seen from outside
    # (outward normals away from the axis: convex) and from inside (normals towards it)
    rng = np.random.default_rng(5)
    a = np.array([np.sin(np.radians(25.0)), 0.0, np.cos(np.radians(25.0))])
    e1 = np.cross(a, [0.0, 1.0, 0.0])
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(a, e1)
    phi = np.radians(rng.uniform(-25.0, 25.0, 800))
    t = rng.uniform(-8.0, 8.0, 800)
    radial = np.outer(np.cos(phi), e1) + np.outer(np.sin(phi), e2)
    pts = 35.0 * radial + np.outer(t, a) + 0.05 * rng.standard_normal((800, 3))
    convex, _ = _fit(pts, radial, **fit_policy("efc"))
    assert convex.fit == "free" and convex_fraction(convex.cylinder, pts, radial) == 1.0
    concave, msgs = _fit(pts, -radial, **fit_policy("efc"))
    free = concave.free
    assert free is not None and convex_fraction(free, pts, -radial) == 0.0
    assert concave.fit == "ml_constrained" and "concave" in concave.fit_reason
    assert any("concave" in m for m in msgs)
    # without the fallback the concave cylinder is kept: the rule is what rejects it
    assert _fit(pts, -radial, fallback=False)[0].fit == "free"


@pytest.mark.parametrize("surface", ["ffc_medial", "tf_flexion_lateral"])
def test_constrained_fit_without_free_diagnostics_is_the_same_fit(surface):
    # free_diagnostics=False (centre_margin_sensitivity) skips the free multi-start's other
    # starts: the constrained cylinder and the centre are bit-identical, only ``free`` is gone
    pts, nrm = _condyle(40.0, 16.0, 20.0, 20.0, 0.2, seed=1)
    opts = dict(robust=True, **fit_policy(surface))
    full, _ = _fit(pts, nrm, **opts)
    lean, _ = _fit(pts, nrm, free_diagnostics=False, **opts)
    assert full.fit == lean.fit == "ml_constrained"
    assert lean.free is None and full.free is not None
    assert np.array_equal(lean.centre, full.centre)
    assert lean.cylinder.to_dict() == full.cylinder.to_dict()
    # errors of the patch are raised as by the full multi-start
    with pytest.raises(ValueError, match="too few points"):
        fit_facet(pts[:10], nrm[:10], ML, free_diagnostics=False, **opts)


def test_constrained_fit_without_free_diagnostics_falls_back_to_the_full_free_fit():
    # a constrained refit that fails (a profile straight along ML): the free fit is the result,
    # the best of ALL starts, as with the diagnostics
    pts, nrm = _strip(60.0, 14.0, 20.0, 0.05)
    opts = dict(robust=False, **fit_policy("ffc_medial"))
    with pytest.MonkeyPatch.context() as mp:
        from kneepipe.trochlea import axes

        def failing(*a, **k):
            raise ValueError("constrained refit failed (test)")

        mp.setattr(axes, "_constrained", failing)
        full, _ = _fit(pts, nrm, **opts)
        lean, _ = _fit(pts, nrm, free_diagnostics=False, **opts)
    assert full.fit == lean.fit == "free" and "constrained refit failed" in lean.fit_reason
    assert lean.to_dict() == full.to_dict() and np.array_equal(lean.centre, full.centre)
