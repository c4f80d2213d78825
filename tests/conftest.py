"""Shared fixtures: a minimal valid study on disk, and the optional ../shared folder."""

from __future__ import annotations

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
