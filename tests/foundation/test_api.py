"""``import kneepipe`` exposes the documented API, each with a docstring."""

from __future__ import annotations

import inspect
from pathlib import Path

import pytest

import kneepipe

REPO = Path(__file__).resolve().parents[2]


@pytest.mark.parametrize("name", [n for n in kneepipe.__all__ if n != "__version__"])
def test_every_documented_name_imports_and_has_a_docstring(name: str) -> None:
    obj = getattr(kneepipe, name)
    if inspect.isfunction(obj) or inspect.isclass(obj) or inspect.ismodule(obj):
        assert inspect.getdoc(obj), name


def test_the_api_runs_a_study_dry() -> None:
    cfg = kneepipe.load_config(REPO / "configs" / "sample-study.yaml")
    results = kneepipe.run_study(cfg, kneepipe.RunOptions(stages=("import",), dry_run=True))
    assert {r.subject for r in results} == {"S01", "S02", "S03"}
    with pytest.raises(AttributeError):
        kneepipe.no_such_name  # noqa: B018
