"""The register stage on a tiny synthetic subject: files, schema, flags, one view missing, init."""

from __future__ import annotations

import csv
import json
import sys
from pathlib import Path

import numpy as np
import pytest

from kneepipe.config import config_from_dict
from kneepipe.errors import InputError
from kneepipe.geometry.mesh import Surface
from kneepipe.geometry.projection import Projection
from kneepipe.io.register_summary import write_summary
from kneepipe.paths import StudyPaths
from kneepipe.registration.plausibility import contact, plausibility_flags
from kneepipe.stages import register

sys.path.insert(0, str(Path(__file__).resolve().parent))
from synthetic_bones import (
    long_bone_mesh,
    mtre_mm,
    patella_mesh,
    raster_outline,
    resample_closed,
    true_pose,
)

POSES = {"EOS_0": 0.0, "EOS_45": 45.0}
PROJ = {
    "frontal": Projection("frontal", "eos", 987.0, 1300.0),
    "lateral": Projection("lateral", "eos", 918.0, 1300.0),
}


@pytest.fixture(scope="module")
def subject_data() -> dict:
    """Meshes, true poses and rasterised outlines (0.1 mm pixels) of one subject, two poses."""
    meshes = {
        "femur": long_bone_mesh("femur"),
        "tibia": long_bone_mesh("tibia"),
        "patella": patella_mesh(),
    }
    truth, outlines = {}, {}
    for k, pose in enumerate(POSES):
        truth[pose] = {b: true_pose(b, 50 + k) for b in meshes}
        outlines[pose] = {
            v: {
                b: {
                    "closed": True,
                    "polylines": [
                        resample_closed(
                            raster_outline(m, truth[pose][b], p, px_mm=0.1), 0.5
                        ).tolist()
                    ],
                }
                for b, m in meshes.items()
            }
            for v, p in PROJ.items()
        }
    return {"meshes": meshes, "truth": truth, "outlines": outlines}


def _study(tmp: Path, data: dict, outlines: dict | None = None, **registration: object):
    (tmp / "subjects" / "S01").mkdir(parents=True, exist_ok=True)
    raw = {
        "study": "t",
        "subjects": {"root": str(tmp / "subjects")},
        "output": str(tmp / "out"),
        "poses": {p: {"role": "calibration", "nominal_flexion_deg": f} for p, f in POSES.items()},
        "registration": registration,
    }
    cfg = config_from_dict(raw, tmp / "study.yaml")
    paths = StudyPaths.from_config(cfg)
    for b, m in data["meshes"].items():
        dest = paths.canonical_mesh("S01", b)
        dest.parent.mkdir(parents=True, exist_ok=True)
        m.export(dest)
    paths.canonical_outlines("S01").write_text(
        json.dumps({"outlines": outlines or data["outlines"]})
    )
    return cfg, paths


def test_register_stage_end_to_end(tmp_path: Path, subject_data: dict) -> None:
    cfg, paths = _study(tmp_path, subject_data)
    assert register.STAGE == "register" and register.PER_SUBJECT
    assert paths.canonical_outlines("S01") in register.inputs(cfg, paths, "S01")
    summary = register.run(register.settings(cfg), paths, "S01")
    # the test bones are posed one by one, not as a knee: exactly the implausible ones are flagged
    surf = {b: Surface(m.vertices, m.faces) for b, m in subject_data["meshes"].items()}
    truth = subject_data["truth"]
    implausible = {
        f"{pose}/{b}"
        for pose in POSES
        for b in ("patella", "tibia")
        if plausibility_flags(
            {b: contact(surf["femur"], surf[b], truth[pose]["femur"], truth[pose][b])}, None, None
        )
    }
    assert implausible  # the case exercises the check
    assert summary["registered"] == 6 and set(summary["flagged"]) == implausible
    for pose in POSES:
        doc = json.loads(paths.registered_pose("S01", pose).read_text())
        for bone, e in doc["bones"].items():
            assert set(e) >= {
                "T_world_bone",
                "views",
                "iterations",
                "converged",
                "seconds",
                "flagged",
                "init",
            }
            assert set(e["views"]) == {"frontal", "lateral"}
            assert set(e["views"]["frontal"]) == {"rms_mm", "p95_mm", "n_points"}
            assert e["converged"] and e["flagged"] == (f"{pose}/{bone}" in implausible)
            V = np.asarray(subject_data["meshes"][bone].vertices)
            assert (
                mtre_mm(V, subject_data["truth"][pose][bone], np.asarray(e["T_world_bone"])) < 0.1
            )
    for out in register.outputs(cfg, paths, "S01"):
        assert out.is_file(), out
    write_summary(cfg, paths, ["S01"])  # kneepipe run does this after every subject
    rows = list(csv.DictReader(paths.register_summary.open()))
    flagged_rows = {f"{r['pose']}/{r['bone']}" for r in rows if r["flagged"] == "True"}
    assert len(rows) == 6 and flagged_rows == implausible


def test_one_view_missing_is_flagged(tmp_path: Path, subject_data: dict) -> None:
    outlines = json.loads(json.dumps(subject_data["outlines"]))
    del outlines["EOS_0"]["lateral"]["patella"]
    del outlines["EOS_0"]["frontal"]["tibia"]
    del outlines["EOS_0"]["lateral"]["tibia"]
    cfg, paths = _study(tmp_path, subject_data, outlines, qc_figures=False)
    cfg = cfg.model_copy(update={"poses": {"EOS_0": cfg.poses["EOS_0"]}})
    register.run(register.settings(cfg), paths, "S01")
    doc = json.loads(paths.registered_pose("S01", "EOS_0").read_text())
    pat = doc["bones"]["patella"]
    assert pat["flagged"] and "lateral outline missing" in pat["flag_reasons"]
    assert set(pat["views"]) == {"frontal"}
    assert doc["missing"] == {"tibia": "no outline in either view"}
    assert not doc["bones"]["femur"]["flagged"]


def test_high_residual_is_flagged_and_init_file_used(tmp_path: Path, subject_data: dict) -> None:
    cfg, paths = _study(tmp_path, subject_data, flag_rms_mm=0.001, init="file", qc_figures=False)
    cfg = cfg.model_copy(update={"poses": {"EOS_0": cfg.poses["EOS_0"]}})
    init = paths.inputs("S01").init_pose("EOS_0")
    init.parent.mkdir(parents=True)
    init.write_text(
        json.dumps(
            {
                "bones": {
                    b: {"T_world_bone": T.tolist()}
                    for b, T in subject_data["truth"]["EOS_0"].items()
                }
            }
        )
    )
    register.run(register.settings(cfg), paths, "S01")
    doc = json.loads(paths.registered_pose("S01", "EOS_0").read_text())
    for e in doc["bones"].values():
        assert e["init"] == "file"
        assert e["flagged"] and any("rms" in r for r in e["flag_reasons"])


def test_init_file_required(tmp_path: Path, subject_data: dict) -> None:
    cfg, paths = _study(tmp_path, subject_data, init="file", qc_figures=False)
    with pytest.raises(InputError, match="initial pose"):
        register.run(register.settings(cfg), paths, "S01")
