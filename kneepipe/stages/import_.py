"""Stage ``import``: a subject's raw inputs -> validated canonical inputs in ``import/<subject>/``.

Reads (input layout: :mod:`kneepipe.paths`): ``mri/<bone>.stl|.ply|.obj|.off`` or one label volume
``mri/labels.nii.gz|.nii|.nrrd`` (a mesh file wins for its bone), ``eos/<pose>/<view>_<bone>.*``
for every active pose, view and bone, ``landmarks.*`` and ``subject.yaml``. Writes:

* ``<bone>.ply`` for femur, tibia, patella: binary PLY, mm, kept in the MRI frame of the input (no
  recentring, so poses stay comparable with the input meshes), mirrored for left knees (below);
* ``outlines.json``: ``{"outlines": {pose: {view: {bone: {"closed", "polylines", "source"}}}},
  "mirrored": bool, "mirror": {...} | null, "units": "mm", "frame": "detector_isocentre",
  "spacing_mm": float}``, polylines resampled to ``import.outline_spacing_mm``;
* ``landmarks.json``: ``{"units": "mm", "landmarks": {bone: {name: [x, y, z]}}, "source": {bone:
  {name: "file" | "auto"}}}`` in the canonical mesh frame;
* ``import_report.json``: per bone the mesh report (counts, watertight, volume, bounding box in the
  canonical frame, units check, repairs), the outlines found, the landmark sources, side and
  mirroring. The one-line summary is returned under ``"summary"`` and logged.

Side
----
``study.yaml subjects.side_overrides[<subject>]`` wins, then ``subject.yaml side``, then
``study.yaml subjects.side``: the study file is the analyst's decision about the data, so it can
correct a wrong ``subject.yaml`` without editing the lab's folder. A disagreement is noted.

Mirroring left knees (DESIGN.md: every knee is analysed as a right knee)
----------------------------------------------------------------------------
Any reflection turns a left knee into a right one; kneepipe uses

* mesh frame: ``M = mirror_matrix(2)``, ``z -> -z`` of the MRI frame, applied to the vertices
  and the landmarks (names unchanged: the medial epicondyle stays medial), with every face's
  winding reversed so normals stay outward and volumes positive;
* world frame: ``W = mirror_matrix(2)``, ``z -> -z`` of the EOS world (z vertical). This is the one
  reflection that leaves both views' imaging geometry unchanged: the EOS sources are vertical lines
  at ``(-f, 0, z)`` and ``(0, -f, z)`` and the pinhole source lies at height 0, all mapped onto
  themselves, so a mirrored world projects exactly to ``(u, -v)`` in both views under every
  projection model. Mirroring world y instead (the patient's left-right in the frontal view) would
  flip frontal ``u`` but move the lateral source to ``y = +f``, which the lateral perspective does
  not allow. So outlines are mirrored by ``v -> -v`` in both views, ``u`` unchanged.

A registered pose of a mirrored bone is then ``T_world'_bone' = W @ T_world_bone @ M`` (a proper
rigid transform, det +1), and relative poses are ``M @ T_a_b @ M``: exactly the kinematics of the
right knee that mirrors the subject's. Both matrices are their own inverse, so the original
left-knee results are recovered by applying them again. The matrices are recorded in
``outlines.json`` and ``import_report.json`` (``mirror``).

Failure
-------
Every problem a researcher can fix raises :class:`~kneepipe.errors.InputError` naming the file, what
is wrong and what to do. Everything is read and validated in memory first, then written into a
temporary folder ``import/.<subject>.tmp-*`` that is renamed onto ``import/<subject>``: a failed
subject leaves no partial output (a previous complete output, if any, is left untouched).
"""

from __future__ import annotations

import dataclasses
import os
import shutil
import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import trimesh
import yaml

from .. import __version__, sanity
from ..config import BONES, SIDES, VIEWS, StudyConfig
from ..errors import InputError
from ..geometry.transforms import mirror_matrix
from ..io.atomic import write_json
from ..io.canonical_outlines import write_canonical_outlines
from ..io.landmarks import read_landmarks
from ..io.meshes import MeshReport, decimated, read_mesh, write_mesh
from ..io.outlines import Outline, read_outline
from ..kinematics.landmarks import LANDMARKS, estimate_landmarks
from ..log import get_logger
from ..paths import OUTLINE_SUFFIXES, StudyPaths, SubjectInputs
from .cache import StageConfig, stage_config

