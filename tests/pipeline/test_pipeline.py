"""End to end on the committed sample study: every stage, caching, resume, executors, goldens.

The module runs the whole pipeline a few times on the three sample subjects (data-samples/):
once killed part-way and resumed (the reference run), once with one worker, once on a dask
LocalCluster, once with a corrupted subject. Golden files: tests/golden/ (``make golden``).
"""

from __future__ import annotations

import json
import os
import re
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from pipeline_helpers import GOLDEN, REPO, comparable_outputs, kneepipe, sample_study

SUBJECTS = ["S01", "S02", "S03"]
POSES = ["EOS_0", "EOS_20", "EOS_45", "EOS_60", "EOS_90"]
MODELS = ["hinge-hinge", "hinge-ma", "ma-hinge", "ma-ma", "int-hinge", "int-ma"]
# Registration is iterative (converged to 1e-4 mm) and BLAS may differ between machines, so the
# kinematics are compared to 1e-3 mm / deg; statistics derived from them to matching tolerances.
KINEMATICS_ATOL = 1e-3


def _records(output: Path, stage: str) -> set[str]:
    folder = output / ".kneepipe" / "units" / stage
    return {p.stem for p in folder.glob("*.json")} if folder.is_dir() else set()


@pytest.fixture(scope="module")
def reference_run(tmp_path_factory) -> dict:
    """Kill a run with SIGKILL once a unit has finished, then resume it to the end."""
    folder = tmp_path_factory.mktemp("reference")
    study = sample_study(folder)
    output = folder / "output"
    proc = subprocess.Popen(
        [sys.executable, "-m", "kneepipe", "run", str(study), "--workers", "1"],
        cwd=REPO,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        start_new_session=True,
    )
    deadline = time.monotonic() + 300
    while time.monotonic() < deadline and "S01" not in _records(output, "register"):
        if proc.poll() is not None:
            raise AssertionError(f"run ended before it could be killed: {proc.stderr.read()}")
        time.sleep(0.05)
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()
    finished_before_kill = {(st, s) for st in ("import", "register") for s in _records(output, st)}
    assert ("register", "S01") in finished_before_kill
    t0 = time.perf_counter()
    resumed = kneepipe("run", str(study), "--workers", "2")
    cold_seconds = time.perf_counter() - t0
    return {
        "folder": folder,
        "study": study,
        "output": output,
        "resumed": resumed,
        "finished_before_kill": finished_before_kill,
        "seconds": cold_seconds,
    }


def test_every_stage_wrote_its_outputs(reference_run: dict) -> None:
    out = reference_run["output"]
    for s in SUBJECTS:
        for bone in ("femur", "tibia", "patella"):
            assert (out / "import" / s / f"{bone}.ply").is_file()
        for pose in POSES:
            doc = json.loads((out / "register" / s / f"{pose}.json").read_text())
            assert set(doc["bones"]) == {"femur", "tibia", "patella"}
            assert (out / "register" / s / "qc" / f"{pose}_frontal.png").is_file()
        fits = json.loads((out / "trochlea" / s / "fits.json").read_text())
        assert set(fits["axes"]) == {"hinge", "efc", "ffc", "tf_extension", "tf_flexion"}
        models = json.loads((out / "calibrate" / s / "models.json").read_text())
        assert set(MODELS) <= set(json.dumps(models).replace('"', " ").split())
    summary = pd.read_csv(out / "register" / "summary.csv")
    assert len(summary) == len(SUBJECTS) * len(POSES) * 3
    kin = pd.read_csv(out / "predict" / "kinematics.csv")
    assert set(kin["source"]) == {"EOS", *MODELS}
    assert len(kin) == len(SUBJECTS) * len(POSES) * (1 + len(MODELS)) * 12
    assert (out / "predict" / "curves.csv").is_file()
    for name in ("rmse", "mean_diff", "predictive", "normality", "anova", "posthoc"):
        assert (out / "evaluate" / f"{name}.csv").is_file()
    for name in ("table1", "table2", "table3", "supp_table1", "supp_table9"):
        for suffix in ("csv", "md", "tex"):
            assert (out / "report" / f"{name}.{suffix}").is_file()
    assert (out / "report" / "figure3.png").is_file() and (out / "report" / "figure3.svg").is_file()
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["stages"]["report"]["_study"]["status"] == "ok"


def test_resume_after_kill_redoes_no_finished_unit(reference_run: dict) -> None:
    log = reference_run["resumed"].stderr
    for stage, subject in reference_run["finished_before_kill"]:
        assert f"ran {stage:<9} {subject:<10}" not in log, (stage, subject)
    assert "ran register  S02" in log and "ran report" in log


