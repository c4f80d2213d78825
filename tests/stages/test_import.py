"""Stage ``import``: canonical outputs, left-knee mirroring, every bad input, fault isolation."""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path

import nibabel as nib
import nrrd
import numpy as np
import pytest
import trimesh
import yaml
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from PIL import Image

from kneepipe.config import BONES, VIEWS, config_from_dict
from kneepipe.errors import InputError
from kneepipe.io.meshes import read_mesh
from kneepipe.paths import StudyPaths
from kneepipe.stages import import_ as stage

POSES = ("EOS_0", "EOS_90")
LANDMARKS = stage.LANDMARKS
# bone -> (scale of a unit icosphere, centre), mm: asymmetric so that mirroring shows
BONE_SHAPES = {
    "femur": ((30.0, 60.0, 35.0), (5.0, 70.0, 12.0)),
    "tibia": ((28.0, 55.0, 33.0), (0.0, -60.0, 8.0)),
    "patella": ((12.0, 18.0, 9.0), (45.0, 20.0, 3.0)),
}


def bone_mesh(bone: str) -> trimesh.Trimesh:
    scale, centre = BONE_SHAPES[bone]
    m = trimesh.creation.icosphere(subdivisions=2)
    m.apply_scale(scale)
    m.apply_translation(centre)
    return m


def outline_points(pose: str, view: str, bone: str) -> np.ndarray:
    """A closed, egg-shaped outline (asymmetric in v), mm: at one height in both views (as the
    EOS views of one bone are), shifted sideways per view."""
    k = POSES.index(pose) + 3 * BONES.index(bone)
    t = np.linspace(0, 2 * np.pi, 80, endpoint=False)
    r = 20.0 + 3.0 * np.sin(t)
    return np.c_[r * np.cos(t) + 10.0 * (k + 2 * VIEWS.index(view)), r * np.sin(t) + 30.0 + 5.0 * k]


def surface_landmarks() -> dict[str, dict[str, list[float]]]:
    """Every landmark on its bone's surface (a vertex), the joint centres a femur and a tibia
    length away."""
    lms = {}
    for b, names in LANDMARKS.items():
        V = bone_mesh(b).vertices
        lms[b] = {n: [float(x) for x in V[7 * j + 3]] for j, n in enumerate(names)}
    lms["femur"]["hip_centre"] = [5.0, 70.0 + 400.0, 12.0]
    lms["tibia"]["ankle_centre"] = [0.0, -60.0 - 330.0, 8.0]
    return lms


def write_mesh_file(path: Path, mesh: trimesh.Trimesh, file_type: str | None = None) -> None:
    data = mesh.export(file_type=file_type or path.suffix[1:])
    path.write_bytes(data.encode() if isinstance(data, str) else data)


def make_subject(
    root: Path,
    sid: str,
    *,
    side: str | None = None,
    mesh_suffix: str = ".ply",
    outline_suffix: str = ".csv",
    meshes: bool = True,
) -> Path:
    folder = root / sid
    (folder / "mri").mkdir(parents=True)
    if side is not None:
        (folder / "subject.yaml").write_text(yaml.safe_dump({"side": side}))
    if meshes:
        for bone in BONES:
            write_mesh_file(folder / "mri" / f"{bone}{mesh_suffix}", bone_mesh(bone))
    for pose in POSES:
        (folder / "eos" / pose).mkdir(parents=True)
        for view in VIEWS:
            for bone in BONES:
                write_outline(
                    folder / "eos" / pose / f"{view}_{bone}{outline_suffix}",
                    outline_points(pose, view, bone),
                )
    lms = surface_landmarks()
    (folder / "landmarks.json").write_text(json.dumps({"units": "mm", "landmarks": lms}))
    (folder / "truth").mkdir()
    (folder / "truth" / "poses.json").write_text("{}")
    return folder