STAGE = "import"
PER_SUBJECT = True

log = get_logger("import")

MESH_MIRROR_AXIS = 2  # z of the MRI frame
WORLD_MIRROR_AXIS = 2  # z (vertical) of the EOS world


# ------------------------------------------------------------------------------------------
# stage API (docs/formats.md)
# ------------------------------------------------------------------------------------------
#: The config fields this stage reads (its cache key; kneepipe.stages.cache). ``raw.import``
#: tells whether study.yaml sets ``import.label_map`` itself.
READS = (
    "import_", "imaging", "poses", "subjects.side", "subjects.side_overrides", "raw.import",
)  # fmt: skip


def settings(cfg: StudyConfig) -> StageConfig:
    """The part of the study config this stage reads.

    Parameters
    ----------
    cfg : StudyConfig
        The validated study config.

    Returns
    -------
    StageConfig
        The read-only view of the fields in ``READS``; part of the stage's cache key.
    """
    return stage_config(cfg, READS, STAGE)


def inputs(cfg: StageConfig, paths: StudyPaths, subject: str) -> list[Path]:
    """Every input file of the subject except ``truth/``.

    Parameters
    ----------
    cfg : StageConfig
        This stage's settings (:func:`settings`); reading an undeclared field raises
        ``UndeclaredSetting``.
    paths : StudyPaths
        The study's input and output paths (:mod:`kneepipe.paths`).
    subject : str
        Subject id.

    Returns
    -------
    list of Path
        The files the stage reads for ``subject``; their hashes are part of the cache key.
    """
    return paths.inputs(subject).all_files()


def outputs(cfg: StageConfig, paths: StudyPaths, subject: str) -> list[Path]:
    """The canonical files written for ``subject``.

    Parameters
    ----------
    cfg : StageConfig
        This stage's settings (:func:`settings`); reading an undeclared field raises
        ``UndeclaredSetting``.
    paths : StudyPaths
        The study's input and output paths (:mod:`kneepipe.paths`).
    subject : str
        Subject id.

    Returns
    -------
    list of Path
        The files the stage writes for ``subject``; a unit re-runs when one is missing or modified.
    """
    return [
        *(paths.canonical_mesh(subject, b) for b in BONES),
        paths.canonical_outlines(subject),
        paths.canonical_landmarks(subject),
        paths.import_report(subject),
    ]


def run(cfg: StageConfig, paths: StudyPaths, subject: str) -> dict[str, Any]:
    """Import one subject; returns ``{"summary": one line, ...}``.

    Parameters
    ----------
    cfg : StageConfig
        This stage's settings (:func:`settings`); reading an undeclared field raises
        ``UndeclaredSetting``.
    paths : StudyPaths
        The study's input and output paths (:mod:`kneepipe.paths`).
    subject : str
        Subject id.

    Returns
    -------
    dict
        ``summary`` (one line), ``side``, ``mirrored``, ``n_outlines`` and ``n_repairs`` (mesh
        repairs made).

    Raises
    ------
    InputError
        For any bad input; nothing is written for the subject then.
    """
    imported = import_subject(cfg, paths, subject)
    _write_subject(paths, subject, imported)
    log.debug(imported.summary)  # the CLI prints the summary line
    return {
        "summary": imported.summary,
        "side": imported.side,
        "mirrored": imported.mirrored,
        "n_outlines": imported.n_outlines,
        "n_repairs": sum(len(r.repairs) for r in imported.reports.values()),
    }