def test_warm_run_skips_everything(reference_run: dict) -> None:
    res = kneepipe("run", str(reference_run["study"]), "--verbose")
    assert " ran " not in res.stderr
    assert "units ok 0" in res.stderr and "failed 0" in res.stderr


def test_dry_run_after_an_input_change(reference_run: dict, tmp_path: Path) -> None:
    study = sample_study(tmp_path, copy_inputs=True)
    # point at the reference outputs: only S02's units and the study units would run
    doc = study.read_text().replace(str(tmp_path / "output"), str(reference_run["output"]))
    study.write_text(doc)
    res = kneepipe("run", str(study), "--dry-run", "--verbose")
    would = [ln for ln in res.stderr.splitlines() if ln.strip().startswith("would run")]
    assert would == []  # same content under a new path: the cache holds
    outline = tmp_path / "subjects" / "S02" / "eos" / "EOS_20" / "frontal_patella.json"
    data = json.loads(outline.read_text())
    data["polylines"][0][0][0] += 0.5
    outline.write_text(json.dumps(data))
    res = kneepipe("run", str(study), "--dry-run")
    assert "would run import    S02" in res.stderr
    assert "S01" not in res.stderr.split("dry run:")[0]


def test_a_code_edit_reruns_only_the_stages_that_run_that_code(
    reference_run: dict, tmp_path: Path
) -> None:
    # stand in for an edit of kneepipe/models/tf.py: every record that fingerprinted it now
    # remembers other bytes (editing the source itself would race the other test workers)
    study = sample_study(tmp_path)
    shutil.copytree(reference_run["output"], tmp_path / "output")
    edited = "kneepipe/models/tf.py"
    for rec_path in (tmp_path / "output" / ".kneepipe" / "units").rglob("*.json"):
        rec = json.loads(rec_path.read_text())
        if edited in rec.get("code", {}):
            rec["code"][edited] = "0" * 64
            rec_path.write_text(json.dumps(rec))
    res = kneepipe("run", str(study), "--dry-run")
    would = re.findall(r"would run ([a-z]+) +(\S+) ", res.stderr)
    stages = {stage for stage, _ in would}
    assert stages == {"calibrate", "predict", "gather", "evaluate", "report"}, res.stderr
    assert {s for st, s in would if st == "calibrate"} == set(SUBJECTS)
    assert f"code changed: {edited}" in res.stderr


def test_matches_golden_files(reference_run: dict) -> None:
    out = reference_run["output"]
    keys = ["subject", "source", "pose", "measure"]
    got = pd.read_csv(out / "predict" / "kinematics.csv").sort_values(keys).reset_index(drop=True)
    want = pd.read_csv(GOLDEN / "kinematics.csv").sort_values(keys).reset_index(drop=True)
    pd.testing.assert_frame_equal(got[keys], want[keys])
    np.testing.assert_allclose(got["value"], want["value"], atol=KINEMATICS_ATOL)
    np.testing.assert_allclose(got["tf_flexion_deg"], want["tf_flexion_deg"], atol=KINEMATICS_ATOL)
    for name in ("rmse", "mean_diff", "predictive"):
        g = pd.read_csv(out / "evaluate" / f"{name}.csv")
        w = pd.read_csv(GOLDEN / f"{name}.csv")
        assert list(g.columns) == list(w.columns) and len(g) == len(w), name
        for col in g.columns:
            if pd.api.types.is_numeric_dtype(w[col]):
                np.testing.assert_allclose(g[col], w[col], atol=5 * KINEMATICS_ATOL, err_msg=name)
            else:
                assert (g[col].astype(str) == w[col].astype(str)).all(), (name, col)


@pytest.mark.parametrize("executor", ["local-1", "dask"])
def test_executors_give_identical_outputs(
    reference_run: dict, tmp_path: Path, executor: str
) -> None:
    # one subject's chain: what an executor could change (its process, threads, pickling) is
    # per unit; the study units' inputs are then the same files (test_matches_golden_files)
    if executor == "dask":  # the optional extra kneepipe[dask] (CI installs every extra)
        pytest.importorskip("distributed")
    study = sample_study(tmp_path, subjects=["S03"])
    args = ["--workers", "1"] if executor == "local-1" else ["--executor", "dask"]
    kneepipe("run", str(study), *args)
    ref = comparable_outputs(reference_run["output"], subject="S03")
    got = comparable_outputs(tmp_path / "output", subject="S03")
    assert sorted(got) == sorted(ref) and len(ref) >= 25  # meshes, poses, fits, models, ...
    for name, value in ref.items():
        if isinstance(value, pd.DataFrame):
            pd.testing.assert_frame_equal(got[name], value, check_exact=True, obj=name)
        else:
            assert got[name] == value, name