def write_outline(path: Path, pts: np.ndarray) -> None:
    if path.suffix == ".csv":
        path.write_text("u_mm,v_mm,closed\n" + "".join(f"{u},{v},true\n" for u, v in pts))
    elif path.suffix == ".json":
        path.write_text(
            json.dumps(
                {
                    "units": "mm",
                    "frame": "detector_isocentre",
                    "closed": True,
                    "polylines": [pts.tolist()],
                }
            )
        )
    else:  # mask image + sidecar, 0.5 mm pixels, origin at column 100, row 300
        rows, cols = 400, 400
        rr, cc = np.mgrid[0:rows, 0:cols]
        from matplotlib.path import Path as MplPath

        uv = np.c_[(cc.ravel() - 100.0) * 0.5, (300.0 - rr.ravel()) * 0.5]
        inside = MplPath(pts).contains_points(uv).reshape(rows, cols)
        Image.fromarray(inside.astype(np.uint8) * 255).save(path)
        path.with_name(path.stem + ".mask.json").write_text(
            json.dumps({"pixel_mm": 0.5, "c0": 100.0, "r0": 300.0})
        )


def make_cfg(tmp_path: Path, **extra):
    raw = {
        "study": "t",
        "subjects": {"root": "subjects"},
        "output": "out",
        "poses": {
            "EOS_0": {"role": "calibration", "nominal_flexion_deg": 0},
            "EOS_90": {"role": "calibration", "nominal_flexion_deg": 90},
        },
    }
    for key, value in extra.items():
        if isinstance(value, dict) and isinstance(raw.get(key), dict):
            raw[key] = {**raw[key], **value}
        else:
            raw[key] = value
    (tmp_path / "subjects").mkdir(exist_ok=True)
    cfg = config_from_dict(raw, path=tmp_path / "study.yaml", check_files=False)
    return cfg, StudyPaths.from_config(cfg)


def load_json(path: Path) -> dict:
    return json.loads(path.read_text())


# ---- good subjects --------------------------------------------------------------------------
def test_import_writes_canonical_outputs(tmp_path: Path) -> None:
    cfg, paths = make_cfg(tmp_path)
    make_subject(cfg.subjects.root, "S01")
    out = stage.run(stage.settings(cfg), paths, "S01")
    assert out["summary"].startswith("S01: right knee;") and "4 outlines" not in out["summary"]
    assert "12 outlines in 2 poses" in out["summary"]
    for p in stage.outputs(cfg, paths, "S01"):
        assert p.is_file(), p
    for bone in BONES:
        mesh, rep = read_mesh(paths.canonical_mesh("S01", bone), bone=bone)
        np.testing.assert_allclose(mesh.vertices, bone_mesh(bone).vertices)  # no recentring
        assert rep.repairs == []
    report = load_json(paths.import_report("S01"))
    assert report["side"] == "right" and report["mirrored"] is False
    femur = report["meshes"]["femur"]
    assert femur["kind"] == "mesh" and femur["file"] == "femur.ply"
    assert femur["n_vertices"] == 162 and femur["n_faces"] == 320 and femur["watertight"]
    assert femur["volume_mm3"] == pytest.approx(bone_mesh("femur").volume)
    assert femur["units_check"]["status"] == "ok"
    assert report["outlines"]["EOS_90"]["lateral"]["patella"]["source"] == "lateral_patella.csv"
    outlines = load_json(paths.canonical_outlines("S01"))
    assert outlines["mirrored"] is False
    entry = outlines["outlines"]["EOS_0"]["frontal"]["femur"]
    assert entry["closed"] is True and entry["source"] == "frontal_femur.csv"
    pts = np.asarray(entry["polylines"][0])
    seg = np.linalg.norm(np.diff(np.vstack([pts, pts[:1]]), axis=0), axis=1)
    assert seg.mean() == pytest.approx(cfg.import_.outline_spacing_mm, rel=0.02)
    lms = load_json(paths.canonical_landmarks("S01"))
    assert lms["units"] == "mm"
    assert (
        lms["landmarks"]["femur"]["lateral_epicondyle"]
        == surface_landmarks()["femur"]["lateral_epicondyle"]
    )
    assert lms["source"]["femur"]["hip_centre"] == "file"
    assert not list(paths.import_dir("S01").parent.glob(".S01*"))