# ------------------------------------------------------------------------------------------
# reading and validation (no writes)
# ------------------------------------------------------------------------------------------
@dataclass
class ImportedSubject:
    """One subject's canonical inputs, in memory, validated (frames: see the module docstring)."""

    subject: str
    side: str
    side_source: str
    mirrored: bool
    meshes: dict[str, trimesh.Trimesh]
    reports: dict[str, MeshReport]
    mesh_inputs: dict[str, dict[str, Any]]
    outlines: dict[str, dict[str, dict[str, Outline]]]
    landmarks: dict[str, dict[str, list[float]]]
    landmark_sources: dict[str, dict[str, str]]
    landmark_file: str | None
    volume: dict[str, Any] | None = None
    notes: list[str] = field(default_factory=list)
    spacing_mm: float = 0.5
    dicom: dict[str, dict[str, Any]] = field(default_factory=dict)

    @property
    def n_outlines(self) -> int:
        return sum(len(b) for v in self.outlines.values() for b in v.values())

    @property
    def summary(self) -> str:
        side = f"{self.side} knee" + (" (mirrored to right)" if self.mirrored else "")
        bones = ", ".join(
            f"{b} {r.n_vertices} v/{r.n_faces} f{'' if r.watertight else ' OPEN'}"
            for b, r in self.reports.items()
        )
        n_rep = sum(len(r.repairs) for r in self.reports.values())
        n_file = sum(v == "file" for s in self.landmark_sources.values() for v in s.values())
        n_auto = sum(v == "auto" for s in self.landmark_sources.values() for v in s.values())
        return (
            f"{self.subject}: {side}; {bones}; {self.n_outlines} outlines in "
            f"{len(self.outlines)} poses; landmarks {n_file} file + {n_auto} auto; "
            f"{n_rep} mesh repairs"
        )


def import_subject(cfg: StageConfig, paths: StudyPaths, subject: str) -> ImportedSubject:
    """Read and validate every input of ``subject``; return the canonical data in memory.

    Parameters
    ----------
    cfg : StageConfig
        This stage's settings (:func:`settings`); reading an undeclared field raises
        ``UndeclaredSetting``.
    paths : StudyPaths
        The study's input and output paths (:mod:`kneepipe.paths`).
    subject : str
        Subject id.

    Returns
    -------
    ImportedSubject
        Meshes (MRI frame, mm; a left knee mirrored z -> -z), outlines (detector mm at the
        isocentre, ``(u, v)``; mirrored v -> -v), landmarks (bone mesh frame, mm) and their
        sources, the import reports and notes.

    Raises
    ------
    InputError
        The first problem found (file, what is wrong, what to do).
    """
    inp = paths.inputs(subject)
    if not inp.folder.is_dir():
        raise InputError(
            inp.folder,
            "subject folder not found",
            "check subjects.root and subjects.ids in study.yaml",
        )
    side, side_source, notes = _resolve_side(cfg, inp, subject)
    mirrored = side == "left"
    meshes, reports, mesh_inputs, volume = _read_meshes(cfg, inp)
    dicom: dict[str, dict[str, Any]] = {}
    outlines = _read_outlines(cfg, inp, dicom)
    raw_landmarks, lm_file = _read_file_landmarks(inp)

    M = mirror_matrix(MESH_MIRROR_AXIS)
    if mirrored:
        for bone, mesh in meshes.items():
            mesh = trimesh.Trimesh(
                mesh.vertices @ M[:3, :3].T, mesh.faces[:, ::-1], process=False, validate=False
            )
            meshes[bone] = mesh
            _update_bbox(reports[bone], mesh)
        outlines = {
            p: {v: {b: o.mirrored_v() for b, o in bo.items()} for v, bo in vb.items()}
            for p, vb in outlines.items()
        }
        raw_landmarks = {
            b: {n: p @ M[:3, :3].T for n, p in d.items()} for b, d in raw_landmarks.items()
        }
    _check_file_landmarks(raw_landmarks, meshes, lm_file)
    outlines = _checked_outlines(outlines, meshes, inp, cfg.import_.outline_spacing_mm)
    landmarks, sources = _complete_landmarks(raw_landmarks, meshes, lm_file, inp)
    return ImportedSubject(
        subject=subject,
        side=side,
        side_source=side_source,
        mirrored=mirrored,
        meshes=meshes,
        reports=reports,
        mesh_inputs=mesh_inputs,
        outlines=outlines,
        landmarks=landmarks,
        landmark_sources=sources,
        landmark_file=lm_file.name if lm_file else None,
        volume=volume,
        notes=notes,
        spacing_mm=cfg.import_.outline_spacing_mm,
        dicom=dicom,
    )


