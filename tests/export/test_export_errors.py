"""``kneepipe export`` refuses bad input with the file, the field and the fix, exits non-zero
and writes nothing (no OpenSim needed: the inputs are checked before OpenSim is asked for)."""

from __future__ import annotations

import json
import sys

import pandas as pd
import pytest
from click.testing import CliRunner
from export_helpers import copy_study, shared_predicted_study, write_study

from kneepipe.cli import main as cli
from kneepipe.config import load_config
from kneepipe.errors import InputError
from kneepipe.export.study import plan_subject
from kneepipe.paths import StudyPaths


@pytest.fixture
def study(tmp_path_factory, tmp_path):
    return copy_study(shared_predicted_study(tmp_path_factory), tmp_path)


def _plan(study, model_ids=()):
    cfg = load_config(study)
    return plan_subject(cfg, StudyPaths.from_config(cfg), "S01", model_ids, "opensim")


def _paths(study):
    return StudyPaths.from_config(load_config(study))


def test_a_good_study_plans_every_defined_model(study):
    plan = _plan(study)
    assert [m.model_id for m in plan.models] == list(load_config(study).models.ids)
    assert [m.model_id for m in _plan(study, ["int-ma"]).models] == ["int-ma"]


def test_no_calibrate_output(tmp_path):
    with pytest.raises(InputError, match="calibrate output is missing") as err:
        _plan(write_study(tmp_path))
    assert err.value.path.name == "models.json" and "kneepipe calibrate" in err.value.fix


def test_no_predict_output(study):
    _paths(study).subject_curves("S01").unlink()
    with pytest.raises(InputError, match="predict output is missing") as err:
        _plan(study)
    assert err.value.path.name == "curves.csv" and "kneepipe predict" in err.value.fix


def test_unknown_model_id(study):
    with pytest.raises(InputError, match="'foo-ma' was not calibrated") as err:
        _plan(study, ["foo-ma"])
    assert err.value.field == "model_ids"


def test_model_undefined_for_the_subject(study):
    path = _paths(study).models_file("S01")
    doc = json.loads(path.read_text())
    doc["undefined"] = {"int-ma": "the tendon cannot be closed"}
    path.write_text(json.dumps(doc))
    with pytest.raises(InputError, match=r"undefined for subject S01 \(the tendon") as err:
        _plan(study, ["int-ma"])
    assert err.value.field == "undefined.int-ma" and "--model" in err.value.fix
    assert "int-ma" not in [m.model_id for m in _plan(study).models]  # default: left out


def test_curves_out_of_date_with_the_models(study):
    path = _paths(study).subject_curves("S01")
    frame = pd.read_csv(path, keep_default_na=False)
    row = (frame["source"] == "ma-ma") & (frame["measure"] == "ap")
    frame.loc[row, "value"] += 0.01
    frame.to_csv(path, index=False)
    with pytest.raises(InputError, match=r"'ma-ma'.*out of date") as err:
        _plan(study)
    assert err.value.path == path and "--force" in err.value.fix


def test_missing_mesh(study):
    _paths(study).canonical_mesh("S01", "patella").unlink()
    with pytest.raises(InputError, match="canonical mesh missing") as err:
        _plan(study)
    assert "kneepipe import" in err.value.fix


def test_cli_exits_non_zero_and_writes_nothing(study):
    res = CliRunner().invoke(cli, ["export", str(study), "--format", "opensim",
                                   "--model", "hinge-hinge", "--model", "nope-ma"])
    assert res.exit_code == 1
    assert "models.json [model_ids]: model 'nope-ma' was not calibrated" in res.output
    assert not (_paths(study).output / "export").exists()


def test_cli_unknown_subject_and_format(study):
    res = CliRunner().invoke(cli, ["export", str(study), "--format", "opensim",
                                   "--subject", "S99"])
    assert res.exit_code == 1 and "unknown subject(s) S99" in res.output
    res = CliRunner().invoke(cli, ["export", str(study), "--format", "simbody"])
    assert res.exit_code == 2 and "simbody" in res.output


def test_without_opensim_the_cli_names_the_fix_and_writes_nothing(study, monkeypatch):
    monkeypatch.setitem(sys.modules, "opensim", None)  # `import opensim` raises ImportError
    res = CliRunner().invoke(cli, ["export", str(study), "--format", "opensim"])
    assert res.exit_code == 1 and "pip install 'kneepipe[opensim]'" in res.output
    assert not (_paths(study).output / "export").exists()


def test_a_left_knee_is_reported_as_exported_mirrored(study):
    # the sample's knees are right knees: make import's report say left (as for a left knee,
    # whose canonical meshes and poses are mirrored to a right knee at import)
    path = _paths(study).import_report("S01")
    doc = json.loads(path.read_text())
    doc.update(side="left", mirrored=True)
    path.write_text(json.dumps(doc))
    assert _plan(study).side == "left"
    pytest.importorskip("opensim")
    res = CliRunner().invoke(cli, ["export", str(study), "--format", "opensim", "--model",
                                   "hinge-hinge"])
    assert res.exit_code == 0 and "LEFT knee, exported mirrored" in res.output
    report = json.loads(_paths(study).export_report("opensim", "S01").read_text())
    assert report["side"].startswith("left, exported mirrored")