def test_stage_api(tmp_path: Path) -> None:
    cfg, paths = make_cfg(tmp_path)
    make_subject(cfg.subjects.root, "S01")
    assert stage.STAGE == "import" and stage.PER_SUBJECT is True
    json.dumps(stage.settings(cfg).values())
    files = stage.inputs(cfg, paths, "S01")
    assert cfg.subjects.root / "S01" / "landmarks.json" in files
    assert not any("truth" in p.parts for p in files)
    assert len(stage.outputs(cfg, paths, "S01")) == 6


def test_every_format_in_one_subject(tmp_path: Path) -> None:
    cfg, paths = make_cfg(tmp_path)
    folder = make_subject(cfg.subjects.root, "S01", meshes=False, outline_suffix=".json")
    write_mesh_file(folder / "mri" / "femur.stl", bone_mesh("femur"), "stl_ascii")
    write_mesh_file(folder / "mri" / "tibia.obj", bone_mesh("tibia"))
    write_mesh_file(folder / "mri" / "patella.off", bone_mesh("patella"))
    for view, bone, sfx in (("frontal", "femur", ".png"), ("lateral", "tibia", ".tif")):
        (folder / "eos" / "EOS_0" / f"{view}_{bone}.json").unlink()
        write_outline(
            folder / "eos" / "EOS_0" / f"{view}_{bone}{sfx}", outline_points("EOS_0", view, bone)
        )
    (folder / "eos" / "EOS_90" / "frontal_patella.json").unlink()
    write_outline(
        folder / "eos" / "EOS_90" / "frontal_patella.csv",
        outline_points("EOS_90", "frontal", "patella"),
    )
    stage.run(stage.settings(cfg), paths, "S01")
    report = load_json(paths.import_report("S01"))
    assert [report["meshes"][b]["file"] for b in BONES] == ["femur.stl", "tibia.obj", "patella.off"]
    assert any("merged" in r for r in report["meshes"]["femur"]["repairs"])
    o = report["outlines"]["EOS_0"]
    assert o["frontal"]["femur"]["units"] == "mask" and o["lateral"]["tibia"]["units"] == "mask"
    # the traced mask lies on the drawn outline (within a pixel)
    got = np.asarray(
        load_json(paths.canonical_outlines("S01"))["outlines"]["EOS_0"]["frontal"]["femur"][
            "polylines"
        ][0]
    )
    want = outline_points("EOS_0", "frontal", "femur")
    d = np.min(np.linalg.norm(got[:, None] - want[None], axis=2), axis=1)
    assert d.max() < 1.0


#: label value, centre voxel and radius (voxels = mm) of each bone's sphere in _label_volume
LABEL_SPHERES = {
    "femur": (1, (20, 20, 20), 14),
    "tibia": (2, (50, 30, 25), 13),
    "patella": (3, (25, 45, 30), 9),
}


def _label_volume() -> tuple[np.ndarray, np.ndarray]:
    shape = (70, 60, 50)
    g = np.stack(np.meshgrid(*[np.arange(n) for n in shape], indexing="ij"), axis=-1) * 1.0
    lab = np.zeros(shape, np.uint8)
    for value, c, r in LABEL_SPHERES.values():
        lab[np.linalg.norm(g - c, axis=-1) <= r] = value
    A = np.diag([1.0, 1.0, 1.0, 1.0])
    A[:3, 3] = [-20.0, 5.0, 40.0]
    return lab, A


def _label_sphere_landmarks(A: np.ndarray, lps: bool) -> dict:
    """Landmarks on the label spheres' surfaces (RAS mm: an LPS file's x, y are negated)."""
    flip = np.array([-1.0, -1.0, 1.0]) if lps else np.ones(3)
    dirs = np.eye(3)[[0, 1, 2, 0, 1, 2]] * np.array([[1], [1], [1], [-1], [-1], [-1]])
    lms = {}
    for bone, names in LANDMARKS.items():
        _, c, r = LABEL_SPHERES[bone]
        centre = (np.asarray(c, float) + A[:3, 3]) * flip
        lms[bone] = {n: (centre + r * dirs[j % 6]).tolist() for j, n in enumerate(names)}
    femur_c = (np.asarray(LABEL_SPHERES["femur"][1], float) + A[:3, 3]) * flip
    tibia_c = (np.asarray(LABEL_SPHERES["tibia"][1], float) + A[:3, 3]) * flip
    lms["femur"]["hip_centre"] = (femur_c + np.array([0.0, 0.0, 400.0])).tolist()
    lms["tibia"]["ankle_centre"] = (tibia_c - np.array([0.0, 0.0, 330.0])).tolist()
    return {"units": "mm", "landmarks": lms}


