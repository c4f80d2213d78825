"""Shared fixtures (a minimal valid study on disk, the optional ../shared folder), and the
rule that `make test` fails on a skip for a missing optional extra."""

from __future__ import annotations

import os
from collections.abc import Iterator
from pathlib import Path

import pytest
import yaml

REPO = Path(__file__).resolve().parents[1]
SHARED = REPO.parent / "shared"
REAL_KNEE = SHARED / "real-geometry" / "opensim-jam-lenhart2015"


@pytest.fixture
def real_knee() -> Path:
    """The real MRI-derived knee in ../shared (skips cleanly when absent)."""
    if not (REAL_KNEE / "femur_bone.stl").is_file():
        pytest.skip("../shared/real-geometry is not available")
    return REAL_KNEE


@pytest.fixture
def study_dir(tmp_path: Path) -> Path:
    """A folder with subjects/S01, subjects/S02 and a valid study.yaml."""
    for sid in ("S01", "S02"):
        (tmp_path / "subjects" / sid).mkdir(parents=True)
    cfg = {"study": "t", "subjects": {"root": "subjects"}, "output": "out"}
    (tmp_path / "study.yaml").write_text(yaml.safe_dump(cfg))
    return tmp_path


# `make test` installs every optional extra (OpenSim, pydicom, dask, selenium ...), so there a
# test skipped by `pytest.importorskip` means a broken install, not a user's lighter machine: it
# fails. A plain `pytest` run keeps the skip.
REQUIRE_EXTRAS = os.environ.get("KNEEPIPE_REQUIRE_EXTRAS") == "1"


def _fail_a_missing_extra(report: pytest.TestReport | pytest.CollectReport) -> None:
    if REQUIRE_EXTRAS and report.skipped and "could not import" in str(report.longrepr):
        report.outcome = "failed"
        report.longrepr = (
            f"{report.longrepr}\nKNEEPIPE_REQUIRE_EXTRAS=1 (make test): every optional extra "
            "must be installed; run `make venv` again or see docs/install.md"
        )


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_makereport(item: pytest.Item, call: pytest.CallInfo) -> Iterator[None]:
    outcome = yield
    _fail_a_missing_extra(outcome.get_result())


@pytest.hookimpl(hookwrapper=True)
def pytest_make_collect_report(collector: pytest.Collector) -> Iterator[None]:
    outcome = yield
    _fail_a_missing_extra(outcome.get_result())
