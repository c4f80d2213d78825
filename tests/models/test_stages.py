"""The calibrate and predict stages on a synthetic subject written in the output layout."""

from __future__ import annotations

import json

import numpy as np
import pandas as pd
import pytest
import trimesh
from conftest import PAPER_IDS
from scipy.spatial.transform import Rotation

from kneepipe.config import config_from_dict
from kneepipe.errors import ConfigError, InputError
from kneepipe.geometry.transforms import make_transform
from kneepipe.models.synthetic import synthetic_subject
from kneepipe.paths import StudyPaths
from kneepipe.stages import calibrate, predict


def _write_subject(paths: StudyPaths, subject: str, seed: int) -> None:
    data, _ = synthetic_subject(seed, subject=subject)
    rng = np.random.default_rng(100 + seed)
    for k, pose in enumerate(data.pose_names):
        T_wf = make_transform(Rotation.random(random_state=rng).as_matrix(),
                              rng.uniform(-300, 300, 3))
        doc = {"bones": {
            "femur": {"T_world_bone": T_wf, "flagged": False},
            "tibia": {"T_world_bone": T_wf @ data.T_femur_tibia[k], "flagged": k == 2},
            "patella": {"T_world_bone": T_wf @ data.T_femur_patella[k], "flagged": False},
        }}
        p = paths.registered_pose(subject, pose)
        p.parent.mkdir(parents=True, exist_ok=True)
        p.write_text(json.dumps(doc, default=lambda a: a.tolist()))
    fits = {"surfaces": {}, "axes": {
        name: {"medial_centre": m.tolist(), "lateral_centre": lat.tolist()}
        for name, (m, lat) in data.axes.items()
    }}
    paths.trochlea_fits(subject).parent.mkdir(parents=True, exist_ok=True)
    paths.trochlea_fits(subject).write_text(json.dumps(fits))
    lms = {"units": "mm", "landmarks": {
        b: {n: v.tolist() for n, v in pts.items()} for b, pts in data.landmarks.items()
    }}
    paths.canonical_landmarks(subject).parent.mkdir(parents=True, exist_ok=True)
    paths.canonical_landmarks(subject).write_text(json.dumps(lms))
    # stand-in canonical meshes for predict's plausibility checks (their values are not tested
    # here: tests/models/test_plausibility.py)
    for bone, radius in (("femur", 40.0), ("patella", 12.0)):
        trimesh.creation.icosphere(subdivisions=2, radius=radius).export(
            paths.canonical_mesh(subject, bone)
        )


@pytest.fixture
def study(tmp_path):
    (tmp_path / "subjects").mkdir()
    cfg = config_from_dict(
        {"study": "t", "subjects": {"root": str(tmp_path / "subjects")},
         "output": str(tmp_path / "out")},
        tmp_path / "study.yaml", check_files=False,
    )
    paths = StudyPaths.from_config(cfg)
    for i, s in enumerate(("S01", "S02")):
        _write_subject(paths, s, i)
    return cfg, paths


def test_stage_modules_follow_the_contract(study):
    cfg, paths = study
    for mod in (calibrate, predict):
        assert mod.PER_SUBJECT is True
        json.dumps(mod.settings(cfg).values())
        assert all(p.is_file() for p in mod.inputs(cfg, paths, "S01") if mod is calibrate)


