from __future__ import annotations

from pathlib import Path

import pytest
import yaml

from kneepipe.config import PAPER_MODELS, config_from_dict, load_config, schema_reference
from kneepipe.errors import ConfigError


def write(path: Path, doc: dict | str) -> Path:
    path.write_text(doc if isinstance(doc, str) else yaml.safe_dump(doc, sort_keys=False))
    return path


def problems(path: Path) -> list[str]:
    with pytest.raises(ConfigError) as info:
        load_config(path)
    return info.value.problems


def test_good_config_has_documented_defaults(study_dir: Path) -> None:
    cfg = load_config(study_dir / "study.yaml")
    assert cfg.subject_ids() == ["S01", "S02"]
    assert cfg.output == (study_dir / "out").resolve()
    assert cfg.calibration_poses == ["EOS_0", "EOS_90"]
    assert cfg.evaluation_poses == ["EOS_20", "EOS_45", "EOS_60"]
    assert cfg.active_poses == ["EOS_0", "EOS_20", "EOS_45", "EOS_60", "EOS_90"]
    assert cfg.models.ids == PAPER_MODELS
    assert (cfg.stats.alpha, cfg.stats.family, cfg.stats.reference) == (0.05, 18, "EOS")
    assert cfg.imaging.frontal.source_isocentre_mm == 987.0
    assert cfg.imaging.lateral.source_isocentre_mm == 918.0
    assert cfg.imaging.frontal.source_detector_mm == cfg.imaging.lateral.source_detector_mm == 1300
    assert cfg.imaging.frontal.pixel_mm == pytest.approx(0.179)
    assert cfg.side_of("S01") == "right"


def test_relative_paths_resolve_against_config_folder(tmp_path: Path, study_dir: Path) -> None:
    elsewhere = tmp_path / "cwd-does-not-matter"
    elsewhere.mkdir()
    cfg = load_config(study_dir / "study.yaml")
    assert cfg.subjects.root == (study_dir / "subjects").resolve()


def test_overrides_and_side(study_dir: Path) -> None:
    doc = {
        "study": "t",
        "subjects": {"root": "subjects", "ids": ["S02"], "side_overrides": {"S02": "left"}},
        "output": "out",
        "imaging": {"lateral": {"projection": "parallel", "pixel_mm": 0.2}},
        "stats": {"alpha": 0.01},
    }
    cfg = load_config(write(study_dir / "s.yaml", doc))
    assert cfg.subject_ids() == ["S02"]
    assert cfg.side_of("S02") == "left"
    assert cfg.imaging.lateral.projection == "parallel"
    assert cfg.imaging.lateral.source_isocentre_mm == 918.0  # default kept per view
    assert cfg.stats.alpha == 0.01


def test_five_mistakes_give_five_precise_messages(study_dir: Path) -> None:
    doc = {
        "study": "t",
        "subjects": {"root": "subjects", "ids": ["S01", "S01", "S09"]},
        "output": "subjects/out",
        "registration": {"max_iteratons": 10},
        "stats": {"alpha": "five percent"},
        "poses": {
            "EOS_0": {"nominal_flexion_deg": 0},
            "EOS_90": {"role": "evaluation", "nominal_flexion_deg": 90},
        },
    }
    msgs = problems(write(study_dir / "bad.yaml", doc))
    text = "\n".join(msgs)
    assert all(str(study_dir / "bad.yaml") in m for m in msgs)
    assert "registration.max_iteratons: unknown key (did you mean 'max_iterations'?)" in text
    assert "stats.alpha: expected a number" in text
    assert "subjects.ids: duplicate subject id 'S01'" in text
    assert "S09 does not exist" in text
    assert "poses.EOS_0.role: missing" in text
    assert "poses: no calibration pose" in text
    assert "output: output folder" in text and "inside the input folder" in text
    assert len(msgs) == 7


def test_unknown_top_level_key_suggests(study_dir: Path) -> None:
    doc = {"study": "t", "subjects": {"root": "subjects"}, "output": "out", "modles": {}}
    (msg,) = problems(write(study_dir / "s.yaml", doc))
    assert msg.endswith("modles: unknown key (did you mean 'models'?)")


def test_wrong_types_and_values(study_dir: Path) -> None:
    doc = {
        "study": 3,
        "subjects": {"root": "subjects"},
        "output": "out",
        "imaging": {"frontal": {"projection": "fan", "source_isocentre_mm": 1400}},
        "models": {"ids": ["hinge-hinge", "hinge-sliding"]},
        "executor": {"kind": "slurm"},
    }
    text = "\n".join(problems(write(study_dir / "s.yaml", doc)))
    assert "study: expected a string" in text
    assert "imaging.frontal.projection: expected one of eos, pinhole, parallel" in text
    assert "imaging.frontal: need 0 < source_isocentre_mm < source_detector_mm" in text
    assert "models.ids: unknown model 'hinge-sliding'" in text
    assert "executor.kind: expected local or dask" in text


def test_missing_required_and_bad_yaml(tmp_path: Path) -> None:
    text = "\n".join(problems(write(tmp_path / "s.yaml", {"poses": None})))
    assert "study: missing" in text and "subjects: missing" in text and "output: missing" in text
    (msg,) = problems(write(tmp_path / "broken.yaml", "study: [unclosed\n"))
    assert "not valid YAML at line" in msg
    (msg,) = problems(tmp_path / "nope.yaml")
    assert "file not found" in msg


def test_yaml_is_loaded_safely(tmp_path: Path) -> None:
    (msg,) = problems(
        write(tmp_path / "evil.yaml", "study: !!python/object/apply:os.system ['true']\n")
    )
    assert "not valid YAML" in msg


def test_output_containing_inputs_is_rejected(study_dir: Path) -> None:
    doc = {"study": "t", "subjects": {"root": "subjects"}, "output": "."}
    (msg,) = problems(write(study_dir / "s.yaml", doc))
    assert "input folder" in msg and "inside the output folder" in msg


def test_pose_without_role_and_wrong_number_of_calibration_poses() -> None:
    with pytest.raises(ConfigError) as info:
        config_from_dict(
            {
                "study": "t",
                "subjects": {"root": "."},
                "output": "/tmp/x",
                "poses": {"A": {"role": "calibration", "nominal_flexion_deg": 0}},
            },
            check_files=False,
        )
    assert any("exactly 2 calibration poses, got 1" in p for p in info.value.problems)


def test_schema_reference_documents_every_section() -> None:
    keys = [k for k, _, _ in schema_reference()]
    for key in (
        "study",
        "subjects.root",
        "imaging.frontal.source_isocentre_mm",
        "poses",
        "import.outline_spacing_mm",
        "registration.flag_rms_mm",
        "trochlea.gap_margin_mm",
        "models.ids",
        "stats.family",
        "executor.kind",
        "output",
    ):
        assert key in keys
    assert all(doc for _, _, doc in schema_reference())