@pytest.mark.parametrize("name", ["labels.nii.gz", "labels.nrrd"])
def test_label_volume_subject(tmp_path: Path, name: str) -> None:
    cfg, paths = make_cfg(tmp_path, **{"import": {"smoothing_iterations": 3}})
    folder = make_subject(cfg.subjects.root, "S01", meshes=False)
    lab, A = _label_volume()
    landmarks = _label_sphere_landmarks(A, lps=name.endswith(".nrrd"))
    (folder / "landmarks.json").write_text(json.dumps(landmarks))
    for pose in POSES:  # outlines the size of the spheres (half the default)
        for view in VIEWS:
            for bone in BONES:
                pts = outline_points(pose, view, bone)
                write_outline(folder / "eos" / pose / f"{view}_{bone}.csv", 0.5 * pts)
    if name.endswith(".nii.gz"):
        nib.save(nib.Nifti1Image(lab, A), folder / "mri" / name)
    else:
        nrrd.write(
            str(folder / "mri" / name),
            lab,
            {
                "space": "left-posterior-superior",
                "space directions": A[:3, :3],
                "space origin": A[:3, 3],
            },
        )
    stage.run(stage.settings(cfg), paths, "S01")
    report = load_json(paths.import_report("S01"))
    assert report["meshes"]["tibia"] == {
        **report["meshes"]["tibia"],
        "kind": "label_volume",
        "label": 2,
        "file": name,
    }
    assert report["label_volume"]["labels_present"] == [1, 2, 3]
    mesh, rep = read_mesh(paths.canonical_mesh("S01", "femur"), bone="femur")
    # voxel (20, 20, 20) of the sphere centre; NRRD LPS is converted to RAS (x, y negated)
    expected = [0.0, 25.0, 60.0] if name.endswith(".nii.gz") else [0.0, -25.0, 60.0]
    np.testing.assert_allclose(mesh.vertices.mean(axis=0), expected, atol=0.5)
    assert rep.watertight and rep.volume_mm3 > 0


# ---- left knees -----------------------------------------------------------------------------
def test_left_knee_equals_mirrored_right_knee(tmp_path: Path) -> None:
    cfg, paths = make_cfg(tmp_path, subjects={"side_overrides": {"L1": "left"}})
    make_subject(cfg.subjects.root, "R1")
    make_subject(cfg.subjects.root, "L1")
    stage.run(cfg, paths, "R1")
    out = stage.run(cfg, paths, "L1")
    assert "left knee (mirrored to right)" in out["summary"] and out["mirrored"]
    flip = np.array([1.0, 1.0, -1.0])
    for bone in BONES:
        right, _ = read_mesh(paths.canonical_mesh("R1", bone))
        left, rep = read_mesh(paths.canonical_mesh("L1", bone))
        np.testing.assert_allclose(left.vertices, right.vertices * flip)
        np.testing.assert_array_equal(left.faces, right.faces[:, ::-1])
        assert rep.volume_mm3 == pytest.approx(right.volume)  # winding reversed: still outward
    o_r, o_l = load_json(paths.canonical_outlines("R1")), load_json(paths.canonical_outlines("L1"))
    assert o_l["mirrored"] is True and o_l["mirror"]["world"]["axis"] == "z"
    for pose in POSES:
        for view in VIEWS:
            for bone in BONES:
                a = np.asarray(o_r["outlines"][pose][view][bone]["polylines"][0])
                b = np.asarray(o_l["outlines"][pose][view][bone]["polylines"][0])
                np.testing.assert_allclose(b, a * [1.0, -1.0])  # v -> -v, u unchanged
    l_r = load_json(paths.canonical_landmarks("R1"))
    l_l = load_json(paths.canonical_landmarks("L1"))
    for bone in BONES:
        for name, p in l_r["landmarks"][bone].items():
            np.testing.assert_allclose(l_l["landmarks"][bone][name], np.asarray(p) * flip)
    report = load_json(paths.import_report("L1"))
    assert report["mirrored"] and report["side_source"] == "study.yaml subjects.side_overrides"
    assert np.allclose(report["mirror"]["mesh"]["T_canonical_input"], np.diag([1, 1, -1, 1]))
    assert report["meshes"]["femur"]["bbox_min_mm"][2] == pytest.approx(
        -bone_mesh("femur").vertices[:, 2].max()
    )