def test_calibrate_predict_gather(study):
    cfg, paths = study
    for s in ("S01", "S02"):
        summary = calibrate.run(calibrate.settings(cfg), paths, s)
        assert summary["models"] == list(PAPER_IDS)
        assert summary["flagged"] == ["EOS_45/tibia"]
        doc = json.loads(paths.models_file(s).read_text())
        assert set(doc["tf"]) == {"hinge", "ma", "int"} and set(doc["pf"]) == {"hinge", "ma"}
        psum = predict.run(predict.settings(cfg), paths, s)
        assert psum["curve_gaps_deg"] == {}
        assert all(p.is_file() for p in predict.outputs(cfg, paths, s))
        checks = json.loads(paths.prediction_checks(s).read_text())
        assert set(checks["models"]) == set(PAPER_IDS)  # every model checked at every pose
        assert all(len(poses) == 5 for poses in checks["models"].values())
    out = predict.gather(cfg, paths, ["S01", "S02"])
    kin = pd.read_csv(paths.kinematics, keep_default_na=False)
    assert out["rows"] == len(kin) == 2 * 7 * 5 * 12
    assert set(kin["subject"].astype(str)) == {"S01", "S02"}
    curves = pd.read_csv(paths.curves, keep_default_na=False)
    assert len(curves) == 2 * 6 * 131 * 12 and (curves["pose"] == "").all()
    # Calibration reproduction survives the files: ma-ma equals EOS at EOS_0 and EOS_90.
    wide = kin.pivot_table(index=["subject", "source", "pose"], columns="measure", values="value")
    for pose in ("EOS_0", "EOS_90"):
        np.testing.assert_allclose(wide.loc[("S01", "ma-ma", pose)], wide.loc[("S01", "EOS", pose)],
                                   atol=1e-6)


def test_missing_fits_axis_is_a_clear_error(study):
    cfg, paths = study
    f = paths.trochlea_fits("S01")
    doc = json.loads(f.read_text())
    del doc["axes"]["efc"]
    f.write_text(json.dumps(doc))
    with pytest.raises(Exception, match=r"S01.*efc"):
        calibrate.run(cfg, paths, "S01")


def test_missing_pose_file_is_an_input_error(study):
    cfg, paths = study
    paths.registered_pose("S01", "EOS_45").unlink()
    with pytest.raises(InputError, match="registered pose is missing"):
        calibrate.run(cfg, paths, "S01")


def _config(tmp_path, **kinematics):
    raw = {"study": "t", "subjects": {"root": str(tmp_path / "subjects")},
           "output": str(tmp_path / "out")}
    if kinematics:
        raw["kinematics"] = kinematics
    return config_from_dict(raw, tmp_path / "study.yaml", check_files=False)


def test_pf_translations_is_in_the_predict_cache_key_not_calibrate(study, tmp_path):
    cfg, _ = study
    femur = _config(tmp_path, pf_translations="femur")
    assert cfg.kinematics.pf_translations == "jcs"
    assert predict.settings(cfg).values()["kinematics.pf_translations"] == "jcs"
    assert predict.settings(femur).values()["kinematics.pf_translations"] == "femur"
    assert predict.settings(cfg).hash() != predict.settings(femur).hash()
    assert calibrate.settings(cfg).hash() == calibrate.settings(femur).hash()


def test_predict_stage_with_femur_translations(study, tmp_path):
    cfg, paths = study
    calibrate.run(cfg, paths, "S01")
    models_json = paths.models_file("S01").read_text()
    predict.run(cfg, paths, "S01")
    kin_j = pd.read_csv(paths.subject_kinematics("S01"), keep_default_na=False)
    cur_j = pd.read_csv(paths.subject_curves("S01"), keep_default_na=False)
    femur = _config(tmp_path, pf_translations="femur")
    assert StudyPaths.from_config(femur).models_file("S01") == paths.models_file("S01")
    summary = predict.run(femur, paths, "S01")
    assert summary["pf_translations"] == "femur"
    assert paths.models_file("S01").read_text() == models_json  # calibration untouched
    kin_f = pd.read_csv(paths.subject_kinematics("S01"), keep_default_na=False)
    cur_f = pd.read_csv(paths.subject_curves("S01"), keep_default_na=False)
    angles_tf = ["flexion", "rotation", "tilt", "tf_flexion", "tf_adduction",
                 "tf_internal_rotation", "tf_medial", "tf_anterior", "tf_proximal"]
    for a, b in ((kin_j, kin_f), (cur_j, cur_f)):
        keys = ["subject", "source", "pose", "tf_flexion_deg", "measure"]
        pd.testing.assert_frame_equal(a[keys], b[keys])
        same = a["measure"].isin(angles_tf).to_numpy()
        np.testing.assert_array_equal(a["value"][same], b["value"][same])  # identical
        moved = a["measure"].isin(["ap", "si"]).to_numpy()
        assert not np.allclose(a["value"][moved], b["value"][moved], atol=1e-3)
    wj = kin_j.pivot_table(index=["source", "pose"], columns="measure", values="value")
    wf = kin_f.pivot_table(index=["source", "pose"], columns="measure", values="value")
    diff = wj.xs("EOS_90", level="pose")[["ap", "si"]] - wf.xs("EOS_90", level="pose")[["ap", "si"]]
    assert (np.hypot(diff["ap"], diff["si"]) > 5.0).all()