def test_a_bad_subject_is_isolated_and_reported(reference_run: dict, tmp_path: Path) -> None:
    # the reference run's outputs with S02's tibia mesh broken afterwards: S01 and S03 stay
    # cached, S02 fails, the study units re-run without it
    study = sample_study(tmp_path, copy_inputs=True)
    shutil.copytree(reference_run["output"], tmp_path / "output")
    (tmp_path / "subjects" / "S02" / "mri" / "tibia.stl").write_bytes(b"solid truncated\nfacet")
    res = kneepipe("run", str(study), "--verbose", check=False)
    assert res.returncode == 1
    assert "failed: import S02" in res.stderr and "tibia.stl" in res.stderr
    assert "ran import    S01" not in res.stderr and "ran evaluate" in res.stderr
    out = tmp_path / "output"
    meta = json.loads((out / "evaluate" / "meta.json").read_text())
    assert meta["excluded"]["S02"].startswith("import failed")
    # the sample's S01 is left out by QC too (an ambiguous patella at EOS_90, a calibration pose)
    assert set(meta["excluded"]) == {"S01", "S02"} and meta["excluded"]["S01"].startswith("QC:")
    kin = pd.read_csv(out / "predict" / "kinematics.csv")
    assert sorted(kin["subject"].unique()) == ["S01", "S03"]
    ref = pd.read_csv(reference_run["output"] / "predict" / "kinematics.csv")
    ref = ref[ref["subject"] != "S02"].reset_index(drop=True)
    pd.testing.assert_frame_equal(kin, ref, check_exact=True)
    assert "S02" in (out / "report" / "table1.md").read_text()
    again = kneepipe("run", str(study), "--keep-going", check=False)
    assert again.returncode == 1  # a failed unit is never an exit 0, --keep-going or not
    assert "1 unit(s) failed (every unit that did not depend on it ran)" in again.stderr


def _browser():
    """Headless Chromium driven by selenium (Debian's chromium + chromium-driver; .ci/run
    installs them). Skips only where they are absent (a user's machine, not CI)."""
    webdriver = pytest.importorskip("selenium.webdriver")
    from selenium.webdriver.chrome.options import Options
    from selenium.webdriver.chrome.service import Service

    if not (Path("/usr/bin/chromium").is_file() and Path("/usr/bin/chromedriver").is_file()):
        pytest.skip(
            "needs /usr/bin/chromium and /usr/bin/chromedriver (apt install chromium "
            "chromium-driver)"
        )
    opts = Options()
    for arg in (
        "--headless=new",
        "--no-sandbox",
        "--disable-gpu",
        "--disable-quic",
        "--disable-background-networking",
        "--disable-component-update",
        "--disable-sync",
        "--no-first-run",
        "--window-size=1280,1400",
    ):
        opts.add_argument(arg)
    opts.binary_location = "/usr/bin/chromium"
    opts.set_capability("goog:loggingPrefs", {"browser": "ALL"})
    return webdriver.Chrome(service=Service("/usr/bin/chromedriver"), options=opts)


def test_the_html_report_opens_in_a_browser(reference_run: dict, tmp_path: Path) -> None:
    page = reference_run["output"] / "report" / "index.html"
    text = page.read_text()
    assert "http://" not in text and "https://" not in text and "<script" not in text
    driver = _browser()
    try:
        driver.get(page.as_uri())
        images = driver.execute_script(
            "return Array.from(document.images).map(i => [i.alt, i.complete && i.naturalWidth])"
        )
        # Figure 3, and per subject its 10 registration overlays and its trochlea picture
        assert len(images) == 1 + len(SUBJECTS) * (2 * len(POSES) + 1)
        assert all(width > 0 for _, width in images), [alt for alt, w in images if not w]
        errors = [e for e in driver.get_log("browser") if e["level"] == "SEVERE"]
        assert errors == []
        headings = driver.execute_script(
            "return Array.from(document.querySelectorAll('h2')).map(h => h.textContent)"
        )
        assert headings == ["Quality control", "Tables", "Figure 3", "Subjects", "Provenance"]
        table1 = driver.execute_script(
            "const t = Array.from(document.querySelectorAll('table')).find("
            "  t => t.caption && t.caption.textContent.startsWith('Table 1'));"
            "return Array.from(t.querySelectorAll('th')).map(h => h.textContent)"
        )
        assert table1[2:] == [
            "n", "ML (mm)", "AP (mm)", "SI (mm)", "Flexion (deg)", "Rotation (deg)", "Tilt (deg)"
        ]  # fmt: skip
        assert driver.save_screenshot(str(tmp_path / "report.png"))
    finally:
        driver.quit()
    assert (tmp_path / "report.png").stat().st_size > 20_000  # something was drawn
