"""Tidy kinematics and curves of one subject (kneepipe.models.predict)."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest
from conftest import GRID, PAPER_IDS

from kneepipe.models.predict import (
    COLUMNS,
    MEASURES,
    flexion_grid_deg,
    measures_from_relative_poses,
    predict_subject,
)


def _predict(data, models):
    return predict_subject(
        data.subject, models, data.pose_names, data.tf_flexion_deg, data.T_femur_tibia,
        data.T_femur_patella, data.T_femur_acs, data.T_tibia_acs, data.T_patella_acs, GRID,
    )


def test_grid_is_inclusive():
    g = flexion_grid_deg((-10.0, 120.0), 1.0)
    assert g.shape == (131,) and g[0] == -10.0 and g[-1] == 120.0


def test_kinematics_table_is_complete(subject, models):
    data, _ = subject
    kin, curves, gaps = _predict(data, models)
    assert list(kin.columns) == list(COLUMNS)
    assert len(MEASURES) == 12
    assert len(kin) == (1 + len(PAPER_IDS)) * len(data.pose_names) * 12
    assert set(kin["source"]) == {"EOS", *PAPER_IDS}
    assert kin["value"].notna().all()
    counts = kin.groupby(["source", "pose"]).size()
    assert (counts == 12).all()
    # Every row sits at the pose's MEASURED TF flexion.
    by_pose = dict(zip(data.pose_names, data.tf_flexion_deg, strict=True))
    np.testing.assert_array_equal(kin["tf_flexion_deg"], kin["pose"].map(by_pose))
    assert gaps == {}
    assert len(curves) == len(PAPER_IDS) * GRID.size * 12
    assert (curves["pose"] == "").all()


def test_eos_rows_match_the_truth_measures_and_models_reproduce_calibration(subject, models):
    data, _ = subject
    kin, _, _ = _predict(data, models)
    wide = kin.pivot_table(index=["source", "pose"], columns="measure", values="value")
    eos_tf = wide.loc["EOS"].loc[list(data.pose_names), ["tf_flexion"]].to_numpy()[:, 0]
    np.testing.assert_allclose(eos_tf, data.tf_flexion_deg, atol=1e-9)
    for model_id in ("ma-ma", "int-ma"):
        for pose in (data.extension_pose, data.flexion_pose):
            np.testing.assert_allclose(wide.loc[(model_id, pose)], wide.loc[("EOS", pose)],
                                       atol=1e-6)
    np.testing.assert_allclose(wide.loc[("hinge-hinge", data.extension_pose)],
                               wide.loc[("EOS", data.extension_pose)], atol=1e-6)


def test_tidy_table_survives_csv(tmp_path, subject, models):
    data, _ = subject
    kin, _, _ = _predict(data, models)
    kin.to_csv(tmp_path / "k.csv", index=False)
    back = pd.read_csv(tmp_path / "k.csv")
    np.testing.assert_allclose(back["value"], kin["value"], rtol=1e-12)


PF_ANGLES = ["flexion", "rotation", "tilt"]
TF_COLS = ["tf_flexion", "tf_adduction", "tf_internal_rotation", "tf_medial", "tf_anterior",
           "tf_proximal"]


def _wide(kin):
    return kin.pivot_table(index=["source", "pose"], columns="measure", values="value")


def test_pf_translations_femur_changes_only_ap_si_ml(subject, models):
    data, _ = subject
    kin_j, cur_j, gaps_j = _predict(data, models)
    kin_f, cur_f, gaps_f = predict_subject(
        data.subject, models, data.pose_names, data.tf_flexion_deg, data.T_femur_tibia,
        data.T_femur_patella, data.T_femur_acs, data.T_tibia_acs, data.T_patella_acs, GRID,
        pf_translations="femur",
    )
    assert gaps_f == gaps_j
    for a, b in ((kin_j, kin_f), (cur_j, cur_f)):
        assert list(b.columns) == list(COLUMNS) and len(a) == len(b)
        keys = ["source", "pose", "tf_flexion_deg", "measure"]
        pd.testing.assert_frame_equal(a[keys], b[keys])
        same = a["measure"].isin(PF_ANGLES + TF_COLS).to_numpy()
        np.testing.assert_array_equal(a["value"][same], b["value"][same])
        moved = a["measure"].isin(["ap", "si"]).to_numpy()
        assert not np.allclose(a["value"][moved], b["value"][moved], atol=1e-3)
    # At the flexion calibration pose (patella flexed ~ -45 deg) every source's (ap, si) vector
    # turns by roughly the PF flexion (one of the two can coincide by chance); near PF flexion 0
    # the two readings nearly coincide by construction.
    wj, wf = _wide(kin_j), _wide(kin_f)
    at90 = wj.index.get_level_values("pose") == data.flexion_pose
    diff = wj.loc[at90, ["ap", "si"]].to_numpy() - wf.loc[at90, ["ap", "si"]].to_numpy()
    assert np.all(np.hypot(diff[:, 0], diff[:, 1]) > 5.0)
    # EOS rows in the femur reading are the patella-ACS origin in femur-ACS axes, by hand.
    F, P = data.T_femur_acs, data.T_femur_patella @ data.T_patella_acs
    d = (P[:, :3, 3] - F[:3, 3]) @ F[:3, :3]  # rows: R_F^T (o_P - o_F)
    eos = _wide(kin_f).loc["EOS"].loc[list(data.pose_names), ["ml", "ap", "si"]].to_numpy()
    np.testing.assert_allclose(eos, d[:, [2, 0, 1]], atol=1e-9)


def test_pf_translations_invalid_raises(subject, models):
    data, _ = subject
    with pytest.raises(ValueError, match="pf_translations"):
        predict_subject(
            data.subject, models, data.pose_names, data.tf_flexion_deg, data.T_femur_tibia,
            data.T_femur_patella, data.T_femur_acs, data.T_tibia_acs, data.T_patella_acs, GRID,
            pf_translations="floating",
        )
    with pytest.raises(ValueError, match="translations"):
        measures_from_relative_poses(
            data.T_femur_tibia, data.T_femur_patella, data.T_femur_acs, data.T_tibia_acs,
            data.T_patella_acs, pf_translations="Femur",
        )


def test_measures_from_relative_poses_default_is_jcs(subject):
    data, _ = subject
    args = (data.T_femur_tibia, data.T_femur_patella, data.T_femur_acs, data.T_tibia_acs,
            data.T_patella_acs)
    np.testing.assert_array_equal(
        measures_from_relative_poses(*args),
        measures_from_relative_poses(*args, pf_translations="jcs"),
    )


def test_unreachable_tf_flexion_leaves_that_model_out_only(subject, models, monkeypatch):
    """A TF axis that cannot reach some flexions: no rows there for its models, others intact."""
    from kneepipe.models.base import TFFlexionUnreachable

    data, _ = subject
    ma_tf = models["ma-ma"].tf
    limit = float(np.sort(data.tf_flexion_deg)[-2]) + 0.5  # the deepest pose is out of reach
    real_pose = type(ma_tf).pose

    def limited(self, th):
        th = np.atleast_1d(th)
        if self is ma_tf and np.any(th > limit):
            raise TFFlexionUnreachable("axis cannot reach")
        return real_pose(self, th)

    monkeypatch.setattr(type(ma_tf), "pose", limited)
    kin, curves, gaps = _predict(data, models)
    deepest = data.pose_names[int(np.argmax(data.tf_flexion_deg))]
    for mid in ("ma-hinge", "ma-ma"):
        assert gaps["unreachable_poses"][mid] == [deepest]
        assert deepest not in set(kin.loc[kin["source"] == mid, "pose"])
        assert curves.loc[curves["source"] == mid, "tf_flexion_deg"].max() <= limit
        assert all(g > limit for g in gaps[mid])
    for mid in ("hinge-hinge", "int-ma"):
        assert (kin["source"] == mid).sum() == len(data.pose_names) * 12
    assert kin["value"].notna().all()


def test_unclosable_tendon_at_a_pose_leaves_that_model_out_only(subject, models, monkeypatch):
    data, _ = subject
    pf = models["hinge-hinge"].pf
    limit = float(np.sort(data.tf_flexion_deg)[-2]) + 0.5
    real_pose = type(pf).pose

    def no_root_deep(self, th, T_ft, *, on_no_root="raise"):
        out = real_pose(self, th, T_ft, on_no_root=on_no_root)
        if self is pf:
            out = out.copy()
            out[np.atleast_1d(th) > limit] = np.nan
        return out

    monkeypatch.setattr(type(pf), "pose", no_root_deep)
    kin, _, gaps = _predict(data, models)
    deepest = data.pose_names[int(np.argmax(data.tf_flexion_deg))]
    affected = [m for m in PAPER_IDS if models[m].pf is pf]
    assert affected and set(gaps["unreachable_poses"]) == set(affected)
    for mid in affected:
        assert deepest not in set(kin.loc[kin["source"] == mid, "pose"])
    assert kin["value"].notna().all()
