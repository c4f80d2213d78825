"""A hand-edited fits.json or models.json stops ``kneepipe`` with the file, the field and the
fix, exit code 1, and leaves the stage's output as it was (nothing half-written).

The study: the committed sample subject S01, imported; its registered poses and trochlear axes
are the subject's ground truth (as tests/export does), written with the artefact writers.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import yaml
from click.testing import CliRunner

from kneepipe.cli import main as cli
from kneepipe.config import load_config
from kneepipe.io.artefacts import write_registered_pose
from kneepipe.io.trochlea_fits import write_trochlea_fits
from kneepipe.paths import StudyPaths

REPO = Path(__file__).resolve().parents[2]
SAMPLE = REPO / "data-samples" / "subjects"


@pytest.fixture(scope="module")
def study(tmp_path_factory: pytest.TempPathFactory) -> Path:
    from kneepipe.stages import import_

    folder = tmp_path_factory.mktemp("artefacts_cli")
    doc = yaml.safe_load((REPO / "configs" / "sample-study.yaml").read_text())
    doc["subjects"] = {"root": str(SAMPLE), "ids": ["S01"], "side": "right"}
    doc["output"] = str(folder / "output")
    path = folder / "study.yaml"
    path.write_text(yaml.safe_dump(doc, sort_keys=False))
    cfg = load_config(path)
    paths = StudyPaths.from_config(cfg)
    import_.run(cfg, paths, "S01")
    truth = SAMPLE / "S01" / "truth"
    for pose, bones in json.loads((truth / "poses.json").read_text()).items():
        write_registered_pose(
            paths.registered_pose("S01", pose),
            {"bones": {b: {"T_world_bone": T, "flagged": False} for b, T in bones.items()}},
        )
    axes = json.loads((truth / "trochlea.json").read_text())["axes"]
    write_trochlea_fits(paths.trochlea_fits("S01"), {"surfaces": {}, "axes": axes})
    return path


def _run(study: Path, stage: str) -> tuple[int, str]:
    res = CliRunner().invoke(cli, [stage, str(study), "--subject", "S01", "--force"])
    return res.exit_code, res.output


def _files(folder: Path) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in sorted(folder.iterdir())} if folder.is_dir() else {}


def test_hand_edited_fits_json_stops_calibrate(study: Path) -> None:
    paths = StudyPaths.from_config(load_config(study))
    fits = paths.trochlea_fits("S01")
    good = fits.read_text()
    doc = json.loads(good)
    doc["axes"]["efc"]["medial_centre"] = "[1, 2, 3]"  # edited by hand into a string
    fits.write_text(json.dumps(doc))
    before = _files(paths.models_file("S01").parent)
    try:
        code, out = _run(study, "calibrate")
    finally:
        fits.write_text(good)
    assert code == 1
    assert f"{fits} [axes.efc.medial_centre]: trochlea fits: expected a list, got str" in out
    assert "re-run `kneepipe trochlea --force --subject S01`" in out
    assert _files(paths.models_file("S01").parent) == before  # nothing written, no temp file


def test_hand_edited_models_json_stops_predict(study: Path) -> None:
    paths = StudyPaths.from_config(load_config(study))
    code, out = _run(study, "calibrate")
    assert code == 0, out
    models = paths.models_file("S01")
    good = models.read_text()
    doc = json.loads(good)
    del doc["undefined"]  # as a models.json of an older kneepipe would lack it
    models.write_text(json.dumps(doc))
    before = _files(paths.subject_kinematics("S01").parent)
    try:
        code, out = _run(study, "predict")
    finally:
        models.write_text(good)
    assert code == 1
    assert f"{models} [undefined]: calibrated models: missing" in out
    assert "re-run `kneepipe calibrate --force --subject S01`" in out
    assert _files(paths.subject_kinematics("S01").parent) == before  # nothing half-written
    code, out = _run(study, "predict")  # the file restored: predict runs
    assert code == 0, out
    assert paths.subject_kinematics("S01").is_file()
