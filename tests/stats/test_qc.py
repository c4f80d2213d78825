"""Flags reach the reader (kneepipe.qc): what leaves the statistics, the QC table, the report."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import pandas as pd
import pytest

from kneepipe import qc
from kneepipe.config import config_from_dict
from kneepipe.errors import InputError
from kneepipe.paths import StudyPaths
from kneepipe.stages import evaluate, report

sys.path.insert(0, str(Path(__file__).resolve().parent))
from test_evaluate_report import synthetic_table

ROLES = {
    "EOS_0": "calibration",
    "EOS_20": "evaluation",
    "EOS_45": "evaluation",
    "EOS_60": "evaluation",
    "EOS_90": "calibration",
}


def _flag(subject: str, pose: str, bone: str = "patella") -> qc.Finding:
    return qc.Finding(subject, pose, bone, "register", "flag", "ambiguous: ...")


def test_the_rule_excludes_a_pose_or_the_subject_and_keeps_warnings() -> None:
    findings = [
        _flag("S01", "EOS_20"),
        _flag("S02", "EOS_90", "tibia"),
        _flag("S02", "EOS_45"),
        qc.Finding("S03", "", "", "trochlea", "warning", "efc_medial: ..."),
    ]
    out = qc.decide(findings, ROLES)
    assert out.subjects == {"S02": "EOS_90 tibia flagged (a calibration pose)"}
    assert out.poses == {("S01", "EOS_20"): "patella flagged"}
    actions = dict(
        zip(zip(out.table.subject, out.table.pose, strict=True), out.table.action, strict=True)
    )
    assert actions[("S01", "EOS_20")] == "pose excluded"
    assert actions[("S02", "EOS_45")] == "subject excluded"
    assert actions[("S03", "")].startswith("listed")
    kept = qc.decide(findings, ROLES, exclude_flagged=False)
    assert kept.subjects == {} and kept.poses == {}
    assert set(kept.table.action[kept.table.kind == "flag"]) == {
        "kept (qc.exclude_flagged is false)"
    }


def test_drop_excluded_removes_every_source_of_the_pose() -> None:
    data = synthetic_table(n=3)
    out = qc.decide([_flag("S01", "EOS_20"), _flag("S03", "EOS_0")], ROLES)
    left = qc.drop_excluded(data, out)
    assert not ((left.subject == "S01") & (left.pose == "EOS_20")).any()
    assert "S03" not in set(left.subject)
    assert len(left[(left.subject == "S01") & (left.pose == "EOS_45")]) == len(
        data[(data.subject == "S01") & (data.pose == "EOS_45")]
    )


def _study(tmp_path: Path, **extra):
    raw = {
        "study": "t",
        "subjects": {"root": str(tmp_path / "in")},
        "output": str(tmp_path / "out"),
        **extra,
    }
    cfg = config_from_dict(raw, check_files=False)
    paths = StudyPaths.from_config(cfg)
    paths.kinematics.parent.mkdir(parents=True)
    synthetic_table(n=5).to_csv(paths.kinematics, index=False)
    # a planted failure: S02's patella at EOS_45 registered ambiguously
    doc = {
        "bones": {
            "patella": {"flagged": True, "flag_reasons": ["ambiguous: planted"]},
            "femur": {"flagged": False, "flag_reasons": []},
        }
    }
    pose_file = paths.registered_pose("S02", "EOS_45")
    pose_file.parent.mkdir(parents=True)
    pose_file.write_text(json.dumps(doc))
    return cfg, paths


def test_a_planted_failure_reaches_the_qc_section_and_leaves_the_statistics(tmp_path) -> None:
    cfg, paths = _study(tmp_path)
    subjects = ["S01", "S02", "S03", "S04", "S05"]
    assert paths.registered_pose("S02", "EOS_45") in evaluate.inputs(cfg, paths, subjects)
    summary = evaluate.run(evaluate.settings(cfg), paths, subjects)
    assert summary["qc"] == {
        "flags": 1, "warnings": 0, "undefined_models": 0, "excluded_subjects": 0,
        "excluded_poses": 1,
    }  # fmt: skip
    table = pd.read_csv(paths.evaluate_dir / "qc.csv")
    assert table.loc[0, "reason"] == "ambiguous: planted" and table.loc[0, "action"] == (
        "pose excluded"
    )
    meta = json.loads((paths.evaluate_dir / "meta.json").read_text())
    assert meta["excluded_poses"] == {"S02/EOS_45": "patella flagged"}
    assert {v for k, v in meta["n_per_cell"].items() if k.endswith("EOS_45")} == {4}
    assert {v for k, v in meta["n_per_cell"].items() if k.endswith("EOS_20")} == {5}
    report.run(report.settings(cfg), paths, subjects)
    md = (paths.report_dir / "qc.md").read_text()
    assert "| S02 | EOS_45 | patella | register | flag | ambiguous: planted | pose excluded |" in md
    assert "S02 EOS_45 (patella flagged)" in (paths.report_dir / "table1.md").read_text()


def test_exclude_flagged_false_keeps_the_planted_failure_in(tmp_path) -> None:
    cfg, paths = _study(tmp_path, qc={"exclude_flagged": False})
    evaluate.run(evaluate.settings(cfg), paths, ["S01", "S02", "S03", "S04", "S05"])
    meta = json.loads((paths.evaluate_dir / "meta.json").read_text())
    assert meta["excluded_poses"] == {}
    assert set(meta["n_per_cell"].values()) == {5}
    table = pd.read_csv(paths.evaluate_dir / "qc.csv")
    assert table.loc[0, "action"] == "kept (qc.exclude_flagged is false)"


def test_every_subject_excluded_gives_empty_tables_and_a_note_not_a_crash(tmp_path) -> None:
    cfg, paths = _study(tmp_path)
    for s in ("S01", "S02", "S03", "S04", "S05"):
        f = paths.registered_pose(s, "EOS_0")
        f.parent.mkdir(parents=True, exist_ok=True)
        f.write_text(json.dumps({"bones": {"tibia": {"flagged": True, "flag_reasons": ["x"]}}}))
    summary = evaluate.run(evaluate.settings(cfg), paths, ["S01", "S02", "S03", "S04", "S05"])
    assert summary["n_subjects_in_statistics"] == 0
    meta = json.loads((paths.evaluate_dir / "meta.json").read_text())
    assert "no subject is left in the statistics" in meta["note"]
    assert pd.read_csv(paths.evaluate_dir / "rmse.csv").empty
    report.run(report.settings(cfg), paths, ["S01", "S02", "S03", "S04", "S05"])
    assert "(no rows)" in (paths.report_dir / "table1.md").read_text()
    assert "subject excluded" in (paths.report_dir / "qc.md").read_text()


def test_a_pose_every_subject_loses_leaves_the_other_poses_with_a_note(tmp_path) -> None:
    cfg, paths = _study(tmp_path)
    for s in ("S01", "S02", "S03", "S04", "S05"):
        f = paths.registered_pose(s, "EOS_45")
        f.parent.mkdir(parents=True, exist_ok=True)
        f.write_text(json.dumps({"bones": {"patella": {"flagged": True, "flag_reasons": ["x"]}}}))
    summary = evaluate.run(evaluate.settings(cfg), paths, ["S01", "S02", "S03", "S04", "S05"])
    assert summary["n_subjects_in_statistics"] == 5
    meta = json.loads((paths.evaluate_dir / "meta.json").read_text())
    assert meta["evaluation_poses"] == ["EOS_20", "EOS_60"] and meta["emptied_poses"] == ["EOS_45"]
    report.run(report.settings(cfg), paths, ["S01", "S02", "S03", "S04", "S05"])
    assert "no subject is left at EOS_45" in (paths.report_dir / "table1.md").read_text()


def test_a_truncated_artefact_is_an_input_error_naming_the_file(tmp_path) -> None:
    cfg, paths = _study(tmp_path)
    pose_file = paths.registered_pose("S02", "EOS_45")
    pose_file.write_text(pose_file.read_text()[:40])  # a hand-edit gone wrong
    with pytest.raises(InputError, match="registered pose is not valid JSON") as err:
        evaluate.run(evaluate.settings(cfg), paths, ["S01", "S02", "S03", "S04", "S05"])
    assert err.value.path == pose_file
    assert not (paths.evaluate_dir / "rmse.csv").exists()  # nothing half-written
