from __future__ import annotations

from pathlib import Path
from typing import get_args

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
    assert "models.ids[1]: unknown model 'hinge-sliding'" in text  # the list position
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


# ---- the typed schema (issue 26, item 4): each kind of field, and the messages it gives ----
BASE = {"study": "t", "subjects": {"root": "subjects"}, "output": "out"}


def with_sections(study_dir: Path, **sections) -> list[str]:
    """The problems of the study_dir study with ``sections`` added (``import_`` -> import)."""
    doc = {**BASE, **{k.rstrip("_"): v for k, v in sections.items()}}
    return problems(write(study_dir / "s.yaml", doc))


def test_a_literal_field_names_its_choices(study_dir: Path) -> None:
    (msg,) = with_sections(study_dir, registration={"init": "manual"})
    assert msg.endswith("registration.init: expected auto or file, got 'manual'")
    (msg,) = with_sections(study_dir, imaging={"lateral": {"projection": 3}})
    assert msg.endswith("imaging.lateral.projection: expected one of eos, pinhole, parallel, got 3")
    (msg,) = with_sections(
        study_dir,
        poses={
            "A": {"role": "calib", "nominal_flexion_deg": 0},
            "B": {"role": "calibration", "nominal_flexion_deg": 90},
            "C": {"role": "calibration", "nominal_flexion_deg": 45},
        },
    )
    assert "poses.A.role: expected one of calibration, evaluation, ignore, got 'calib'" in msg


def test_a_list_of_numbers_names_the_item_that_is_not_one(study_dir: Path) -> None:
    (msg,) = with_sections(study_dir, models={"curve_range_deg": [0, "ninety"]})
    assert msg.endswith("models.curve_range_deg[1]: expected a number, got str 'ninety'")
    (msg,) = with_sections(study_dir, models={"curve_range_deg": [0]})
    assert msg.endswith("expected a list of two numbers [low, high], got [0]")
    (msg,) = with_sections(study_dir, models={"curve_range_deg": [90, 0]})
    assert msg.endswith(
        "models.curve_range_deg: expected [low, high] with low < high, got [90.0, 0.0]"
    )
    cfg = load_config(
        write(study_dir / "ok.yaml", {**BASE, "models": {"curve_range_deg": [0, 90]}})
    )
    assert cfg.models.curve_range_deg == (0.0, 90.0)
    assert all(type(x) is float for x in cfg.models.curve_range_deg)  # 0 read as 0.0


def test_optional_fields_take_null_or_their_type(study_dir: Path) -> None:
    cfg = load_config(
        write(
            study_dir / "ok.yaml",
            {
                **BASE,
                "executor": {"workers": None},
                "import": {"mask_pixel_mm": 0.2},
                "models": {"opensim_knee": "models/knee.osim"},
            },
        )
    )
    assert cfg.executor.workers is None and cfg.import_.mask_pixel_mm == 0.2
    assert cfg.models.opensim_knee == str((study_dir / "models" / "knee.osim").resolve())
    assert load_config(study_dir / "study.yaml").models.opensim_knee is None
    msgs = with_sections(study_dir, executor={"workers": "two"}, import_={"mask_pixel_mm": "x"})
    text = "\n".join(msgs)
    assert "executor.workers: expected an integer, got str 'two'" in text
    assert "import.mask_pixel_mm: expected a number, got str 'x'" in text
    (msg,) = with_sections(study_dir, executor={"workers": 0})
    assert msg.endswith("executor.workers: expected a positive integer, got 0")


def test_values_are_not_coerced(study_dir: Path) -> None:
    text = "\n".join(
        with_sections(
            study_dir,
            registration={"max_iterations": True, "qc_figures": 1, "tolerance_mm": "0.01"},
            stats={"family": 18.0},
        )
    )
    assert "registration.max_iterations: expected an integer, got bool True" in text
    assert "registration.qc_figures: expected true or false, got 1" in text
    assert "registration.tolerance_mm: expected a number, got str '0.01'" in text
    assert "stats.family: expected an integer, got float 18.0" in text


def test_a_removed_key_gives_its_migration_hint(study_dir: Path, monkeypatch) -> None:
    from kneepipe import config

    monkeypatch.setitem(
        config.REMOVED_KEYS,
        "registration.max_iter",
        "renamed in 0.2: write registration.max_iterations",
    )
    monkeypatch.setitem(config.REMOVED_KEYS, "cache", "removed in 0.2: results are always cached")
    doc = {**BASE, "registration": {"max_iter": 10}, "cache": True}
    text = "\n".join(problems(write(study_dir / "s.yaml", doc)))
    assert "registration.max_iter: renamed in 0.2: write registration.max_iterations" in text
    assert "cache: removed in 0.2: results are always cached" in text
    assert "did you mean" not in text


def test_unknown_keys_views_and_bones_suggest_the_known_ones(study_dir: Path) -> None:
    text = "\n".join(
        with_sections(
            study_dir,
            trochlea={"gap_margin": 2.0, "zzz": 1},
            imaging={"frontl": {}},
            import_={"label_map": {"tibai": 2}},
        )
    )
    assert "trochlea.gap_margin: unknown key (did you mean 'gap_margin_mm'?)" in text
    assert "trochlea.zzz: unknown key (known keys: gap_margin_mm, min_points, robust" in text
    assert "imaging.frontl: unknown view (did you mean 'frontal'?)" in text
    assert "import.label_map.tibai: unknown bone (did you mean 'tibia'?)" in text


def test_every_problem_is_reported_in_one_pass(study_dir: Path) -> None:
    doc = {
        "study": "t",
        "subjects": {"root": "subjects", "ids": ["S01", "S07"], "side": "up"},
        "output": "out",
        "imaging": {"frontal": {"projection": "fan", "source_isocentre_mm": 1400}},
        "registration": {"init": "manual", "n_starts": 0},
        "models": {"ids": ["delp-ma"], "curve_range_deg": [0, "x"]},
        "stats": {"alpha": 1.5, "refrence": "EOS"},
        "executor": {"kind": "slurm"},
    }
    msgs = problems(write(study_dir / "s.yaml", doc))
    keys = sorted(m.split(": ")[1] for m in msgs)
    assert all(m.startswith(f"{study_dir / 's.yaml'}: ") for m in msgs)
    assert keys == sorted(
        [
            "subjects.side",
            "subjects.ids",  # S07's folder does not exist: the file checks ran too
            "imaging.frontal.projection",
            "imaging.frontal",  # f >= D, checked although the projection failed
            "registration.init",
            "registration.n_starts",
            "models.curve_range_deg[1]",
            "models.opensim_knee",  # delp needs it, checked although the range failed
            "stats.alpha",
            "stats.refrence",
            "executor.kind",
        ]
    )
    text = "\n".join(msgs)
    assert "stats.alpha: expected 0 < alpha < 1, got 1.5" in text
    assert "registration.n_starts: expected a positive integer, got 0" in text
    assert "subjects.ids: subject folder" in text and "S07 does not exist" in text


def test_the_config_is_read_only(study_dir: Path) -> None:
    cfg = load_config(study_dir / "study.yaml")
    with pytest.raises(ValueError, match="frozen"):
        cfg.registration.max_iterations = 3  # type: ignore[misc]


def test_the_pf_translation_choices_are_those_the_kinematics_accept() -> None:
    # one list in two places: the config's Literal (the message) and jcs (direct API callers)
    from kneepipe.config import KinematicsSettings
    from kneepipe.kinematics.jcs import PF_TRANSLATIONS

    field = KinematicsSettings.model_fields["pf_translations"]
    assert get_args(field.annotation) == PF_TRANSLATIONS