def mirror_record() -> dict[str, Any]:
    """How a left knee was mirrored (stored in outlines.json and import_report.json).

    Returns
    -------
    dict
        JSON-ready: the mesh and world mirror matrices (4x4 nested lists), what happens to the
        outlines and poses, and how to undo it.
    """
    return {
        "mesh": {
            "axis": "z",
            "T_canonical_input": mirror_matrix(MESH_MIRROR_AXIS).tolist(),
            "faces": "winding reversed",
        },
        "world": {"axis": "z", "T_mirroredworld_world": mirror_matrix(WORLD_MIRROR_AXIS).tolist()},
        "outlines": "v -> -v in both views, u unchanged",
        "poses": "T_world'_bone' = W @ T_world_bone @ M; relative poses M @ T_a_b @ M",
        "undo": "apply the same matrices again (each is its own inverse)",
    }


def _resolve_side(cfg: StageConfig, inp: SubjectInputs, subject: str) -> tuple[str, str, list[str]]:
    notes: list[str] = []
    yaml_side = None
    if inp.subject_yaml.is_file():
        try:
            doc = yaml.safe_load(inp.subject_yaml.read_text(encoding="utf-8"))
        except (yaml.YAMLError, UnicodeDecodeError, OSError) as exc:
            raise InputError(
                inp.subject_yaml,
                f"not valid YAML ({type(exc).__name__})",
                "fix the file, e.g. 'side: left'",
            ) from None
        if doc is not None and not isinstance(doc, dict):
            raise InputError(
                inp.subject_yaml, "expected a mapping such as 'side: left'", "fix the file"
            )
        yaml_side = (doc or {}).get("side")
        if yaml_side is not None and yaml_side not in SIDES:
            raise InputError(
                inp.subject_yaml,
                f"side must be right or left, got {yaml_side!r}",
                "write 'side: right' or 'side: left'",
                field="side",
            )
    override = cfg.subjects.side_overrides.get(subject)
    if override is not None:
        if yaml_side is not None and yaml_side != override:
            notes.append(
                f"subject.yaml says {yaml_side}; study.yaml side_overrides says {override} (used)"
            )
        return override, "study.yaml subjects.side_overrides", notes
    if yaml_side is not None:
        return yaml_side, "subject.yaml", notes
    return cfg.subjects.side, "study.yaml subjects.side", notes


def _read_meshes(
    cfg: StageConfig, inp: SubjectInputs
) -> tuple[
    dict[str, trimesh.Trimesh],
    dict[str, MeshReport],
    dict[str, dict[str, Any]],
    dict[str, Any] | None,
]:
    from ..io.volumes import read_label_volume, surface_from_labels, volume_info

    meshes: dict[str, trimesh.Trimesh] = {}
    reports: dict[str, MeshReport] = {}
    mesh_inputs: dict[str, dict[str, Any]] = {}
    volume = None
    volume_path = None
    for bone in BONES:
        path = inp.mesh(bone)
        if path is not None:
            meshes[bone], reports[bone] = read_mesh(path, bone=bone)
            mesh_inputs[bone] = {"kind": "mesh", "file": path.name}
            _decimate(meshes, reports, bone, cfg.import_.max_faces)
            continue
        if volume is None:
            volume_path = inp.label_volume()
            if volume_path is None:
                close = inp.mesh_suggestions(bone)
                hint = f" (did you mean {' or '.join(close)}?)" if close else ""
                raise InputError(
                    inp.mri_dir,
                    f"no surface for the {bone}: no {bone}.stl|.ply|.obj|.off (any case; "
                    f"{bone}_<anything> too) and no label volume (labels.nii.gz, labels.nii, "
                    f"labels.nrrd){hint}",
                    f"add the {bone} mesh or a label volume",
                )
            volume = read_label_volume(volume_path)
        label, segment = _label_for(cfg, volume, bone, volume_path)
        if label is None:
            raise InputError(
                volume_path,
                f"no label value is configured for the {bone}",
                f"set import.label_map.{bone} in study.yaml",
                field=f"import.label_map.{bone}",
            )
        meshes[bone], reports[bone] = surface_from_labels(
            volume,
            label,
            bone=bone,
            smoothing_iterations=cfg.import_.smoothing_iterations,
            path=volume_path,
        )
        mesh_inputs[bone] = {"kind": "label_volume", "file": volume_path.name, "label": label}
        if segment is not None:
            mesh_inputs[bone]["segment"] = segment
        _decimate(meshes, reports, bone, cfg.import_.max_faces)
    info = volume_info(volume) if volume is not None else None
    return meshes, reports, mesh_inputs, info


