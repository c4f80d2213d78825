"""Correlated outline error model (whitening), arc-ordered views and the registration settings."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest
import yaml

from kneepipe.config import load_config
from kneepipe.errors import ConfigError
from kneepipe.geometry.projection import Projection
from kneepipe.geometry.silhouette import SilhouetteMesh
from kneepipe.registration import (
    RefineOptions,
    ViewData,
    estimate_error_model,
    outline_residuals,
    points_from_polylines,
    refine_correlated,
    refine_pose,
    register_from,
    view_from_polylines,
    whitened,
)
from kneepipe.synth.imaging import NoiseModel, noisy_outline

sys.path.insert(0, str(Path(__file__).resolve().parent))
from synthetic_bones import (
    long_bone_mesh,
    mtre_mm,
    open_outline,
    perturb,
    raster_outline,
    resample_closed,
    rotation_error_deg,
    true_pose,
)

PROJ = {
    "frontal": Projection("frontal", "eos", 987.0, 1300.0),
    "lateral": Projection("lateral", "eos", 918.0, 1300.0),
}


def _two_lines() -> list[np.ndarray]:
    s = np.linspace(0.0, 20.0, 21)
    return [np.stack([s, 0.1 * s], 1), np.stack([s, 30.0 + 0.0 * s], 1)]


def test_view_from_polylines_keeps_arc_order() -> None:
    lines = _two_lines()
    v = view_from_polylines("frontal", PROJ["frontal"], lines, closed=False, spacing_mm=1.0)
    pts, ends = points_from_polylines(lines, closed=False, spacing_mm=1.0)
    np.testing.assert_allclose(v.points_uv_mm, pts)
    np.testing.assert_allclose(v.endpoints_uv_mm, ends)
    assert v.polyline_id is not None and v.closed is False
    assert list(np.unique(v.polyline_id)) == [0, 1]
    # the points of each polyline are consecutive
    assert np.all(np.diff(v.polyline_id) >= 0)


def test_whitener_whitens_the_model_covariance() -> None:
    """W Sigma W^T = I per polyline, polylines independent (block diagonal), ell = 0 -> None."""
    lines = _two_lines()
    v = view_from_polylines("frontal", PROJ["frontal"], lines, closed=False, spacing_mm=1.0)
    ell, f = 4.0, 0.6
    Wop = v.whitener(ell, f)
    assert Wop is v.whitener(ell, f)  # cached
    W = Wop.matrix
    ids = v.polyline_id
    Sigma = np.zeros((len(ids), len(ids)))
    for pid in (0, 1):
        idx = np.flatnonzero(ids == pid)
        P = v.points_uv_mm[idx]
        s = np.r_[0.0, np.cumsum(np.linalg.norm(np.diff(P, axis=0), axis=1))]
        d = np.abs(s[:, None] - s[None, :])
        Sigma[np.ix_(idx, idx)] = f * np.exp(-0.5 * (d / ell) ** 2) + (1 - f) * np.eye(len(idx))
    np.testing.assert_allclose(W @ Sigma @ W.T, np.eye(len(ids)), atol=1e-8)
    assert np.all(W[np.ix_(ids == 0, ids == 1)] == 0.0)
    assert v.whitener(0.0, f) is None and v.whitener(ell, 0.0) is None
    # without arc order the errors are treated as independent
    assert ViewData("frontal", PROJ["frontal"], v.points_uv_mm).whitener(ell, f) is None


def test_whitener_closed_outline_wraps() -> None:
    """On a closed outline the first and last points are neighbours (wrapped arc distance)."""
    t = np.linspace(0.0, 2 * np.pi, 64, endpoint=False)
    ring = np.stack([10 * np.cos(t), 10 * np.sin(t)], 1)
    v = view_from_polylines("lateral", PROJ["lateral"], [ring], closed=True, spacing_mm=1.0)
    assert v.closed
    W = v.whitener(3.0, 0.7).matrix
    Sigma = np.linalg.inv(W.T @ W)
    n = len(v.points_uv_mm)
    # the covariance is circulant: first/last correlation equals that of neighbours
    assert Sigma[0, n - 1] == pytest.approx(Sigma[0, 1], rel=0.05)
    assert Sigma[0, n // 2] < 1e-3


def _raster_views(m, T, cut: str) -> list[ViewData]:
    out = []
    for v, p in PROJ.items():
        ro = resample_closed(raster_outline(m, T, p, px_mm=0.04), 0.5)
        keep = ro[:, 1] < ro[:, 1].max() - 40.0 if cut == "top" else np.ones(len(ro), bool)
        out.append(view_from_polylines(v, p, open_outline(ro, keep), bool(keep.all()), 1.0))
    return out


@pytest.mark.parametrize("ell", [0.0, 5.0])
def test_recovery_with_and_without_error_model(ell: float) -> None:
    """Noise-free (0.04 mm rasterised, open) outlines: pose recovered to 0.01 mm either way."""
    m = long_bone_mesh("femur")
    sm = SilhouetteMesh.from_trimesh(m)
    T = true_pose("femur", 3)
    views = _raster_views(m, T, "top")
    start = perturb(T, np.random.default_rng(4), 5.0, 5.0, sm.centre)
    options = RefineOptions(error_correlation_mm=ell, error_correlated_fraction=0.5)
    res = refine_pose(sm, views, start, options=options)
    assert res.converged
    assert mtre_mm(sm.vertices, T, res.T_world_bone) <= 0.01
    assert rotation_error_deg(T, res.T_world_bone) <= 0.02
    res2 = register_from(sm, views, start, options=options)
    assert mtre_mm(sm.vertices, T, res2.T_world_bone) <= 0.01


def test_refine_rejects_bad_error_model() -> None:
    with pytest.raises(ValueError, match="error_correlated_fraction"):
        RefineOptions(error_correlated_fraction=1.0, error_correlation_mm=5.0)
    with pytest.raises(ValueError, match="error_correlation_mm"):
        RefineOptions(error_correlation_mm=-1.0)
    for bad in ({"max_iterations": 0}, {"tolerance_mm": 0.0}, {"robust_scale_mm": -1.0}):
        with pytest.raises(ValueError, match=next(iter(bad))):
            RefineOptions(**bad)


def test_registration_settings_validated(tmp_path: Path) -> None:
    doc = {
        "study": "t",
        "subjects": {"root": "subjects"},
        "output": "out",
        "registration": {
            "point_spacing_mm": 0,
            "outline_error_correlation_mm": -2.0,
            "outline_error_correlated_fraction": 1.5,
            "robust_scale_mm": -1,
            "n_starts": 0,
        },
    }
    path = tmp_path / "study.yaml"
    path.write_text(yaml.safe_dump(doc))
    with pytest.raises(ConfigError) as info:
        load_config(path, check_files=False)
    text = "\n".join(info.value.problems)
    for key in (
        "point_spacing_mm",
        "outline_error_correlation_mm",
        "outline_error_correlated_fraction",
        "robust_scale_mm",
        "n_starts",
    ):
        assert f"registration.{key}" in text
    assert str(path) in str(info.value)
    ok = dict(doc, registration={"point_spacing_mm": 0.5, "outline_error_correlation_mm": 4.0})
    path.write_text(yaml.safe_dump(ok))
    reg = load_config(path, check_files=False).registration
    assert (reg.point_spacing_mm, reg.outline_error_correlation_mm) == (0.5, 4.0)
    assert reg.outline_error_correlated_fraction == 0.75
    assert reg.estimate_outline_error is True


def _outward_normals(ring: np.ndarray) -> np.ndarray:
    """Outward unit normals of a closed ring (k, 2) (shoelace orientation)."""
    t = np.roll(ring, -1, axis=0) - np.roll(ring, 1, axis=0)
    t /= np.linalg.norm(t, axis=1, keepdims=True)
    ccw = np.sum(ring[:, 0] * np.roll(ring[:, 1], -1) - np.roll(ring[:, 0], -1) * ring[:, 1]) > 0
    n = np.stack([t[:, 1], -t[:, 0]], axis=1)
    return n if ccw else -n


@pytest.mark.parametrize("offset_mm", [0.3, -0.3])
def test_residuals_are_signed_outward_along_the_arc(offset_mm: float) -> None:
    """Traced points moved out of (into) the silhouette have r > 0 (< 0), without sign flips.

    The mesh edges have an arbitrary vertex order; before the outward convention about half the
    residuals came out with the opposite sign, in runs of a few edges, which broke whitening.
    """
    m = long_bone_mesh("femur")
    sm = SilhouetteMesh.from_trimesh(m)
    T = true_pose("femur", 3)
    for v, p in PROJ.items():
        ro = resample_closed(raster_outline(m, T, p, px_mm=0.04), 0.5)
        q = ro + offset_mm * _outward_normals(ro)
        keep = ro[:, 1] < ro[:, 1].max() - 40.0
        view = view_from_polylines(v, p, open_outline(q, keep), False, 1.0)
        c = T[:3, :3] @ sm.centre + T[:3, 3]
        r = outline_residuals(sm, T, [view], c, jacobian=False).r * np.sign(offset_mm)
        assert np.mean(r > 0) >= 0.99, v
        assert np.median(r) == pytest.approx(abs(offset_mm), abs=0.03)
        # the mesh test alone (no arc order) gets most of them (measured 91-100 %)
        bare = ViewData(v, p, view.points_uv_mm)
        r2 = outline_residuals(sm, T, [bare], c, jacobian=False).r * np.sign(offset_mm)
        assert np.mean(r2 > 0) >= 0.85, v


def _true_outlines(m, T) -> dict[str, list[np.ndarray]]:
    """0.1 mm rasterised outline per view at 0.5 mm spacing, open 40 mm short of the femur cut."""
    out = {}
    for v, p in PROJ.items():
        ro = resample_closed(raster_outline(m, T, p, px_mm=0.1), 0.5)
        out[v] = open_outline(ro, ro[:, 1] < ro[:, 1].max() - 40.0)
    return out


def _noisy_views(true: dict, rng, noise: NoiseModel) -> list[ViewData]:
    out = []
    for v, lines in true.items():
        noisy, _ = noisy_outline(rng, lines, False, [], noise)
        out.append(view_from_polylines(v, PROJ[v], noisy, False, 1.0))
    return out


def test_estimated_error_model_tells_correlated_from_white() -> None:
    """The synth default error is estimated correlated (f ~ 0.8), 0.4 mm white error is not."""
    m = long_bone_mesh("femur")
    sm = SilhouetteMesh.from_trimesh(m)
    T = true_pose("femur", 3)
    c = T[:3, :3] @ sm.centre + T[:3, 3]
    rng = np.random.default_rng(5)
    white = NoiseModel(white_sd_mm=0.4, correlated_sd_mm=0.0, pixel_mm=0.0, p_missing_overlap=0)
    true = _true_outlines(m, T)
    for noise, lo, hi in ((NoiseModel(p_missing_overlap=0.0), 0.5, 0.9), (white, 0.0, 0.1)):
        views = _noisy_views(true, rng, noise)
        est = estimate_error_model(outline_residuals(sm, T, views, c), views, 1.0)
        assert lo <= est["correlated_fraction"] <= hi
        assert est["sd_mm"] == pytest.approx(noise.expected_rms_mm, rel=0.3)
        if hi > 0.5:
            assert 4.5 <= est["correlation_mm"] <= 12.0
    # white error: the re-fit keeps the independent-error pose
    res = refine_correlated(sm, views, T)
    assert not res.info["error_model"]["used"]
    np.testing.assert_array_equal(res.T_world_bone, T)


def test_estimated_error_model_reduces_pose_error_on_correlated_outline_error() -> None:
    """Synth default error: the whitened step with the estimated model beats the plain one.

    One Gauss-Newton step from the truth (the linearised estimators; the full fits add a
    near-equal-minima spread): the RMS rotation error about the long axis over 30 realisations
    drops by > 25 % (measured 0.65 -> 0.37 deg with the generator's own model, 0.39 with the
    estimated one). With the residual sign of the
    mesh edge's vertex order, the whitened step was WORSE than the plain one.
    """
    m = long_bone_mesh("femur")
    sm = SilhouetteMesh.from_trimesh(m)
    T = true_pose("femur", 3)
    c = T[:3, :3] @ sm.centre + T[:3, 3]
    axis = T[:3, :3] @ sm.axes[:, 0]
    rng = np.random.default_rng(9)
    true = _true_outlines(m, T)
    e_ols, e_gls = [], []
    for i in range(30):
        views = _noisy_views(true, rng, NoiseModel(p_missing_overlap=0.0))
        res = outline_residuals(sm, T, views, c)
        est = estimate_error_model(res, views, 1.0)
        for model, out in (
            ((0.0, 0.0), e_ols),
            ((est["correlation_mm"], est["correlated_fraction"]), e_gls),
        ):
            rw, Jw, _ = whitened(res, views, 1.0, *model)
            delta = -np.linalg.lstsq(Jw, rw, rcond=None)[0]
            out.append(np.degrees(delta[:3] @ axis))
        if i < 2:  # the full re-fit runs with the estimated model and converges
            fit = refine_correlated(sm, views, refine_pose(sm, views, T).T_world_bone)
            assert fit.info["error_model"]["used"] and fit.converged
    rms = lambda e: float(np.sqrt(np.mean(np.square(e))))  # noqa: E731
    assert rms(e_gls) < 0.75 * rms(e_ols)


def test_correlated_refit_reusing_the_first_fits_residuals_is_identical() -> None:
    """Passing the independent-error fit's residuals (RegistrationResult.residuals) saves one
    evaluation and gives bit-identical poses and a whitened covariance of the pose."""
    m = long_bone_mesh("femur")
    sm = SilhouetteMesh.from_trimesh(m)
    T = true_pose("femur", 3)
    views = _noisy_views(_true_outlines(m, T), np.random.default_rng(8), NoiseModel())
    first = refine_pose(sm, views, perturb(T, np.random.default_rng(9), 3.0, 3.0, sm.centre))
    assert first.residuals is not None
    a = refine_correlated(sm, views, first.T_world_bone)
    b = refine_correlated(sm, views, first.T_world_bone, residuals=first.residuals)
    assert a.info["error_model"]["used"]
    np.testing.assert_array_equal(a.T_world_bone, b.T_world_bone)
    assert b.evaluations == a.evaluations - 1
    assert b.covariance is not None and np.all(np.linalg.eigvalsh(b.covariance) > 0)
