"""Cohort and subject generation: shape, seating, tendon, placement, files (the steps of
:mod:`kneepipe.synth`)."""

from __future__ import annotations

import functools
import json
import operator
import struct
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import trimesh
from numpy.typing import NDArray

from kneepipe.geometry.projection import Projection
from kneepipe.geometry.transforms import invert_transform
from kneepipe.io.atomic import dumps_json, write_bytes, write_text
from kneepipe.models.pf import tendon_length_from_poses

from . import anatomy, imaging, kinematics, truth
from .imaging import NoiseModel

FloatArray = NDArray[np.float64]

__all__ = [
    "NoiseModel",
    "generate_cohort",
    "generate_subject",
    "render_subject_picture",
]

BONES = ("femur", "tibia", "patella")
VIEWS = ("frontal", "lateral")
SOURCE_ISOCENTRE_MM = {"frontal": 987.0, "lateral": 918.0}
SOURCE_DETECTOR_MM = 1300.0
MAX_ATTEMPTS = 20


# --------------------------------------------------------------------------------------------
# small writers
# --------------------------------------------------------------------------------------------
def stl_bytes(vertices: FloatArray, faces: NDArray[np.int64], name: str) -> bytes:
    """Binary STL (float32) with a fixed 80-byte header: deterministic bytes.

    Parameters
    ----------
    vertices : (n, 3) float
        Vertices (mm), written as float32.
    faces : (m, 3) int
        Triangles (indices into ``vertices``), outward-oriented.
    name : str
        Bone name, in the header.

    Returns
    -------
    bytes
        The file's content: header, triangle count, per triangle its unit normal and three
        vertices.
    """
    v = np.asarray(vertices, dtype=np.float64)
    tri = v[np.asarray(faces)]
    nrm = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    nrm /= np.maximum(np.linalg.norm(nrm, axis=1, keepdims=True), 1e-20)
    rec = np.zeros(len(tri), dtype=[("n", "<f4", 3), ("v", "<f4", (3, 3)), ("a", "<u2")])
    rec["n"] = nrm
    rec["v"] = tri
    header = f"kneepipe synthetic {name}, mm".encode()[:80].ljust(80, b" ")
    return header + struct.pack("<I", len(tri)) + rec.tobytes()


def _json(obj: object, ndigits: int = 6) -> str:
    return dumps_json(truth.jsonable(obj, ndigits))


def _compact_json(obj: object, ndigits: int) -> str:
    """One-line JSON (outlines: thousands of points) with rounded floats."""
    return json.dumps(truth.jsonable(obj, ndigits), separators=(",", ":"), allow_nan=False) + "\n"


def _transform(T: FloatArray, p: FloatArray) -> FloatArray:
    p = np.asarray(p, dtype=float)
    return p @ T[:3, :3].T + T[:3, 3]


def _acs(bone: str, landmarks: dict[str, FloatArray]) -> FloatArray:
    from kneepipe.kinematics.acs import acs_from_landmarks

    keys = {
        "femur": ("medial_epicondyle", "lateral_epicondyle", "hip_centre"),
        "patella": ("superior", "inferior", "medial", "lateral"),
        "tibia": ("medial_condyle", "lateral_condyle", "ankle_centre"),
    }[bone]
    return acs_from_landmarks(bone, {k: landmarks[k] for k in keys})


