from __future__ import annotations

from pathlib import Path

import pytest
import yaml
from click.testing import CliRunner

from kneepipe import __version__
from kneepipe.cli import main

COMMANDS = [
    "run",
    "import",
    "register",
    "trochlea",
    "calibrate",
    "predict",
    "evaluate",
    "report",
    "synth",
    "validate",
]


def test_version() -> None:
    res = CliRunner().invoke(main, ["--version"])
    assert res.exit_code == 0 and __version__ in res.output


@pytest.mark.parametrize("command", COMMANDS)
def test_every_command_has_help_saying_what_it_reads_and_writes(command: str) -> None:
    res = CliRunner().invoke(main, [command, "--help"])
    assert res.exit_code == 0, res.output
    text = res.output.lower()
    assert "read" in text and "write" in text


def test_validate_good_and_bad(study_dir: Path) -> None:
    sample = Path(__file__).resolve().parents[2] / "configs" / "sample-study.yaml"
    res = CliRunner().invoke(main, ["validate", str(sample)])
    assert res.exit_code == 0, res.output
    assert "valid" in res.output and "S01, S02, S03" in res.output
    # subject folders without their inputs: every missing file is listed
    res = CliRunner().invoke(main, ["validate", str(study_dir / "study.yaml")])
    assert res.exit_code == 1
    assert "S01/mri: no femur mesh" in res.output and "S02/eos/EOS_90: no lateral_patella" in (
        res.output
    )
    bad = study_dir / "bad.yaml"
    bad.write_text(
        yaml.safe_dump(
            {"study": "t", "subjects": {"root": "nowhere"}, "output": "o", "stats": {"famly": 3}}
        )
    )
    res = CliRunner().invoke(main, ["validate", str(bad)])
    assert res.exit_code == 1
    assert "subjects.root: folder" in res.output and "does not exist" in res.output
    assert "stats.famly: unknown key (did you mean 'family'?)" in res.output


def test_unknown_subject_is_an_error(study_dir: Path) -> None:
    res = CliRunner().invoke(main, ["register", str(study_dir / "study.yaml"), "--subject", "S99"])
    assert res.exit_code == 1
    assert "unknown subject(s) S99" in res.output


def test_built_stages_reads_the_sources_as_load_stage_imports_them(monkeypatch) -> None:
    from kneepipe import stages

    imported = {n: stages.load_stage(n) is not None for n in stages.STAGE_ORDER}
    assert stages.built_stages() == imported
    # a stage whose module is missing is reported as not built (validate's note)
    monkeypatch.setitem(stages._MODULES, "report", "no_such_stage_module")
    assert stages.built_stages()["report"] is False
    assert stages.load_stage("report") is None
