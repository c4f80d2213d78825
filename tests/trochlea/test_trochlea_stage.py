"""The trochlea stage end to end on the synthetic knee written in the output layout."""

from __future__ import annotations

import json
import warnings

import numpy as np
import pytest
import trimesh

from kneepipe.config import config_from_dict
from kneepipe.errors import InputError
from kneepipe.geometry.transforms import transform_from_params
from kneepipe.paths import StudyPaths
from kneepipe.stages import trochlea as stage

SUBJECT = "S01"


def _write_subject(knee, tmp_path, *, poses=None, facet_rule="free"):
    cfg = config_from_dict(
        {
            "study": "t",
            "subjects": {"root": str(tmp_path / "subjects")},
            "output": str(tmp_path / "out"),
            "trochlea": {"gap_margin_mm": 1.5, "facet_rule": facet_rule},
        },
        check_files=False,
    )
    (tmp_path / "subjects" / SUBJECT).mkdir(parents=True, exist_ok=True)
    paths = StudyPaths.from_config(cfg)
    for bone, (v, f) in {
        "femur": (knee.femur_v, knee.femur_f),
        "patella": (knee.patella_v, knee.patella_f),
        "tibia": (knee.tibia_v, knee.tibia_f),
    }.items():
        dest = paths.canonical_mesh(SUBJECT, bone)
        dest.parent.mkdir(parents=True, exist_ok=True)
        trimesh.Trimesh(v, f, process=False).export(dest)
    lm = {"units": "mm", "landmarks": {"femur": {k: list(v) for k, v in knee.landmarks.items()}}}
    # a landmark given as a patch (list of points): its mean is used
    lm["landmarks"]["femur"]["hip_centre"] = [
        list(knee.landmarks["hip_centre"] + d) for d in ([1.0, 0, 0], [-1.0, 0, 0])
    ]
    paths.canonical_landmarks(SUBJECT).write_text(json.dumps(lm))
    rng = np.random.default_rng(7)
    for pose in poses or knee.patella_angle:
        T_wf = transform_from_params(np.concatenate([rng.normal(0, 0.5, 3), rng.normal(0, 100, 3)]))
        doc = {
            "bones": {
                "femur": {"T_world_bone": T_wf.tolist()},
                "patella": {
                    "T_world_bone": (T_wf @ knee.T_femur_patella(knee.patella_angle[pose])).tolist()
                },
                "tibia": {
                    "T_world_bone": (T_wf @ knee.T_femur_tibia(knee.tibia_angle[pose])).tolist()
                },
            }
        }
        dest = paths.registered_pose(SUBJECT, pose)
        dest.parent.mkdir(parents=True, exist_ok=True)
        dest.write_text(json.dumps(doc))
    return cfg, paths


def test_stage_contract_and_outputs(knee, tmp_path):
    cfg, paths = _write_subject(knee, tmp_path)
    assert stage.STAGE == "trochlea" and stage.PER_SUBJECT is True
    s = stage.settings(cfg)
    assert set(json.loads(json.dumps(s.values()))) == {"trochlea", "poses"}
    assert stage._calibration_pair(s) == ("EOS_0", "EOS_90")
    ins = stage.inputs(cfg, paths, SUBJECT)
    assert paths.registered_pose(SUBJECT, "EOS_0") in ins
    assert paths.canonical_landmarks(SUBJECT) in ins
    outs = stage.outputs(cfg, paths, SUBJECT)
    summary = stage.run(s, paths, SUBJECT)  # the runner hands run only the declared settings
    assert all(p.is_file() for p in outs)
    assert summary["hinge_angle_to_epicondylar_deg"] < 1e-3

    fits = json.loads(paths.trochlea_fits(SUBJECT).read_text())
    assert set(fits["axes"]) == {"hinge", "efc", "ffc", "tf_extension", "tf_flexion"}
    for name, surf in fits["surfaces"].items():
        for key in ("point", "direction", "radius", "rms_mm", "n_points", "axis_sd_deg"):
            assert key in surf, (name, key)
        assert surf["fit_points"] == "dense", name  # automatic: selection rule 6
        # fitted to Phong-tessellated samples between the (float32 PLY) vertices (selection
        # rule 6): exact to fourth order in the edge angle, ~2e-4 mm on this 20 mm cylinder
        assert surf["radius"] == pytest.approx(20.0 if name.endswith("medial") else 24.0, abs=1e-3)
        np.testing.assert_allclose(surf["direction"], knee.axis_dir, atol=1e-5)
    for entry in fits["axes"].values():
        for side in ("medial_centre", "lateral_centre"):
            c = knee.model_points(np.array([entry[side]]))[0]
            np.testing.assert_allclose(c[:2], 0.0, atol=1e-4)
    sel = json.loads(paths.trochlea_selections(SUBJECT).read_text())
    assert sel["surfaces"]["hinge_medial"]["source"] == "auto"
    # default hinge poses: every active pose with a registration
    poses = ["EOS_0", "EOS_20", "EOS_45", "EOS_60", "EOS_90"]
    assert sel["surfaces"]["hinge_medial"]["poses"] == poses
    hinge = set(sel["surfaces"]["hinge_medial"]["vertex_ids"])
    ext_flex = set(sel["surfaces"]["efc_medial"]["vertex_ids"]) | set(
        sel["surfaces"]["ffc_medial"]["vertex_ids"]
    )
    assert ext_flex < hinge
    assert sel["surfaces"]["efc_medial"]["info"]["EOS_0"]["gap_margin_mm"] == 1.5
    png = paths.trochlea_qc(SUBJECT).read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n"


