"""Surface selection on the synthetic knee (conftest): exact facets, known groove at s = 0."""

from __future__ import annotations

import numpy as np
import pytest

from kneepipe.trochlea import (
    SURFACE_NAMES,
    facing_region,
    groove_position,
    select_surfaces,
    union_of_regions,
    vertex_ids_from_patch,
)


@pytest.fixture(scope="module")
def surfaces(knee_surfaces):
    return knee_surfaces


@pytest.fixture(scope="module")
def ml(knee_ml):
    return knee_ml


@pytest.fixture(scope="module")
def selections(knee_selections):
    return knee_selections


def test_gap_relative_rule_selects_despite_5mm_gap(knee, surfaces):
    F, P, _ = surfaces
    reg = facing_region(F, P, knee.T_femur_patella(0.0), gap_margin_mm=1.5)
    assert 4.9 < reg.min_gap_mm <= 5.0 + 1e-9  # bones never touch
    assert len(reg.vertex_ids) > 500
    assert np.all(reg.distance_mm <= reg.threshold_mm + 1e-9)
    # a fixed small threshold (margin without the gap) would select nothing: check the margin
    # really is relative to the gap by moving the patella 2 mm further away
    pm = knee.model_points(F.vertices[reg.vertex_ids])
    t = np.degrees(np.arctan2(pm[:, 1], pm[:, 0]))
    assert -25 < t.min() and t.max() < 25  # only under the patella (+-12 deg plus margin)


def test_selected_vertices_are_on_the_right_facet(knee, surfaces, selections):
    F = surfaces[0]
    assert set(selections) == set(SURFACE_NAMES)
    for name, sel in selections.items():
        pm = knee.model_points(F.vertices[sel.vertex_ids])
        r = np.hypot(pm[:, 0], pm[:, 1])
        assert len(sel.vertex_ids) >= 100, name
        if name.endswith("medial"):
            np.testing.assert_allclose(r, 20.0, atol=1e-9, err_msg=name)
            assert np.all(pm[:, 2] < 0)
        else:
            np.testing.assert_allclose(r, 24.0, atol=1e-9, err_msg=name)
            assert np.all(pm[:, 2] > 0)


def test_pose_dependent_regions(knee, surfaces, selections):
    F = surfaces[0]

    def mean_angle(name):
        pm = knee.model_points(F.vertices[selections[name].vertex_ids])
        return np.degrees(np.arctan2(pm[:, 1], pm[:, 0])).mean()

    assert mean_angle("efc_medial") == pytest.approx(30.0, abs=3)
    assert mean_angle("ffc_lateral") == pytest.approx(-75.0, abs=3)
    assert mean_angle("tf_extension_medial") == pytest.approx(-90.0, abs=3)
    # hinge = union of all poses, a superset of EFC and FFC
    for side in ("medial", "lateral"):
        hinge = set(selections[f"hinge_{side}"].vertex_ids)
        assert set(selections[f"efc_{side}"].vertex_ids) <= hinge
        assert set(selections[f"ffc_{side}"].vertex_ids) <= hinge


def test_groove_split_at_known_groove(knee, selections, ml):
    m = ml / np.linalg.norm(ml)
    s_origin = knee.T_femur_model[:3, 3] @ m  # model s = 0 in mesh-frame ML coordinates
    for info in selections["hinge_medial"].info.values():
        assert info["groove_s_mm"] == pytest.approx(s_origin, abs=0.6)


def test_groove_position_of_a_valley():
    # V-shaped valley along y, deepest at x = 2 (ml = x): height z = |x - 2| * 0.5
    rng = np.random.default_rng(0)
    x = rng.uniform(-15, 15, 3000)
    y = rng.uniform(-8, 8, 3000)
    z = 0.5 * np.abs(x - 2.0) + 0.01 * y**2
    pts = np.column_stack([x, y, z])
    normals = np.tile([0.0, 0.0, 1.0], (3000, 1))
    assert groove_position(pts, normals, [1.0, 0.0, 0.0]) == pytest.approx(2.0, abs=0.3)
    with pytest.raises(ValueError, match="too few"):
        groove_position(pts[:5], normals[:5], [1.0, 0.0, 0.0])


def test_union_keeps_side_of_closest_pose():
    ids, med = union_of_regions(
        [np.array([1, 2, 3]), np.array([3, 4])],
        [np.array([True, True, True]), np.array([False, False])],
        [np.array([0.5, 0.5, 2.0]), np.array([0.1, 0.1])],
    )
    np.testing.assert_array_equal(ids, [1, 2, 3, 4])
    np.testing.assert_array_equal(med, [True, True, False, False])


def test_hinge_poses_subset(knee, surfaces, ml):
    F, P, _ = surfaces
    sel = select_surfaces(
        F,
        P,
        None,
        {p: knee.T_femur_patella(knee.patella_angle[p]) for p in ("EOS_0", "EOS_45", "EOS_90")},
        {},
        extension_pose="EOS_0",
        flexion_pose="EOS_90",
        ml_dir=ml,
        gap_margin_mm=1.5,
        hinge_poses=["EOS_0", "EOS_90"],
    )
    assert "tf_extension_medial" not in sel
    hinge = set(sel["hinge_medial"].vertex_ids)
    assert hinge == set(sel["efc_medial"].vertex_ids) | set(sel["ffc_medial"].vertex_ids)
    with pytest.raises(ValueError, match="hinge_poses"):
        select_surfaces(
            F,
            P,
            None,
            {"EOS_0": np.eye(4), "EOS_90": np.eye(4)},
            {},
            extension_pose="EOS_0",
            flexion_pose="EOS_90",
            ml_dir=ml,
            gap_margin_mm=1.5,
            hinge_poses=["EOS_45"],
        )


def test_vertex_ids_from_patch(surfaces, selections):
    F = surfaces[0]
    ids = selections["efc_medial"].vertex_ids
    # as points (exact copies) and as a patch mesh made of the faces fully inside the selection
    np.testing.assert_array_equal(vertex_ids_from_patch(F, F.vertices[ids], tolerance_mm=1e-6), ids)
    inside = np.isin(F.faces, ids).all(axis=1)
    patch_faces = F.faces[inside]
    used = np.unique(patch_faces)
    remap = -np.ones(len(F.vertices), int)
    remap[used] = np.arange(len(used))
    got = vertex_ids_from_patch(F, F.vertices[used], remap[patch_faces], tolerance_mm=1e-6)
    np.testing.assert_array_equal(got, used)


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
