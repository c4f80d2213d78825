"""The pipeline's own artefacts: one typed reader and writer each, schema-validated.

Each artefact round-trips byte for byte; a missing field, a wrong type, an unknown key or an
unknown schema version is an InputError naming the file, the field and the fix; a writer refuses
a document its reader would refuse and then writes nothing.
"""

from __future__ import annotations

import copy
import json
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import pytest

from kneepipe.errors import InputError
from kneepipe.io.artefacts import (
    read_registered_pose,
    read_registered_pose_file,
    write_registered_pose,
)
from kneepipe.io.atomic import dumps_json
from kneepipe.io.models_file import read_models_file, write_models_file
from kneepipe.io.study_files import (
    read_evaluation_meta,
    read_excluded_subjects,
    read_import_side,
    read_prediction_checks,
    write_evaluation_meta,
    write_excluded_subjects,
    write_prediction_checks,
)
from kneepipe.io.tables import (
    COLUMNS,
    read_curves,
    read_kinematics,
    read_stage_table,
    write_table,
)
from kneepipe.io.trochlea_fits import read_trochlea_fits, write_trochlea_fits
from kneepipe.models.predict import COLUMNS as PREDICT_COLUMNS

ROT = [[0.0, -1.0, 0.0, 10.5], [1.0, 0.0, 0.0, -3.25], [0.0, 0.0, 1.0, 700.0], [0.0, 0.0, 0.0, 1.0]]


def _fits() -> dict[str, Any]:
    surface = {
        "point": [-79.6, 25.7, 58.0], "direction": [-0.93, 0.07, 0.35], "radius": 28.98,
        "rms_mm": 0.21, "n_points": 4127, "axis_sd_deg": 0.08, "radius_sd_mm": 0.02,
        "converged": True, "iterations": 87, "warnings": [], "centre": [-79.6, 25.7, 58.0],
        "seed": "ml-30", "fit": "free", "fit_reason": "", "fit_points": "dense",
    }  # fmt: skip
    return {
        "units": "mm", "frame": "femur_mesh", "subject": "S01",
        "ml_direction": np.array([1.0, 0.0, 0.0]), "extension_pose": "EOS_0",
        "flexion_pose": "EOS_90", "hinge_poses": ["EOS_0", "EOS_90"],
        "surfaces": {"efc_medial": surface, "efc_lateral": {**surface, "fit_points": "vertices"}},
        "axes": {"efc": {"medial_centre": [-20.0, 1.5, 3.0], "lateral_centre": [22.0, 1.0, 2.5]}},
        "warnings": ["efc_lateral: a warning"],
    }  # fmt: skip


def _models() -> dict[str, Any]:
    hinge = {"kind": "tf", "name": "hinge", "params": {"T_femur_axis": ROT, "theta0_deg": 3.2}}
    return {
        "subject": "S01", "units": "mm, deg", "frame": "femur mesh frame",
        "model_ids": ["hinge-hinge"], "moving_axis_offset": "interpolate",
        "calibration": {"poses": ["EOS_0", "EOS_90"],
                        "tf_flexion_deg": {"EOS_0": 3.17, "EOS_90": 88.98},
                        "extension_pose": "EOS_0", "flexion_pose": "EOS_90"},
        "tf": {"hinge": hinge}, "pf": {"hinge": {**hinge, "kind": "pf"}},
        "undefined": {"ma-ma": "no tendon root"},
    }  # fmt: skip


def _pose() -> dict[str, Any]:
    bone = {
        "T_world_bone": ROT,
        "views": {"frontal": {"rms_mm": 0.29, "p95_mm": 0.57, "n_points": 365}},
        "iterations": 12, "converged": True, "seconds": 0.85, "flagged": False, "init": "auto",
        "flag_reasons": [],
        "uncertainty": {"vertex_rms_mm": 0.17, "rotation_sd_deg": 0.16, "translation_sd_mm": 0.08},
        "competitor": None,
    }  # fmt: skip
    flagged = {**bone, "flagged": True, "flag_reasons": ["ambiguous"], "uncertainty": None,
               "competitor": {"z": 0.5, "pf_change": {"ml": 1.0}}}  # fmt: skip
    return {"bones": {"femur": bone, "tibia": bone, "patella": flagged},
            "checks": {"tf_flexion_deg": 3.1}, "missing": {}}  # fmt: skip


