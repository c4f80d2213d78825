"""Robust runs (issue 20): one writer per study, workers that die with their parent, clear errors
for bad output paths, subject ids and duplicate keys, and one table of exit codes."""

from __future__ import annotations

import errno
import json
import os
import signal
import subprocess
import sys
import tempfile
import textwrap
import time
from pathlib import Path

import pytest
import yaml
from click.testing import CliRunner

from kneepipe.cli import main
from kneepipe.errors import EXIT_CODES, OutputError
from kneepipe.io import atomic
from kneepipe.io.lock import StudyLocked, lock_path, study_lock

REPO = Path(__file__).resolve().parents[2]


def _cli(*args: str, **kw) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "kneepipe", *args], capture_output=True, text=True, cwd=REPO, **kw
    )


def _hold_lock(output: Path) -> subprocess.Popen:
    """Another process holding the study lock (prints 'locked' once it does)."""
    code = textwrap.dedent(f"""
        import time
        from pathlib import Path
        from kneepipe.io.lock import study_lock
        with study_lock(Path({str(output)!r})):
            print("locked", flush=True)
            time.sleep(60)
    """)
    proc = subprocess.Popen(
        [sys.executable, "-c", code], stdout=subprocess.PIPE, text=True, cwd=REPO
    )
    assert proc.stdout.readline().strip() == "locked"
    return proc


# ---- the study lock ------------------------------------------------------------------------------
def test_a_second_run_refuses_naming_the_holder_and_a_dead_holder_frees_it(study_dir) -> None:
    output = study_dir / "out"
    holder = _hold_lock(output)
    try:
        res = _cli("run", str(study_dir / "study.yaml"))
        assert res.returncode == 4, res.stderr
        assert f"pid {holder.pid}" in res.stderr and "started" in res.stderr
        assert not (output / "import").exists()  # refused before writing anything
    finally:
        holder.send_signal(signal.SIGKILL)
        holder.wait()
    # the kernel released the dead holder's lock: the next run takes it over
    with study_lock(output) as path:
        assert json.loads(path.read_text())["pid"] == os.getpid()
    assert lock_path(output).read_text() == ""  # released on exit, holder record cleared


def test_the_lock_is_exclusive_within_a_process_too(tmp_path: Path) -> None:
    with study_lock(tmp_path), pytest.raises(StudyLocked, match=f"pid {os.getpid()}"):
        with study_lock(tmp_path):
            pass


# ---- workers die with their parent ---------------------------------------------------------------
def test_pool_workers_die_when_their_parent_is_killed(tmp_path: Path) -> None:
    marker = tmp_path / "late.txt"
    code = textwrap.dedent(f"""
        import os, time
        from concurrent.futures import ProcessPoolExecutor
        from kneepipe.io.lock import die_with_parent

        def slow(path):
            print(os.getpid(), flush=True)
            time.sleep(5)
            open(path, "w").write("written after the parent died")

        with ProcessPoolExecutor(1, initializer=die_with_parent) as pool:
            pool.submit(slow, {str(marker)!r})
            time.sleep(60)
    """)
    parent = subprocess.Popen(
        [sys.executable, "-c", code], stdout=subprocess.PIPE, text=True, cwd=REPO
    )
    worker = int(parent.stdout.readline())
    parent.send_signal(signal.SIGKILL)
    parent.wait()
    deadline = time.monotonic() + 10
    while time.monotonic() < deadline:
        try:
            os.kill(worker, 0)
        except ProcessLookupError:
            break
        time.sleep(0.1)
    else:
        os.kill(worker, signal.SIGKILL)
        pytest.fail("the worker outlived its parent")
    time.sleep(0.5)
    assert not marker.exists()


# ---- bad output paths ------------------------------------------------------------------------
def _study_with_output(study_dir: Path, output: str) -> Path:
    doc = yaml.safe_load((study_dir / "study.yaml").read_text())
    doc["output"] = output
    path = study_dir / "bad-output.yaml"
    path.write_text(yaml.safe_dump(doc))
    return path


def test_an_output_under_a_file_is_a_clear_error(study_dir: Path) -> None:
    (study_dir / "afile").write_text("x")
    res = _cli("run", str(_study_with_output(study_dir, "afile/out")))
    assert res.returncode == 1 and "Traceback" not in res.stderr
    assert "a parent of it is a file" in res.stderr or "file of that name" in res.stderr


def test_a_too_long_path_component_is_a_clear_error(study_dir: Path) -> None:
    res = _cli("run", str(_study_with_output(study_dir, "o" * 300)))
    assert res.returncode == 1 and "Traceback" not in res.stderr
    assert "longer than the file system allows" in res.stderr


