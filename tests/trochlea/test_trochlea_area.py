"""Selection rule 1c (kneepipe.trochlea.area): widening a side patch by area."""

from __future__ import annotations

import numpy as np
import pytest

from kneepipe.trochlea.area import area_margin, vertex_areas
from kneepipe.trochlea.selection import select_surfaces


@pytest.fixture(scope="module")
def surfaces(knee_surfaces):
    return knee_surfaces


@pytest.fixture(scope="module")
def ml(knee_ml):
    return knee_ml


def test_vertex_areas_sum_to_the_mesh_area(surfaces):

    F = surfaces[0]
    assert np.isclose(vertex_areas(F).sum(), F.mesh.area, rtol=1e-9)


def test_margin_widening_for_one_sided_contact(knee, surfaces, ml):
    # shift the patella laterally at EOS_0 (model +z): its medial patch now faces the groove and
    # the lateral facet's edge; with a small margin the medial side is short, widening restores it
    F, P, _ = surfaces
    from kneepipe.geometry.transforms import make_transform

    shift = knee.T_femur_model @ make_transform(np.eye(3), [0.0, 0.0, 9.0])
    T0 = shift @ np.linalg.inv(knee.T_femur_model) @ knee.T_femur_patella(30.0)
    poses = {"EOS_0": T0, "EOS_90": knee.T_femur_patella(-75.0)}
    base = select_surfaces(
        F,
        P,
        None,
        poses,
        {},
        extension_pose="EOS_0",
        flexion_pose="EOS_90",
        ml_dir=ml,
        gap_margin_mm=1.0,
    )
    wide = select_surfaces(
        F,
        P,
        None,
        poses,
        {},
        extension_pose="EOS_0",
        flexion_pose="EOS_90",
        ml_dir=ml,
        gap_margin_mm=1.0,
        min_points=len(base["efc_medial"].vertex_ids) + 50,
        margin_steps_mm=(4.0, 6.0, 8.0, 10.0),
    )
    used = wide["efc_medial"].info["EOS_0"]["gap_margin_mm"]
    assert used > 1.0
    assert len(wide["efc_medial"].vertex_ids) > len(base["efc_medial"].vertex_ids)
    # the hinge union (two poses) has enough on both sides: it keeps the base margin
    assert wide["hinge_medial"].info["EOS_0"]["gap_margin_mm"] == 1.0
    assert wide["ffc_medial"].info["EOS_90"]["gap_margin_mm"] == 1.0


def test_one_sided_contact_keeps_the_base_margin_with_side_gaps(knee, surfaces, ml):
    # a patella shifted 9 mm laterally at EOS_0: the medial facet is farther away than the
    # lateral one; the per-side gap (rule 1b) still selects it at the base margin, and the area
    # rule (1c) widens only a side that stays too small
    F, P, _ = surfaces
    from kneepipe.geometry.transforms import make_transform

    shift = knee.T_femur_model @ make_transform(np.eye(3), [0.0, 0.0, 9.0])
    T0 = shift @ np.linalg.inv(knee.T_femur_model) @ knee.T_femur_patella(30.0)
    poses = {"EOS_0": T0, "EOS_90": knee.T_femur_patella(-75.0)}
    kw = dict(extension_pose="EOS_0", flexion_pose="EOS_90", ml_dir=ml, gap_margin_mm=1.0)
    base = select_surfaces(F, P, None, poses, {}, **kw)
    info = base["efc_medial"].info["EOS_0"]
    assert info["medial"]["side_gap_mm"] > info["lateral"]["side_gap_mm"]
    assert len(base["efc_medial"].vertex_ids) > 0
    area = vertex_areas(F)
    need = area[base["efc_medial"].vertex_ids].sum() + 100.0
    wide = select_surfaces(
        F, P, None, poses, {}, **kw, min_area_mm2=need, margin_steps_mm=(4.0, 6.0, 8.0, 10.0)
    )
    w = wide["efc_medial"].info["EOS_0"]
    assert w["medial"]["gap_margin_mm"] > 1.0
    assert area[wide["efc_medial"].vertex_ids].sum() >= need
    assert len(wide["efc_medial"].vertex_ids) > len(base["efc_medial"].vertex_ids)


def test_area_widening_stops_at_the_margin_that_covers_the_area(knee, surfaces, ml):
    # rule 1c with the dense refinement: a side short of the area is not jumped to the next
    # margin step (4 mm) but cut back to the margin at which it covers the area, so that the
    # patch changes continuously with the poses and the required area
    from kneepipe.geometry.mesh import distances_to_posed_surface

    F, P, _ = surfaces
    poses = {p: knee.T_femur_patella(a) for p, a in knee.patella_angle.items()}
    kw = dict(extension_pose="EOS_0", flexion_pose="EOS_90", ml_dir=ml, gap_margin_mm=1.0)
    kw |= dict(dense_spacing_mm=0.5, margin_steps_mm=(4.0, 6.0, 8.0, 10.0))
    base = select_surfaces(F, P, None, poses, {}, **kw)["efc_medial"].info["EOS_0"]["medial"]
    per_sample = base["dense_area_mm2"] / base["n_dense"]
    margins = []
    for extra in (20.0, 21.0, 40.0):
        need = base["dense_area_mm2"] + extra
        s = select_surfaces(F, P, None, poses, {}, **kw, min_area_mm2=need)["efc_medial"]
        got = s.info["EOS_0"]["medial"]
        assert 1.0 < got["gap_margin_mm"] < 10.0
        assert got["gap_margin_mm"] not in (4.0, 6.0, 8.0)
        assert need <= got["dense_area_mm2"] < need + 2 * per_sample
        assert got["n_dense"] == len(s.dense_points)
        d, _, _ = distances_to_posed_surface(s.dense_points, P, poses["EOS_0"])
        assert d.max() - d.min() <= got["gap_margin_mm"] + 1e-6
        margins.append(got["gap_margin_mm"])
    assert margins[0] <= margins[1] < margins[2]
    assert margins[1] - margins[0] < 0.2  # 1 mm^2 more area: a small step, not a jump


def test_area_margin_is_the_excess_of_the_point_that_completes_the_area():
    # 10 points of 20 mm^2 each at excesses 0, 0.1, ..., 0.9 mm: 150 mm^2 needs ceil(7.5) = 8
    # points, the 8th closest is at 0.7 mm; never below the floor (the previous margin tried)
    excess = np.arange(10)[::-1] * 0.1
    assert area_margin(excess, 20.0, 150.0, 0.0) == pytest.approx(0.7, abs=1e-12)
    assert area_margin(excess, 20.0, 160.0, 0.0) == pytest.approx(0.7, abs=1e-12)
    assert area_margin(excess, 20.0, 160.1, 0.0) == pytest.approx(0.8, abs=1e-12)
    assert area_margin(excess, 20.0, 150.0, 0.75) == 0.75
    # fewer points than the area needs: the widest; no points: the floor
    assert area_margin(excess, 20.0, 1e6, 0.0) == pytest.approx(0.9, abs=1e-12)
    assert area_margin(np.zeros(0), 20.0, 150.0, 2.5) == 2.5
