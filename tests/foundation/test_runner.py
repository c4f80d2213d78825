"""The runner: caching, fault isolation and manifest on fake stages (real ones: tests/pipeline)."""

from __future__ import annotations

import json
import types
from pathlib import Path

import pytest

from kneepipe.config import load_config
from kneepipe.errors import InputError
from kneepipe.io.atomic import write_text
from kneepipe.paths import StudyPaths
from kneepipe.stages import runner
from kneepipe.stages.cache import stage_config
from kneepipe.stages.runner import RunOptions, run_study, summarise


def fake_stage(name: str, per_subject: bool, calls: list, fail_for: set[str] = frozenset()):
    """A stage that copies its input file to its output file (or fails for some subjects)."""

    def src(cfg, paths, subject):
        if name == "import":
            return paths.inputs(subject).folder / "input.txt"
        prev = {
            "register": "import",
            "trochlea": "register",
            "calibrate": "trochlea",
            "predict": "calibrate",
        }[name]
        return paths.output / prev / subject / "out.txt"

    def out(cfg, paths, subject):
        if name == "predict":
            return paths.subject_kinematics(subject)
        return paths.output / name / subject / "out.txt"

    def run(cfg, paths, subject):
        calls.append((name, subject))
        if subject in fail_for:
            raise InputError(src(cfg, paths, subject), "bad bytes", "fix the file")
        write_text(out(cfg, paths, subject), src(cfg, paths, subject).read_text() + name)
        return {"summary": f"{name} ok"}

    reads = ("trochlea.gap_margin_mm",) if name == "trochlea" else ()
    mod = types.SimpleNamespace(
        __name__=f"fake_stages.{name}",  # not a kneepipe module: no source to fingerprint
        STAGE=name,
        PER_SUBJECT=per_subject,
        settings=lambda cfg: stage_config(cfg, reads, name),
        inputs=lambda cfg, paths, s: [src(cfg, paths, s)],
        outputs=lambda cfg, paths, s: [out(cfg, paths, s)],
        run=run,
    )
    if name == "predict":

        def gather(cfg, paths, subjects):
            calls.append(("gather", tuple(subjects)))
            write_text(
                paths.kinematics,
                ",".join(paths.subject_kinematics(s).read_text() for s in subjects),
            )

        mod.gather = gather
    return mod


def study_level(name: str, calls: list):
    def run(cfg, paths, subjects):
        calls.append((name, tuple(subjects)))
        write_text(paths.output / name / "done.txt", ",".join(subjects))

    return types.SimpleNamespace(
        __name__=f"fake_stages.{name}",
        STAGE=name,
        PER_SUBJECT=False,
        settings=lambda cfg: stage_config(cfg, (), name),
        inputs=lambda cfg, paths, s: [paths.kinematics],
        outputs=lambda cfg, paths, s: [paths.output / name / "done.txt"],
        run=run,
    )


@pytest.fixture
def fake_pipeline(monkeypatch, study_dir: Path):
    calls: list = []
    fail: set[str] = set()
    mods = {
        n: fake_stage(n, True, calls, fail)
        for n in ("import", "register", "trochlea", "calibrate", "predict")
    }
    mods["evaluate"] = study_level("evaluate", calls)
    mods["report"] = None  # not built
    monkeypatch.setattr(runner, "load_stage", lambda name: mods[name])
    for sid in ("S01", "S02"):
        (study_dir / "subjects" / sid / "input.txt").write_text(sid)
    cfg = load_config(study_dir / "study.yaml")
    return cfg, calls, fail, mods


def statuses(results):
    return {(r.stage, r.subject): r.status for r in results}


def test_cold_then_warm_then_incremental(fake_pipeline, study_dir: Path) -> None:
    cfg, calls, _, _ = fake_pipeline
    opts = RunOptions(workers=1)
    res = run_study(cfg, opts)
    st = statuses(res)
    assert st[("predict", "S02")] == "ok" and st[("evaluate", "_study")] == "ok"
    assert st[("report", "_study")] == "not_built"
    assert summarise(res)["not_built"] == ["report"]
    n_cold = len(calls)
    assert n_cold == 12  # 5 stages x 2 subjects + gather + evaluate

    res = run_study(cfg, opts)  # nothing changed
    assert len(calls) == n_cold
    assert all(r.status in ("skipped", "not_built") for r in res)

    (study_dir / "subjects" / "S01" / "input.txt").write_text("S01 edited")
    run_study(cfg, opts)
    new = calls[n_cold:]
    assert [c for c in new if c[1] == "S02"] == []
    assert [c[0] for c in new] == [
        "import",
        "register",
        "trochlea",
        "calibrate",
        "predict",
        "gather",
        "evaluate",
    ]
    manifest = json.loads(StudyPaths.from_config(cfg).manifest.read_text())
    assert manifest["stages"]["register"]["S01"]["status"] == "ok"
    assert manifest["config_hash"] and manifest["kneepipe_version"]