def test_the_facet_rule_reaches_the_fits_and_the_cache_key(knee, tmp_path):
    cfg, paths = _write_subject(knee, tmp_path, facet_rule="efc-constrained-bounded")
    default, _ = _write_subject(knee, tmp_path / "default")
    assert stage.settings(cfg).hash() != stage.settings(default).hash()
    stage.run(stage.settings(cfg), paths, SUBJECT)
    fits = json.loads(paths.trochlea_fits(SUBJECT).read_text())
    for name, surf in fits["surfaces"].items():
        free = name.startswith("hinge")
        assert surf["fit"] == ("free" if free else "ml_constrained"), name
        # the knee's facets are cylinders about the epicondylar axis: every rule recovers them
        assert surf["radius"] == pytest.approx(20.0 if name.endswith("medial") else 24.0, abs=1e-3)


def test_user_selection_overrides(knee, knee_selections, tmp_path):
    cfg, paths = _write_subject(knee, tmp_path)
    ids = [int(i) for i in knee_selections["efc_medial"].vertex_ids[::2]]
    lateral = [int(i) for i in knee_selections["efc_lateral"].vertex_ids]
    folder = paths.inputs(SUBJECT).folder
    trimesh.PointCloud(knee.femur_v[lateral]).export(folder / "efc_lateral.ply")
    (folder / "selections.json").write_text(
        json.dumps(
            {
                "surfaces": {
                    "efc_medial": {"vertex_ids": ids},
                    "efc_lateral": {"mesh": "efc_lateral.ply", "tolerance_mm": 1e-3},
                }
            }
        )
    )
    assert folder / "selections.json" in stage.inputs(cfg, paths, SUBJECT)
    assert folder / "efc_lateral.ply" in stage.inputs(cfg, paths, SUBJECT)
    stage.run(cfg, paths, SUBJECT)
    sel = json.loads(paths.trochlea_selections(SUBJECT).read_text())["surfaces"]
    assert sel["efc_medial"]["source"] == "user" and sel["efc_medial"]["vertex_ids"] == ids
    assert sel["efc_lateral"]["source"] == "user"
    assert sel["efc_lateral"]["vertex_ids"] == lateral
    assert sel["ffc_medial"]["source"] == "auto"
    fits = json.loads(paths.trochlea_fits(SUBJECT).read_text())
    assert fits["surfaces"]["efc_medial"]["n_points"] == len(ids)
    assert fits["surfaces"]["efc_medial"]["fit_points"] == "vertices"
    assert fits["surfaces"]["efc_lateral"]["fit_points"] == "vertices"
    assert fits["surfaces"]["ffc_medial"]["fit_points"] == "dense"
    # the extent sensitivity is measured on automatic dense patches only
    assert fits["surfaces"]["ffc_medial"]["centre_sensitivity_mm_per_mm"] >= 0.0
    assert "centre_sensitivity_mm_per_mm" not in fits["surfaces"]["efc_medial"]


