"""A calibrated TF model as the gait study's KneeCoupling: round trip, analytic cases, mirroring,
the CSV the gait study reads, and ``kneepipe export --format coupling``."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest
from click.testing import CliRunner
from export_helpers import copy_study, shared_predicted_study

from kneepipe.cli import main as cli
from kneepipe.config import load_config
from kneepipe.export.coupling import (
    coupling_rows,
    displacements_from_coupling,
    knee_coupling_from_displacements,
    knee_coupling_from_table,
    mirrored_coupling,
)
from kneepipe.export.tables import MM_TO_M, knee_tables
from kneepipe.gait.osim_models import KneeCoupling
from kneepipe.gait.study import read_knee_coupling
from kneepipe.geometry.transforms import invert_transform
from kneepipe.models import build_models
from kneepipe.models.coupled import TFCoupledTranslation
from kneepipe.models.synthetic import synthetic_subject
from kneepipe.paths import StudyPaths

GRID = np.arange(-10.0, 121.0, 1.0)
IDS = ("hinge-ma", "ma-ma", "int-ma", "fha-ma", "fourbar-ma")


@pytest.fixture(scope="module", params=[0, 5])
def subject_models(request):
    data, _ = synthetic_subject(request.param, subject=f"SYN{request.param}")
    return data, build_models(IDS, data)


def _tibia_from_coupling(c: KneeCoupling, data, tables, axis=(0.0, 0.0, 1.0)) -> np.ndarray:
    """T_femur_tibia (n, 4, 4) mm rebuilt from the coupling and the 0-deg tibia of the table."""
    zero = int(np.flatnonzero(tables.tf.knots_deg == 0.0)[0])
    D = displacements_from_coupling(c, axis)
    D[:, :3, 3] /= MM_TO_M
    T0 = knee_tables_tf_pose_mm(tables, zero)
    return data.T_femur_acs @ D @ T0 @ invert_transform(data.T_tibia_acs)


def knee_tables_tf_pose_mm(tables, row: int) -> np.ndarray:
    from kneepipe.export.tables import joint_transform

    T = joint_transform(tables.tf.rotations_rad[row : row + 1], tables.tf.translations_m[row :
                                                                                     row + 1])[0]
    T[:3, 3] /= MM_TO_M
    return T


def test_convert_then_rebuild_gives_the_models_tibia_within_1e9(subject_models):
    data, models = subject_models
    for m, km in models.items():
        tables = knee_tables(km, data.T_femur_acs, data.T_tibia_acs, data.T_patella_acs, GRID)
        c = knee_coupling_from_table(tables.tf, source=m)
        zero = c.flexion_deg == 0.0
        assert np.all(np.diff(c.flexion_deg) > 0) and np.count_nonzero(zero) == 1
        want = km.tf.pose(tables.tf.knots_deg)
        got = _tibia_from_coupling(c, data, tables)
        if m.startswith("int"):  # clamped outside its poses: those knots are left out
            assert len(got) < len(want)
            err = np.abs(got[:, None] - want[None]).max(axis=(2, 3)).min(axis=1)
            assert err.max() < 1e-9, m
        else:
            np.testing.assert_allclose(got, want, atol=1e-9, err_msg=m)
        # OpenSim's composition: translation in P, then R(a, -q) Ry Rx, identity at 0
        np.testing.assert_allclose(displacements_from_coupling(c)[zero][0], np.eye(4),
                                   atol=1e-12)


def test_a_given_coupling_is_recovered_from_its_displacements():
    q = np.linspace(-10.0, 120.0, 27)
    c = KneeCoupling(q, np.column_stack([2e-5 * q, -1e-4 * q, 3e-5 * q]),
                     np.column_stack([0.08 * q, -0.03 * q]), "made up")
    for axis in ((0.0, 0.0, 1.0), (0.05, -0.1, 0.99)):
        back = knee_coupling_from_displacements(q, displacements_from_coupling(c, axis), axis)
        np.testing.assert_allclose(back.flexion_deg, q, atol=1e-10)
        np.testing.assert_allclose(back.translation_m, c.translation_m, atol=1e-15)
        np.testing.assert_allclose(back.rotation_deg, c.rotation_deg, atol=1e-10)


def test_a_planar_knee_about_the_femoral_ml_axis_has_no_extra_rotation(subject_models):
    # delp: a rotation about the femur ACS z by the JCS flexion: q = theta, r_y = r_x = 0
    data, _ = subject_models
    splines = {"tx": ([-2.0, -1.0, 0.0, 0.2], [0.006, 0.007, -0.004, -0.005]),
               "ty": ([-2.0, -1.0, 0.0, 0.2], [-0.42, -0.41, -0.396, -0.395])}
    tf = TFCoupledTranslation.calibrate(data, knee_splines=splines)
    T = tf.pose(GRID)
    T_facs_tacs = invert_transform(data.T_femur_acs) @ T @ data.T_tibia_acs
    D = T_facs_tacs @ invert_transform(T_facs_tacs[GRID == 0.0][0])
    D[:, :3, 3] *= MM_TO_M
    c = knee_coupling_from_displacements(GRID, D)
    np.testing.assert_allclose(c.flexion_deg, GRID, atol=1e-9)
    np.testing.assert_allclose(c.rotation_deg, 0.0, atol=1e-9)
    np.testing.assert_allclose(c.translation_m[:, 2], 0.0, atol=1e-12)


def test_mirroring_flips_the_out_of_plane_parts_only():
    q = np.array([0.0, 30.0, 60.0])
    c = KneeCoupling(q, np.array([[0, 0, 0], [1e-3, 2e-3, 3e-4], [2e-3, 1e-3, 5e-4]]),
                     np.array([[0, 0], [2.0, -1.0], [3.0, 1.5]]))
    m = mirrored_coupling(c)
    np.testing.assert_array_equal(m.flexion_deg, q)
    np.testing.assert_array_equal(m.translation_m[:, :2], c.translation_m[:, :2])
    np.testing.assert_array_equal(m.translation_m[:, 2], -c.translation_m[:, 2])
    np.testing.assert_array_equal(m.rotation_deg, -c.rotation_deg)
    # the mirror of the displacement: S D S with S = diag(1, 1, -1)
    S = np.diag([1.0, 1.0, -1.0, 1.0])
    np.testing.assert_allclose(displacements_from_coupling(m), S @ displacements_from_coupling(c)
                               @ S, atol=1e-15)


def test_the_gait_reader_reads_the_rows_back(tmp_path, subject_models):
    data, models = subject_models
    km = models["fourbar-ma"]
    tables = knee_tables(km, data.T_femur_acs, data.T_tibia_acs, data.T_patella_acs, GRID)
    c = knee_coupling_from_table(tables.tf)
    path = tmp_path / "knee.csv"
    pd.DataFrame(coupling_rows(c, "r") + coupling_rows(mirrored_coupling(c), "l")).to_csv(
        path, index=False, float_format="%.17g")
    back = read_knee_coupling(path, ("r", "l"))
    np.testing.assert_allclose(back["r"].translation_m, c.translation_m, atol=1e-15)
    np.testing.assert_allclose(back["r"].rotation_deg, c.rotation_deg, atol=1e-12)
    np.testing.assert_allclose(back["l"].rotation_deg, -c.rotation_deg, atol=1e-12)


def test_a_table_without_a_zero_knot_is_refused(subject_models):
    data, models = subject_models
    km = models["hinge-ma"]
    tables = knee_tables(km, data.T_femur_acs, data.T_tibia_acs, data.T_patella_acs,
                         np.arange(5.0, 90.0, 5.0))
    with pytest.raises(ValueError, match="0 deg"):
        knee_coupling_from_table(tables.tf)


def test_export_format_coupling_writes_the_gait_csv(tmp_path_factory, tmp_path):
    study = copy_study(shared_predicted_study(tmp_path_factory), tmp_path)
    res = CliRunner().invoke(cli, ["export", str(study), "--format", "coupling", "--model",
                                   "ma-ma", "--quiet"])
    assert res.exit_code == 0, res.output
    cfg = load_config(study)
    path = StudyPaths.from_config(cfg).export_model("coupling", "S01", "ma-ma", "csv")
    couplings = read_knee_coupling(path, ("r", "l"))
    frame = pd.read_csv(path)
    assert set(frame.side) == {"r", "l"}
    assert couplings["r"].flexion_deg[0] < 0.0 < couplings["r"].flexion_deg[-1]
    np.testing.assert_allclose(couplings["r"].translation_m[:, 2],
                               -couplings["l"].translation_m[:, 2], atol=1e-12)