def _checks() -> dict[str, Any]:
    return {
        "units": "mm", "limits": {"pf_gap_max_mm": 12.0, "penetration_max_mm": 5.0},
        "models": {"hinge-hinge": {"EOS_0": {"gap_mm": 5.3, "penetration_mm": 0.0}}},
        "implausible": [{"model": "ma-ma", "pose": "EOS_45", "reason": "too far"}],
    }  # fmt: skip


def _meta() -> dict[str, Any]:
    return {
        "kneepipe_version": "0.1.0", "kinematics_csv": "/x/kinematics.csv", "reference": "EOS",
        "evaluation_poses": ["EOS_20"], "all_poses": ["EOS_0", "EOS_20"], "models": ["ma-ma"],
        "measures": ["ml"], "alpha": 0.05, "family": 18, "per_test_alpha": 0.05 / 18,
        "n_subjects": 2, "n_per_cell": {"ml/EOS_20": 2}, "dropped_listwise": {"ml/EOS_20": ["S3"]},
        "excluded": {"S01": "QC"}, "mean_diff_sign": "model - reference",
        "posthoc_sign": "level_i - level_j", "excluded_poses": {"S03/EOS_45": "flagged"},
    }  # fmt: skip


# (document, writer, reader, what recreates the file)
ARTEFACTS: dict[str, tuple[Callable, Callable, Callable, str]] = {
    "fits.json": (_fits, write_trochlea_fits, lambda p: read_trochlea_fits(p, "S01"),
                  "re-run `kneepipe trochlea --force --subject S01`"),
    "models.json": (_models, write_models_file, lambda p: read_models_file(p, "S01"),
                    "re-run `kneepipe calibrate --force --subject S01`"),
    "EOS_0.json": (_pose, write_registered_pose, read_registered_pose_file,
                   "re-run `kneepipe register --force`"),
    "checks.json": (_checks, write_prediction_checks, lambda p: read_prediction_checks(p, "S01"),
                    "re-run `kneepipe predict --force --subject S01`"),
    "meta.json": (_meta, write_evaluation_meta,
                  lambda p: read_evaluation_meta(p, "re-run `kneepipe evaluate --force`"),
                  "re-run `kneepipe evaluate --force`"),
}  # fmt: skip


@pytest.mark.parametrize("name", list(ARTEFACTS))
def test_round_trip_is_byte_identical(tmp_path: Path, name: str) -> None:
    make, write, read, _ = ARTEFACTS[name]
    doc = make()
    path = write(tmp_path / name, doc)
    assert path.read_text() == dumps_json(doc)  # the writer writes the stage's document as is
    back = read(path)
    assert back.document() == json.loads(dumps_json(doc))
    again = write(tmp_path / f"again-{name}", back)  # the typed artefact written back
    assert again.read_bytes() == path.read_bytes()


def test_typed_values() -> None:
    fits = read_trochlea_fits(write_trochlea_fits(Path(_tmp()) / "fits.json", _fits()))
    m, lat = fits.finite_axes_mm()["efc"]
    np.testing.assert_array_equal(m, [-20.0, 1.5, 3.0])
    np.testing.assert_array_equal(lat, [22.0, 1.0, 2.5])
    assert fits.surfaces["efc_lateral"].fit_points == "vertices"
    assert fits.surfaces["efc_medial"].n_points == 4127
    pose = read_registered_pose(write_registered_pose(Path(_tmp()) / "p.json", _pose()))
    np.testing.assert_array_equal(pose.T_world_bone["tibia"], np.array(ROT))
    assert pose.flagged == {"patella"}
    models = read_models_file(write_models_file(Path(_tmp()) / "models.json", _models()))
    assert models.tf["hinge"].as_dict()["params"]["theta0_deg"] == 3.2
    assert models.undefined == {"ma-ma": "no tendon root"}


def _tmp() -> str:
    import tempfile

    return tempfile.mkdtemp()


def _edit(doc: dict, path: tuple, value: Any) -> dict:
    """``doc`` with the value at ``path`` replaced (``...``: deleted)."""
    doc = copy.deepcopy(json.loads(dumps_json(doc)))
    node = doc
    for key in path[:-1]:
        node = node[key]
    if value is ...:
        del node[path[-1]]
    else:
        node[path[-1]] = value
    return doc


