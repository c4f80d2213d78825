from __future__ import annotations

from pathlib import Path

import pytest

from kneepipe.config import load_config
from kneepipe.paths import StudyPaths


def test_output_layout(study_dir: Path) -> None:
    cfg = load_config(study_dir / "study.yaml")
    p = StudyPaths.from_config(cfg)
    out = cfg.output
    assert p.manifest == out / "manifest.json"
    assert p.canonical_mesh("S01", "femur") == out / "import/S01/femur.ply"
    assert p.canonical_outlines("S01") == out / "import/S01/outlines.json"
    assert p.registered_pose("S01", "EOS_20") == out / "register/S01/EOS_20.json"
    assert p.register_qc("S01", "EOS_20", "lateral") == out / "register/S01/qc/EOS_20_lateral.png"
    assert p.trochlea_fits("S01") == out / "trochlea/S01/fits.json"
    assert p.models_file("S01") == out / "calibrate/S01/models.json"
    assert p.kinematics == out / "predict/kinematics.csv"
    assert p.curves == out / "predict/curves.csv"
    assert p.evaluate_dir == out / "evaluate" and p.report_dir == out / "report"
    with pytest.raises(ValueError):
        p.canonical_mesh("S01", "fibula")
    with pytest.raises(ValueError):
        p.register_qc("S01", "EOS_0", "oblique")


def test_input_layout_finds_files_and_ignores_truth(study_dir: Path) -> None:
    cfg = load_config(study_dir / "study.yaml")
    inp = StudyPaths.from_config(cfg).inputs("S01")
    (inp.mri_dir).mkdir()
    (inp.mri_dir / "femur.obj").write_text("")
    (inp.eos_dir / "EOS_0").mkdir(parents=True)
    (inp.eos_dir / "EOS_0" / "frontal_femur.csv").write_text("")
    inp.truth_dir.mkdir()
    (inp.truth_dir / "poses.json").write_text("{}")
    assert inp.mesh("femur") == inp.mri_dir / "femur.obj"
    assert inp.mesh("tibia") is None
    assert inp.outline("EOS_0", "frontal", "femur") == inp.eos_dir / "EOS_0/frontal_femur.csv"
    assert all("truth" not in f.parts for f in inp.all_files())
    assert len(inp.all_files()) == 2


def _mri(tmp_path: Path, *names: str):
    from kneepipe.paths import SubjectInputs

    inp = SubjectInputs(tmp_path / "S01")
    inp.mri_dir.mkdir(parents=True)
    for n in names:
        (inp.mri_dir / n).write_text("")
    return inp


def test_mesh_names_are_matched_as_labs_write_them(tmp_path: Path) -> None:
    inp = _mri(tmp_path, "Femur.STL", "Tibia_001.stl", "patella_bone.ply", "patella_cartilage.ply")
    assert inp.mesh("femur").name == "Femur.STL"
    assert inp.mesh("tibia").name == "Tibia_001.stl"
    assert inp.mesh("patella").name == "patella_bone.ply"  # the cartilage is not the bone


def test_two_possible_meshes_are_an_error_naming_both(tmp_path: Path) -> None:
    from kneepipe.errors import InputError

    inp = _mri(tmp_path, "femur_left.stl", "femur_right.stl")
    with pytest.raises(InputError, match=r"femur_left\.stl, femur_right\.stl"):
        inp.mesh("femur")
    assert _mri(tmp_path / "b", "femur.stl", "femur_old.stl").mesh("femur").name == "femur.stl"


def test_a_misspelt_mesh_gets_a_did_you_mean(tmp_path: Path) -> None:
    inp = _mri(tmp_path, "Femr.stl", "tibia.stl")
    assert inp.mesh("femur") is None
    assert inp.mesh_suggestions("femur") == ["Femr.stl"]
