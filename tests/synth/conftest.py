"""A one-subject synthetic cohort shared by the synth tests (generated once per session)."""

from __future__ import annotations

from pathlib import Path

import pytest

from kneepipe.synth import generate_cohort

SEED = 11
TARGET_FACES = 8000


@pytest.fixture(scope="session")
def cohort(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """OUT folder of ``generate_cohort(OUT, 1, SEED)`` (subjects/S01, study.yaml, truth/)."""
    out = tmp_path_factory.mktemp("synth") / "cohort"
    generate_cohort(out, 1, SEED, target_faces=TARGET_FACES)
    return out


@pytest.fixture(scope="session")
def cohort_settings() -> tuple[int, int]:
    """(seed, target_faces) of the shared cohort."""
    return SEED, TARGET_FACES


@pytest.fixture(scope="session")
def subject(cohort: Path) -> Path:
    return cohort / "subjects" / "S01"
