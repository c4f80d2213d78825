"""``kneepipe export --into``: the subject's knee in gait2392, verified by OpenSim (skips without
OpenSim or ../shared/opensim-models): the knee and the patella follow kneepipe's model, the
quadriceps insert on the patella and the rectus femoris MT length changes continuously over
0-120 deg of flexion."""

from __future__ import annotations

import json

import numpy as np
import pytest
from click.testing import CliRunner
from export_helpers import REPO, copy_study, shared_predicted_study

from kneepipe.cli import main as cli
from kneepipe.config import load_config
from kneepipe.errors import InputError
from kneepipe.export.opensim import _transform_to_numpy
from kneepipe.export.tables import model_poses
from kneepipe.export.verify import load_osim, pose_errors
from kneepipe.io.artefacts import read_acs_frames
from kneepipe.paths import StudyPaths
from kneepipe.stages.predict import load_models

pytest.importorskip("opensim")
MODELS = REPO.parent / "shared" / "opensim-models" / "models"
GAIT2392 = MODELS / "gait2392_thelen2003muscle.osim"
if not GAIT2392.is_file():
    pytest.skip("../shared/opensim-models is not available", allow_module_level=True)


@pytest.fixture(scope="module")
def into(tmp_path_factory):
    study = copy_study(shared_predicted_study(tmp_path_factory), tmp_path_factory.mktemp("into"))
    res = CliRunner().invoke(cli, ["export", str(study), "--format", "opensim", "--model",
                                   "ma-ma", "--into", str(GAIT2392)])
    assert res.exit_code == 0, res.output
    paths = StudyPaths.from_config(load_config(study))
    path = paths.export_into_model("opensim", "S01", "ma-ma", GAIT2392)
    report = json.loads(paths.export_report("opensim", "S01").read_text())
    model, state = load_osim(path)
    return paths, report["models"][0]["into"], model, state


def _drive(model, state, flexion_deg):
    knee = model.getCoordinateSet().get("knee_angle_r")
    bodies = model.getBodySet()
    rf = model.getMuscles().get("rect_fem_r")
    out = []
    for th in flexion_deg:
        knee.setValue(state, -np.radians(th), True)  # gait2392: negative in flexion
        model.realizePosition(state)
        X_gf = _transform_to_numpy(bodies.get("femur_r").getTransformInGround(state))
        inv = np.linalg.inv(X_gf)
        out.append((inv @ _transform_to_numpy(bodies.get("tibia_r").getTransformInGround(state)),
                    inv @ _transform_to_numpy(bodies.get("patella_r").getTransformInGround(state)),
                    rf.getLength(state)))
    return out


def test_the_knee_and_patella_in_gait2392_follow_kneepipe(into):
    paths, entry, model, state = into
    T_facs, T_tacs, T_pacs = read_acs_frames(paths, "S01")
    km = load_models(paths.models_file("S01"), ["ma-ma"])["ma-ma"]
    P = np.asarray(entry["femur_acs_in_femur_r_m"])
    C = np.asarray(entry["tibia_acs_in_tibia_r_m"])
    th = np.arange(-10.0, 120.01, 2.5)
    R_t, R_p = model_poses(km, th)
    got_t, got_p = [], []
    for X_ft, X_fp, _ in _drive(model, state, th):
        # femur mesh frame (mm) <- femur_r: T_facs @ inv(P); tibia_r <- tibia mesh: C @ inv(T_tacs)
        to_mesh = np.diag([1e3, 1e3, 1e3, 1.0])
        F = T_facs @ np.linalg.inv(to_mesh @ P @ np.linalg.inv(to_mesh))
        got_t.append(F @ to_mesh @ X_ft @ C @ np.linalg.inv(to_mesh) @ np.linalg.inv(T_tacs))
        got_p.append(F @ to_mesh @ X_fp @ np.linalg.inv(to_mesh))
    mm, deg = pose_errors(np.stack(got_t), R_t, T_tacs)
    assert mm.max() < 0.1 and deg.max() < 0.1
    mm, deg = pose_errors(np.stack(got_p), R_p, T_pacs)
    assert mm.max() < 0.1 and deg.max() < 0.1


def test_rectus_femoris_lengthens_continuously_over_0_to_120_deg(into):
    _, _, model, state = into
    lengths = np.array([r[2] for r in _drive(model, state, np.arange(0.0, 120.01, 0.5))])
    steps = np.diff(lengths)
    assert np.all(steps > 0)  # the quadriceps lengthen in flexion
    assert steps.max() < 3 * np.median(steps)  # no jump (a switching via point would be one)
    assert 0.03 < lengths[-1] - lengths[0] < 0.12  # tens of mm, as gait2392's own knee gives


def test_quadriceps_insert_on_the_patella(into):
    _, _, model, _ = into
    for name in ("rect_fem_r", "vas_med_r", "vas_int_r", "vas_lat_r"):
        pps = model.getMuscles().get(name).getGeometryPath().getPathPointSet()
        frames = [pps.get(i).getParentFrame().getName() for i in range(pps.getSize())]
        assert frames[-1] == "patella_r" and "tibia_r" not in frames


def test_a_model_with_a_patella_is_refused(tmp_path_factory):
    rajagopal = MODELS / "Rajagopal2016.osim"
    if not rajagopal.is_file():
        pytest.skip("Rajagopal2016.osim is not available")
    from kneepipe.export.into import load_generic

    with pytest.raises(InputError, match=r"gait2392-type|patella_r"):
        load_generic(rajagopal)


def test_at_zero_flexion_the_tibia_sits_where_gait2392_puts_it(into):
    _, _, model, state = into
    from kneepipe.export.into import load_generic

    generic = load_generic(GAIT2392)
    g_state = generic.initSystem()
    generic.getCoordinateSet().get("knee_angle_r").setValue(g_state, 0.0, False)
    generic.realizePosition(g_state)
    bodies = generic.getBodySet()
    X_gen = np.linalg.inv(_transform_to_numpy(bodies.get("femur_r").getTransformInGround(
        g_state))) @ _transform_to_numpy(bodies.get("tibia_r").getTransformInGround(g_state))
    X_ft = _drive(model, state, [0.0])[0][0]
    np.testing.assert_allclose(X_ft, X_gen, atol=1e-9)


def test_a_missing_generic_model_writes_nothing(tmp_path_factory, tmp_path):
    study = copy_study(shared_predicted_study(tmp_path_factory), tmp_path)
    res = CliRunner().invoke(cli, ["export", str(study), "--format", "opensim", "--into",
                                   str(tmp_path / "nope.osim")])
    assert res.exit_code == 1 and "nope.osim: the generic model is missing" in res.output
    assert not (StudyPaths.from_config(load_config(study)).output / "export").exists()