def test_invalid_pf_translations_is_a_config_error(tmp_path):
    (tmp_path / "subjects").mkdir(exist_ok=True)
    with pytest.raises(ConfigError, match="pf_translations"):
        _config(tmp_path, pf_translations="floating")


def test_a_model_that_cannot_be_calibrated_is_undefined_not_a_lost_subject(study, monkeypatch):
    """A PF moving axis whose rigid tendon flips branch (seen on 6 of 100 cohort subjects)
    leaves its three models undefined, with the reason; the PF hinge models stay."""
    import kneepipe.models as models_pkg
    from kneepipe.models.base import ModelError

    original = models_pkg.build_pf_model

    def flipping(name, data, **kw):
        if name == "ma":
            raise ModelError("PF moving axis: the EOS_90 patella lies on the other branch")
        return original(name, data, **kw)

    cfg, paths = study
    monkeypatch.setattr(models_pkg, "build_pf_model", flipping)
    summary = calibrate.run(cfg, paths, "S01")
    assert summary["models"] == ["hinge-hinge", "ma-hinge", "int-hinge"]
    assert set(summary["undefined"]) == {"hinge-ma", "ma-ma", "int-ma"}
    assert "other branch" in summary["undefined"]["ma-ma"]
    psum = predict.run(cfg, paths, "S01")
    assert set(psum["undefined"]) == {"hinge-ma", "ma-ma", "int-ma"}
    kin = pd.read_csv(paths.subject_kinematics("S01"), keep_default_na=False)
    assert set(kin["source"]) == {"EOS", "hinge-hinge", "ma-hinge", "int-hinge"}
    from kneepipe import qc

    found = qc.calibrate_findings("S01", json.loads(paths.models_file("S01").read_text()))
    assert {f.bone for f in found} == {"hinge-ma", "ma-ma", "int-ma"}
    table = qc.decide(found, {}).table
    assert set(table["action"]) == {
        "that model has no values for the subject (its statistics use the others)"
    }


def test_every_model_failing_is_still_an_error(study, monkeypatch):
    import kneepipe.models as models_pkg
    from kneepipe.models.base import ModelError

    def failing(name, data, **kw):
        raise ModelError(f"PF {name}: no tendon root")

    cfg, paths = study
    monkeypatch.setattr(models_pkg, "build_pf_model", failing)
    with pytest.raises(ModelError, match="S01: PF hinge: no tendon root"):
        calibrate.run(cfg, paths, "S01")


def test_functional_models_through_calibrate_and_predict(study, tmp_path):
    """The issue-21 models in models.ids: models.json round trip, leave-one-out rows and
    summary, the paper's models' rows unchanged by their presence."""
    _, paths = study
    new = ["fha-fha", "fhas-fhas", "mfha-ma5", "sara-hinge"]
    raw = {"study": "t", "subjects": {"root": str(tmp_path / "subjects")},
           "output": str(tmp_path / "out"), "models": {"ids": [*PAPER_IDS, *new]}}
    cfg = config_from_dict(raw, tmp_path / "study.yaml", check_files=False)
    paper_cfg = _config(tmp_path)
    calibrate.run(paper_cfg, paths, "S01")
    predict.run(paper_cfg, paths, "S01")
    paper_kin = pd.read_csv(paths.subject_kinematics("S01"), keep_default_na=False)
    summary = calibrate.run(cfg, paths, "S01")
    assert summary["models"] == [*PAPER_IDS, *new] and summary["undefined"] == {}
    doc = json.loads(paths.models_file("S01").read_text())
    assert set(doc["tf"]["mfha"]["params"]["leave_one_out"]) == {"EOS_20", "EOS_45", "EOS_60"}
    psum = predict.run(cfg, paths, "S01")
    assert psum["leave_one_out"] == {m: ["EOS_20", "EOS_45", "EOS_60"]
                                     for m in ("mfha-ma5", "sara-hinge")}
    kin = pd.read_csv(paths.subject_kinematics("S01"), keep_default_na=False)
    assert set(kin["source"]) == {"EOS", *PAPER_IDS, *new}
    pd.testing.assert_frame_equal(
        kin[kin["source"].isin(["EOS", *PAPER_IDS])].reset_index(drop=True), paper_kin,
        check_exact=True,
    )


