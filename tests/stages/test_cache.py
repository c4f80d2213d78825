"""What a unit's cache key covers: the declared settings view and the code fingerprint."""

from __future__ import annotations

import json
import pickle
from pathlib import Path

import pytest

from kneepipe.config import PAPER_MODELS, config_from_dict
from kneepipe.stages import SUBJECT_STAGES, load_stage
from kneepipe.stages.cache import (
    UndeclaredSetting,
    code_changes,
    code_closure,
    code_fingerprint,
    stage_config,
)


@pytest.fixture
def cfg(tmp_path: Path):
    raw = {"study": "t", "subjects": {"root": str(tmp_path / "in")}, "output": str(tmp_path / "o")}
    return config_from_dict(raw, tmp_path / "study.yaml", check_files=False)


def _with(tmp_path: Path, **sections):
    raw = {"study": "t", "subjects": {"root": str(tmp_path / "in")}, "output": str(tmp_path / "o")}
    return config_from_dict({**raw, **sections}, tmp_path / "study.yaml", check_files=False)


def test_a_view_answers_declared_fields_and_refuses_the_others(cfg) -> None:
    view = stage_config(cfg, ("registration", "kinematics.pf_translations", "poses"), "register")
    assert view.registration == cfg.registration
    assert view.kinematics.pf_translations == "jcs"
    assert view.active_poses == cfg.active_poses  # properties run on the view
    assert view.config_path == cfg.config_path  # named in messages, not hashed
    with pytest.raises(UndeclaredSetting, match=r"'models'.*kneepipe/stages/register\.py"):
        _ = view.models
    with pytest.raises(UndeclaredSetting, match=r"'kinematics\.other'"):
        _ = view.kinematics.other
    with pytest.raises(UndeclaredSetting, match="'subjects"):
        view.side_of("S01")  # a method may use only declared fields too
    with pytest.raises(AttributeError, match="read-only"):
        view.poses = {}


def test_the_hash_covers_exactly_the_declared_fields(tmp_path: Path) -> None:
    reads = ("kinematics.pf_translations", "models.ids")
    base = stage_config(_with(tmp_path), reads, "predict")
    femur = stage_config(_with(tmp_path, kinematics={"pf_translations": "femur"}), reads, "p")
    other = stage_config(_with(tmp_path, stats={"alpha": 0.01}), reads, "predict")
    assert base.hash() != femur.hash()
    assert base.hash() == other.hash()  # stats is not read by this view
    assert set(base.values()) == set(reads)


def test_a_view_survives_pickling_for_the_process_pool(cfg) -> None:
    view = stage_config(cfg, ("poses",), "trochlea")
    back = pickle.loads(pickle.dumps(view))
    assert back.hash() == view.hash() and back.active_poses == view.active_poses


def test_the_hashed_values_are_plain_json_and_an_integer_hashes_as_its_float(tmp_path) -> None:
    # the settings models hash through kneepipe.config._jsonable: field names as keys, tuples
    # as lists, and a whole number given for a float read as that float (so 1000 and 1000.0
    # give one cache key)
    reads = ("imaging", "import_", "models.ids")
    whole = stage_config(_with(tmp_path, imaging={"frontal": {"source_isocentre_mm": 1000}}),
                         reads, "import")  # fmt: skip
    real = stage_config(_with(tmp_path, imaging={"frontal": {"source_isocentre_mm": 1000.0}}),
                        reads, "import")  # fmt: skip
    assert whole.hash() == real.hash()
    values = whole.values()
    assert json.loads(json.dumps(values)) == values
    assert values["imaging"]["frontal"]["source_isocentre_mm"] == 1000.0
    assert values["imaging"]["lateral"]["source_isocentre_mm"] == 918.0
    assert values["import_"]["label_map"] == {"femur": 1, "tibia": 2, "patella": 3}
    assert values["models.ids"] == list(PAPER_MODELS)


def test_every_stage_reads_only_what_it_declares(cfg) -> None:
    # inputs() and outputs() see the same view as run(); a read outside READS raises here
    from kneepipe.paths import StudyPaths

    paths = StudyPaths.from_config(cfg)
    for name in SUBJECT_STAGES:
        mod = load_stage(name)
        view = mod.settings(cfg)
        mod.inputs(view, paths, "S01")
        mod.outputs(view, paths, "S01")


def _files(stage: str) -> set[str]:
    mod = load_stage(stage)
    return {m.replace(".", "/") for m in code_closure(mod.__name__)[0]}


def test_a_model_edit_reaches_calibrate_and_predict_not_upstream() -> None:
    for stage in ("calibrate", "predict"):
        assert "kneepipe/models/tf" in _files(stage), stage
    for stage in ("import", "register", "trochlea"):
        assert not any(f.startswith("kneepipe/models") for f in _files(stage)), stage
        assert not any(f.startswith("kneepipe/stages/calibrate") for f in _files(stage)), stage


def test_function_level_imports_are_followed() -> None:
    # kneepipe/stages/register.py imports matplotlib inside its QC-figure function
    assert "matplotlib" in code_closure("kneepipe.stages.register")[1]


def test_the_fingerprint_names_what_changed() -> None:
    fp = code_fingerprint("kneepipe.stages.calibrate")
    assert "kneepipe/models/tf.py" in fp and "dist:numpy" in fp and "numerics" in fp
    edited = {**fp, "kneepipe/models/tf.py": "0" * 64}
    assert code_changes(fp, edited) == ["kneepipe/models/tf.py"]
    assert code_changes(fp, fp) == []
    assert code_changes(None, fp) == ["(no code fingerprint recorded)"]
