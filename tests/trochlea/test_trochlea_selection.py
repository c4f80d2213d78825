"""select_surfaces on the synthetic knee (conftest): the rules together give the exact facets."""

from __future__ import annotations

import numpy as np
import pytest

from kneepipe.trochlea import (
    SURFACE_NAMES,
    select_surfaces,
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


def test_the_rule_modules_names_stay_importable_from_selection():
    # kneepipe.synth.truth and the benchmarks import these from kneepipe.trochlea.selection
    from kneepipe.trochlea import area, contact, dense, selection, split, window

    assert selection.facing_mask is contact.facing_mask
    assert selection.area_margin is area.area_margin
    assert selection.sagittal_window is window.sagittal_window
    assert selection.dense_patch is dense.dense_patch
    assert selection.notch_position is split.notch_position
    assert selection.MIN_PATCH_AREA_MM2 is area.MIN_PATCH_AREA_MM2
    assert selection.TF_WINDOW_DEG is window.TF_WINDOW_DEG
    assert selection.SIDE_GAP_SEARCH_MM is contact.SIDE_GAP_SEARCH_MM