def test_delp_model_reads_the_users_opensim_file_at_calibration(study, tmp_path):
    from test_coupled import write_osim

    _, paths = study
    osim = write_osim(tmp_path / "toy.osim")
    raw = {"study": "t", "subjects": {"root": str(tmp_path / "subjects")},
           "output": str(tmp_path / "out"),
           "models": {"ids": ["delp-ma", "hinge-hinge"], "opensim_knee": str(osim)}}
    cfg = config_from_dict(raw, tmp_path / "study.yaml", check_files=False)
    assert osim in calibrate.inputs(cfg, paths, "S01")
    assert calibrate.settings(cfg).values()["models.opensim_knee"] == str(osim.resolve())
    assert calibrate.settings(_config(tmp_path)).values()["models.opensim_knee"] is None
    view = calibrate.settings(cfg)
    assert calibrate.run(view, paths, "S01")["models"] == ["delp-ma", "hinge-hinge"]
    doc = json.loads(paths.models_file("S01").read_text())
    assert doc["tf"]["delp"]["params"]["ty_m"] == [-0.42, -0.41, -0.40, -0.396, -0.395]
    predict.run(cfg, paths, "S01")
    kin = pd.read_csv(paths.subject_kinematics("S01"), keep_default_na=False)
    assert (kin["source"] == "delp-ma").sum() == 5 * 12


def test_fourbar_and_the_delp_sd_variant_through_calibrate_and_predict(study, tmp_path):
    """fourbar: leave-one-out fits in models.json and in predict; models.coupling_sd reaches the
    delp model through the stage's declared settings; the paper's rows are unchanged."""
    from test_coupled import write_osim

    _, paths = study
    paper_cfg = _config(tmp_path)
    calibrate.run(paper_cfg, paths, "S01")
    predict.run(paper_cfg, paths, "S01")
    paper_kin = pd.read_csv(paths.subject_kinematics("S01"), keep_default_na=False)
    osim = write_osim(tmp_path / "toy.osim")
    raw = {"study": "t", "subjects": {"root": str(tmp_path / "subjects")},
           "output": str(tmp_path / "out"),
           "models": {"ids": [*PAPER_IDS, "fourbar-ma", "delp-ma"], "opensim_knee": str(osim),
                      "coupling_sd": 2.0}}
    cfg = config_from_dict(raw, tmp_path / "study.yaml", check_files=False)
    view = calibrate.settings(cfg)
    assert view.values()["models.coupling_sd"] == 2.0
    summary = calibrate.run(view, paths, "S01")
    assert summary["models"] == [*PAPER_IDS, "fourbar-ma", "delp-ma"]
    doc = json.loads(paths.models_file("S01").read_text())
    assert set(doc["tf"]["fourbar"]["params"]["leave_one_out"]) == {"EOS_20", "EOS_45", "EOS_60"}
    assert doc["tf"]["delp"]["params"]["coupling_sd"] == 2.0
    psum = predict.run(cfg, paths, "S01")
    assert psum["leave_one_out"] == {"fourbar-ma": ["EOS_20", "EOS_45", "EOS_60"]}
    kin = pd.read_csv(paths.subject_kinematics("S01"), keep_default_na=False)
    pd.testing.assert_frame_equal(
        kin[kin["source"].isin(["EOS", *PAPER_IDS])].reset_index(drop=True), paper_kin,
        check_exact=True,
    )
    assert (kin["source"] == "fourbar-ma").sum() == 5 * 12