def _label_for(
    cfg: StageConfig, volume: Any, bone: str, path: Path
) -> tuple[int | None, str | None]:
    """The bone's label value (and segment name): by segment name in a 3D Slicer segmentation
    unless study.yaml sets ``import.label_map`` itself, else from ``import.label_map``."""
    explicit = "label_map" in ((cfg.raw or {}).get("import") or {})
    if volume.segments and not explicit:
        hit = volume.label_of(bone)
        if hit is None:
            names = ", ".join(f"{n!r} ({v})" for n, v in volume.segments.items())
            raise InputError(
                path,
                f"no segment (or more than one) is named for the {bone}: segments {names}",
                f"name the {bone}'s segment '{bone.capitalize()}' in 3D Slicer, or set "
                f"import.label_map.{bone} to its label value in study.yaml",
                field=f"import.label_map.{bone}",
            )
        return hit
    return cfg.import_.label_map.get(bone), None


def _decimate(
    meshes: dict[str, trimesh.Trimesh], reports: dict[str, MeshReport], bone: str, max_faces: int
) -> None:
    """Decimate the bone's surface above ``import.max_faces`` (recorded as a repair)."""
    mesh, note = decimated(meshes[bone], max_faces)
    if note is None:
        return
    meshes[bone] = mesh
    rep = reports[bone]
    rep.repairs.append(note)
    rep.n_vertices, rep.n_faces = len(mesh.vertices), len(mesh.faces)
    rep.volume_mm3 = float(mesh.volume) if mesh.is_watertight else None
    _update_bbox(rep, mesh)


def _read_outlines(
    cfg: StageConfig, inp: SubjectInputs, dicom: dict[str, dict[str, Any]]
) -> dict[str, dict[str, dict[str, Outline]]]:
    out: dict[str, dict[str, dict[str, Outline]]] = {}
    suffixes = "/".join(OUTLINE_SUFFIXES)
    for pose in cfg.active_poses:
        pose_dir = inp.eos_dir / pose
        if not pose_dir.is_dir():
            raise InputError(
                pose_dir,
                f"pose folder for active pose {pose} is missing",
                f"add eos/{pose}/ with <view>_<bone>{suffixes} for every view "
                "and bone, or set the pose's role to 'ignore' in study.yaml",
            )
        missing = [(v, b) for v in VIEWS for b in BONES if inp.outline(pose, v, b) is None]
        if missing:
            hints = [
                f"{v}_{b} (did you mean {' or '.join(close)}?)" if close else f"{v}_{b}"
                for v, b in missing
                for close in [inp.outline_suggestions(pose, v, b)]
            ]
            raise InputError(
                pose_dir,
                f"missing outline(s) {', '.join(hints)} (looked for {suffixes}, any case)",
                "add the outline of every bone in both views, or set the pose's "
                "role to 'ignore' in study.yaml",
            )
        out[pose] = {}
        for view in VIEWS:
            out[pose][view] = {}
            geo = getattr(cfg.imaging, view)
            pixel_mm = _dicom_pixel_mm(inp, pose, view, geo, dicom)
            for bone in BONES:
                path = inp.outline(pose, view, bone)
                out[pose][view][bone] = read_outline(
                    path,
                    default_pixel_mm=pixel_mm,
                    mask_pixel_mm=cfg.import_.mask_pixel_mm,
                    spacing_mm=cfg.import_.outline_spacing_mm,
                    view=view,
                    bone=bone,
                    pose=pose,
                )
    return out


#: Largest difference (mm) between a DICOM distance tag and study.yaml's imaging geometry.
DICOM_DISTANCE_TOLERANCE_MM = 1.0


