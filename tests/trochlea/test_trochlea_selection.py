"""Surface selection on the synthetic knee (conftest): exact facets, known groove at s = 0."""

from __future__ import annotations

import numpy as np
import pytest

from kneepipe.trochlea import (
    SURFACE_NAMES,
    facing_region,
    groove_position,
    select_surfaces,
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


def test_side_region_uses_each_sides_own_gap():
    from kneepipe.trochlea.selection import ContactRegion, side_region

    wide = ContactRegion(
        vertex_ids=np.arange(6, dtype=np.int64),
        distance_mm=np.array([5.0, 6.0, 9.0, 8.0, 9.5, 12.0]),
        min_gap_mm=5.0,
        threshold_mm=20.0,
    )
    medial = np.array([True, True, True, False, False, False])
    med = side_region(wide, medial, 2.5)
    lat = side_region(wide, ~medial, 2.5)
    np.testing.assert_array_equal(med.vertex_ids, [0, 1])  # 5 + 2.5
    np.testing.assert_array_equal(lat.vertex_ids, [3, 4])  # its own gap: 8 + 2.5
    assert lat.min_gap_mm == 8.0 and lat.threshold_mm == 10.5
    empty = side_region(wide, np.zeros(6, bool), 2.5)
    assert len(empty.vertex_ids) == 0 and np.isinf(empty.min_gap_mm)


def test_one_sided_contact_keeps_the_base_margin_with_side_gaps(knee, surfaces, ml):
    # a patella shifted 9 mm laterally at EOS_0: the medial facet is farther away than the
    # lateral one; the per-side gap (rule 1b) still selects it at the base margin, and the area
    # rule (1c) widens only a side that stays too small
    F, P, _ = surfaces
    from kneepipe.geometry.transforms import make_transform
    from kneepipe.trochlea.selection import vertex_areas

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


def test_vertex_areas_sum_to_the_mesh_area(surfaces):
    from kneepipe.trochlea.selection import vertex_areas

    F = surfaces[0]
    assert np.isclose(vertex_areas(F).sum(), F.mesh.area, rtol=1e-9)


def test_groove_bins_follow_a_coarse_mesh():
    # rule 2 on a coarse sampling (3.5 mm apart): 1 mm bins are mostly empty by sampling
    # alone; the mesh-adapted bin width still finds the valley at s = 3
    from kneepipe.geometry.mesh import Surface
    from kneepipe.trochlea.selection import profile_bin_mm

    s = np.arange(-24.0, 24.01, 3.5)
    t = np.arange(-10.0, 10.01, 3.5)
    S, Tg = np.meshgrid(s, t, indexing="ij")
    h = 0.2 * np.abs(S - 3.0)  # V-shaped valley, deepest at s = 3
    pts = np.column_stack([Tg.ravel(), h.ravel(), S.ravel()])  # x along groove, y up, z = ML
    nrm = np.tile([0.0, 1.0, 0.0], (len(pts), 1))
    ni, nj = S.shape
    idx = np.arange(ni * nj).reshape(ni, nj)
    a, b, c, d = idx[:-1, :-1], idx[1:, :-1], idx[:-1, 1:], idx[1:, 1:]
    faces = np.concatenate(
        [np.stack([a, b, c], -1).reshape(-1, 3), np.stack([b, d, c], -1).reshape(-1, 3)]
    )
    bin_mm = profile_bin_mm(Surface(pts, faces))
    assert bin_mm >= 3.5 - 1e-9
    got = groove_position(pts, nrm, [0.0, 0.0, 1.0], bin_mm=bin_mm)
    assert abs(got - 3.0) < 2.0


def test_dense_refinement_samples_the_selected_faces(knee, surfaces, ml):
    # rule 6: the refined patch (this mesh is already fine: about one sample per vertex) lies
    # on the selected side and satisfies the same gap rule (within the side's smallest sample
    # gap + margin)
    from kneepipe.geometry.mesh import distances_to_posed_surface

    F, P, _ = surfaces
    poses = {p: knee.T_femur_patella(a) for p, a in knee.patella_angle.items()}
    sel = select_surfaces(
        F,
        P,
        None,
        poses,
        {},
        extension_pose="EOS_0",
        flexion_pose="EOS_90",
        ml_dir=ml,
        gap_margin_mm=1.5,
        dense_spacing_mm=0.5,
    )
    for side in ("medial", "lateral"):
        s = sel[f"efc_{side}"]
        pts, nrm = s.dense_points, s.dense_normals
        assert len(pts) > 0.5 * len(s.vertex_ids)
        np.testing.assert_allclose(np.linalg.norm(nrm, axis=1), 1.0, atol=1e-9)
        s0 = s.info["EOS_0"]["groove_s_mm"]
        m = ml / np.linalg.norm(ml)
        assert np.all((pts @ m < s0) if side == "medial" else (pts @ m >= s0))
        d, _, _ = distances_to_posed_surface(pts, P, poses["EOS_0"])
        assert d.max() - d.min() <= 1.5 + 1e-6
    # without the option there are no dense points
    base = select_surfaces(
        F,
        P,
        None,
        poses,
        {},
        extension_pose="EOS_0",
        flexion_pose="EOS_90",
        ml_dir=ml,
        gap_margin_mm=1.5,
    )
    assert base["efc_medial"].dense_points is None


def test_condylar_window_follows_the_plateau_direction():
    # points on an arc about the z axis from phi = 120 to 240 deg; the plateau faces -x
    # (outward tibial normal +x), so the window centres on phi = 180 deg whatever vertex is
    # closest (here the distances make phi = 231 deg the closest point)
    from kneepipe.trochlea.selection import sagittal_window

    phi = np.radians(np.arange(121.0, 240.0, 2.0))
    pts = np.column_stack([22.0 * np.cos(phi), 22.0 * np.sin(phi), np.zeros_like(phi)])
    d = np.abs(np.degrees(phi) - 231.0)
    normals = np.tile([1.0, 0.0, 0.0], (len(phi), 1))
    by_plateau = sagittal_window(pts, d, [0, 0, 1.0], [0, 0, 0], 30.0, facing_normals=normals)
    by_closest = sagittal_window(pts, d, [0, 0, 1.0], [0, 0, 0], 30.0)
    deg = np.degrees(phi)
    np.testing.assert_array_equal(by_plateau, np.abs(deg - 180.0) <= 30.0 + 1e-9)
    np.testing.assert_array_equal(by_closest, np.abs(deg - 231.0) <= 30.0 + 1e-9)


def test_dense_query_cutoff_never_changes_the_patch(knee, surfaces, ml):
    # rule 6: the closest-point cut-off is for speed only; a cut-off below the side's smallest
    # sample distance + margin makes dense_patch query that pose again without one
    from kneepipe.trochlea.selection import dense_patch

    F, P, _ = surfaces
    T = knee.T_femur_patella(knee.patella_angle["EOS_0"])
    sel = select_surfaces(
        F,
        P,
        None,
        {"EOS_0": T, "EOS_90": knee.T_femur_patella(knee.patella_angle["EOS_90"])},
        {},
        extension_pose="EOS_0",
        flexion_pose="EOS_90",
        ml_dir=ml,
        gap_margin_mm=1.5,
    )
    s = sel["efc_medial"]
    kw = dict(margin_mm=1.5, ml_dir=ml, s0=s.info["EOS_0"]["groove_s_mm"], medial=True)
    ref = dense_patch(F, s.vertex_ids, [(P, T)], **kw)
    assert len(ref[0]) > 100
    threshold = s.info["EOS_0"]["medial"]["threshold_mm"]
    for cut in (threshold + 1.0, 0.1, float("inf")):
        got = dense_patch(F, s.vertex_ids, [(P, T)], **kw, max_distance_mm=[cut])
        np.testing.assert_array_equal(got[0], ref[0])
        np.testing.assert_array_equal(got[1], ref[1])
        assert got[2] == ref[2]
        np.testing.assert_array_equal(got[3], ref[3])


def test_facing_mask():
    from kneepipe.trochlea.selection import facing_mask

    p = np.zeros((4, 3))
    n = np.tile([0.0, 0.0, 1.0], (4, 1))
    closest = np.array([[0, 0, 5.0], [0, 5.0, 5.0], [0, 0, 5.0], [0, 0, 0.0]])
    n_other = np.array([[0, 0, -1.0], [0, 0, -1.0], [0, 0, 1.0], [0, 0, -1.0]])
    # facing; 45 deg off (within 60); other normal pointing away; touching: uses -n_other
    np.testing.assert_array_equal(facing_mask(p, n, closest, n_other, 60.0), [1, 1, 0, 1])
    np.testing.assert_array_equal(facing_mask(p, n, closest, n_other, 30.0), [1, 0, 0, 1])


def test_condyles_exclude_the_notch_band(knee, ml, select_knee):
    # rule 2b: the notch band is the ML gap between the two tf_flexion patches (the tibia faces
    # the condyles at 4 <= |s| <= 15, the femoral facets start at |s| = 3); both condylar
    # surfaces keep out of it, at extension too
    m = ml / np.linalg.norm(ml)
    mid = 0.5 * (knee.landmarks["medial_epicondyle"] + knee.landmarks["lateral_epicondyle"])
    sel = select_knee(dense_spacing_mm=0.5, ml_midpoint=mid)
    s_mid = float(mid @ m)
    for key, pose in (("tf_extension", "EOS_0"), ("tf_flexion", "EOS_90")):
        lo, hi = sel[f"{key}_medial"].info[pose]["medial"]["notch_band_mm"]
        assert -7.0 < lo - s_mid < -2.0 and 2.0 < hi - s_mid < 7.0
        assert np.all(sel[f"{key}_medial"].dense_points @ m < lo)
        assert np.all(sel[f"{key}_lateral"].dense_points @ m >= hi)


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


def test_first_in_each_cell_is_numpy_rowwise_unique():
    from kneepipe.trochlea.selection import first_in_each_cell

    rng = np.random.default_rng(8)
    for n in (0, 1, 7, 5000):
        cells = np.floor(rng.normal(0, 6, (n, 3)) / 0.5).astype(np.int64)
        if n:
            _, ref = np.unique(cells, axis=0, return_index=True)
        else:
            ref = np.zeros(0, dtype=np.int64)
        np.testing.assert_array_equal(first_in_each_cell(cells), np.sort(ref))