def test_mirroring_keeps_projection_consistent() -> None:
    """W = z-mirror maps every projection model's (u, v) to (u, -v): the outline rule."""
    from kneepipe.geometry.projection import Projection

    rng = np.random.default_rng(1)
    pts = rng.uniform(-150, 150, (50, 3))
    W = np.diag([1.0, 1.0, -1.0])
    for view in VIEWS:
        for kind in ("eos", "pinhole", "parallel"):
            proj = Projection(view, kind, 918.0, 1300.0)
            np.testing.assert_allclose(
                proj.project(pts @ W.T), proj.project(pts) * [1, -1], atol=1e-9
            )


def test_side_precedence(tmp_path: Path) -> None:
    cfg, paths = make_cfg(tmp_path, subjects={"side_overrides": {"S02": "right"}})
    make_subject(cfg.subjects.root, "S01", side="left")
    make_subject(cfg.subjects.root, "S02", side="left")
    # subject.yaml over the default
    assert stage.run(stage.settings(cfg), paths, "S01")["mirrored"] is True
    assert stage.run(cfg, paths, "S02")["mirrored"] is False  # study override over subject.yaml
    report = load_json(paths.import_report("S02"))
    assert any("side_overrides" in n for n in report["notes"])
    assert load_json(paths.import_report("S01"))["side_source"] == "subject.yaml"


# ---- bad inputs -----------------------------------------------------------------------------
def _truncate(path: Path) -> None:
    data = path.read_bytes()
    path.write_bytes(data[: len(data) - 41])


def _nonmanifold(folder: Path) -> None:
    m = bone_mesh("tibia")
    a, b = m.faces[0, :2]
    v = np.vstack([m.vertices, [[0.0, 0.0, 200.0]]])
    f = np.vstack([m.faces, [[a, b, len(v) - 1]]])
    write_mesh_file(folder / "mri" / "tibia.ply", trimesh.Trimesh(v, f, process=False))


def _nan_mesh(folder: Path) -> None:
    m = bone_mesh("patella")
    (folder / "mri" / "patella.ply").unlink()
    lines = [f"v {x} {y} {z}" for x, y, z in m.vertices]
    lines[3] = "v nan 0 0"
    lines += [f"f {a + 1} {b + 1} {c + 1}" for a, b, c in m.faces]
    (folder / "mri" / "patella.obj").write_text("\n".join(lines) + "\n")


def _metres(folder: Path) -> None:
    m = bone_mesh("femur")
    m.apply_scale(0.001)
    write_mesh_file(folder / "mri" / "femur.ply", m)


def _empty_mesh(folder: Path) -> None:
    (folder / "mri" / "femur.ply").unlink()
    (folder / "mri" / "femur.stl").write_bytes(b"solid empty\nendsolid empty\n")


def _short_outline(folder: Path) -> None:
    write_outline(
        folder / "eos" / "EOS_90" / "lateral_femur.csv",
        outline_points("EOS_90", "lateral", "femur")[::10],
    )


def _crossing_outline(folder: Path) -> None:
    t = np.linspace(0, 2 * np.pi, 40, endpoint=False)
    write_outline(
        folder / "eos" / "EOS_0" / "frontal_tibia.csv", np.c_[20 * np.sin(t), 10 * np.sin(2 * t)]
    )


def _missing_view(folder: Path) -> None:
    (folder / "eos" / "EOS_90" / "lateral_patella.csv").unlink()


def _missing_bone(folder: Path) -> None:
    for view in VIEWS:
        (folder / "eos" / "EOS_0" / f"{view}_tibia.csv").unlink()


def _missing_pose(folder: Path) -> None:
    import shutil

    shutil.rmtree(folder / "eos" / "EOS_90")