def _dicom_pixel_mm(
    inp: SubjectInputs, pose: str, view: str, geo: Any, record: dict[str, dict[str, Any]]
) -> float:
    """Pixel size (mm at the isocentre) for px outlines and masks of one view.

    With ``eos/<pose>/<view>.dcm`` present: its pixel spacing (PixelSpacing, else
    ImagerPixelSpacing * f / D), after checking that its source-to-isocentre and source-to-
    detector distances agree with study.yaml (registration uses study.yaml's geometry, so a
    mismatch would silently mis-scale every pose). Only the allow-listed geometry is recorded;
    no patient attribute is ever read. Without a DICOM file: study.yaml ``pixel_mm``.
    """
    path = inp.eos_dicom(pose, view)
    if not path.is_file():
        return geo.pixel_mm
    from ..io.dicom import read_eos_dicom

    info, _ = read_eos_dicom(path)
    for tag, got, want, key in (
        (
            "DistanceSourceToIsocenter",
            info.source_isocentre_mm,
            geo.source_isocentre_mm,
            "source_isocentre_mm",
        ),
        (
            "DistanceSourceToDetector",
            info.source_detector_mm,
            geo.source_detector_mm,
            "source_detector_mm",
        ),
    ):
        if got is not None and abs(got - want) > DICOM_DISTANCE_TOLERANCE_MM:
            raise InputError(
                path,
                f"{tag} is {got:g} mm but study.yaml imaging.{view}.{key} is {want:g} mm",
                f"set imaging.{view}.{key}: {got:g} in study.yaml",
                field=tag,
            )
    record.setdefault(pose, {})[view] = info.to_dict()
    pixel = info.isocentre_pixel_mm()
    return geo.pixel_mm if pixel is None else pixel


# ------------------------------------------------------------------------------------------
# input sanity (kneepipe.sanity): can these outlines be these bones?
# ------------------------------------------------------------------------------------------
def _checked_outlines(
    outlines: dict[str, dict[str, dict[str, Outline]]],
    meshes: dict[str, trimesh.Trimesh],
    inp: SubjectInputs,
    spacing_mm: float,
) -> dict[str, dict[str, dict[str, Outline]]]:
    """Refuse outlines of the wrong size or of another bone; cut out straight cut-end jumps.

    Raises
    ------
    InputError
        An outline whose extent cannot be its bone's
        (:func:`kneepipe.sanity.outline_extent_problem`) or a bone whose two views disagree in
        height (:func:`kneepipe.sanity.view_consistency_problem`).
    """
    for pose, by_view in outlines.items():
        for view, by_bone in by_view.items():
            for bone, ol in by_bone.items():
                path = inp.outline(pose, view, bone)
                problem = sanity.outline_extent_problem(
                    ol.polylines_mm, meshes[bone].vertices, bone
                )
                if problem:
                    raise InputError(
                        path,
                        problem,
                        "pixel coordinates must be marked as such (JSON units 'px' with pixel_mm, "
                        "or CSV columns u_px, v_px); otherwise check that the file holds this "
                        "bone's outline",
                    )
                if bone != "patella":
                    by_bone[bone] = _without_cut_end_jump(ol, spacing_mm, path)
        for bone in BONES:
            f, lat = by_view["frontal"][bone], by_view["lateral"][bone]
            problem = sanity.view_consistency_problem(
                (f.polylines_mm, f.closed), (lat.polylines_mm, lat.closed)
            )
            if problem:
                raise InputError(
                    inp.eos_dir / pose,
                    f"the {bone} outlines of the two views cannot be one bone: {problem}",
                    f"check that frontal_{bone} and lateral_{bone} hold the {bone} of pose "
                    f"{pose} (outlines of two bones or two poses swapped?)",
                )
    return outlines


def _without_cut_end_jump(ol: Outline, spacing_mm: float, path: Path | None) -> Outline:
    """The outline with a straight stretch across its cut end cut out (noted), or as it is."""
    polys: list[np.ndarray] = []
    notes = list(ol.notes)
    closed = ol.closed
    for k, P in enumerate(ol.polylines_mm):
        run = sanity.cut_end_jump(P, ol.closed, spacing_mm)
        if run is None:
            polys.append(P)
            continue
        length = float(np.linalg.norm(P[(run[1] - 1) % len(P)] - P[run[0] % len(P)]))
        note = (
            f"polyline {k}: a {length:.0f} mm straight stretch with the outline turning back at "
            "both ends (traced across the cut end of the MRI field of view) was cut out; the "
            "outline is open there"
        )
        notes.append(note)
        log.warning("%s: %s", path if path is not None else ol.source, note)
        polys += sanity.split_at(P, run, ol.closed)
        closed = False
    if len(notes) == len(ol.notes):
        return ol
    return dataclasses.replace(ol, polylines_mm=polys, closed=closed, notes=notes)