def test_user_selection_errors(knee, tmp_path):
    cfg, paths = _write_subject(knee, tmp_path)
    f = paths.inputs(SUBJECT).folder / "selections.json"
    f.write_text(json.dumps({"surfaces": {"efc_medail": {"vertex_ids": [1, 2]}}}))
    with pytest.raises(InputError, match="did you mean 'efc_medial'"):
        stage.run(cfg, paths, SUBJECT)
    f.write_text(json.dumps({"surfaces": {"efc_medial": {"vertex_ids": [10**9]}}}))
    with pytest.raises(InputError, match="out of range"):
        stage.run(cfg, paths, SUBJECT)


def test_missing_inputs_are_input_errors(knee, tmp_path):
    cfg, paths = _write_subject(knee, tmp_path, poses=["EOS_0"])
    with pytest.raises(InputError, match="registered pose is missing"):
        stage.run(cfg, paths, SUBJECT)
    cfg, paths = _write_subject(knee, tmp_path)
    paths.canonical_landmarks(SUBJECT).write_text(json.dumps({"landmarks": {"femur": {}}}))
    with pytest.raises(InputError, match="medial_epicondyle"):
        stage.run(cfg, paths, SUBJECT)


def test_too_few_points_is_an_input_error(knee, tmp_path):
    cfg, paths = _write_subject(knee, tmp_path)
    # move the patella far away at the flexion pose: nothing faces it within gap + margin
    doc = json.loads(paths.registered_pose(SUBJECT, "EOS_90").read_text())
    T = np.array(doc["bones"]["patella"]["T_world_bone"])
    T[:3, 3] += 500.0
    doc["bones"]["patella"]["T_world_bone"] = T.tolist()
    paths.registered_pose(SUBJECT, "EOS_90").write_text(json.dumps(doc))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        with pytest.raises(InputError, match="ffc_medial"):
            stage.run(cfg, paths, SUBJECT)


def _strict_json(text: str):
    def reject(name):
        raise ValueError(f"non-standard JSON constant {name}")

    return json.loads(text, parse_constant=reject)


def test_hinge_pose_facing_nothing_on_one_side_writes_valid_json(knee, tmp_path):
    # tilt the patella at EOS_45 about the groove direction through its lateral patch: the
    # medial patch lifts off and faces nothing (side gap undefined), the lateral one stays in
    # contact; the hinge still has both sides from the other poses, so the stage completes
    # and selections.json records the undefined gap as null (not inf, which is not JSON)
    from scipy.spatial.transform import Rotation

    from kneepipe.geometry.transforms import make_transform

    cfg, paths = _write_subject(knee, tmp_path)
    a = np.radians(knee.patella_angle["EOS_45"])
    tangent = np.array([-np.sin(a), np.cos(a), 0.0])
    c = np.array([29.0 * np.cos(a), 29.0 * np.sin(a), 9.5])  # lateral patch centre (model)
    R = Rotation.from_rotvec(np.radians(45.0) * tangent).as_matrix()
    tilt = knee.T_femur_model @ make_transform(R, c - R @ c) @ np.linalg.inv(knee.T_femur_model)
    ppath = paths.registered_pose(SUBJECT, "EOS_45")
    doc = json.loads(ppath.read_text())
    T_wf = np.array(doc["bones"]["femur"]["T_world_bone"])
    T_fp = tilt @ knee.T_femur_patella(knee.patella_angle["EOS_45"])
    doc["bones"]["patella"]["T_world_bone"] = (T_wf @ T_fp).tolist()
    ppath.write_text(json.dumps(doc))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        stage.run(cfg, paths, SUBJECT)
    sel = _strict_json(paths.trochlea_selections(SUBJECT).read_text())
    info = sel["surfaces"]["hinge_medial"]["info"]["EOS_45"]
    assert info["medial"]["side_gap_mm"] is None and info["medial"]["threshold_mm"] is None
    assert info["medial"]["n_vertices"] == 0
    assert info["lateral"]["side_gap_mm"] > 0 and info["lateral"]["n_vertices"] > 0
    fits = _strict_json(paths.trochlea_fits(SUBJECT).read_text())
    assert fits["surfaces"]["hinge_medial"]["n_points"] > 0