def _garbage_outline(folder: Path) -> None:
    (folder / "eos" / "EOS_0" / "frontal_femur.csv").unlink()
    (folder / "eos" / "EOS_0" / "frontal_femur.png").write_bytes(b"\x89PNG\r\n\x1a\nnot really")


def _unknown_landmark(folder: Path) -> None:
    doc = load_json(folder / "landmarks.json")
    doc["landmarks"]["femur"]["medial_epicondyl"] = [1.0, 2.0, 3.0]
    (folder / "landmarks.json").write_text(json.dumps(doc))


def _missing_label(folder: Path) -> None:
    (folder / "mri" / "patella.ply").unlink()
    lab, A = _label_volume()
    lab[lab == 3] = 0
    nib.save(nib.Nifti1Image(lab, A), folder / "mri" / "labels.nii.gz")


def _bad_subject_yaml(folder: Path) -> None:
    (folder / "subject.yaml").write_text("side: both\n")


BAD_INPUTS: dict[str, tuple[Callable[[Path], None], str, str]] = {
    # name: (break the subject, file named in the error, words in the error)
    "truncated mesh": (lambda f: _truncate(f / "mri" / "femur.ply"), "femur.ply", "cannot parse"),
    "empty mesh": (_empty_mesh, "femur.stl", "empty"),
    "non-manifold mesh": (_nonmanifold, "tibia.ply", "non-manifold"),
    "metres mesh": (_metres, "femur.ply", "metres"),
    "NaN mesh": (_nan_mesh, "patella.obj", "NaN"),
    "short outline": (_short_outline, "lateral_femur.csv", "distinct points"),
    "crossing outline": (_crossing_outline, "frontal_tibia.csv", "crosses"),
    "missing view": (_missing_view, "EOS_90", "lateral_patella"),
    "missing bone": (_missing_bone, "EOS_0", "frontal_tibia, lateral_tibia"),
    "missing pose": (_missing_pose, "EOS_90", "pose folder"),
    "garbage outline": (_garbage_outline, "frontal_femur.png", "cannot read the image"),
    "unknown landmark": (_unknown_landmark, "landmarks.json", "medial_epicondyl"),
    "missing label": (_missing_label, "labels.nii.gz", "label 3 (patella)"),
    "bad subject.yaml": (_bad_subject_yaml, "subject.yaml", "side"),
}


@pytest.mark.parametrize("case", list(BAD_INPUTS))
def test_bad_input_fails_cleanly(tmp_path: Path, case: str) -> None:
    cfg, paths = make_cfg(tmp_path)
    folder = make_subject(cfg.subjects.root, "S01")
    breaker, file_name, words = BAD_INPUTS[case]
    breaker(folder)
    with pytest.raises(InputError) as err:
        stage.run(stage.settings(cfg), paths, "S01")
    msg = str(err.value)
    assert file_name in msg and words in msg, msg
    assert err.value.fix, "every error says what to do"
    assert not paths.import_dir("S01").exists()  # no partial output
    parent = paths.import_dir("S01").parent
    assert not parent.exists() or not list(parent.iterdir())


def test_failed_rerun_keeps_previous_output_intact(tmp_path: Path) -> None:
    cfg, paths = make_cfg(tmp_path)
    folder = make_subject(cfg.subjects.root, "S01")
    stage.run(stage.settings(cfg), paths, "S01")
    before = {p.name: p.read_bytes() for p in paths.import_dir("S01").iterdir()}
    _metres(folder)
    with pytest.raises(InputError):
        stage.run(stage.settings(cfg), paths, "S01")
    after = {p.name: p.read_bytes() for p in paths.import_dir("S01").iterdir()}
    assert after == before
    # a good rerun replaces the folder whole
    write_mesh_file(folder / "mri" / "femur.ply", bone_mesh("femur"))
    stage.run(stage.settings(cfg), paths, "S01")
    assert sorted(p.name for p in paths.import_dir("S01").parent.iterdir()) == ["S01"]