@pytest.mark.parametrize("code", [errno.EACCES, errno.EROFS, errno.ENOSPC])
def test_unwritable_outputs_are_output_errors(tmp_path: Path, monkeypatch, code: int) -> None:
    """Read-only folders and full disks (simulated: the tests may run as root, who can write
    anywhere)."""

    def refuse(*_a, **_k):
        raise OSError(code, os.strerror(code))

    monkeypatch.setattr(tempfile, "mkstemp", refuse)
    with pytest.raises(OutputError, match="cannot write"):
        atomic.make_output_folder(tmp_path / "out")
    with pytest.raises(OutputError, match=str(tmp_path / "x.json")):
        atomic.write_json(tmp_path / "x.json", {})


# ---- config ------------------------------------------------------------------------------------
def test_subject_ids_must_be_plain_folder_names(study_dir: Path) -> None:
    doc = yaml.safe_load((study_dir / "study.yaml").read_text())
    doc["subjects"]["ids"] = ["../x", "S01"]
    (study_dir / "study.yaml").write_text(yaml.safe_dump(doc))
    res = CliRunner().invoke(main, ["validate", str(study_dir / "study.yaml")])
    assert res.exit_code == 1 and "subject id '../x' is not a plain folder name" in res.output


def test_a_pose_given_twice_is_refused_with_both_lines(study_dir: Path) -> None:
    text = (study_dir / "study.yaml").read_text() + textwrap.dedent("""\
        poses:
          EOS_0: {role: calibration, nominal_flexion_deg: 0}
          EOS_45: {role: evaluation, nominal_flexion_deg: 45}
          EOS_45: {role: evaluation, nominal_flexion_deg: 50}
          EOS_90: {role: calibration, nominal_flexion_deg: 90}
    """)
    (study_dir / "study.yaml").write_text(text)
    n = len(text.splitlines())
    res = CliRunner().invoke(main, ["validate", str(study_dir / "study.yaml")])
    assert res.exit_code == 1
    assert f"'EOS_45' is given twice in one mapping (lines {n - 2} and {n - 1})" in res.output


# ---- exit codes: one test per code ----------------------------------------------------------
def test_exit_code_table_is_complete() -> None:
    assert set(EXIT_CODES) == {0, 1, 2, 3, 4, 130}


def test_exit_0_and_1_and_2(study_dir: Path) -> None:
    sample = REPO / "configs" / "sample-study.yaml"
    assert CliRunner().invoke(main, ["validate", str(sample)]).exit_code == 0
    missing = _cli("run", str(study_dir / "nowhere.yaml"))
    assert missing.returncode == 1 and "file not found" in missing.stderr
    assert _cli("run", "--no-such-option", "x.yaml").returncode == 2


def test_exit_3_for_a_stage_that_is_not_built(study_dir: Path, monkeypatch) -> None:
    from kneepipe.stages import runner

    monkeypatch.setattr(runner, "_stage_api", lambda stage: None)
    res = CliRunner().invoke(main, ["import", str(study_dir / "study.yaml")])
    assert res.exit_code == 3 and "not built" in res.output


def test_exit_4_when_locked(study_dir: Path) -> None:
    holder = _hold_lock(study_dir / "out")
    try:
        assert _cli("import", str(study_dir / "study.yaml")).returncode == 4
    finally:
        holder.kill()
        holder.wait()


def test_exit_130_on_ctrl_c(tmp_path: Path) -> None:
    sys.path.insert(0, str(REPO / "tests" / "pipeline"))
    from pipeline_helpers import sample_study

    study = sample_study(tmp_path, subjects=["S01"])
    proc = subprocess.Popen(
        [sys.executable, "-m", "kneepipe", "run", str(study), "--workers", "1"],
        cwd=REPO,
        stderr=subprocess.PIPE,
        text=True,
        start_new_session=True,
    )
    deadline = time.monotonic() + 60
    while not (tmp_path / "output" / "import" / "S01").is_dir():
        assert time.monotonic() < deadline and proc.poll() is None
        time.sleep(0.1)
    os.killpg(proc.pid, signal.SIGINT)  # what a terminal's Ctrl-C does
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, err
    assert "interrupted: finished units are kept" in err and "Traceback" not in err


def test_a_stage_command_processes_every_subject_then_exits_1(tmp_path: Path) -> None:
    sys.path.insert(0, str(REPO / "tests" / "pipeline"))
    from pipeline_helpers import sample_study

    study = sample_study(tmp_path, copy_inputs=True)
    for s, bone in (("S01", "femur"), ("S02", "tibia")):
        (tmp_path / "subjects" / s / "mri" / f"{bone}.stl").write_bytes(b"solid x\nfacet")
    res = _cli("import", str(study), "--workers", "1")
    assert res.returncode == 1
    assert "failed: import S01" in res.stderr and "failed: import S02" in res.stderr
    assert "femur.stl" in res.stderr and "tibia.stl" in res.stderr  # each names its file
    assert (tmp_path / "output" / "import" / "S03" / "femur.ply").is_file()  # the intact one ran
