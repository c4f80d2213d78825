"""Input sanity at import (kneepipe.sanity): landmarks off the bone, outlines of the wrong size or
bone, and a traced jump across a long bone's cut end. Each case is refused with the file, the
field and the likely fix, or repaired with a note."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
import trimesh

from kneepipe import sanity
from kneepipe.config import BONES, VIEWS, config_from_dict
from kneepipe.errors import InputError
from kneepipe.io.outlines import resample_polyline
from kneepipe.paths import StudyPaths
from kneepipe.stages import import_ as stage

REPO = Path(__file__).resolve().parents[2]
SAMPLE = REPO / "data-samples" / "subjects" / "S01"
POSES = ("EOS_0", "EOS_90")


@pytest.fixture
def subject(tmp_path: Path) -> tuple:
    """The committed sample's S01 with two active poses, copied so that a test can break it."""
    root = tmp_path / "subjects"
    shutil.copytree(SAMPLE, root / "S01", ignore=shutil.ignore_patterns("truth"))
    raw = {
        "study": "t",
        "subjects": {"root": "subjects"},
        "output": "out",
        "poses": {p: {"role": "calibration", "nominal_flexion_deg": 0} for p in POSES},
    }
    cfg = config_from_dict(raw, path=tmp_path / "study.yaml", check_files=False)
    return cfg, StudyPaths.from_config(cfg), root / "S01"


def _edit_landmarks(folder: Path, edit) -> None:
    path = folder / "landmarks.json"
    doc = json.loads(path.read_text())
    edit(doc["landmarks"])
    path.write_text(json.dumps(doc))


def _refusal(cfg, paths) -> InputError:
    with pytest.raises(InputError) as info:
        stage.run(cfg, paths, "S01")
    assert not paths.import_dir("S01").exists()  # nothing half-written
    return info.value


def test_the_intact_sample_imports(subject) -> None:
    cfg, paths, _ = subject
    stage.run(cfg, paths, "S01")
    report = json.loads(paths.import_report("S01").read_text())
    notes = [
        n
        for p in report["outlines"].values()
        for v in p.values()
        for o in v.values()
        for n in o["notes"]
    ]
    assert not any("straight stretch" in n for n in notes)


def test_landmarks_in_slicer_lps_are_refused_with_the_cause(subject) -> None:
    cfg, paths, folder = subject

    def to_lps(lms):
        for entries in lms.values():
            for name, p in entries.items():
                entries[name] = [-p[0], -p[1], p[2]]

    _edit_landmarks(folder, to_lps)
    err = _refusal(cfg, paths)
    assert err.path.name == "landmarks.json"
    assert "femur.medial_epicondyle" in err.field and "patella.superior" in err.field
    assert "mm from the femur surface" in err.problem
    assert "LPS" in err.fix


def test_a_landmark_1000_mm_off_is_refused_by_name(subject) -> None:
    cfg, paths, folder = subject

    def move(lms):
        lms["tibia"]["tuberosity"][0] += 1000.0

    _edit_landmarks(folder, move)
    err = _refusal(cfg, paths)
    assert err.field == "tibia.tuberosity"
    assert "mm from the tibia surface" in err.problem and err.path.name == "landmarks.json"


def test_landmarks_in_metres_are_refused_as_metres(subject) -> None:
    cfg, paths, folder = subject

    def to_m(lms):
        for entries in lms.values():
            for name, p in entries.items():
                entries[name] = [x / 1000.0 for x in p]

    _edit_landmarks(folder, to_m)
    assert "metres" in _refusal(cfg, paths).fix


def test_a_landmark_on_another_bone_is_refused_as_the_wrong_bone(subject) -> None:
    cfg, paths, folder = subject

    def misfile(lms):
        lms["tibia"]["medial_condyle"] = lms["femur"]["medial_epicondyle"]

    _edit_landmarks(folder, misfile)
    err = _refusal(cfg, paths)
    assert err.field == "tibia.medial_condyle" and "femur's surface" in err.fix


def test_a_hip_centre_that_makes_no_femur_is_refused(subject) -> None:
    cfg, paths, folder = subject

    def near(lms):
        lms["femur"]["hip_centre"] = lms["femur"]["medial_epicondyle"]

    _edit_landmarks(folder, near)
    err = _refusal(cfg, paths)
    assert err.field == "femur.hip_centre" and "makes the femur" in err.problem


def test_pixel_coordinates_given_as_mm_are_refused(subject) -> None:
    cfg, paths, folder = subject
    path = folder / "eos" / "EOS_90" / "lateral_patella.json"
    doc = json.loads(path.read_text())
    doc["polylines"] = [(np.asarray(p) / 0.179).tolist() for p in doc["polylines"]]
    path.write_text(json.dumps(doc))
    err = _refusal(cfg, paths)
    assert err.path == path and "larger than any projection of this patella" in err.problem
    assert "px" in err.fix