# (artefact, location, new value (... deletes), field named, words of the problem)
BAD = [
    ("fits.json", ("axes", "efc", "lateral_centre"), ..., "axes.efc.lateral_centre",
     "missing (hand-edited, or written by an older kneepipe)"),
    ("fits.json", ("axes", "efc", "medial_centre", 1), "1.5", "axes.efc.medial_centre[1]",
     "expected a number, got str '1.5'"),
    ("fits.json", ("axes", "efc", "medial_centre"), [1.0, 2.0], "axes.efc.medial_centre",
     "too few numbers"),
    ("fits.json", ("surfaces", "efc_medial", "fit_points"), "all", "surfaces.efc_medial.fit_points",
     "expected one of dense, vertices, got 'all'"),
    ("fits.json", ("surfaces",), ..., "surfaces", "missing"),
    ("models.json", ("undefined",), ..., "undefined", "older kneepipe"),
    ("models.json", ("tf", "hinge", "kind"), "xx", "tf.hinge.kind", "expected one of tf, pf"),
    ("models.json", ("calibration", "tf_flexion_deg", "EOS_0"), None,
     "calibration.tf_flexion_deg.EOS_0", "expected a number, got NoneType None"),
    ("models.json", ("modle_ids",), ["hinge-hinge"], "modle_ids",
     "unknown key (did you mean 'model_ids'?)"),
    ("EOS_0.json", ("bones", "femur", "T_world_bone", 3), [0, 0, 0], "bones.femur.T_world_bone[3]",
     "too few numbers"),
    ("EOS_0.json", ("bones", "tibia", "flagged"), 1, "bones.tibia.flagged",
     "expected true or false, got int 1"),
    ("checks.json", ("implausible", 0, "pose"), ..., "implausible[0].pose", "missing"),
    ("meta.json", ("n_subjects",), 2.5, "n_subjects", "expected an integer"),
]  # fmt: skip


@pytest.mark.parametrize(("name", "loc", "value", "field", "words"), BAD)
def test_a_bad_file_names_the_file_the_field_and_the_fix(
    tmp_path: Path, name: str, loc: tuple, value: Any, field: str, words: str
) -> None:
    make, _, read, fix = ARTEFACTS[name]
    path = tmp_path / name
    path.write_text(json.dumps(_edit(make(), loc, value)))
    with pytest.raises(InputError) as err:
        read(path)
    assert err.value.path == path
    assert err.value.field == field
    assert words in err.value.problem
    assert err.value.fix == fix
    assert str(err.value).startswith(f"{path} [{field}]: ")


@pytest.mark.parametrize("name", list(ARTEFACTS))
def test_an_unknown_schema_version_is_refused(tmp_path: Path, name: str) -> None:
    make, _, read, fix = ARTEFACTS[name]
    path = tmp_path / name
    path.write_text(json.dumps({"schema_version": 2, **json.loads(dumps_json(make()))}))
    with pytest.raises(InputError, match="schema version 2; this kneepipe reads version 1") as e:
        read(path)
    assert e.value.field == "schema_version" and e.value.fix.startswith(fix)
    path.write_text(json.dumps({"schema_version": 1, **json.loads(dumps_json(make()))}))
    assert read(path).document() == json.loads(dumps_json(make()))  # version 1 written out


@pytest.mark.parametrize(
    ("text", "problem"),
    [("{not json", "is not valid JSON"), ("[1, 2]", "expected a JSON object, got list")],
)
def test_not_json_or_not_an_object(tmp_path: Path, text: str, problem: str) -> None:
    path = tmp_path / "fits.json"
    path.write_text(text)
    with pytest.raises(InputError, match=problem):
        read_trochlea_fits(path, "S01")


def test_a_missing_file_says_which_stage_makes_it(tmp_path: Path) -> None:
    with pytest.raises(InputError, match="trochlea fits is missing") as err:
        read_trochlea_fits(tmp_path / "fits.json", "S02")
    assert err.value.fix == "run `kneepipe trochlea --subject S02`"
    with pytest.raises(InputError, match="calibrated models is missing") as err:
        read_models_file(tmp_path / "models.json", "S02")
    assert err.value.fix == "run `kneepipe calibrate --subject S02`"


def test_a_writer_refuses_an_invalid_document_and_writes_nothing(tmp_path: Path) -> None:
    doc = _edit(_models(), ("undefined",), ...)
    with pytest.raises(ValueError, match="refusing to write an invalid calibrated models"):
        write_models_file(tmp_path / "models.json", doc)
    assert list(tmp_path.iterdir()) == []


