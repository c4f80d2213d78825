"""Normalised RMS differences as the paper defines them, and the pedal config (no OpenSim)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from testkit import write_coupling_csv

from kneepipe.errors import ConfigError
from kneepipe.pedal.compare import normalised_rms, paper_outputs
from kneepipe.pedal.config import load_pedal_config
from kneepipe.pedal.study import paper_table1, rms_against_reference, rms_markdown

CRANK = np.linspace(0.0, 360.0, 37)  # the last point repeats the first


def _curves(scale: float = 1.0, shift: float = 0.0) -> pd.DataFrame:
    th = np.radians(CRANK)
    return pd.DataFrame(
        {
            "crank_deg": CRANK,
            "force:VASL": 200.0 * (1.0 + np.sin(th)) * scale,  # peak 400 N
            "excitation:VASL": 0.5 + 0.1 * np.sin(th) + shift,
            "jrf:knee_y": -1000.0 * np.cos(th) * scale,  # max |.| 1000 N
        }
    )


def test_a_constant_offset_gives_its_size_relative_to_the_reference_peak() -> None:
    ref = _curves()
    other = ref.copy()
    other["force:VASL"] += 40.0  # 10 % of the 400 N peak
    other["jrf:knee_y"] -= 250.0  # 25 % of the 1000 N peak |.|
    other["excitation:VASL"] += 0.03  # excitations are not normalised: 3 %
    r = normalised_rms(ref, other).set_index(["kind", "name"])["rms_percent"]
    assert r[("force", "VASL")] == pytest.approx(10.0)
    assert r[("jrf", "knee_y")] == pytest.approx(25.0)
    assert r[("excitation", "VASL")] == pytest.approx(3.0)


def test_a_scaled_sinusoid_gives_the_analytic_rms() -> None:
    # (1.2 - 1) * 1000 cos: RMS over whole periods = 200 / sqrt(2) N, i.e. 14.14 % of 1000 N
    r = normalised_rms(_curves(), _curves(scale=1.2)).set_index("name")
    assert r.loc["knee_y", "rms_percent"] == pytest.approx(20.0 / np.sqrt(2.0), rel=1e-12)
    assert r.loc["knee_y", "normaliser"] == pytest.approx(1000.0)


def test_the_reference_against_itself_is_zero_and_other_angles_are_refused() -> None:
    assert np.all(normalised_rms(_curves(), _curves())["rms"] == 0.0)
    shifted = _curves()
    shifted["crank_deg"] += 1.0
    with pytest.raises(ValueError, match="same crank angles"):
        normalised_rms(_curves(), shifted)


def test_paper_groups_sum_forces_and_average_excitations() -> None:
    table = pd.DataFrame(
        {
            "crank_deg": [0.0, 180.0],
            **{f"glut_max{i}_r/force": [10.0 * i, 0.0] for i in (1, 2, 3)},
            **{f"glut_max{i}_r/excitation": [0.1 * i, 0.0] for i in (1, 2, 3)},
            "jrf_knee_x": [1.0, 2.0],
            "quad_ma_vas_lat_r": [0.04, 0.05],
        }
    )
    out = paper_outputs(table)
    assert out["force:GMAX"].tolist() == [60.0, 0.0]
    assert out["excitation:GMAX"].tolist() == pytest.approx([0.2, 0.0])
    assert out["jrf:knee_x"].tolist() == [1.0, 2.0]
    assert out["moment_arm:vas_lat_r"].tolist() == [0.04, 0.05]


def test_the_rms_table_sits_beside_the_papers_table_1() -> None:
    paper = paper_table1()
    assert len(paper) == 28
    assert paper.set_index(["kind", "name"]).loc[("jrf", "knee_x"), "pin"] == 22.6
    rms = rms_against_reference({"contact": _curves(), "pin": _curves(scale=1.1)})
    row = rms.set_index(["kind", "name"]).loc[("force", "VASL")]
    assert row["paper_percent"] == 29.7 and row["model"] == "pin"
    md = rms_markdown(rms)
    assert "| force VASL |" in md and "(29.7)" in md


def test_the_config_reads_resolves_paths_and_reports_every_problem(tmp_path: Path) -> None:
    cfg_file = tmp_path / "p.yaml"
    cfg_file.write_text("pedal:\n  model: m.osim\n  output: out\n  knees: [contact, pin]\n")
    cfg = load_pedal_config(cfg_file)
    assert cfg.model == tmp_path / "m.osim" and cfg.knees == ("contact", "pin")
    assert cfg.load().power_w == 250.0 and cfg.seat().crank_length_m == 0.170
    cfg_file.write_text("pedal:\n  model: m.osim\n  knees: [pin]\n  cadense_rpm: 80\n")
    with pytest.raises(ConfigError) as err:
        load_pedal_config(cfg_file)
    text = str(err.value)
    assert "pedal.output: required" in text and "did you mean 'cadence_rpm'" in text
    assert "including contact" in text


def test_the_shipped_config_is_valid() -> None:
    cfg = load_pedal_config(Path(__file__).resolve().parents[2] / "configs" / "pedal-gait2392.yaml")
    assert cfg.knees == ("contact", "fourbar", "pin") and cfg.mesh_interval_s == 0.02


def _coupling_csv(path: Path, flexion_deg, tx_mm, ty_mm) -> Path:
    """A knee_coupling table with out-of-plane columns the planar pedaling knee drops."""
    return write_coupling_csv(path, flexion_deg, tx_mm, ty_mm, tz_mm=0.7, rot_y_deg=1.5)


def test_a_subject_knee_enters_from_its_coupling_table(tmp_path: Path) -> None:
    from kneepipe.pedal.study import knee_spec

    f = np.arange(0.0, 121.0, 10.0)
    _coupling_csv(tmp_path / "S01_ma-hinge.csv", f, -0.05 * f, 0.02 * f)
    cfg_file = tmp_path / "p.yaml"
    cfg_file.write_text(
        "pedal:\n  model: m.osim\n  output: out\n  knees: [contact, S01-ma-hinge]\n"
        "  coupling_knees:\n    S01-ma-hinge: S01_ma-hinge.csv\n"
    )
    cfg = load_pedal_config(cfg_file)
    assert cfg.coupling_knees == {"S01-ma-hinge": tmp_path / "S01_ma-hinge.csv"}
    spec = knee_spec(cfg, "S01-ma-hinge")
    assert spec.kind == "coupling" and spec.flexion_deg == tuple(f)
    # the sagittal translations, in metres; tz and the extra rotations are not used
    np.testing.assert_allclose(spec.translation_m, np.column_stack([-5e-5 * f, 2e-5 * f]))
    assert knee_spec(cfg, "pin").kind == "pin"


def test_a_subject_knee_without_its_table_or_with_a_bad_name_is_refused(tmp_path: Path) -> None:
    cfg_file = tmp_path / "p.yaml"
    cfg_file.write_text(
        "pedal:\n  model: m.osim\n  output: out\n  knees: [contact, S02, other]\n"
        "  coupling_knees:\n    S02: missing.csv\n    pin: x.csv\n    a/b: y.csv\n"
    )
    with pytest.raises(ConfigError) as err:
        load_pedal_config(cfg_file)
    text = str(err.value)
    assert "pedal.coupling_knees.S02:" in text and "--format coupling" in text
    assert "pedal.coupling_knees.pin: a knee name must be a plain id" in text
    assert "pedal.coupling_knees.a/b: a knee name" in text
    assert "pedal.knees: expected a list of contact, fourbar, pin, S02" in text  # 'other'


def test_the_contact_knees_sd_variants_are_solved_beside_it(tmp_path: Path) -> None:
    from kneepipe.pedal.study import knee_spec

    cfg_file = tmp_path / "p.yaml"
    cfg_file.write_text("pedal:\n  model: m.osim\n  output: out\n  contact_sd: [-2, 2]\n")
    cfg = load_pedal_config(cfg_file)
    assert cfg.solved_knees() == ("contact", "fourbar", "pin", "contact-2sd", "contact+2sd")
    spec = knee_spec(cfg, "contact+2sd")
    assert spec.kind == "contact" and spec.coupling_sd == 2.0
    cfg_file.write_text("pedal:\n  model: m.osim\n  output: out\n  contact_sd: [0, x]\n")
    with pytest.raises(ConfigError, match=r"pedal\.contact_sd: expected a list of nonzero"):
        load_pedal_config(cfg_file)


def test_the_out_of_plane_motion_a_subject_knee_loses_is_reported(tmp_path: Path) -> None:
    from kneepipe.pedal.study import dropped_motion

    f = np.arange(0.0, 121.0, 5.0)
    write_coupling_csv(
        tmp_path / "k.csv", f, -0.05 * f, 0.02 * f, tz_mm=0.01 * f, rot_y_deg=-0.04 * f
    )
    (tmp_path / "p.yaml").write_text(
        "pedal:\n  model: gait2392.osim\n  output: out\n  knees: [contact, S01]\n"
        "  coupling_knees: {S01: k.csv}\n"
    )
    cfg = load_pedal_config(tmp_path / "p.yaml")
    got = dropped_motion(cfg, "S01")
    assert got == pytest.approx({"tz_mm": 1.2, "rot_y_deg": 4.8, "rot_x_deg": 0.0}, abs=1e-9)
    assert dropped_motion(cfg, "contact") is None