@pytest.mark.parametrize("pair", [("femur", "tibia"), ("patella", "femur")])
def test_two_bones_outlines_swapped_in_one_view_are_refused(subject, pair) -> None:
    cfg, paths, folder = subject
    pose = folder / "eos" / "EOS_0"
    a, b = (pose / f"frontal_{bone}.json" for bone in pair)
    da, db = json.loads(a.read_text()), json.loads(b.read_text())
    da["bone"], db["bone"] = pair[1], pair[0]
    a.write_text(json.dumps(db))
    b.write_text(json.dumps(da))
    err = _refusal(cfg, paths)
    # the size check or the two views' heights, whichever sees it first, names the swap
    assert err.path in (pose, a, b)
    assert "cannot be one bone" in err.problem or "projection of this" in err.problem


def test_a_jump_across_the_cut_end_is_cut_out_with_a_note(subject) -> None:
    cfg, paths, folder = subject
    path = folder / "eos" / "EOS_0" / "frontal_femur.json"
    doc = json.loads(path.read_text())
    doc["closed"] = True  # traced round the whole femur: the closing segment crosses the shaft
    path.write_text(json.dumps(doc))
    stage.run(cfg, paths, "S01")
    report = json.loads(paths.import_report("S01").read_text())
    entry = report["outlines"]["EOS_0"]["frontal"]["femur"]
    assert any("straight stretch" in n for n in entry["notes"])
    assert entry["closed"] is False
    out = json.loads(paths.canonical_outlines("S01").read_text())
    ends = np.asarray(out["outlines"]["EOS_0"]["frontal"]["femur"]["polylines"][0])[[0, -1]]
    original = np.asarray(doc["polylines"][0])[[0, -1]]
    # the open ends are back where the tracing stopped (within the resampling spacing)
    assert np.min(np.linalg.norm(ends[:, None] - original[None], axis=2), axis=1).max() < 1.0


# ---- the pure checks ----------------------------------------------------------------------------
def _u_shape(cap: bool) -> np.ndarray:
    """A long bone's outline: two 80 mm sides 30 mm apart, a round end below (radius 15 mm), and
    (``cap``) the straight stretch across the top; resampled every 0.5 mm."""
    t = np.linspace(np.pi, 2 * np.pi, 60)
    bottom = np.c_[15 * np.cos(t), 15 * np.sin(t)]
    right = np.c_[np.full(20, 15.0), np.linspace(0, 80, 20)]
    left = np.c_[np.full(20, -15.0), np.linspace(80, 0, 20)]
    if cap:  # closed: round the bottom, up the right side, across the top, down the left side
        return resample_polyline(np.vstack([bottom, right[1:], left[:-1]]), 0.5, closed=True)
    return resample_polyline(np.vstack([left, bottom[1:], right[1:]]), 0.5, closed=False)


def test_the_jump_detector_finds_the_cap_and_only_the_cap() -> None:
    closed = _u_shape(cap=True)
    run = sanity.cut_end_jump(closed, True, 0.5)
    assert run is not None
    n = len(closed)
    cap = closed[np.arange(run[0], run[1]) % n]
    assert np.allclose(cap[:, 1], 80.0, atol=0.6) and np.ptp(cap[:, 0]) == pytest.approx(30, abs=1)
    (open_,) = sanity.split_at(closed, run, True)
    assert len(open_) == n - (run[1] - run[0]) + 2
    assert sanity.cut_end_jump(_u_shape(cap=False), False, 0.5) is None
    t = np.linspace(0, 2 * np.pi, 400, endpoint=False)  # an ellipse: no straight stretch at all
    assert sanity.cut_end_jump(np.c_[25 * np.cos(t), 15 * np.sin(t)], True, 0.5) is None


def test_the_sample_outlines_pass_every_check() -> None:
    meshes = {b: trimesh.load(SAMPLE / "mri" / f"{b}.stl") for b in BONES}
    lms = json.loads((SAMPLE / "landmarks.json").read_text())["landmarks"]
    assert sanity.landmark_distance_problems(lms, meshes) == []
    assert sanity.joint_centre_problems(lms, meshes) == []
    for pose_dir in sorted((SAMPLE / "eos").iterdir()):
        views = {}
        for view in VIEWS:
            for bone in BONES:
                doc = json.loads((pose_dir / f"{view}_{bone}.json").read_text())
                polys = [
                    resample_polyline(np.asarray(p), 0.5, closed=doc["closed"])
                    for p in doc["polylines"]
                ]
                views[view, bone] = (polys, doc["closed"])
                assert sanity.outline_extent_problem(polys, meshes[bone].vertices, bone) is None
                if bone != "patella":
                    assert all(sanity.cut_end_jump(p, doc["closed"], 0.5) is None for p in polys)
        for bone in BONES:
            assert (
                sanity.view_consistency_problem(views["frontal", bone], views["lateral", bone])
                is None
            )
