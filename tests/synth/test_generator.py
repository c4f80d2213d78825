"""The synthetic cohort generator: meshes, gaps, outlines, files, determinism, truth consistency."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import shapely
import trimesh

from kneepipe.config import load_config
from kneepipe.kinematics.acs import acs_from_landmarks
from kneepipe.kinematics.jcs import pf_measures_from_poses, tf_measures_from_poses
from kneepipe.paths import SubjectInputs
from kneepipe.synth import anatomy, generate_cohort, imaging
from kneepipe.synth.kinematics import POSES, BonePair

BONES = ("femur", "tibia", "patella")
VIEWS = ("frontal", "lateral")


def _mesh(subject: Path, bone: str) -> trimesh.Trimesh:
    return trimesh.load(subject / "mri" / f"{bone}.stl", force="mesh")


def _poses(subject: Path) -> dict:
    return json.loads((subject / "truth" / "poses.json").read_text())


def test_bones_are_closed_manifolds_within_the_face_budget(subject: Path) -> None:
    for bone in BONES:
        m = _mesh(subject, bone)
        assert m.is_watertight, bone
        assert m.is_winding_consistent, bone
        assert m.volume > 0, bone  # outward normals
        assert 5000 <= len(m.faces) <= 30000, (bone, len(m.faces))
        assert len(m.split(only_watertight=False)) == 1, bone


def test_bone_sizes_are_anatomical(subject: Path) -> None:
    gen = json.loads((subject / "truth" / "generation.json").read_text())
    s = gen["shape"]["scale"]
    assert 0.85 <= s <= 1.15
    ext = {b: _mesh(subject, b).bounding_box_oriented.primitive.extents for b in BONES}
    # femur and tibia segments ~150 mm long (bounding-box long side), patella ~40-55 mm
    assert 130 < max(ext["femur"]) < 210
    assert 130 < max(ext["tibia"]) < 200
    assert 35 < max(ext["patella"]) < 60


def test_meshes_are_not_axis_aligned(subject: Path) -> None:
    gen = json.loads((subject / "truth" / "generation.json").read_text())
    R = np.asarray(gen["T_mri_canonical"]["femur"])[:3, :3]
    # no canonical axis within 5 deg of an MRI axis
    assert np.max(np.abs(R)) < np.cos(np.radians(5.0))


def test_cartilage_gaps_at_every_pose(subject: Path) -> None:
    """Recomputed from the WRITTEN meshes and truth poses, independently of the generator."""
    meshes = {b: _mesh(subject, b) for b in BONES}
    poses = _poses(subject)
    pf, tf = (
        BonePair(meshes["femur"], meshes["patella"]),
        BonePair(meshes["femur"], meshes["tibia"]),
    )
    for pose in POSES:
        T = {b: np.asarray(poses[pose][b]) for b in BONES}
        T_fp = np.linalg.inv(T["femur"]) @ T["patella"]
        T_ft = np.linalg.inv(T["femur"]) @ T["tibia"]
        d_pf, d_tf = pf.distance(T_fp), tf.distance(T_ft)
        assert 4.0 <= d_pf <= 7.0, (pose, d_pf)
        assert 2.0 <= d_tf <= 6.0, (pose, d_tf)
        # a second code path: trimesh proximity of patella vertices to the femur surface
        pv = trimesh.transform_points(meshes["patella"].vertices, T_fp)
        _, dist, _ = trimesh.proximity.closest_point(meshes["femur"], pv[::3])
        assert dist.min() > 3.9, (pose, dist.min())
        assert not meshes["femur"].contains(pv[::7]).any(), pose  # no penetration


def test_outlines_inside_detector_closed_or_open(subject: Path) -> None:
    gen = json.loads((subject / "truth" / "generation.json").read_text())
    scale = gen["shape"]["scale"]
    poses = _poses(subject)
    from kneepipe.geometry.projection import Projection

    for pose in POSES:
        for view in VIEWS:
            for bone in BONES:
                doc = json.loads((subject / "eos" / pose / f"{view}_{bone}.json").read_text())
                assert (doc["view"], doc["bone"], doc["pose"]) == (view, bone, pose)
                assert doc["units"] == "mm" and doc["frame"] == "detector_isocentre"
                pts = np.concatenate([np.asarray(p) for p in doc["polylines"]])
                assert np.abs(pts[:, 0]).max() < 225.0
                if bone == "patella":
                    assert doc["closed"] is True and len(doc["polylines"]) == 1
                    continue
                assert doc["closed"] is False
                first, last = (
                    np.asarray(doc["polylines"][0][0]),
                    np.asarray(doc["polylines"][-1][-1]),
                )
                assert np.linalg.norm(first - last) > 10.0  # open where the mesh is cut
                # nothing traced along the cut edge: where the rim of the cut face lies on the
                # silhouette boundary, no outline point comes within 2 mm of it
                T_mri_c = np.asarray(gen["T_mri_canonical"][bone])
                mesh = _mesh(subject, bone)
                v = trimesh.transform_points(mesh.vertices, np.linalg.inv(T_mri_c))
                cap = (
                    (v[:, 1] > anatomy.FEMUR_CUT_Y * scale - 0.5)
                    if bone == "femur"
                    else (v[:, 1] < -anatomy.TIBIA_CUT_DEPTH * scale + 0.5)
                )
                proj = Projection(view, "eos", 987.0 if view == "frontal" else 918.0, 1300.0)
                v_world = trimesh.transform_points(mesh.vertices, np.asarray(poses[pose][bone]))
                sil = imaging.projected_union(v_world, mesh.faces, proj)
                rim_uv = proj.project(v_world[cap])
                on_boundary = shapely.distance(shapely.points(rim_uv), sil.boundary) < 0.3
                if on_boundary.any():  # the cut edge shows on the silhouette (almost always)
                    rim_uv = rim_uv[on_boundary]
                    d = np.linalg.norm(pts[:, None, :] - rim_uv[None, :, :], axis=-1).min()
                    assert d > 2.0, (pose, view, bone, d)


def test_input_layout_and_study_yaml(cohort: Path, subject: Path) -> None:
    cfg = load_config(cohort / "study.yaml")
    assert cfg.subject_ids() == ["S01"]
    assert cfg.output == (cohort / "output").resolve()
    inp = SubjectInputs(subject)
    for bone in BONES:
        assert inp.mesh(bone) is not None and inp.mesh(bone).suffix == ".stl"
        for pose in cfg.active_poses:
            for view in VIEWS:
                assert inp.outline(pose, view, bone) is not None
    lm = json.loads(inp.landmarks().read_text())
    assert lm["units"] == "mm"
    assert set(lm["landmarks"]) == set(BONES)
    assert set(lm["landmarks"]["femur"]) == {
        "medial_epicondyle",
        "lateral_epicondyle",
        "hip_centre",
    }
    assert {"superior", "inferior", "medial", "lateral", "tendon_origin"} <= set(
        lm["landmarks"]["patella"]
    )
    assert {"medial_condyle", "lateral_condyle", "ankle_centre", "tuberosity"} <= set(
        lm["landmarks"]["tibia"]
    )
    assert not any("truth" in p.parts for p in inp.all_files())


def test_truth_poses_match_truth_kinematics(subject: Path) -> None:
    """truth/poses.json + truth/landmarks.json -> kneepipe.kinematics == truth/kinematics.csv."""
    poses = _poses(subject)
    lm = json.loads((subject / "truth" / "landmarks.json").read_text())["landmarks"]
    acs = {
        b: acs_from_landmarks(
            b,
            {
                k: np.asarray(v)
                for k, v in lm[b].items()
                if k not in ("tendon_origin", "tuberosity")
            },
        )
        for b in BONES
    }
    T = {b: np.stack([np.asarray(poses[p][b]) for p in POSES]) for b in BONES}
    pf = pf_measures_from_poses(T["femur"], T["patella"], acs["femur"], acs["patella"])
    tf = tf_measures_from_poses(T["femur"], T["tibia"], acs["femur"], acs["tibia"])
    rows = (subject / "truth" / "kinematics.csv").read_text().splitlines()
    assert rows[0] == "subject,source,pose,tf_flexion_deg,measure,value"
    table = {(r.split(",")[2], r.split(",")[4]): float(r.split(",")[5]) for r in rows[1:]}
    pf_names = ("ml", "ap", "si", "flexion", "rotation", "tilt")
    tf_names = (
        "tf_flexion",
        "tf_adduction",
        "tf_internal_rotation",
        "tf_medial",
        "tf_anterior",
        "tf_proximal",
    )
    for i, pose in enumerate(POSES):
        for j, m in enumerate(pf_names):
            assert table[(pose, m)] == pytest.approx(pf[i, j], abs=1e-4)
        for j, m in enumerate(tf_names):
            assert table[(pose, m)] == pytest.approx(tf[i, j], abs=1e-4)
    # the TF pattern of a loaded lunge: flexion near nominal, screw-home internal rotation
    flex = [table[(p, "tf_flexion")] for p in POSES]
    assert np.all(np.abs(np.array(flex) - [0, 20, 45, 60, 90]) < 15)
    assert table[("EOS_90", "tf_internal_rotation")] > table[("EOS_0", "tf_internal_rotation")]


def test_patellar_tendon_is_near_isometric(subject: Path) -> None:
    """Recomputed from the WRITTEN truth poses and landmarks: the apex-to-tuberosity distance
    is the one generation.json records and varies by a few mm over the lunge, as in vivo (the
    real Lenhart 2015 knee: 3.6 mm over 2-52 deg), not the 5-20 mm of a free patella."""
    poses = _poses(subject)
    lm = json.loads((subject / "truth" / "landmarks.json").read_text())["landmarks"]
    gen = json.loads((subject / "truth" / "generation.json").read_text())
    lengths = []
    for pose in POSES:
        T = {b: np.asarray(poses[pose][b]) for b in BONES}
        origin = trimesh.transform_points([lm["patella"]["tendon_origin"]], T["patella"])[0]
        insertion = trimesh.transform_points([lm["tibia"]["tuberosity"]], T["tibia"])[0]
        lengths.append(np.linalg.norm(origin - insertion))
    lengths = np.array(lengths)
    recorded = np.array(gen["tendon_length_mm"][: len(POSES)])
    np.testing.assert_allclose(lengths, recorded, atol=1e-3)
    assert 35.0 < lengths.mean() < 75.0
    assert np.ptp(lengths) <= 0.07 * lengths[0] + 0.05
    strain = np.array(gen["tendon_strain"][: len(POSES)])
    np.testing.assert_allclose(lengths, lengths[0] * (1.0 + strain), atol=0.02)


def test_trochlea_truth_schema(subject: Path) -> None:
    doc = json.loads((subject / "truth" / "trochlea.json").read_text())
    lm = json.loads((subject / "truth" / "landmarks.json").read_text())
    T_acs = np.asarray(lm["acs"]["femur"])
    for name in ("hinge", "efc", "ffc", "tf_extension", "tf_flexion"):
        ax = doc["axes"][name]
        med = np.linalg.inv(T_acs) @ np.r_[ax["medial_centre"], 1.0]
        lat = np.linalg.inv(T_acs) @ np.r_[ax["lateral_centre"], 1.0]
        assert med[2] < lat[2], name  # medial centre on the medial side (femur ACS z lateral)
        assert 10.0 < lat[2] - med[2] < 80.0, name
        assert np.linalg.norm(med[:3]) < 60 and np.linalg.norm(lat[:3]) < 60, name


def test_same_seed_byte_identical_different_seed_differs(
    cohort: Path,
    tmp_path: Path,
    cohort_settings: tuple[int, int],
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    SEED, TARGET_FACES = cohort_settings
    again = tmp_path / "again"
    generate_cohort(again, 1, SEED, target_faces=TARGET_FACES)
    files = sorted(p.relative_to(cohort) for p in cohort.rglob("*") if p.is_file())
    assert files == sorted(p.relative_to(again) for p in again.rglob("*") if p.is_file())
    for rel in files:
        assert (cohort / rel).read_bytes() == (again / rel).read_bytes(), rel
    other = tmp_path / "other"
    # the files compared below do not depend on the (slow) trochlea truth: skip it here
    from kneepipe.synth import cohort as generator

    monkeypatch.setattr(generator, "_trochlea_truth", lambda seated, T: {"skipped": True})
    generate_cohort(other, 1, SEED + 1, target_faces=TARGET_FACES)
    for rel in (
        "subjects/S01/mri/femur.stl",
        "subjects/S01/landmarks.json",
        "subjects/S01/eos/EOS_45/lateral_patella.json",
        "subjects/S01/truth/kinematics.csv",
    ):
        assert (cohort / rel).read_bytes() != (other / rel).read_bytes(), rel


def test_bad_arguments_raise() -> None:
    with pytest.raises(ValueError):
        generate_cohort("unused", 0, 1)
    with pytest.raises(ValueError):
        generate_cohort("unused", 1, 1, projection="fisheye")
