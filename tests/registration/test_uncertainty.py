"""Pose uncertainty of a registration: the covariance summary and its calibration."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

from kneepipe.geometry.projection import Projection
from kneepipe.geometry.silhouette import SilhouetteMesh
from kneepipe.registration import ViewData, pose_uncertainty, refine_pose

sys.path.insert(0, str(Path(__file__).resolve().parent))
from synthetic_bones import (
    add_outline_noise,
    long_bone_mesh,
    raster_outline,
    resample_closed,
    true_pose,
)

PROJ = {
    "frontal": Projection("frontal", "eos", 987.0, 1300.0),
    "lateral": Projection("lateral", "eos", 918.0, 1300.0),
}


def test_pose_uncertainty_of_known_covariances() -> None:
    """Pure translation: vertex RMS = sqrt(trace); pure rotation: SD * RMS distance to axis."""
    rng = np.random.default_rng(3)
    X = rng.normal(size=(2000, 3)) * [10.0, 20.0, 30.0]
    c = X.mean(axis=0)
    C = np.zeros((6, 6))
    C[3:, 3:] = np.diag([0.04, 0.09, 0.01])  # mm^2
    u = pose_uncertainty(C, X, c)
    assert u["vertex_rms_mm"] == pytest.approx(np.sqrt(0.14))
    assert u["translation_sd_mm"] == pytest.approx(0.3)
    assert u["rotation_sd_deg"] == 0.0
    C = np.zeros((6, 6))
    C[2, 2] = np.radians(0.5) ** 2  # about world z through c
    u = pose_uncertainty(C, X, c)
    d = X - c
    expect = np.radians(0.5) * np.sqrt(np.mean(d[:, 0] ** 2 + d[:, 1] ** 2))
    assert u["vertex_rms_mm"] == pytest.approx(expect)
    assert u["rotation_sd_deg"] == pytest.approx(0.5)


def test_predicted_uncertainty_matches_realised_error_with_white_noise() -> None:
    """With independent outline error (the fit's own model) the predicted RMS vertex
    displacement matches the realised one over noise realisations (within sampling error)."""
    mesh = long_bone_mesh("femur")
    sm = SilhouetteMesh.from_trimesh(mesh)
    T = true_pose("femur", 2)
    clean = {
        v: resample_closed(raster_outline(mesh, T, p, px_mm=0.1), 1.0) for v, p in PROJ.items()
    }
    rng = np.random.default_rng(7)
    realised, predicted = [], []
    for _ in range(25):
        views = [
            ViewData(v, p, add_outline_noise(clean[v], rng, white_mm=0.3, smooth_mm=0.0))
            for v, p in PROJ.items()
        ]
        res = refine_pose(sm, views, T, pre_align=False)
        Tf = res.T_world_bone
        V = sm.vertices
        dX = (V @ Tf[:3, :3].T + Tf[:3, 3]) - (V @ T[:3, :3].T + T[:3, 3])
        realised.append(np.mean(np.sum(dX**2, axis=1)))
        u = pose_uncertainty(res.covariance, V @ Tf[:3, :3].T + Tf[:3, 3], res.centre_world_mm)
        predicted.append(u["vertex_rms_mm"] ** 2)
    ratio = np.sqrt(np.mean(realised) / np.mean(predicted))
    # 25 realisations of a 6-dof error: the RMS ratio's sampling SD is about 0.1
    assert 0.7 < ratio < 1.4, ratio
