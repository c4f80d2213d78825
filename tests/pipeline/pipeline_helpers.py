"""Helpers for the end-to-end tests: a copy of the sample study writing into a temporary folder."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import pandas as pd
import yaml

REPO = Path(__file__).resolve().parents[2]
SAMPLE_CONFIG = REPO / "configs" / "sample-study.yaml"
SAMPLE_SUBJECTS = REPO / "data-samples" / "subjects"
GOLDEN = REPO / "tests" / "golden"


def sample_study(
    folder: Path, subjects: list[str] | None = None, copy_inputs: bool = False, **overrides
) -> Path:
    """Write a study.yaml in ``folder`` for the committed sample (or a copy of it)."""
    doc = yaml.safe_load(SAMPLE_CONFIG.read_text())
    root = SAMPLE_SUBJECTS
    if copy_inputs:
        root = folder / "subjects"
        shutil.copytree(SAMPLE_SUBJECTS, root, dirs_exist_ok=True)
    doc["subjects"]["root"] = str(root)
    if subjects:
        doc["subjects"]["ids"] = subjects
    doc["output"] = str(folder / "output")
    doc.update(overrides)
    path = folder / "study.yaml"
    path.write_text(yaml.safe_dump(doc, sort_keys=False))
    return path


def kneepipe(*args: str, check: bool = True) -> subprocess.CompletedProcess:
    """Run the CLI in a subprocess (as a user would)."""
    res = subprocess.run(
        [sys.executable, "-m", "kneepipe", *args], capture_output=True, text=True, cwd=REPO
    )
    if check and res.returncode != 0:
        raise AssertionError(f"kneepipe {' '.join(args)} exited {res.returncode}:\n{res.stderr}")
    return res


def comparable_outputs(output: Path, subject: str | None = None) -> dict[str, object]:
    """Every output file of a run (or only the files of one subject, ``<stage>/<subject>/...``):
    CSV as DataFrames, JSON without timings, the rest as bytes (figures included: they are
    byte-reproducible)."""
    files: dict[str, object] = {}
    for p in sorted(output.rglob("*")):
        rel = p.relative_to(output).as_posix()
        if not p.is_file() or rel.startswith(".kneepipe") or p.name == "manifest.json":
            continue
        if subject is not None and rel.split("/")[1:2] != [subject]:
            continue
        if p.suffix == ".csv":
            frame = pd.read_csv(p)
            files[rel] = frame.drop(columns=[c for c in ("seconds",) if c in frame])
        elif p.suffix == ".json":
            text = p.read_text().replace(str(output), "<output>")
            files[rel] = _drop_timings(json.loads(text))
        elif p.suffix in (".md", ".tex", ".ply", ".png", ".svg"):
            files[rel] = p.read_bytes()
    return files


def _drop_timings(obj):
    if isinstance(obj, dict):
        return {
            k: _drop_timings(v)
            for k, v in obj.items()
            if k not in ("seconds", "version", "kneepipe_version", "written")
        }
    if isinstance(obj, list):
        return [_drop_timings(v) for v in obj]
    return obj
