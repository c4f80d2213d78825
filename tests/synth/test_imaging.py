"""Masks, placement and the cohort study.yaml text (cheap checks of kneepipe.synth.imaging)."""

from __future__ import annotations

import io

import numpy as np
import pytest
import shapely
import trimesh
import yaml
from PIL import Image

from kneepipe.config import config_from_dict
from kneepipe.geometry.projection import Projection
from kneepipe.synth import study_yaml_text
from kneepipe.synth.imaging import (
    NoiseModel,
    lunge_femur_poses,
    mask_png,
    noisy_outline,
    true_outline,
)


def test_mask_area_and_pixel_convention() -> None:
    pixel = 0.179
    box = shapely.box(10.0, -5.0, 30.0, 5.0)  # 20 x 10 mm, right of and centred on v = 0
    img = np.asarray(Image.open(io.BytesIO(mask_png(box, pixel))))
    assert img.dtype == np.uint8 and set(np.unique(img)) <= {0, 255}
    assert (img == 255).sum() * pixel**2 == pytest.approx(200.0, rel=0.03)
    rows, cols = np.nonzero(img)
    n_rows, n_cols = img.shape
    u = (cols - (n_cols - 1) / 2) * pixel
    v = ((n_rows - 1) / 2 - rows) * pixel
    assert u.mean() == pytest.approx(20.0, abs=0.2) and v.mean() == pytest.approx(0.0, abs=0.2)


def test_lunge_posture_inclines_thigh_back_and_shank_forward() -> None:
    rng = np.random.default_rng(0)
    T = lunge_femur_poses(rng, np.array([0.0, 45.0, 90.0]), np.zeros(3))
    up_femur = T[:, :3, 1]  # femur canonical +y (towards the hip) in the world
    # subject faces -x: at 90 deg the hip is behind (+x) and above the knee
    assert up_femur[2, 0] > 0.5 and up_femur[2, 2] > 0.2
    assert abs(up_femur[0, 0]) < 0.3
    assert np.all(np.abs(T[:, :3, 3]) < 200)


@pytest.mark.parametrize("kind", ["eos", "pinhole", "parallel"])
def test_outline_of_a_sphere_is_its_projected_circle(kind: str) -> None:
    sphere = trimesh.creation.icosphere(subdivisions=4, radius=20.0)
    verts = sphere.vertices + np.array([0.0, 30.0, 10.0])
    proj = Projection("frontal", kind, 987.0, 1300.0)
    lines, closed, _ = true_outline(verts, sphere.faces, proj, 0.5, None)
    assert closed and len(lines) == 1
    centre = proj.project(np.array([[0.0, 30.0, 10.0]]))[0]
    r = np.linalg.norm(lines[0] - centre, axis=1)
    # a sphere at the isocentre depth projects to a circle of about its radius (perspective
    # enlarges it slightly: f / sqrt(f^2 - R^2) ~ 1.0002)
    assert r.mean() == pytest.approx(20.0, rel=0.01)


@pytest.mark.parametrize("masks", [False, True])
def test_study_yaml_text_is_a_valid_config(masks: bool) -> None:
    raw = yaml.safe_load(study_yaml_text("synth", "pinhole", masks, 0.2))
    cfg = config_from_dict(raw, check_files=False)
    assert cfg.imaging.frontal.projection == "pinhole"
    assert cfg.calibration_poses == ["EOS_0", "EOS_90"]
    assert (cfg.import_.mask_pixel_mm == 0.2) is masks


def test_noise_model_covariance_matches_the_generators_draws() -> None:
    """NoiseModel.offset_covariance is what noisy_outline draws (the registration bound uses it)."""
    noise = NoiseModel()
    n = 400
    line = np.stack([np.arange(n) * noise.spacing_mm, np.zeros(n)], axis=1)
    rng = np.random.default_rng(3)
    offsets = []
    for _ in range(300):
        (noisy,), _ = noisy_outline(rng, [line], False, [], noise)
        assert len(noisy) == n  # a straight line keeps every point
        offsets.append(noisy[:, 1])
    V = np.asarray(offsets)[:, 60:-60]  # away from the filter's reflecting ends
    V = V - V.mean()
    model = noise.offset_covariance(np.arange(n) * noise.spacing_mm)
    for lag_mm in (0.0, 4.0, 8.0, 12.0):
        k = round(lag_mm / noise.spacing_mm)
        empirical = float(np.mean(V[:, : V.shape[1] - k] * V[:, k:]))
        assert empirical == pytest.approx(model[0, k], rel=0.1), lag_mm
    # a closed outline's distances wrap around its perimeter
    closed = noise.offset_covariance([0.0, 99.0], perimeter_mm=100.0)
    assert closed[0, 1] == pytest.approx(noise.correlated_sd_mm**2 * np.exp(-1 / (4 * 36.0)))