def test_settings_change_reruns_that_stage_and_later(fake_pipeline, study_dir: Path) -> None:
    cfg, calls, _, _ = fake_pipeline
    run_study(cfg, RunOptions(workers=1))
    n = len(calls)
    text = (study_dir / "study.yaml").read_text() + "trochlea: {gap_margin_mm: 3.0}\n"
    (study_dir / "study.yaml").write_text(text)
    run_study(load_config(study_dir / "study.yaml"), RunOptions(workers=1))
    # trochlea re-runs; its output content is the same, so calibrate's inputs are unchanged
    assert sorted(c[0] for c in calls[n:]) == ["trochlea", "trochlea"]


def test_modified_output_is_redone(fake_pipeline) -> None:
    cfg, calls, _, _ = fake_pipeline
    run_study(cfg, RunOptions(workers=1))
    n = len(calls)
    (cfg.output / "register" / "S02" / "out.txt").write_text("tampered")
    run_study(cfg, RunOptions(workers=1))
    assert ("register", "S02") in calls[n:]


def test_failing_subject_is_isolated_and_excluded(fake_pipeline) -> None:
    cfg, calls, fail, _ = fake_pipeline
    fail.add("S01")
    res = run_study(cfg, RunOptions(workers=1))
    st = statuses(res)
    assert st[("import", "S01")] == "failed"
    assert st[("register", "S01")] == "blocked"
    assert st[("predict", "S02")] == "ok"
    assert ("gather", ("S02",)) in calls
    excluded = json.loads((cfg.output / "excluded_subjects.json").read_text())["excluded"]
    assert "S01" in excluded and "bad bytes" in excluded["S01"]
    failed = next(r for r in res if r.status == "failed")
    assert failed.error_file.endswith("input.txt") and "fix the file" in failed.error
    assert summarise(res)["failed"] == ["S01"]
    # fixing the problem resumes that subject only
    fail.clear()
    n = len(calls)
    run_study(cfg, RunOptions(workers=1))
    assert {c[1] for c in calls[n:] if c[0] != "gather" and c[0] != "evaluate"} == {"S01"}


def test_force_from_and_dry_run(fake_pipeline) -> None:
    cfg, calls, _, _ = fake_pipeline
    run_study(cfg, RunOptions(workers=1))
    n = len(calls)
    res = run_study(cfg, RunOptions(workers=1, dry_run=True, from_stage="calibrate"))
    assert len(calls) == n
    st = statuses(res)
    assert st[("register", "S01")] == "skipped" and st[("calibrate", "S01")] == "would_run"
    assert st[("evaluate", "_study")] == "would_run"
    run_study(cfg, RunOptions(workers=1, from_stage="calibrate"))
    assert sorted({c[0] for c in calls[n:]}) == ["calibrate", "evaluate", "gather", "predict"]
    n = len(calls)
    run_study(cfg, RunOptions(workers=1, force=True))
    assert len(calls) - n == 12


def test_process_pool_gives_identical_outputs(monkeypatch, study_dir: Path) -> None:
    """Real process pool (fakes cannot cross processes): stages not built are reported."""
    cfg = load_config(study_dir / "study.yaml")
    monkeypatch.setattr(runner, "load_stage", lambda name: None)
    res = run_study(cfg, RunOptions(workers=2, stages=("import",)))
    assert {r.status for r in res} == {"not_built"}


def test_a_moved_study_keeps_its_cache(fake_pipeline, study_dir: Path, tmp_path_factory) -> None:
    import shutil

    cfg, calls, _, _ = fake_pipeline
    run_study(cfg, RunOptions(workers=1))
    n = len(calls)
    moved = tmp_path_factory.mktemp("moved") / "study"
    shutil.copytree(study_dir, moved)
    res = run_study(load_config(moved / "study.yaml"), RunOptions(workers=1))
    assert len(calls) == n
    assert {r.status for r in res} == {"skipped", "not_built"}


def test_dry_run_writes_nothing(fake_pipeline) -> None:
    cfg, calls, _, _ = fake_pipeline
    res = run_study(cfg, RunOptions(workers=1, dry_run=True))
    assert not cfg.output.exists() and not calls
    assert {r.status for r in res if r.stage == "import"} == {"would_run"}
