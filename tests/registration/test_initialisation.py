"""Automatic initialisation: the shaft direction of a long bone and the open-end constraint."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

from kneepipe.config import load_config
from kneepipe.geometry.projection import Projection, projection_from_geometry
from kneepipe.geometry.silhouette import SilhouetteMesh
from kneepipe.registration import ViewData, auto_register, view_from_polylines
from kneepipe.registration.init import open_end_direction_world, shaft_direction_mesh
from kneepipe.registration.placement import open_end_gap_uv

sys.path.insert(0, str(Path(__file__).resolve().parent))
from synthetic_bones import long_bone_mesh, mtre_mm, patella_mesh, rotation_error_deg

SAMPLE = Path(__file__).resolve().parents[2] / "data-samples"


@pytest.mark.parametrize(("kind", "shaft_z"), [("femur", 1.0), ("tibia", -1.0)])
def test_shaft_direction_points_to_the_narrow_end(kind: str, shaft_z: float) -> None:
    """Test femur: knee end at z = -75, shaft +z; test tibia: plateau at +70, shaft -z."""
    sm = SilhouetteMesh.from_trimesh(long_bone_mesh(kind))
    s = shaft_direction_mesh(sm)
    assert s is not None
    assert s[2] * shaft_z > 0.9


def test_shaft_direction_of_a_patella_is_undefined() -> None:
    assert shaft_direction_mesh(SilhouetteMesh.from_trimesh(patella_mesh())) is None


def test_open_end_direction_combines_unnormalised_view_vectors() -> None:
    """Frontal u = world y, lateral u = world x, v = z: a shaft along +x seen end-on in the
    frontal view (short vector) and in full in the lateral view gives a direction near +x."""
    proj = {
        "frontal": Projection("frontal", "eos", 987.0, 1300.0),
        "lateral": Projection("lateral", "eos", 918.0, 1300.0),
    }
    rng = np.random.default_rng(0)
    pts = rng.normal(size=(200, 2)) * 5.0
    frontal = ViewData("frontal", proj["frontal"], pts, np.array([[1.0, 4.0], [-1.0, 6.0]]))
    lateral = ViewData("lateral", proj["lateral"], pts, np.array([[40.0, 4.0], [44.0, 6.0]]))
    w = open_end_direction_world([frontal, lateral])
    c = pts.mean(axis=0)
    expect = np.array([42.0 - c[0], 0.0 - c[0], 5.0 - c[1]])
    np.testing.assert_allclose(w, expect / np.linalg.norm(expect), atol=1e-12)
    assert open_end_direction_world([ViewData("frontal", proj["frontal"], pts)]) is None


def test_open_end_is_the_widest_gap_not_a_stretch_missing_at_the_joint() -> None:
    """A femur traced at EOS_0 with its cut 30 mm wide at the top and two stretches (12 and
    14 mm) missing at the joint line, where the tibia overlaps it: four of the six polyline ends
    lie at the bottom. The open end is the top gap, and the shaft direction points up (the mean
    of all ends pointed down, and the femur was registered upside down)."""
    proj = Projection("frontal", "eos", 987.0, 1300.0)
    left = np.column_stack([np.full(161, 15.0), np.linspace(120.0, -40.0, 161)])
    bottom = np.column_stack([np.linspace(1.0, -9.0, 11), np.full(11, -41.0)])
    right = np.column_stack([np.full(161, -15.0), np.linspace(-40.0, 120.0, 161)])
    lines = [left, bottom, right]
    pts = np.vstack(lines)
    ends = np.vstack([line[[0, -1]] for line in lines])
    view = ViewData("frontal", proj, pts, ends)
    gap = open_end_gap_uv(view)
    np.testing.assert_allclose(sorted(gap[:, 0]), [-15.0, 15.0])
    np.testing.assert_allclose(gap[:, 1], [120.0, 120.0])
    assert open_end_direction_world([view])[2] > 0.99
    # one open polyline: its own two ends are the gap
    single = ViewData("frontal", proj, left, left[[0, -1]])
    np.testing.assert_allclose(open_end_gap_uv(single), left[[0, -1]])
    assert open_end_gap_uv(ViewData("frontal", proj, pts)) is None  # closed outline


#: The sample subject S02 femur at EOS_90 as the generator wrote it on 2026-12-14 (mesh in its MRI
#: frame, the two traced femur outlines, the true pose): kept as a fixture because later sample
#: data no longer hold this geometry.
FLIPPED_FEMUR_CASE = Path(__file__).resolve().parent / "data" / "flipped_femur_s02_eos90.npz"


def _flipped_femur_case() -> tuple[SilhouetteMesh, list[ViewData], np.ndarray]:
    case = np.load(FLIPPED_FEMUR_CASE)
    cfg = load_config(SAMPLE / "study.yaml")  # the same EOS geometry as when the case was written
    views = []
    for v in ("frontal", "lateral"):
        lines = [case[k] for k in sorted(case.files) if k.startswith(f"{v}_polyline_")]
        proj = projection_from_geometry(v, getattr(cfg.imaging, v))
        views.append(view_from_polylines(v, proj, lines, False, 1.0))
    return SilhouetteMesh(case["vertices_mm"], case["faces"]), views, case["T_world_bone_true"]


def test_flexed_femur_is_not_registered_flipped() -> None:
    """S02 at EOS_90 (fixture above): the femur's shaft points 21 deg from the frontal beam and
    the traced outline covers the condyles only. Without the open-end constraint the search
    returned the femur flipped by 160 deg (condyles on the traced condyles, shaft where nothing
    was traced); from these noisy outlines it must land within 1 mm / 1 deg of the truth."""
    sm, views, T = _flipped_femur_case()
    res = auto_register(sm, views)
    assert mtre_mm(sm.vertices, T, res.T_world_bone) < 1.0
    assert rotation_error_deg(T, res.T_world_bone) < 1.0
