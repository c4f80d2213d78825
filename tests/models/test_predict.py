"""Tidy kinematics and curves of one subject (kneepipe.models.predict)."""

from __future__ import annotations

import numpy as np
import pandas as pd
from conftest import GRID, PAPER_IDS

from kneepipe.models.predict import COLUMNS, MEASURES, flexion_grid_deg, predict_subject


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