def test_one_bad_subject_does_not_stop_the_others(tmp_path: Path) -> None:
    cfg, paths = make_cfg(tmp_path)
    for sid in ("S01", "S02", "S03"):
        make_subject(cfg.subjects.root, sid)
    _crossing_outline(cfg.subjects.root / "S02")
    results = {}
    for sid in cfg.subject_ids():
        try:
            results[sid] = stage.run(cfg, paths, sid)["summary"]
        except InputError as exc:
            results[sid] = exc
    assert isinstance(results["S02"], InputError)
    assert results["S01"].startswith("S01") and results["S03"].startswith("S03")
    assert paths.import_report("S01").is_file() and paths.import_report("S03").is_file()
    assert not paths.import_dir("S02").exists()


def test_runner_records_the_failed_subject(tmp_path: Path) -> None:
    """Through the runner: the bad subject is failed with its file, the others ok."""
    from kneepipe.stages.runner import run_unit

    cfg, paths = make_cfg(tmp_path)
    for sid in ("S01", "S02"):
        make_subject(cfg.subjects.root, sid)
    _missing_view(cfg.subjects.root / "S01")
    bad = run_unit(cfg, paths, "import", "S01")
    good = run_unit(cfg, paths, "import", "S02")
    assert bad.status == "failed" and "lateral_patella" in bad.error
    assert good.status == "ok" and good.summary["summary"].startswith("S02")
    assert run_unit(cfg, paths, "import", "S02").status == "skipped"  # cached


def test_missing_landmark_is_estimated(tmp_path: Path) -> None:
    cfg, paths = make_cfg(tmp_path)
    folder = make_subject(cfg.subjects.root, "S01")
    doc = load_json(folder / "landmarks.json")
    c = np.array(BONE_SHAPES["patella"][1])
    si, ml = np.array([0.0, 18.0, 0.0]), np.array([0.0, 0.0, 9.0])
    doc["landmarks"]["patella"] = {  # a frame-defining set on the patella; tendon_origin omitted
        "superior": (c + si).tolist(),
        "inferior": (c - si).tolist(),
        "medial": (c - ml).tolist(),
        "lateral": (c + ml).tolist(),
    }
    (folder / "landmarks.json").write_text(json.dumps(doc))
    out = stage.run(stage.settings(cfg), paths, "S01")
    assert "1 auto" in out["summary"]
    lms = load_json(paths.canonical_landmarks("S01"))
    assert lms["source"]["patella"]["tendon_origin"] == "auto"
    assert lms["source"]["patella"]["superior"] == "file"
    assert lms["landmarks"]["patella"]["tendon_origin"][1] < c[1]  # near the inferior pole


def test_landmark_that_cannot_be_estimated_names_the_file(tmp_path: Path) -> None:
    cfg, paths = make_cfg(tmp_path)
    folder = make_subject(cfg.subjects.root, "S01")
    doc = load_json(folder / "landmarks.json")
    del doc["landmarks"]["femur"]["hip_centre"]  # a distal femur has no head to fit
    (folder / "landmarks.json").write_text(json.dumps(doc))
    with pytest.raises(InputError, match="hip_centre") as err:
        stage.run(stage.settings(cfg), paths, "S01")
    assert err.value.path == folder / "landmarks.json"
    assert not paths.import_dir("S01").exists()