def _mri_frame(rng: np.random.Generator) -> FloatArray:
    """T_mri_femurcanonical: scanner-like axes (x left, y posterior, z superior for the patient)
    tilted by 6-15 deg about each of three axes (no bone axis within 6 deg of a scanner axis),
    the knee 40-120 mm right of the scanner origin."""
    from scipy.spatial.transform import Rotation

    base = np.array([[0.0, 0.0, -1.0], [-1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
    ang = rng.uniform(6.0, 15.0, 3) * rng.choice([-1.0, 1.0], 3)
    tilt = Rotation.from_euler("zyx", ang, degrees=True).as_matrix()
    T = np.eye(4)
    T[:3, :3] = tilt @ base
    T[:3, 3] = [-rng.uniform(40.0, 120.0), rng.uniform(-40.0, 40.0), rng.uniform(-60.0, 60.0)]
    return T


# --------------------------------------------------------------------------------------------
# one subject
# --------------------------------------------------------------------------------------------
@dataclass
class _Seated:
    shape: anatomy.BoneShape
    kin: kinematics.SubjectKinematics
    femur: trimesh.Trimesh
    patella: trimesh.Trimesh
    tibia: trimesh.Trimesh
    lm: dict[str, dict[str, FloatArray]]  # canonical
    acs: dict[str, FloatArray]  # canonical T_<bone>c_acs
    T_femur_patella: FloatArray  # (n_poses, 4, 4) patella canonical in femur canonical
    T_femur_tibia: FloatArray  # tibia canonical in femur canonical
    pf_gap: FloatArray
    tf_gap: FloatArray
    pt_gap: FloatArray
    ap_start: FloatArray
    tendon_mm: FloatArray
    tuberosity_unit: FloatArray


def _seat(rng: np.random.Generator, subject_id: str, target_faces: int) -> tuple[_Seated, int]:
    """Draw, mesh and seat one subject (all poses), redrawing infeasible draws."""
    last_error = ""
    for attempt in range(1, MAX_ATTEMPTS + 1):
        shape = anatomy.sample_shape(rng)
        kin = kinematics.sample_kinematics(rng)
        tub_unit = anatomy.sample_tuberosity(rng, shape)
        femur = anatomy.build_femur(shape, target_faces)
        patella = anatomy.build_patella(shape, max(target_faces * 2 // 3, 5200))
        tibia, _ = anatomy.build_tibia(shape, tub_unit, target_faces)
        lm = {
            "femur": anatomy.femur_landmarks(femur, shape),
            "patella": anatomy.patella_landmarks(patella, shape),
            "tibia": anatomy.tibia_landmarks(tibia, shape, tub_unit),
        }
        acs = {b: _acs(b, lm[b]) for b in BONES}
        pf_pair = kinematics.BonePair(femur, patella)
        tf_pair = kinematics.BonePair(femur, tibia)
        pt_pair = kinematics.BonePair(tibia, patella)
        n = len(kin.poses)
        T_femur_patella, T_femur_tibia = np.empty((n, 4, 4)), np.empty((n, 4, 4))
        pf, tf = kin.pf.copy(), kin.tf.copy()
        tendon = np.empty(n)
        try:
            for i in range(n):
                tf[i, 5], T_femur_tibia[i] = kinematics.seat_tibia(
                    tf_pair,
                    tf[i],
                    kin.tf_gap_mm[i],
                    acs["femur"],
                    acs["tibia"],
                    start=-35.0 * shape.scale,
                )
            # EOS_0 as sampled fixes the tendon length; every other pose is seated on it
            pf[0, 1], T_femur_patella[0] = kinematics.seat_patella(
                pf_pair, pf[0], kin.pf_gap_mm[0], acs["femur"], acs["patella"]
            )
            tendon[0] = _tendon_length(lm, T_femur_patella[0], T_femur_tibia[0])
            for i in range(1, n):
                pf[i, 2], pf[i, 1], T_femur_patella[i] = kinematics.seat_patella_on_tendon(
                    pf_pair,
                    pf[i],
                    kin.pf_gap_mm[i],
                    acs["femur"],
                    acs["patella"],
                    functools.partial(_tendon_length, lm, T_femur_tibia=T_femur_tibia[i]),
                    tendon[0] * (1.0 + kin.tendon_strain[i]),
                    start_si=pf[_nearest_solved(tf[:, 0], i), 2],
                )
                tendon[i] = _tendon_length(lm, T_femur_patella[i], T_femur_tibia[i])
            for i in range(n):
                pt = pt_pair.distance(invert_transform(T_femur_tibia[i]) @ T_femur_patella[i])
                if pt < 2.0:
                    raise RuntimeError(f"patella within {pt:.2f} mm of the tibia at {kin.poses[i]}")
        except RuntimeError as exc:
            last_error = str(exc)
            continue
        # independent re-check of every constraint on the final meshes
        pf_gap = np.array([pf_pair.distance(T_femur_patella[i]) for i in range(n)])
        tf_gap = np.array([tf_pair.distance(T_femur_tibia[i]) for i in range(n)])
        pt_gap = np.array(
            [
                pt_pair.distance(invert_transform(T_femur_tibia[i]) @ T_femur_patella[i])
                for i in range(n)
            ]
        )
        for i, pose in enumerate(kin.poses):
            lo, hi = kinematics.PF_GAP_LIMITS_MM
            if not lo <= pf_gap[i] <= hi:
                raise RuntimeError(
                    f"{subject_id} {pose}: patellofemoral bone gap {pf_gap[i]:.3f} mm "
                    f"outside [{lo}, {hi}] after seating"
                )
            if not kinematics.TF_GAP_MIN_MM <= tf_gap[i] <= 6.0:
                raise RuntimeError(
                    f"{subject_id} {pose}: tibiofemoral bone gap {tf_gap[i]:.3f} mm "
                    f"outside [{kinematics.TF_GAP_MIN_MM}, 6] after seating"
                )
            if pt_gap[i] < 1.0:
                raise RuntimeError(
                    f"{subject_id} {pose}: patella within {pt_gap[i]:.3f} mm of the tibia"
                )
        seated = _Seated(
            shape,
            kin,
            femur,
            patella,
            tibia,
            lm,
            acs,
            T_femur_patella,
            T_femur_tibia,
            pf_gap,
            tf_gap,
            pt_gap,
            kin.pf[:, 1].copy(),
            tendon,
            tub_unit,
        )
        return seated, attempt
    raise RuntimeError(f"{subject_id}: no feasible subject in {MAX_ATTEMPTS} draws ({last_error})")


def _nearest_solved(flexion_deg: FloatArray, i: int) -> int:
    """Index of the pose before ``i`` (already seated) whose TF flexion is nearest pose i's."""
    return int(np.argmin(np.abs(np.asarray(flexion_deg[:i]) - flexion_deg[i])))


def _tendon_length(
    lm: dict[str, dict[str, FloatArray]], T_femur_patella: FloatArray, T_femur_tibia: FloatArray
) -> float:
    """Patellar-tendon length (mm): patellar ``tendon_origin`` to tibial ``tuberosity``
    landmarks, both posed in the femur canonical frame (the models' own definition)."""
    return float(
        tendon_length_from_poses(
            T_femur_patella,
            T_femur_tibia,
            lm["patella"]["tendon_origin"],
            lm["tibia"]["tuberosity"],
        )[0]
    )


def sample_seated_pf(rng: np.random.Generator, target_faces: int = 6000) -> tuple[FloatArray, int]:
    """The seated PF truth of one subject without imaging or files (cohort statistics).

    Runs the generator's own draw-mesh-seat step (same random stream, same rejections) and
    returns the seated PF measures.

    Parameters
    ----------
    rng : numpy.random.Generator
        The subject's random stream.
    target_faces : int
        Femur and tibia face budget (as the generator's).

    Returns
    -------
    pf : (n_poses, 6) float
        Seated PF measures in the femoral-axis reading (:mod:`kneepipe.synth.kinematics`), poses
        EOS_0..EOS_90 then MRI: ``ml, ap, si`` (mm), ``flexion, rotation, tilt`` (deg).
    attempts : int
        Draws made until one could be seated (1 when the first fitted).
    """
    seated, attempts = _seat(rng, "cohort-sample", target_faces)
    pf = np.array(
        [
            kinematics.femoral_axes_from_pose(
                seated.T_femur_patella[i], seated.acs["femur"], seated.acs["patella"]
            )
            for i in range(len(seated.kin.poses))
        ]
    )
    return pf, attempts


def generate_subject(
    rng_or_seed: np.random.Generator | int,
    subject_id: str,
    out_dir: str | Path,
    *,
    projection: str = "eos",
    noise: NoiseModel | None = None,
    write_masks: bool = False,
    mask_pixel_mm: float = 0.179,
    target_faces: int = 8000,
) -> Path:
    """Generate one synthetic subject folder ``out_dir/subject_id`` (input layout + truth/).

    Parameters
    ----------
    rng_or_seed : numpy.random.Generator or int
        Random stream (a cohort passes one spawned child per subject) or a seed.
    subject_id : str
        Folder name, e.g. ``"S01"``.
    out_dir : str or Path
        The subjects root (the folder holding the subject folders).
    projection : {'eos', 'pinhole', 'parallel'}
        Projection model of both views (kneepipe.geometry.projection).
    noise : NoiseModel, optional
        Segmentation error (default :class:`NoiseModel()`).
    write_masks : bool
        Also write ``eos/<pose>/<view>_<bone>.png`` masks of the noise-free silhouettes.
    mask_pixel_mm : float
        Mask pixel size at the isocentre plane (mm).
    target_faces : int
        Approximate faces per bone (femur, tibia; the patella gets 2/3, at least 5200); every
        mesh is checked to have 5k-30k faces.

    Returns
    -------
    Path
        The subject folder.

    Raises
    ------
    ValueError
        For a bad projection, id or pixel size.
    RuntimeError
        If a cartilage-gap constraint is violated after seating (names subject and pose).
    """
    if projection not in ("eos", "pinhole", "parallel"):
        raise ValueError(f"projection must be eos, pinhole or parallel, got {projection!r}")
    if not subject_id or "/" in subject_id or subject_id.startswith("."):
        raise ValueError(f"invalid subject id {subject_id!r}")
    if mask_pixel_mm <= 0:
        raise ValueError("mask_pixel_mm must be > 0")
    noise = NoiseModel() if noise is None else noise
    rng = (
        rng_or_seed
        if isinstance(rng_or_seed, np.random.Generator)
        else np.random.default_rng(rng_or_seed)
    )
    from kneepipe.kinematics.jcs import (
        PF_MEASURES,
        TF_MEASURES,
        pf_measures_from_poses,
        tf_measures_from_poses,
    )

    folder = Path(out_dir) / subject_id
    seated, attempts = _seat(rng, subject_id, target_faces)
    kin = seated.kin
    n_eos = len(kinematics.POSES)
    i_mri = kin.poses.index(kinematics.MRI_POSE)

    # ---- frames: canonical -> MRI (mesh frame) and -> world per EOS pose ---------------------
    T_mri_c = {"femur": _mri_frame(rng)}
    T_mri_c["patella"] = T_mri_c["femur"] @ seated.T_femur_patella[i_mri]
    T_mri_c["tibia"] = T_mri_c["femur"] @ seated.T_femur_tibia[i_mri]
    theta = kin.tf[:n_eos, 0]
    T_world_fc = imaging.lunge_femur_poses(rng, theta, seated.acs["femur"][:3, 3])
    T_world_c = {
        "femur": T_world_fc,
        "patella": T_world_fc @ seated.T_femur_patella[:n_eos],
        "tibia": T_world_fc @ seated.T_femur_tibia[:n_eos],
    }
    meshes = {"femur": seated.femur, "tibia": seated.tibia, "patella": seated.patella}
    T_world_mesh = {b: T_world_c[b] @ invert_transform(T_mri_c[b]) for b in BONES}

    # ---- meshes and landmarks ------------------------------------------------------------------
    for b in BONES:
        v_mri = _transform(T_mri_c[b], meshes[b].vertices)
        write_bytes(folder / "mri" / f"{b}.stl", stl_bytes(v_mri, meshes[b].faces, b))
    lm_mri = {b: {k: _transform(T_mri_c[b], v) for k, v in seated.lm[b].items()} for b in BONES}
    lm_input = lm_mri
    if noise.landmark_sd_mm > 0:
        lm_input = {
            b: {k: v + noise.landmark_sd_mm * rng.standard_normal(3) for k, v in d.items()}
            for b, d in lm_mri.items()
        }
    write_text(folder / "landmarks.json", _json({"units": "mm", "landmarks": lm_input}, 4))
    write_text(folder / "subject.yaml", "side: right\n")

    # ---- outlines --------------------------------------------------------------------------------
    cut_masks = {
        "femur": seated.femur.vertices[:, 1]
        > anatomy.FEMUR_CUT_Y * seated.shape.scale - anatomy.CUT_MARGIN_MM,
        "tibia": seated.tibia.vertices[:, 1]
        < -anatomy.TIBIA_CUT_DEPTH * seated.shape.scale + anatomy.CUT_MARGIN_MM,
        "patella": None,
    }
    noise_stats: dict[str, dict] = {}
    sum_sq, n_pts = 0.0, 0
    for i, pose in enumerate(kinematics.POSES):
        for view in VIEWS:
            proj = Projection(view, projection, SOURCE_ISOCENTRE_MM[view], SOURCE_DETECTOR_MM)
            true = {}
            for b in BONES:
                v_w = _transform(T_world_c[b][i], meshes[b].vertices)
                true[b] = imaging.true_outline(
                    v_w, meshes[b].faces, proj, noise.spacing_mm, cut_masks[b]
                )
            for b in BONES:
                lines, closed, sil = true[b]
                others = [true[o][2] for o in BONES if o != b]
                noisy, stats = imaging.noisy_outline(rng, lines, closed, others, noise)
                allp = np.concatenate(noisy)
                if np.abs(allp[:, 0]).max() >= imaging.DETECTOR_WIDTH_MM / 2:
                    raise RuntimeError(
                        f"{subject_id} {pose} {view} {b}: outline leaves the detector"
                    )
                doc = {
                    "view": view,
                    "bone": b,
                    "pose": pose,
                    "units": "mm",
                    "frame": "detector_isocentre",
                    "closed": bool(closed and len(noisy) == 1),
                    "polylines": noisy,
                }
                write_text(folder / "eos" / pose / f"{view}_{b}.json", _compact_json(doc, 3))
                if write_masks:
                    write_bytes(
                        folder / "eos" / pose / f"{view}_{b}.png",
                        imaging.mask_png(sil, mask_pixel_mm),
                    )
                noise_stats[f"{pose}/{view}_{b}"] = stats
                sum_sq += stats.pop("sum_sq_mm2")
                n_pts += stats["n_points"]

    # ---- truth -----------------------------------------------------------------------------------
    tdir = folder / "truth"
    poses_doc = {
        pose: {b: T_world_mesh[b][i] for b in BONES} for i, pose in enumerate(kinematics.POSES)
    }
    write_text(tdir / "poses.json", _json(poses_doc, 9))
    acs_mri = {b: T_mri_c[b] @ seated.acs[b] for b in BONES}
    write_text(
        tdir / "landmarks.json",
        _json({"units": "mm", "frame": "mri", "landmarks": lm_mri, "acs": acs_mri}, 6),
    )
    pf_true = pf_measures_from_poses(
        T_world_mesh["femur"], T_world_mesh["patella"], acs_mri["femur"], acs_mri["patella"]
    )
    tf_true = tf_measures_from_poses(
        T_world_mesh["femur"], T_world_mesh["tibia"], acs_mri["femur"], acs_mri["tibia"]
    )
    write_text(
        tdir / "kinematics.csv",
        truth.tidy_rows(
            subject_id,
            list(kinematics.POSES),
            tf_true[:, 0],
            pf_true,
            tf_true,
            PF_MEASURES,
            TF_MEASURES,
        ),
    )
    write_text(tdir / "trochlea.json", _json(_trochlea_truth(seated, T_mri_c["femur"]), 6))
    write_text(
        tdir / "noise.json",
        _json(
            {
                "model": noise.to_dict(),
                "realised": {
                    "rms_mm": float(np.sqrt(sum_sq / max(n_pts, 1))),
                    "n_points": n_pts,
                    "missing_mm": float(sum(s["missing_mm"] for s in noise_stats.values())),
                },
                "outlines": noise_stats,
            },
            6,
        ),
    )
    write_text(
        tdir / "generation.json",
        _json(
            {
                "subject": subject_id,
                "attempts": attempts,
                "projection": projection,
                "shape": seated.shape.to_dict(),
                "poses": list(kin.poses),
                "tf_flexion_deg": kin.tf[:, 0],
                "pf_sampled": {m: kin.pf[:, j] for j, m in enumerate(PF_MEASURES)},
                "pf_femoral_axes_seated": {
                    m: v
                    for m, v in zip(
                        PF_MEASURES,
                        np.array(
                            [
                                kinematics.femoral_axes_from_pose(
                                    seated.T_femur_patella[i],
                                    seated.acs["femur"],
                                    seated.acs["patella"],
                                )
                                for i in range(len(kin.poses))
                            ]
                        ).T,
                        strict=True,
                    )
                },
                "pf_gap_target_mm": kin.pf_gap_mm,
                "pf_gap_mm": seated.pf_gap,
                "tf_gap_target_mm": kin.tf_gap_mm,
                "tf_gap_mm": seated.tf_gap,
                "patella_tibia_gap_mm": seated.pt_gap,
                "tendon_length_mm": seated.tendon_mm,
                "tendon_strain": kin.tendon_strain,
                "tuberosity_unit": seated.tuberosity_unit,
                "face_counts": {b: len(meshes[b].faces) for b in BONES},
                "T_mri_canonical": T_mri_c,
            },
            6,
        ),
    )
    return folder


def _trochlea_truth(seated: _Seated, T_mri_fc: FloatArray) -> dict:
    """truth/trochlea.json content (definition: :mod:`kneepipe.synth.trochlea_truth`), femur
    MRI frame."""
    poses = list(seated.kin.poses)
    sh = seated.shape
    sc = sh.scale
    tilt = np.radians(sh.troch_tilt_deg)

    def field(P: FloatArray) -> FloatArray:
        return anatomy.femur_sdf(P / sc, sh) * sc

    def medial_trochlea(P: FloatArray) -> NDArray[np.bool_]:
        zt = (P[:, 2] * np.cos(tilt) + P[:, 1] * np.sin(tilt) * 0.3) / sc
        return zt < sh.groove_z

    def medial_condyle(P: FloatArray) -> NDArray[np.bool_]:
        return P[:, 2] / sc < 0.5 * sh.groove_z

    lm = seated.lm["femur"]
    tub = seated.tuberosity_unit
    axes_c, surf_c, selection = truth.trochlea_truth(
        seated.femur,
        seated.patella,
        seated.tibia,
        field,
        lambda P: anatomy.patella_sdf(P / sc, sh) * sc,
        lambda P: anatomy.tibia_sdf(P / sc, sh, tub) * sc,
        {p: seated.T_femur_patella[poses.index(p)] for p in kinematics.POSES},
        {p: seated.T_femur_tibia[poses.index(p)] for p in ("EOS_0", "EOS_90")},
        lm["lateral_epicondyle"] - lm["medial_epicondyle"],
        medial_trochlea,
        medial_condyle,
    )
    axes = {k: {s: _transform(T_mri_fc, v) for s, v in a.items()} for k, a in axes_c.items()}
    R = T_mri_fc[:3, :3]
    surfaces = {
        k: {
            **v,
            "point": _transform(T_mri_fc, v["point"]),
            "direction": R @ v["direction"],
            "centre": _transform(T_mri_fc, v["centre"]),
            "sphere": {**v["sphere"], "centre": _transform(T_mri_fc, v["sphere"]["centre"])},
        }
        for k, v in surf_c.items()
    }
    return {
        "frame": "femur mesh (MRI)",
        "units": "mm",
        "definition": "kneepipe.synth.trochlea_truth module docstring (per side the "
        f"{truth.CONTACT_AREA_MM2:g} mm^2 of exact femoral surface nearest the facing bone, "
        "constructed medial/lateral split, least-squares cylinder or ML-constrained circle)",
        "dense_spacing_mm": truth.DENSE_SPACING_MM,
        "contact_area_mm2": truth.CONTACT_AREA_MM2,
        "selection": selection,
        "axes": axes,
        "surfaces": surfaces,
    }


# --------------------------------------------------------------------------------------------
# cohort
# --------------------------------------------------------------------------------------------
def study_yaml_text(name: str, projection: str, write_masks: bool, mask_pixel_mm: float) -> str:
    """study.yaml for a generated cohort (subjects under ./subjects, output in ./output).

    Parameters
    ----------
    name : str
        The study name.
    projection : str
        ``imaging.<view>.projection`` of both views.
    write_masks : bool
        Masks were written (adds ``import.mask_pixel_mm``).
    mask_pixel_mm : float
        Pixel pitch at the isocentre plane (mm) of the images and masks.

    Returns
    -------
    str
        The YAML text: EOS_0 and EOS_90 calibration poses, the others evaluation.
    """
    lines = [
        "# Synthetic kneepipe cohort written by kneepipe.synth.generate_cohort.",
        "# Ground truth lives in subjects/<id>/truth/ and truth/: no stage reads it.",
        f"study: {name}",
        "subjects:",
        "  root: subjects",
        "  side: right",
        "output: output",
        "imaging:",
    ]
    for view in VIEWS:
        lines += [
            f"  {view}:",
            f"    projection: {projection}",
            f"    source_isocentre_mm: {SOURCE_ISOCENTRE_MM[view]}",
            f"    source_detector_mm: {SOURCE_DETECTOR_MM}",
            f"    pixel_mm: {mask_pixel_mm}",
        ]
    lines.append("poses:")
    for pose, nom in zip(kinematics.POSES, kinematics.NOMINAL_FLEXION_DEG, strict=True):
        role = "calibration" if pose in ("EOS_0", "EOS_90") else "evaluation"
        lines.append(f"  {pose}: {{role: {role}, nominal_flexion_deg: {nom}}}")
    if write_masks:
        lines += ["import:", f"  mask_pixel_mm: {mask_pixel_mm}"]
    return "\n".join(lines) + "\n"


def generate_cohort(
    out_dir: str | Path,
    n_subjects: int,
    seed: int,
    *,
    projection: str = "eos",
    noise: NoiseModel | None = None,
    write_masks: bool = False,
    mask_pixel_mm: float = 0.179,
    subject_prefix: str = "S",
    target_faces: int = 8000,
) -> list[Path]:
    """Generate a synthetic cohort in ``out_dir`` (layout in the module docstring).

    Parameters
    ----------
    out_dir : str or Path
        Cohort folder; subjects go to ``out_dir/subjects``, ``out_dir/study.yaml`` points at them
        and at the output folder ``out_dir/output`` (beside, not inside, the subjects root).
    n_subjects : int
        Number of subjects (>= 1).
    seed : int
        Master seed: subject i uses ``SeedSequence(seed).spawn(n_subjects)[i]``.
    projection, noise, write_masks, mask_pixel_mm, target_faces
        As :func:`generate_subject`.
    subject_prefix : str
        Subject ids are ``<prefix><i:02d>`` (wider when n_subjects > 99).

    Returns
    -------
    list of Path
        The subject folders, in order.
    """
    if not isinstance(n_subjects, (int, np.integer)) or n_subjects < 1:
        raise ValueError(f"n_subjects must be a positive integer, got {n_subjects!r}")
    if not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ValueError(f"seed must be a non-negative integer, got {seed!r}")
    noise = NoiseModel() if noise is None else noise
    out = Path(out_dir)
    root = out / "subjects"
    width = max(2, len(str(int(n_subjects))))
    children = np.random.SeedSequence(int(seed)).spawn(int(n_subjects))
    folders, rows = [], []
    for i, child in enumerate(children):
        sid = f"{subject_prefix}{i + 1:0{width}d}"
        folder = generate_subject(
            np.random.default_rng(child),
            sid,
            root,
            projection=projection,
            noise=noise,
            write_masks=write_masks,
            mask_pixel_mm=mask_pixel_mm,
            target_faces=target_faces,
        )
        folders.append(folder)
        rows.append(
            (folder / "truth" / "kinematics.csv").read_text(encoding="utf-8").splitlines()[1:]
        )
    header = "subject,source,pose,tf_flexion_deg,measure,value"
    write_text(
        out / "truth" / "kinematics.csv",
        "\n".join([header, *functools.reduce(operator.iadd, rows, [])]) + "\n",
    )
    from kneepipe import __version__

    write_text(
        out / "truth" / "cohort.json",
        _json(
            {
                "generator": "kneepipe.synth.generate_cohort",
                "kneepipe_version": __version__,
                "n_subjects": int(n_subjects),
                "seed": int(seed),
                "projection": projection,
                "write_masks": bool(write_masks),
                "mask_pixel_mm": mask_pixel_mm,
                "target_faces": int(target_faces),
                "noise": noise.to_dict(),
                "subjects": [f.name for f in folders],
            }
        ),
    )
    write_text(
        out / "study.yaml",
        study_yaml_text(f"synth-seed{int(seed)}", projection, write_masks, mask_pixel_mm),
    )
    return folders


def render_subject_picture(
    subject_dir: str | Path, out_png: str | Path, pose: str = "EOS_45"
) -> Path:
    """Shaded picture of one subject's three bones at one true pose (see :mod:`._render`).

    Parameters
    ----------
    subject_dir : str or Path
        A subject folder written by :func:`kneepipe.synth.generate_subject`.
    out_png : str or Path
        Output PNG (written atomically).
    pose : str
        Pose name in truth/poses.json.

    Returns
    -------
    Path
        ``out_png``.
    """
    from kneepipe.synth._render import render_subject_picture as _r

    return _r(subject_dir, out_png, pose)
