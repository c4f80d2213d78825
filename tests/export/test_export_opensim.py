"""``kneepipe export --format opensim`` verified by OpenSim itself (skips without OpenSim): every
exported model loads and initialises, and driving its knee coordinate puts the tibia and the
patella where kneepipe's model puts them (0.01 mm / 0.01 deg at the knots, 0.1 mm / 0.1 deg
between them), reproducing predict/curves.csv."""

from __future__ import annotations

import json
import xml.etree.ElementTree as ET

import numpy as np
import pandas as pd
import pytest
from click.testing import CliRunner
from export_helpers import copy_study, shared_predicted_study

from kneepipe.cli import main as cli
from kneepipe.config import load_config
from kneepipe.export.opensim import COORDINATE, PF_COORDINATE, poses_in_femur
from kneepipe.export.tables import knee_tables
from kneepipe.export.verify import load_osim, round_trip
from kneepipe.io.artefacts import read_acs_frames
from kneepipe.models.predict import MEASURES, flexion_grid_deg, measures_from_relative_poses
from kneepipe.paths import StudyPaths
from kneepipe.stages.predict import load_models

pytest.importorskip("opensim")

PAPER_IDS = ("hinge-hinge", "hinge-ma", "ma-hinge", "ma-ma", "int-hinge", "int-ma")


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    """The one-subject sample study, predicted and exported through the CLI."""
    study = copy_study(shared_predicted_study(tmp_path_factory),
                       tmp_path_factory.mktemp("export"))
    res = CliRunner().invoke(cli, ["export", str(study), "--format", "opensim"])
    assert res.exit_code == 0, res.output
    cfg = load_config(study)
    paths = StudyPaths.from_config(cfg)
    acs = read_acs_frames(paths, "S01")
    models = load_models(paths.models_file("S01"), list(PAPER_IDS))
    return cfg, paths, acs, models, res.output


def test_the_cli_writes_every_model_with_its_meshes_and_report(exported):
    _, paths, _, _, output = exported
    folder = paths.export_dir("opensim", "S01")
    report = json.loads(paths.export_report("opensim", "S01").read_text())
    assert sorted(m["model"] for m in report["models"]) == sorted(PAPER_IDS)
    for m in PAPER_IDS:
        osim = paths.export_model("opensim", "S01", m, "osim")
        assert osim.is_file() and osim.name in output
        meshes = [e.text.strip() for e in ET.parse(osim).getroot().iter("mesh_file")]
        assert sorted(meshes) == ["femur.stl", "patella.stl", "tibia.stl"]  # relative, beside it
    for bone in ("femur", "tibia", "patella"):
        import trimesh

        mesh = trimesh.load(folder / f"{bone}.stl", force="mesh")
        canonical = trimesh.load(paths.canonical_mesh("S01", bone), force="mesh")
        np.testing.assert_allclose(mesh.bounds, canonical.bounds * 1e-3, atol=1e-6)  # metres
    assert not list(folder.glob(".*tmp*"))  # no temporary file left


def _check_round_trip(exported, model_ids):
    cfg, paths, (T_facs, T_tacs, T_pacs), models, _ = exported
    grid = flexion_grid_deg(cfg.models.curve_range_deg, cfg.models.curve_step_deg)
    for m in model_ids:
        km = models[m]
        model, state = load_osim(paths.export_model("opensim", "S01", m, "osim"))
        knots = knee_tables(km, T_facs, T_tacs, T_pacs, grid).tf.knots_deg
        rt = round_trip(model, state, km, knots, T_tacs, T_pacs)
        assert rt.knots_mm < 0.01 and rt.knots_deg < 0.01, (m, rt)
        assert rt.between_mm < 0.1 and rt.between_deg < 0.1, (m, rt)
        assert rt.n_knots >= len(grid)


def test_exported_models_with_kinks_reproduce_kneepipe_in_opensim(exported):
    # INT (piecewise TF) and MA (clamped schedule) PF: the models whose curves have kinks
    _check_round_trip(exported, ["int-ma", "hinge-ma"])


@pytest.mark.slow
def test_every_exported_model_reproduces_kneepipe_in_opensim(exported):
    _check_round_trip(exported, PAPER_IDS)


def test_opensim_poses_give_the_curves_of_predict(exported):
    cfg, paths, acs, _, _ = exported
    curves = pd.read_csv(paths.subject_curves("S01"), keep_default_na=False)
    for m in ("ma-ma", "int-ma"):
        rows = curves[curves["source"] == m]
        ref = rows.pivot_table(index="tf_flexion_deg", columns="measure", values="value")
        model, state = load_osim(paths.export_model("opensim", "S01", m, "osim"))
        T_t, T_p = poses_in_femur(model, state, ref.index.to_numpy())
        got = measures_from_relative_poses(T_t, T_p, *acs,
                                           pf_translations=cfg.kinematics.pf_translations)
        diff = np.abs(got - ref.reindex(columns=list(MEASURES)).to_numpy())
        assert diff.max() < 0.01, (m, MEASURES[int(np.argmax(diff.max(axis=0)))], diff.max())


def test_knee_coordinate_drives_the_patella_and_spans_the_curve_range(exported):
    cfg, paths, _, _, _ = exported
    model, state = load_osim(paths.export_model("opensim", "S01", "ma-ma", "osim"))
    knee = model.getCoordinateSet().get(COORDINATE)
    beta = model.getCoordinateSet().get(PF_COORDINATE)
    lo, hi = cfg.models.curve_range_deg
    assert np.degrees([knee.getRangeMin(), knee.getRangeMax()]) == pytest.approx([lo, hi])
    for th in (0.0, 37.3, 90.0):
        knee.setValue(state, np.radians(th), True)
        assert beta.getValue(state) == pytest.approx(np.radians(th), abs=1e-9)
    assert model.getNumCoordinates() == 2 and model.getConstraintSet().getSize() == 1


def test_a_second_export_keeps_the_report_of_the_models_it_did_not_redo(exported):
    _, paths, _, _, _ = exported
    study = paths.output.parent / "study.yaml"
    res = CliRunner().invoke(cli, ["export", str(study), "--format", "opensim", "--model",
                                   "ma-ma", "--quiet"])
    assert res.exit_code == 0 and res.output == ""
    report = json.loads(paths.export_report("opensim", "S01").read_text())
    assert sorted(m["model"] for m in report["models"]) == sorted(PAPER_IDS)
    assert report["models"][-1]["model"] == "ma-ma"
