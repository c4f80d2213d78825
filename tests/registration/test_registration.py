"""Registration: exact recovery, rasterised outlines, MRI-frame invariance, one view, accuracy."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest
import trimesh

from kneepipe.geometry.projection import Projection
from kneepipe.geometry.silhouette import SilhouetteMesh, outline_from_mesh
from kneepipe.registration import (
    RefineOptions,
    ViewData,
    auto_register,
    points_from_polylines,
    refine_pose,
)

sys.path.insert(0, str(Path(__file__).resolve().parent))
from synthetic_bones import (
    add_outline_noise,
    long_bone_mesh,
    mtre_mm,
    open_outline,
    patella_mesh,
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


@pytest.fixture(scope="module")
def bones() -> dict[str, trimesh.Trimesh]:
    return {
        "femur": long_bone_mesh("femur"),
        "tibia": long_bone_mesh("tibia"),
        "patella": patella_mesh(),
    }


def self_views(sm: SilhouetteMesh, T: np.ndarray, step: int = 3) -> list[ViewData]:
    """Traced points taken from the silhouette itself (noise-free, self-consistent)."""
    return [ViewData(v, p, outline_from_mesh(sm, T, p).uv_mm[::step]) for v, p in PROJ.items()]


def raster_views(
    m: trimesh.Trimesh,
    T: np.ndarray,
    rng: np.random.Generator | None = None,
    cut: str | None = None,
    px_mm: float = 0.04,
    **noise: float,
) -> list[ViewData]:
    """Independently rasterised outlines (optionally noisy, optionally open near the cut)."""
    out = []
    for v, p in PROJ.items():
        ro = resample_closed(raster_outline(m, T, p, px_mm=px_mm), 1.0)
        if rng is not None:
            ro = add_outline_noise(ro, rng, **noise)
        if cut == "top":
            keep = ro[:, 1] < ro[:, 1].max() - 40.0
        elif cut == "bottom":
            keep = ro[:, 1] > ro[:, 1].min() + 40.0
        else:
            keep = np.ones(len(ro), bool)
        lines = open_outline(ro, keep)
        pts, ends = points_from_polylines(lines, closed=keep.all(), spacing_mm=1.0)
        out.append(ViewData(v, p, pts, ends))
    return out


@pytest.mark.parametrize("kind", ["femur", "patella"])
def test_exact_recovery_self_consistent(bones: dict, kind: str) -> None:
    sm = SilhouetteMesh.from_trimesh(bones[kind])
    rng = np.random.default_rng(0)
    T = true_pose(kind, 4)
    views = self_views(sm, T)
    for _ in range(3):
        start = perturb(T, rng, 5.0, 5.0, sm.centre)
        res = refine_pose(sm, views, start)  # default stopping rule: the 0.01 mm
        assert res.converged
        assert mtre_mm(sm.vertices, T, res.T_world_bone) <= 0.01
        # polished to a tight tolerance the optimum is exact: cost and Jacobian agree
        res = refine_pose(sm, views, start, options=RefineOptions(tolerance_mm=1e-7, ftol=1e-12))
        assert res.converged
        assert all(f.rms_mm < 1e-6 for f in res.views.values())


def test_recovery_from_rasterised_outlines(bones: dict) -> None:
    """Independent outlines (0.04 mm pixels): the rasterisation error only (measured ~0.002 mm)."""
    m = bones["tibia"]
    sm = SilhouetteMesh.from_trimesh(m)
    T = true_pose("tibia", 5)
    views = raster_views(m, T)
    res = refine_pose(sm, views, perturb(T, np.random.default_rng(1), 5.0, 5.0, sm.centre))
    assert res.converged
    assert mtre_mm(sm.vertices, T, res.T_world_bone) <= 0.02
    assert rotation_error_deg(T, res.T_world_bone) <= 0.02
    assert all(f.rms_mm < 0.03 for f in res.views.values())


def test_invariance_to_mri_frame(bones: dict) -> None:
    """Re-expressing the mesh by a rigid transform M finds the same world pose of the surface."""
    m = bones["femur"]
    sm = SilhouetteMesh.from_trimesh(m)
    T = true_pose("femur", 6)
    views = self_views(sm, T)
    rng = np.random.default_rng(2)
    M = perturb(np.eye(4), rng, 200.0, 120.0, np.zeros(3))  # T_mri2_mri
    moved = SilhouetteMesh(sm.vertices @ M[:3, :3].T + M[:3, 3], sm.faces)
    T_true2 = T @ np.linalg.inv(M)
    res1 = auto_register(sm, views)
    res2 = auto_register(moved, views)
    w1 = sm.vertices @ res1.T_world_bone[:3, :3].T + res1.T_world_bone[:3, 3]
    T2 = res2.T_world_bone @ M  # original mesh frame -> world, via the moved frame
    w2 = sm.vertices @ T2[:3, :3].T + T2[:3, 3]
    assert np.linalg.norm(w1 - w2, axis=1).mean() <= 0.01
    assert mtre_mm(moved.vertices, T_true2, res2.T_world_bone) <= 0.01


def test_one_view_registers(bones: dict) -> None:
    m = bones["patella"]
    sm = SilhouetteMesh.from_trimesh(m)
    T = true_pose("patella", 7)
    views = self_views(sm, T)[:1]
    res = refine_pose(sm, views, perturb(T, np.random.default_rng(3), 2.0, 2.0, sm.centre))
    assert set(res.views) == {"frontal"}
    assert res.views["frontal"].rms_mm < 0.05


def test_open_outline_does_not_pull_towards_cut(bones: dict) -> None:
    """Traced femur outline stopping 40 mm short of the cut: still exact to the raster error."""
    m = bones["femur"]
    sm = SilhouetteMesh.from_trimesh(m)
    T = true_pose("femur", 8)
    views = raster_views(m, T, cut="top", px_mm=0.08)
    assert views[0].endpoints_uv_mm is not None
    res = refine_pose(sm, views, perturb(T, np.random.default_rng(4), 5.0, 5.0, sm.centre))
    assert mtre_mm(sm.vertices, T, res.T_world_bone) <= 0.04


def test_points_from_polylines() -> None:
    sq = [[0, 0], [10, 0], [10, 10], [0, 10]]
    pts, ends = points_from_polylines([sq], closed=True, spacing_mm=1.0)
    assert ends is None and len(pts) == 40
    pts, ends = points_from_polylines([sq[:2], sq[2:]], closed=False, spacing_mm=2.5)
    assert len(pts) == 10 and len(ends) == 4
    with pytest.raises(ValueError, match="spacing_mm"):
        points_from_polylines([sq], closed=True, spacing_mm=0.0)


def test_refine_rejects_bad_input(bones: dict) -> None:
    sm = SilhouetteMesh.from_trimesh(bones["patella"])
    with pytest.raises(ValueError, match="views"):
        refine_pose(sm, [], np.eye(4))


@pytest.mark.slow
@pytest.mark.parametrize("kind", ["femur", "tibia", "patella"])
def test_accuracy_white_noise(bones: dict, kind: str) -> None:
    """0.3 mm white outline noise: median mTRE / rotation within the issue-6 targets.

    At 0.4 mm the patella's median rotation error is about 0.85 deg (benchmark), above 0.8.
    """
    m = bones[kind]
    sm = SilhouetteMesh.from_trimesh(m)
    rng = np.random.default_rng(10)
    cut = {"femur": "top", "tibia": "bottom", "patella": None}[kind]
    errs = []
    for seed in range(6):
        T = true_pose(kind, 20 + seed)
        views = raster_views(m, T, rng, cut=cut, px_mm=0.1, white_mm=0.3, smooth_mm=0.0)
        res = refine_pose(sm, views, perturb(T, rng, 5.0, 5.0, sm.centre))
        errs.append(
            (mtre_mm(sm.vertices, T, res.T_world_bone), rotation_error_deg(T, res.T_world_bone))
        )
    med = np.median(errs, axis=0)
    lim = (0.3, 0.8) if kind == "patella" else (0.2, 0.3)
    assert med[0] <= lim[0] and med[1] <= lim[1], med


@pytest.mark.slow
def test_capture_range_10mm_10deg(bones: dict) -> None:
    m = bones["femur"]
    sm = SilhouetteMesh.from_trimesh(m)
    T = true_pose("femur", 30)
    views = raster_views(
        m, T, np.random.default_rng(5), cut="top", px_mm=0.1, white_mm=0.2, smooth_mm=0.2
    )
    ref = refine_pose(sm, views, T)
    rng = np.random.default_rng(6)
    ok = 0
    for _ in range(20):
        res = refine_pose(sm, views, perturb(T, rng, 10.0, 10.0, sm.centre))
        ok += mtre_mm(sm.vertices, ref.T_world_bone, res.T_world_bone) < 0.25
    assert ok >= 19


@pytest.mark.slow
@pytest.mark.parametrize("kind", ["femur", "tibia", "patella"])
def test_automatic_initialisation(bones: dict, kind: str) -> None:
    m = bones[kind]
    sm = SilhouetteMesh.from_trimesh(m)
    rng = np.random.default_rng(11)
    cut = {"femur": "top", "tibia": "bottom", "patella": None}[kind]
    for seed in range(3):
        T = true_pose(kind, 40 + seed)
        views = raster_views(m, T, rng, cut=cut, px_mm=0.1, white_mm=0.3, smooth_mm=0.0)
        res = auto_register(sm, views)
        ref = refine_pose(sm, views, T)  # the optimum near the truth
        assert mtre_mm(sm.vertices, ref.T_world_bone, res.T_world_bone) < 0.05


@pytest.mark.slow
@pytest.mark.parametrize("bone", ["femur", "patella"])
def test_real_knee_automatic(real_knee: Path, bone: str) -> None:
    """The real MRI-derived knee (flat cut caps, near-symmetric patella), 0.3 mm white noise."""
    m = trimesh.load(real_knee / f"{bone}_bone.stl", process=False, force="mesh")
    m = trimesh.Trimesh(np.asarray(m.vertices) * 1000.0, m.faces, process=True)  # m -> mm
    sm = SilhouetteMesh.from_trimesh(m)
    T = np.eye(4)
    T[:3, :3] = [[1, 0, 0], [0, 0, -1], [0, 1, 0]]  # OpenSim +y (superior) -> EOS +z (up)
    T[:3, :3] = T[:3, :3] @ trimesh.transformations.rotation_matrix(0.3, [0.3, 1, 0.2])[:3, :3]
    T[:3, 3] = [10.0, -20.0, 450.0]
    cut = "top" if bone == "femur" else None
    views = raster_views(
        m, T, np.random.default_rng(12), cut=cut, px_mm=0.1, white_mm=0.3, smooth_mm=0.0
    )
    res = auto_register(sm, views)
    ref = refine_pose(sm, views, T)  # the optimum near the truth
    assert mtre_mm(sm.vertices, ref.T_world_bone, res.T_world_bone) <= 0.25
    lim = {"femur": (0.4, 0.6), "patella": (0.6, 1.6)}[bone]  # 2x the issue-6 targets
    assert mtre_mm(sm.vertices, T, res.T_world_bone) <= lim[0]
    assert rotation_error_deg(T, res.T_world_bone) <= lim[1]