def _check_file_landmarks(
    raw: dict[str, dict[str, np.ndarray]], meshes: dict[str, trimesh.Trimesh], lm_file: Path | None
) -> None:
    """Refuse landmarks off their bone or joint centres at an impossible distance (every one)."""
    problems = sanity.landmark_distance_problems(raw, meshes)
    problems += sanity.joint_centre_problems(raw, meshes)
    if not problems:
        return
    causes = list(dict.fromkeys(p.cause for p in problems))
    raise InputError(
        lm_file,
        "; ".join(p.problem for p in problems),
        "; ".join(causes),
        field=", ".join(f"{p.bone}.{p.name}" for p in problems),
    )


# ------------------------------------------------------------------------------------------
# landmarks
# ------------------------------------------------------------------------------------------
def _read_file_landmarks(
    inp: SubjectInputs,
) -> tuple[dict[str, dict[str, np.ndarray]], Path | None]:
    path = inp.landmarks()
    if path is None:
        return {}, None
    try:
        raw = read_landmarks(path)
    except InputError:
        raise
    except (ValueError, KeyError, TypeError, OSError) as exc:
        raise InputError(
            path,
            f"cannot read the landmarks ({type(exc).__name__}: {str(exc)[:120]})",
            "fix the landmark file",
        ) from None
    known = LANDMARKS
    out: dict[str, dict[str, np.ndarray]] = {}
    for bone, entries in raw.items():
        if bone not in known:
            raise InputError(
                path, f"unknown bone {bone!r}", f"use one of {', '.join(known)}", field=str(bone)
            )
        out[bone] = {}
        for name, point in entries.items():
            if name not in known[bone]:
                raise InputError(
                    path,
                    f"unknown landmark {bone}.{name}",
                    f"use one of {', '.join(known[bone])}",
                    field=f"{bone}.{name}",
                )
            p = np.asarray(point, dtype=float).reshape(-1, 3).mean(axis=0)
            if not np.all(np.isfinite(p)):
                raise InputError(
                    path,
                    f"landmark {bone}.{name} has NaN or inf coordinates",
                    "fix or remove the landmark",
                    field=f"{bone}.{name}",
                )
            out[bone][name] = p
    return out, path


def _complete_landmarks(
    raw: dict[str, dict[str, np.ndarray]],
    meshes: dict[str, trimesh.Trimesh],
    lm_file: Path | None,
    inp: SubjectInputs,
) -> tuple[dict[str, dict[str, list[float]]], dict[str, dict[str, str]]]:
    landmarks: dict[str, dict[str, list[float]]] = {}
    sources: dict[str, dict[str, str]] = {}
    for bone in BONES:
        given = raw.get(bone, {})
        pts: dict[str, np.ndarray] = dict(given)
        src = dict.fromkeys(given, "file")
        try:
            auto_pts, auto_src = estimate_landmarks(
                bone,
                np.asarray(meshes[bone].vertices),
                np.asarray(meshes[bone].faces),
                known=dict(given),
            )
        except InputError as exc:  # the estimator leaves path None: name the file to edit
            where = lm_file if lm_file is not None else inp.folder / "landmarks.json"
            raise InputError(where, exc.problem, exc.fix, exc.field) from None
        for name, p in auto_pts.items():
            if name not in given:
                pts[name] = np.asarray(p, dtype=float)
                src[name] = auto_src.get(name, "auto")
        landmarks[bone] = {n: [float(x) for x in p] for n, p in pts.items()}
        sources[bone] = src
    return landmarks, sources


# ------------------------------------------------------------------------------------------
# writing
# ------------------------------------------------------------------------------------------
def _update_bbox(report: MeshReport, mesh: trimesh.Trimesh) -> None:
    lo, hi = mesh.vertices.min(axis=0), mesh.vertices.max(axis=0)
    report.bbox_min_mm = [float(x) for x in lo]
    report.bbox_max_mm = [float(x) for x in hi]