@settings(
    max_examples=50, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
@given(
    data=st.one_of(
        st.binary(max_size=200), st.text(max_size=200).map(lambda t: ("side: " + t).encode())
    )
)
def test_garbage_subject_yaml_raises_input_error(tmp_path: Path, data: bytes) -> None:
    cfg, paths = make_cfg(tmp_path)
    inp = paths.inputs("S01")
    inp.folder.mkdir(exist_ok=True)
    inp.subject_yaml.write_bytes(data)
    try:
        side, source, _ = stage._resolve_side(cfg, inp, "S01")
    except InputError:
        return
    assert side in ("right", "left") and source != ""


# ---- optional EOS DICOM geometry ------------------------------------------------------------
def _dicom_writer():
    pytest.importorskip("pydicom")
    import importlib.util

    spec = importlib.util.spec_from_file_location(
        "dicom_tests", Path(__file__).resolve().parents[1] / "io" / "test_dicom.py"
    )
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_dicom_pixel_spacing_scales_pixel_outlines(tmp_path: Path) -> None:
    dm = _dicom_writer()
    cfg, paths = make_cfg(tmp_path)
    folder = make_subject(cfg.subjects.root, "S01")
    px = outline_points("EOS_0", "frontal", "femur") / 0.2
    (folder / "eos/EOS_0/frontal_femur.csv").write_text(
        "u_px,v_px,closed\n" + "".join(f"{u},{v},true\n" for u, v in px)
    )
    dm._write_dicom(folder / "eos/EOS_0/frontal.dcm", pixel_spacing=(0.2, 0.2))
    stage.run(stage.settings(cfg), paths, "S01")
    entry = load_json(paths.canonical_outlines("S01"))["outlines"]["EOS_0"]["frontal"]["femur"]
    pts = np.asarray(entry["polylines"][0])
    want = outline_points("EOS_0", "frontal", "femur")
    np.testing.assert_allclose(np.ptp(pts, axis=0), np.ptp(want, axis=0), atol=0.3)  # mm, not px
    report = load_json(paths.import_report("S01"))
    assert report["dicom"]["EOS_0"]["frontal"]["isocentre_pixel_mm"] == pytest.approx(0.2)
    text = "".join(p.read_text() for p in paths.import_dir("S01").glob("*.json"))
    assert dm.SECRET_NAME not in text and dm.SECRET_ID not in text and dm.SECRET_BIRTH not in text


def test_dicom_geometry_that_disagrees_with_study_yaml_is_refused(tmp_path: Path) -> None:
    dm = _dicom_writer()
    cfg, paths = make_cfg(tmp_path)
    folder = make_subject(cfg.subjects.root, "S01")
    dm._write_dicom(folder / "eos/EOS_90/lateral.dcm")  # f = 987 mm, study.yaml lateral: 918
    with pytest.raises(InputError) as info:
        stage.run(stage.settings(cfg), paths, "S01")
    assert info.value.path.name == "lateral.dcm" and info.value.field == "DistanceSourceToIsocenter"
    assert "imaging.lateral.source_isocentre_mm: 987" in str(info.value)
    assert not paths.import_dir("S01").exists()


def test_a_slicer_segmentation_is_found_and_read_by_segment_name(tmp_path: Path) -> None:
    """3D Slicer's Segmentation.seg.nrrd: labels matched by segment NAME (here in another order
    than import.label_map's numbers)."""
    cfg, paths = make_cfg(tmp_path)
    folder = make_subject(cfg.subjects.root, "S01", meshes=False)
    lab, A = _label_volume()
    renumber = {1: 2, 2: 3, 3: 1}  # femur 2, tibia 3, patella 1
    lab = np.vectorize(lambda v: renumber.get(int(v), 0))(lab).astype(np.uint8)
    (folder / "landmarks.json").write_text(json.dumps(_label_sphere_landmarks(A, lps=True)))
    for pose in POSES:
        for view in VIEWS:
            for bone in BONES:
                pts = outline_points(pose, view, bone)
                write_outline(folder / "eos" / pose / f"{view}_{bone}.csv", 0.5 * pts)
    header = {
        "space": "left-posterior-superior",
        "space directions": A[:3, :3],
        "space origin": A[:3, 3],
        "Segment0_Name": "Patella",
        "Segment0_LabelValue": "1",
        "Segment1_Name": "Femur bone",
        "Segment1_LabelValue": "2",
        "Segment2_Name": "tibia",
        "Segment2_LabelValue": "3",
        "Segment3_Name": "Femur cartilage",
        "Segment3_LabelValue": "9",
    }
    nrrd.write(str(folder / "mri" / "Segmentation.seg.nrrd"), lab, header)
    stage.run(stage.settings(cfg), paths, "S01")
    report = load_json(paths.import_report("S01"))
    assert report["meshes"]["femur"]["segment"] == "Femur bone"
    assert report["meshes"]["femur"]["label"] == 2 and report["meshes"]["patella"]["label"] == 1
    mesh, _ = read_mesh(paths.canonical_mesh("S01", "femur"), bone="femur")
    np.testing.assert_allclose(mesh.vertices.mean(axis=0), [0.0, -25.0, 60.0], atol=0.5)
