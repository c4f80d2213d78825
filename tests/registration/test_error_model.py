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
    ViewData,
    points_from_polylines,
    refine_pose,
    register_from,
    view_from_polylines,
)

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
    W = v.whitener(ell, f)
    assert W is v.whitener(ell, f)  # cached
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
    W = v.whitener(3.0, 0.7)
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
    kw = dict(error_correlation_mm=ell, error_correlated_fraction=0.5)
    res = refine_pose(sm, views, start, **kw)
    assert res.converged
    assert mtre_mm(sm.vertices, T, res.T_world_bone) <= 0.01
    assert rotation_error_deg(T, res.T_world_bone) <= 0.02
    res2 = register_from(sm, views, start, **kw)
    assert mtre_mm(sm.vertices, T, res2.T_world_bone) <= 0.01


def test_refine_rejects_bad_error_model() -> None:
    m = long_bone_mesh("femur")
    sm = SilhouetteMesh.from_trimesh(m)
    T = true_pose("femur", 3)
    views = _raster_views(m, T, "top")
    with pytest.raises(ValueError):
        refine_pose(sm, views, T, error_correlated_fraction=1.0, error_correlation_mm=5.0)
    with pytest.raises(ValueError):
        refine_pose(sm, views, T, error_correlation_mm=-1.0)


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