def report_dict(imported: ImportedSubject) -> dict[str, Any]:
    """The JSON content of ``import_report.json``.

    Parameters
    ----------
    imported : ImportedSubject
        The subject as :func:`import_subject` returned it.

    Returns
    -------
    dict
        JSON-ready: side and mirroring, per-bone mesh reports, per-outline source, units,
        point count and length (mm), DICOM fields, landmark sources, notes and the summary line.
    """
    meshes = {}
    for bone, rep in imported.reports.items():
        meshes[bone] = {
            **imported.mesh_inputs[bone],
            **rep.to_dict(),
            "frame": "MRI frame mirrored z -> -z" if imported.mirrored else "MRI frame",
        }
    outlines = {
        pose: {
            view: {
                bone: {
                    "source": o.source,
                    "units": o.units,
                    "pixel_mm": o.pixel_mm,
                    "closed": o.closed,
                    "n_polylines": len(o.polylines_mm),
                    "n_points": o.n_points,
                    "length_mm": float(sum(_length(p, o.closed) for p in o.polylines_mm)),
                    "notes": o.notes,
                }
                for bone, o in bo.items()
            }
            for view, bo in vb.items()
        }
        for pose, vb in imported.outlines.items()
    }
    return {
        "subject": imported.subject,
        "kneepipe_version": __version__,
        "side": imported.side,
        "side_source": imported.side_source,
        "mirrored": imported.mirrored,
        "mirror": mirror_record() if imported.mirrored else None,
        "meshes": meshes,
        "label_volume": imported.volume,
        "outlines": outlines,
        "outline_spacing_mm": imported.spacing_mm,
        "dicom": imported.dicom,
        "landmarks": {"file": imported.landmark_file, "source": imported.landmark_sources},
        "notes": imported.notes,
        "summary": imported.summary,
    }


def outlines_dict(imported: ImportedSubject) -> dict[str, Any]:
    """The JSON content of ``outlines.json``.

    Parameters
    ----------
    imported : ImportedSubject
        The subject as :func:`import_subject` returned it.

    Returns
    -------
    dict
        JSON-ready ``{"outlines": {pose: {view: {bone: ...}}}, "mirrored", "mirror", "units":
        "mm", "frame": "detector_isocentre", "spacing_mm"}``.
    """
    return {
        "outlines": {
            pose: {
                view: {bone: o.to_canonical() for bone, o in bo.items()} for view, bo in vb.items()
            }
            for pose, vb in imported.outlines.items()
        },
        "mirrored": imported.mirrored,
        "mirror": mirror_record() if imported.mirrored else None,
        "units": "mm",
        "frame": "detector_isocentre",
        "spacing_mm": imported.spacing_mm,
    }


def _length(p: np.ndarray, closed: bool) -> float:
    q = np.vstack([p, p[:1]]) if closed else p
    return float(np.linalg.norm(np.diff(q, axis=0), axis=1).sum())


def _write_subject(paths: StudyPaths, subject: str, imported: ImportedSubject) -> None:
    """Write into ``import/.<subject>.tmp-*`` and rename it onto ``import/<subject>``."""
    final = paths.import_dir(subject)
    parent = final.parent
    parent.mkdir(parents=True, exist_ok=True)
    for pattern in (f".{subject}.tmp-*", f".{subject}.old-*"):  # left by a killed run
        for stale in parent.glob(pattern):
            shutil.rmtree(stale, ignore_errors=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{subject}.tmp-", dir=parent))
    os.chmod(tmp, 0o777 & ~_umask())  # mkdtemp makes it private (0700); outputs are not
    try:
        # the same file names as the final folder, inside the temporary folder
        for bone in BONES:
            write_mesh(tmp / paths.canonical_mesh(subject, bone).name, imported.meshes[bone])
        write_canonical_outlines(tmp / paths.canonical_outlines(subject).name,
                                 outlines_dict(imported))
        write_json(
            tmp / paths.canonical_landmarks(subject).name,
            {"units": "mm", "landmarks": imported.landmarks, "source": imported.landmark_sources},
        )
        write_json(tmp / paths.import_report(subject).name, report_dict(imported))
        old = None
        if final.exists():
            old = Path(tempfile.mkdtemp(prefix=f".{subject}.old-", dir=parent)) / subject
            os.replace(final, old)
        try:
            os.replace(tmp, final)
        except BaseException:
            if old is not None:
                os.replace(old, final)
            raise
        if old is not None:
            shutil.rmtree(old.parent, ignore_errors=True)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise


def _umask() -> int:
    mask = os.umask(0o022)
    os.umask(mask)
    return mask