def test_a_pose_file_without_the_bone_asked_for(tmp_path: Path) -> None:
    path = write_registered_pose(tmp_path / "p.json", _edit(_pose(), ("bones", "tibia"), ...))
    assert set(read_registered_pose(path, ("femur", "patella")).T_world_bone) == {
        "femur", "patella"
    }
    with pytest.raises(InputError, match="no pose of the tibia") as err:
        read_registered_pose(path)
    assert err.value.field == "bones.tibia.T_world_bone"
    not_rigid = _edit(_pose(), ("bones", "femur", "T_world_bone", 0, 0), 2.0)
    path.write_text(json.dumps(not_rigid))
    with pytest.raises(InputError, match="not a proper rotation") as err:
        read_registered_pose(path)
    assert err.value.field == "bones.femur.T_world_bone"


def test_excluded_subjects_and_the_import_side(tmp_path: Path) -> None:
    path = write_excluded_subjects(tmp_path / "excluded_subjects.json", {"S02": "register failed"})
    assert path.read_text() == dumps_json({"excluded": {"S02": "register failed"}})
    assert read_excluded_subjects(path) == {"S02": "register failed"}
    assert read_excluded_subjects(tmp_path / "absent.json") == {}
    report = tmp_path / "import_report.json"
    assert read_import_side(report) == "right"  # no report: import's default
    report.write_text(json.dumps({"subject": "S01", "side": "left", "notes": []}))
    assert read_import_side(report) == "left"
    report.write_text(json.dumps({"subject": "S01", "side": "both"}))
    with pytest.raises(InputError, match="expected one of right, left, got 'both'") as err:
        read_import_side(report, "S01")
    assert err.value.field == "side" and "kneepipe import --force --subject S01" in err.value.fix


# ------------------------------------------------------------------------------------------
# the tidy kinematics tables
# ------------------------------------------------------------------------------------------
def _table(pose: str = "EOS_20") -> pd.DataFrame:
    return pd.DataFrame({
        "subject": ["S01", "S01", "S01"], "source": ["EOS", "ma-ma", "ma-ma"],
        "pose": [pose, pose, pose], "tf_flexion_deg": [19.693699806099882, 19.7, 19.7],
        "measure": ["ml", "ml", "tilt"], "value": [0.1234567890123, np.nan, -3.0],
    })  # fmt: skip


def test_the_table_columns_are_predicts() -> None:
    assert COLUMNS == PREDICT_COLUMNS


def test_a_stage_table_round_trips_byte_for_byte(tmp_path: Path) -> None:
    path = write_table(tmp_path / "kinematics.csv", _table())
    back = read_stage_table(path, "run predict")
    assert np.isnan(back["value"][1]) and back["pose"][0] == "EOS_20"
    again = write_table(tmp_path / "again.csv", back)
    assert again.read_bytes() == path.read_bytes()
    curves = write_table(tmp_path / "curves.csv", _table(pose=""))
    back = read_stage_table(curves, "run predict")
    assert (back["pose"] == "").all()  # empty, not NaN
    assert write_table(tmp_path / "c2.csv", back).read_bytes() == curves.read_bytes()
    assert read_curves(curves, "x")["tf_flexion_deg"].dtype == float


def test_write_table_refuses_other_columns(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="a kinematics table has the columns"):
        write_table(tmp_path / "k.csv", _table().drop(columns="pose"))
    assert not (tmp_path / "k.csv").exists()


def test_tables_with_a_missing_or_non_numeric_column(tmp_path: Path) -> None:
    path = tmp_path / "k.csv"
    _table().drop(columns="measure").to_csv(path, index=False)
    with pytest.raises(InputError, match="missing column 'measure'") as err:
        read_kinematics(path)
    assert err.value.field == "measure"
    with pytest.raises(InputError, match="missing column 'measure'") as err:
        read_curves(path, "re-run predict")
    assert err.value.fix == "re-run predict"
    with pytest.raises(InputError, match="expected the columns") as err:
        read_stage_table(path, "re-run predict")
    assert err.value.field == "measure"
    _table().assign(value=["a", "1", "2"]).to_csv(path, index=False)
    with pytest.raises(InputError, match="non-numeric value 'a' on data row 1") as err:
        read_kinematics(path)
    assert err.value.field == "value"
    with pytest.raises(InputError, match="column 'value' is not numeric"):
        read_curves(path, "x")
