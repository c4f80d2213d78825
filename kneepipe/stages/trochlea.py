"""Stage 3, ``kneepipe trochlea``: femoral surface selections, cylinder fits and joint axes.

Reads (per subject)
    ``import/<s>/femur.ply``, ``patella.ply``, ``tibia.ply`` (canonical meshes, mm, right knee),
    ``import/<s>/landmarks.json`` (femur ``medial_epicondyle``, ``lateral_epicondyle``,
    ``hip_centre``), ``register/<s>/<pose>.json`` (``bones.<bone>.T_world_bone``) and, when present,
    the user override ``<subjects.root>/<s>/selections.json``.
Writes (atomically)
    ``trochlea/<s>/fits.json``, ``selections.json`` and ``qc.png``.

Poses: the calibration poses sorted by nominal flexion; the lowest is the extension pose (EFC,
tf_extension), the highest the flexion pose (FFC, tf_flexion). The hinge surfaces are the union of
the patellar contact regions over the hinge poses (``trochlea.hinge_poses``; see below). The
selection and fitting rules are in :mod:`kneepipe.trochlea.selection` and
:mod:`kneepipe.trochlea.axes`.

Hinge poses (``trochlea.hinge_poses``). ``"all"`` (default; the paper's hinge covers the
trochlear surface the patella visits, and ``truth/trochlea.json`` of ``kneepipe synth`` is
defined the same way) uses every active pose with a registration file; ``"calibration"`` uses
only the calibration poses, so that no evaluation pose informs a model that is later evaluated
at it.

Fits. Each surface gets the free multi-start cylinder of :func:`kneepipe.trochlea.axes.fit_facet`
unless its free fit is anatomically implausible (radius, angle to the epicondylar axis, axis
SD; per-axis limits ``FALLBACK_LIMITS``; or concave, its axis outside the bone) or its axis
is in ``ML_CONSTRAINED_AXES`` (ffc and the condylar axes); then the axis is fixed to the
epicondylar (ML) direction (policy: :func:`kneepipe.trochlea.axes.fit_policy`).
``fits.json`` records per surface ``"fit": "free" | "ml_constrained"``, ``"fit_reason"`` and the
rejected ``"free_fit"``; a fallback is also listed in ``"warnings"``.

Margins. Each side (medial, lateral) of each surface is selected within its own smallest gap +
``trochlea.gap_margin_mm`` (a patella riding laterally at EOS_0 is farther from the medial facet);
a side whose dense patch (after the condylar window) covers less than
``trochlea.min_patch_area_mm2`` (150 mm^2) is widened through ``trochlea.margin_steps_mm`` and
cut back to the margin at which it just covers that area (the vertex count plays no part); gaps
and margins used are recorded per side in ``selections.json`` (rules 1b-1c and 5-6 of
:mod:`kneepipe.trochlea.selection`; a side facing nothing at a pose has ``side_gap_mm`` and
``threshold_mm`` null). Every selection setting is a field of ``trochlea`` (docs/config.md),
read in :func:`select_and_fit`.

Fit points. Automatic surfaces are fitted to their dense Phong samples (selection rule 6);
``fits.json`` records per surface ``"fit_points": "dense" | "vertices"``. ``"vertices"`` (the
selected femur vertices and their normals) is used for user selections and whenever a surface
has fewer dense samples than selected vertices (not expected: then it is also listed in
``"warnings"``).

Pure entry point: :func:`select_and_fit` (meshes, relative poses and landmarks in, selections,
fits and axes out), used by :func:`run` and by the benchmark with the synthetic TRUE poses.

User selections (``<subject input folder>/selections.json``)::

    {
      "units": "mm",
      "surfaces": {
        "hinge_medial":  {"vertex_ids": [102, 103, 250]},
        "hinge_lateral": {"mesh": "hinge_lateral.stl", "tolerance_mm": 0.25},
        "efc_medial":    {"points": [[x, y, z], ...], "tolerance_mm": 0.25}
      }
    }

Surface names are those of ``kneepipe.trochlea.SURFACE_NAMES``; any subset may be given and the
rest stay automatic. ``vertex_ids`` index the CANONICAL femur mesh (``import/<s>/femur.ply``);
``mesh`` (a patch exported from e.g. 3-Matic, path relative to the subject folder) and ``points``
are in the canonical femur frame (mm; for a left knee, after import's mirroring) and select the
femur vertices within ``tolerance_mm`` (default 0.25) of the patch surface (of the points).
"""

from __future__ import annotations

import dataclasses
import difflib
import json
import time
import warnings
from pathlib import Path
from typing import Any

import numpy as np
import trimesh

from ..errors import InputError
from ..geometry.fits import FitWarning
from ..geometry.mesh import Surface
from ..geometry.transforms import relative_transform
from ..io.artefacts import read_json_artefact, read_registered_pose
from ..io.atomic import write_figure, write_json
from ..io.meshes import read_canonical_surface
from ..io.trochlea_fits import write_trochlea_fits
from ..trochlea.axes import (
    AXIS_SURFACES,
    CENTRE_SENSITIVITY_WARN_MM_PER_MM,
    SURFACE_NAMES,
    FacetFit,
    axes_from_facets,
    centre_margin_sensitivity,
    fit_facet,
    fit_policy,
)
from ..trochlea.selection import (
    SurfaceSelection,
    select_surfaces,
    vertex_ids_from_patch,
)
from .cache import StageConfig, stage_config

STAGE = "trochlea"
PER_SUBJECT = True

#: The user override file in a subject's input folder (schema in the module docstring).
USER_SELECTIONS = "selections.json"


# ------------------------------------------------------------------------------------------
# contract
# ------------------------------------------------------------------------------------------
def _calibration_pair(cfg: Any) -> tuple[str, str]:
    cal = sorted(cfg.calibration_poses, key=lambda p: cfg.poses[p].nominal_flexion_deg)
    if len(cal) < 2:
        raise InputError(
            cfg.config_path,
            f"the trochlea stage needs two calibration poses (extension and flexion), got {cal}",
            "give two poses role: calibration in study.yaml (default EOS_0 and EOS_90)",
            "poses",
        )
    return cal[0], cal[-1]


#: The config fields this stage reads (its cache key; kneepipe.stages.cache).
READS = ("trochlea", "poses")


def settings(cfg: Any) -> StageConfig:
    """The part of the study config this stage reads, validated.

    Parameters
    ----------
    cfg : StudyConfig
        The study config.

    Returns
    -------
    StageConfig
        The read-only view of :data:`READS` (``trochlea``, ``poses``) that the runner hands to
        :func:`inputs`, :func:`outputs` and :func:`run` (the stage's cache key).

    Raises
    ------
    InputError
        Fewer than two calibration poses.
    """
    view = stage_config(cfg, READS, STAGE)
    _calibration_pair(view)
    return view


def _hinge_pose_names(cfg: Any, paths: Any, subject: str) -> list[str]:
    ext, flex = _calibration_pair(cfg)
    if cfg.trochlea.hinge_poses == "calibration":
        names = [p for p in cfg.active_poses if p in cfg.calibration_poses]
    else:
        names = [
            p
            for p in cfg.active_poses
            if p in (ext, flex) or paths.registered_pose(subject, p).is_file()
        ]
    return names


def inputs(cfg: Any, paths: Any, subject: str) -> list[Path]:
    """The files the stage reads for one subject (hashed for its cache key).

    Parameters
    ----------
    cfg : StageConfig
        :func:`settings` of the study config.
    paths : StudyPaths
        The study's paths.
    subject : str
        Subject id.

    Returns
    -------
    list of Path
        The canonical femur, patella and tibia meshes and landmarks, the registered poses of the
        hinge and calibration poses and, when present, the user selections file and the patch
        meshes it names.
    """
    files = [paths.canonical_mesh(subject, b) for b in ("femur", "patella", "tibia")]
    files.append(paths.canonical_landmarks(subject))
    ext, flex = _calibration_pair(cfg)
    poses = list(dict.fromkeys([*_hinge_pose_names(cfg, paths, subject), ext, flex]))
    files += [paths.registered_pose(subject, p) for p in poses]
    user = paths.inputs(subject).folder / USER_SELECTIONS
    if user.is_file():
        files.append(user)
        files += _user_mesh_files(user)
    return files


def outputs(cfg: Any, paths: Any, subject: str) -> list[Path]:
    """The files the stage writes for one subject.

    Parameters
    ----------
    cfg : StageConfig
        :func:`settings` of the study config.
    paths : StudyPaths
        The study's paths.
    subject : str
        Subject id.

    Returns
    -------
    list of Path
        ``trochlea/<s>/fits.json``, ``selections.json`` and ``qc.png``.
    """
    return [
        paths.trochlea_fits(subject),
        paths.trochlea_selections(subject),
        paths.trochlea_qc(subject),
    ]


# ------------------------------------------------------------------------------------------
# reading
# ------------------------------------------------------------------------------------------
def _load_surface(path: Path, bone: str) -> Surface:
    return read_canonical_surface(path, bone)


def _landmark(value: Any, path: Path, field: str) -> np.ndarray:
    arr = np.asarray(value, dtype=float)
    if arr.ndim == 2 and arr.shape[1] == 3 and len(arr):
        arr = arr.mean(axis=0)  # a patch: its mean is the landmark (docs/formats.md)
    if arr.shape != (3,) or not np.all(np.isfinite(arr)):
        raise InputError(path, f"expected [x, y, z] or a list of them, got {value!r}", "", field)
    return arr


def _femur_landmarks(path: Path) -> dict[str, np.ndarray]:
    data = read_json_artefact(path, "canonical landmarks", "run `kneepipe import` first")
    try:
        femur = data["landmarks"]["femur"]
    except (KeyError, TypeError) as exc:
        raise InputError(path, "no femur landmarks", "re-run import", "landmarks.femur") from exc
    out = {}
    for name in ("medial_epicondyle", "lateral_epicondyle", "hip_centre"):
        if name not in femur:
            raise InputError(
                path,
                f"femur landmark {name} is missing",
                "add it to the subject's landmarks file and re-run import",
                f"landmarks.femur.{name}",
            )
        out[name] = _landmark(femur[name], path, f"landmarks.femur.{name}")
    if np.linalg.norm(out["lateral_epicondyle"] - out["medial_epicondyle"]) < 1e-6:
        raise InputError(path, "medial and lateral epicondyles coincide", "", "landmarks.femur")
    return out


def _user_mesh_files(path: Path) -> list[Path]:
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
        return [
            path.parent / spec["mesh"]
            for spec in data.get("surfaces", {}).values()
            if isinstance(spec, dict) and isinstance(spec.get("mesh"), str)
        ]
    except (json.JSONDecodeError, UnicodeDecodeError, AttributeError):
        return []  # reported properly by _user_selections


def _user_selections(path: Path, femur: Surface) -> dict[str, SurfaceSelection]:
    """Parse and apply the user override file (schema in the module docstring)."""
    data = read_json_artefact(path, "user selections", "fix the JSON or remove the file")
    surfaces = data.get("surfaces") if isinstance(data, dict) else None
    if not isinstance(surfaces, dict):
        raise InputError(path, 'expected {"surfaces": {name: {...}}}', "see the schema", "surfaces")
    out: dict[str, SurfaceSelection] = {}
    n_vertices = len(femur.vertices)
    for name, spec in surfaces.items():
        field = f"surfaces.{name}"
        if name not in SURFACE_NAMES:
            close = difflib.get_close_matches(name, SURFACE_NAMES, n=1)
            hint = f"did you mean {close[0]!r}?" if close else f"use one of {list(SURFACE_NAMES)}"
            raise InputError(path, f"unknown surface {name!r}", hint, field)
        if (
            not isinstance(spec, dict)
            or sum(k in spec for k in ("vertex_ids", "mesh", "points")) != 1
        ):
            raise InputError(
                path, "give exactly one of vertex_ids, mesh or points", "see the schema", field
            )
        tol = float(spec.get("tolerance_mm", 0.25))
        if "vertex_ids" in spec:
            ids = np.asarray(spec["vertex_ids"])
            if ids.ndim != 1 or not np.issubdtype(ids.dtype, np.integer) or ids.size == 0:
                raise InputError(path, "vertex_ids must be a non-empty list of integers", "", field)
            if ids.min() < 0 or ids.max() >= n_vertices:
                raise InputError(
                    path,
                    f"vertex ids out of range 0..{n_vertices - 1}",
                    "ids index the canonical femur mesh import/<s>/femur.ply",
                    field,
                )
            ids = np.unique(ids.astype(np.int64))
            how = {"vertex_ids": int(ids.size)}
        elif "mesh" in spec:
            mpath = path.parent / str(spec["mesh"])
            if not mpath.is_file():
                raise InputError(mpath, "patch mesh is missing", "fix the path", field + ".mesh")
            try:
                patch = trimesh.load(mpath, process=False)
            except (ValueError, TypeError, OSError) as exc:
                raise InputError(mpath, f"cannot read the patch mesh: {exc}", "", field) from exc
            faces = getattr(patch, "faces", None)
            ids = vertex_ids_from_patch(
                femur,
                np.asarray(patch.vertices, float),
                None if faces is None else np.asarray(faces, np.int64),
                tolerance_mm=tol,
            )
            how = {"mesh": str(spec["mesh"]), "tolerance_mm": tol}
        else:
            pts = np.asarray(spec["points"], dtype=float)
            if pts.ndim != 2 or pts.shape[1] != 3 or len(pts) == 0:
                raise InputError(path, "points must be a non-empty list of [x, y, z]", "", field)
            ids = vertex_ids_from_patch(femur, pts, None, tolerance_mm=tol)
            how = {"points": len(pts), "tolerance_mm": tol}
        if ids.size == 0:
            raise InputError(
                path, "the selection matches no femur vertex", "check the frame", field
            )
        out[name] = SurfaceSelection(ids, "user", (), how)
    return out


# ------------------------------------------------------------------------------------------
# run
# ------------------------------------------------------------------------------------------
class SurfaceError(ValueError):
    """A surface that cannot be fitted: ``kind`` is ``"too_few"`` (points) or ``"fit"``."""

    def __init__(self, name: str, kind: str, message: str, selection: SurfaceSelection | None):
        super().__init__(message)
        self.name, self.kind, self.selection = name, kind, selection


def fit_points(femur: Surface, sel: SurfaceSelection | None) -> tuple[np.ndarray, np.ndarray, str]:
    """The points a surface is fitted to (femur mesh frame, mm).

    Parameters
    ----------
    femur : Surface
        Canonical femur mesh.
    sel : SurfaceSelection or None
        The surface's selection (None: no selection).

    Returns
    -------
    points, normals : (n, 3) float
        The dense samples of selection rule 6 and their outward unit normals when there are at
        least as many as selected vertices, else the selected vertices and their normals.
    kind : str
        ``"dense"`` or ``"vertices"`` (fits.json ``fit_points``).
    """
    if sel is None:
        return np.zeros((0, 3)), np.zeros((0, 3)), "vertices"
    if sel.dense_points is not None and len(sel.dense_points) >= len(sel.vertex_ids):
        return sel.dense_points, sel.dense_normals, "dense"
    return femur.vertices[sel.vertex_ids], femur.vertex_normals[sel.vertex_ids], "vertices"


def select_and_fit(
    femur: Surface,
    patella: Surface,
    tibia: Surface,
    T_femur_patella_by_pose: dict[str, np.ndarray],
    T_femur_tibia_by_pose: dict[str, np.ndarray],
    landmarks: dict[str, np.ndarray],
    *,
    extension_pose: str,
    flexion_pose: str,
    hinge_poses: list[str],
    settings: Any,
    user: dict[str, SurfaceSelection] | None = None,
) -> tuple[dict[str, SurfaceSelection], dict[str, FacetFit], dict, list[str]]:
    """The stage's computation without files: selections, facet fits and axes of one femur.

    Parameters
    ----------
    femur, patella, tibia : Surface
        Canonical meshes (each in its own mesh frame, mm).
    T_femur_patella_by_pose, T_femur_tibia_by_pose : dict of str to (4, 4) float
        Relative poses of the patella (every pose in ``hinge_poses`` and the two calibration
        poses) and of the tibia (the calibration poses) in the femur mesh frame (mm).
    landmarks : dict of str to (3,) float
        Femur ``medial_epicondyle``, ``lateral_epicondyle`` (femur mesh frame, mm).
    extension_pose, flexion_pose : str
        Calibration poses.
    hinge_poses : list of str
        Poses whose patellar contact forms the hinge surfaces.
    settings : TrochleaSettings
        ``cfg.trochlea``: the selection settings (``gap_margin_mm``, ``facing_angle_deg``,
        ``margin_steps_mm``, ``min_patch_area_mm2``, ``dense_spacing_mm``, ``tf_window_deg``,
        ``side_gap_search_mm``, ``notch_search_mm``) and the fit settings (``min_points``,
        ``robust``, ``axis_sd_warn_deg``, ``facet_rule``).
    user : dict of str to SurfaceSelection, optional
        User selections replacing the automatic ones.

    Returns
    -------
    selections, facets, axes, notes
        Per surface selection and :class:`FacetFit`, the axes (``axes_from_facets``) and the
        fit warnings (``"<surface>: <message>"``), femur mesh frame, mm.

    Raises
    ------
    SurfaceError
        A surface with no selected vertex or fewer than ``settings.min_points`` fitted points
        (dense samples or vertices, :func:`fit_points`), or whose fit fails.
    """
    st = settings
    lm = landmarks
    ext, flex = extension_pose, flexion_pose
    ml_dir = lm["lateral_epicondyle"] - lm["medial_epicondyle"]
    ml_dir = ml_dir / np.linalg.norm(ml_dir)
    user = user or {}
    selections = select_surfaces(
        femur,
        patella,
        tibia,
        T_femur_patella_by_pose,
        T_femur_tibia_by_pose,
        extension_pose=ext,
        flexion_pose=flex,
        ml_dir=ml_dir,
        gap_margin_mm=st.gap_margin_mm,
        facing_angle_deg=st.facing_angle_deg,
        hinge_poses=hinge_poses,
        min_points=st.min_points,
        margin_steps_mm=st.margin_steps_mm,
        min_area_mm2=st.min_patch_area_mm2,
        dense_spacing_mm=st.dense_spacing_mm,
        ml_midpoint=0.5 * (lm["medial_epicondyle"] + lm["lateral_epicondyle"]),
        tf_window_deg=st.tf_window_deg,
        side_gap_search_mm=st.side_gap_search_mm,
        notch_search_mm=st.notch_search_mm,
    )
    selections.update(user)

    facets: dict[str, FacetFit] = {}
    notes: list[str] = []
    for name in SURFACE_NAMES:
        sel = selections.get(name)
        n = 0 if sel is None else len(sel.vertex_ids)
        pts, nrm, kind = fit_points(femur, sel)
        what = "dense surface samples" if kind == "dense" else "femoral vertices"
        if sel is not None and sel.source == "auto" and kind == "vertices" and n:
            n_dense = 0 if sel.dense_points is None else len(sel.dense_points)
            notes.append(
                f"{name}: fitted to its {n} selected vertices: only {n_dense} dense samples"
            )
        if n == 0 or len(pts) < st.min_points:
            raise SurfaceError(
                name, "too_few", f"{len(pts)} {what} selected, need {st.min_points}", sel
            )
        options = dict(
            robust=st.robust,
            min_points=st.min_points,
            axis_sd_warn_deg=st.axis_sd_warn_deg,
            **fit_policy(name, st.facet_rule),
        )
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always", FitWarning)
            try:
                facets[name] = fit_facet(pts, nrm, ml_dir, **options)
            except ValueError as exc:
                raise SurfaceError(name, "fit", str(exc), sel) from exc
        notes += [f"{name}: {w.message}" for w in caught if issubclass(w.category, FitWarning)]
        if kind == "dense" and sel is not None and sel.dense_excess is not None:
            sens = centre_margin_sensitivity(
                pts, nrm, sel.dense_excess, ml_dir, facets[name], **options
            )
            facets[name] = dataclasses.replace(facets[name], centre_sensitivity_mm_per_mm=sens)
            if sens is not None and sens > CENTRE_SENSITIVITY_WARN_MM_PER_MM:
                notes.append(
                    f"{name}: the facet centre moves {sens:.1f} mm per mm of selection margin "
                    f"(> {CENTRE_SENSITIVITY_WARN_MM_PER_MM:g}): the patch extent pins it poorly"
                )
    axes = axes_from_facets(facets)
    return selections, facets, axes, notes


def run(cfg: Any, paths: Any, subject: str) -> dict:
    """Select, fit, write ``fits.json``, ``selections.json`` and ``qc.png`` of one subject.

    Parameters
    ----------
    cfg : StageConfig
        :func:`settings` of the study config.
    paths : StudyPaths
        The study's paths.
    subject : str
        Subject id.

    Returns
    -------
    dict
        Summary: ``subject``, ``surfaces`` (selected vertices per surface), the hinge axis's
        ``hinge_angle_to_epicondylar_deg`` (deg), ``warnings`` (list of str) and ``seconds``.

    Raises
    ------
    InputError
        A missing or unreadable input, a bad user selections file, or a surface with too few
        points or whose fit fails (naming the file to check and the fix).
    """
    t0 = time.perf_counter()
    st = cfg.trochlea
    ext, flex = _calibration_pair(cfg)
    femur = _load_surface(paths.canonical_mesh(subject, "femur"), "femur")
    patella = _load_surface(paths.canonical_mesh(subject, "patella"), "patella")
    tibia = _load_surface(paths.canonical_mesh(subject, "tibia"), "tibia")
    lm_path = paths.canonical_landmarks(subject)
    lm = _femur_landmarks(lm_path)
    ml_dir = lm["lateral_epicondyle"] - lm["medial_epicondyle"]
    ml_dir = ml_dir / np.linalg.norm(ml_dir)

    hinge_poses = _hinge_pose_names(cfg, paths, subject)
    T_femur_patella_by_pose: dict[str, np.ndarray] = {}
    T_femur_tibia_by_pose: dict[str, np.ndarray] = {}
    for pose in dict.fromkeys([*hinge_poses, ext, flex]):
        bones = ("femur", "patella", "tibia") if pose in (ext, flex) else ("femur", "patella")
        registered = read_registered_pose(paths.registered_pose(subject, pose), bones)
        T_world_bone = registered.T_world_bone
        T_femur_patella_by_pose[pose] = relative_transform(
            T_world_bone["femur"], T_world_bone["patella"]
        )
        if pose in (ext, flex):
            T_femur_tibia_by_pose[pose] = relative_transform(
                T_world_bone["femur"], T_world_bone["tibia"]
            )

    # User overrides are parsed first so that a bad file fails before the slow part.
    user_path = paths.inputs(subject).folder / USER_SELECTIONS
    user = _user_selections(user_path, femur) if user_path.is_file() else {}
    try:
        selections, facets, axes, notes = select_and_fit(
            femur,
            patella,
            tibia,
            T_femur_patella_by_pose,
            T_femur_tibia_by_pose,
            lm,
            extension_pose=ext,
            flexion_pose=flex,
            hinge_poses=hinge_poses,
            settings=st,
            user=user,
        )
    except SurfaceError as exc:
        sel = exc.selection
        if exc.kind == "too_few":
            raise InputError(
                paths.registered_pose(subject, sel.poses[0]) if sel and sel.poses else user_path,
                f"surface {exc.name}: {exc}",
                "check the registration of that pose, raise trochlea.gap_margin_mm, or give the "
                f"surface in {USER_SELECTIONS}",
                exc.name,
            ) from exc
        raise InputError(
            user_path
            if sel is not None and sel.source == "user"
            else paths.canonical_mesh(subject, "femur"),
            f"surface {exc.name}: cylinder fit failed: {exc}",
            f"inspect {paths.trochlea_qc(subject).name} or give the surface in {USER_SELECTIONS}",
            exc.name,
        ) from exc
    for note in notes:
        warnings.warn(f"{subject} trochlea {note}", FitWarning, stacklevel=2)

    fits_doc = {
        "units": "mm",
        "frame": "femur_mesh",
        "subject": subject,
        "ml_direction": ml_dir,
        "extension_pose": ext,
        "flexion_pose": flex,
        "hinge_poses": hinge_poses,
        "surfaces": {
            name: {**f.to_dict(), "fit_points": fit_points(femur, selections.get(name))[2]}
            for name, f in facets.items()
        },
        "axes": axes,
        "warnings": notes,
    }
    sel_doc = {
        "units": "mm",
        "frame": "femur_mesh",
        "mesh": "import/<subject>/femur.ply vertex ids",
        "rules": "kneepipe.trochlea.selection module docstring",
        "gap_margin_mm": st.gap_margin_mm,
        "facing_angle_deg": st.facing_angle_deg,
        "surfaces": {
            name: {
                "source": s.source,
                "poses": list(s.poses),
                "n_vertices": len(s.vertex_ids),
                "info": s.info,
                "vertex_ids": s.vertex_ids,
            }
            for name, s in selections.items()
        },
    }
    write_json(paths.trochlea_selections(subject), sel_doc)
    write_trochlea_fits(paths.trochlea_fits(subject), fits_doc)
    qc_figure(
        paths.trochlea_qc(subject),
        femur.vertices,
        selections,
        facets,
        axes,
        lm,
        title=f"{subject}: trochlea and condyle selections, axes",
    )
    hinge = np.subtract(axes["hinge"]["lateral_centre"], axes["hinge"]["medial_centre"])
    return {
        "subject": subject,
        "surfaces": {n: len(s.vertex_ids) for n, s in selections.items()},
        "hinge_angle_to_epicondylar_deg": float(
            np.degrees(np.arccos(np.clip(hinge @ ml_dir / np.linalg.norm(hinge), -1, 1)))
        ),
        "warnings": notes,
        "seconds": time.perf_counter() - t0,
    }


# ------------------------------------------------------------------------------------------
# QC figure
# ------------------------------------------------------------------------------------------
_COLOURS = {
    "hinge": ("#1f77b4", "#aec7e8"),
    "efc": ("#2ca02c", "#98df8a"),
    "ffc": ("#d62728", "#ff9896"),
    "tf_extension": ("#9467bd", "#c5b0d5"),
    "tf_flexion": ("#8c564b", "#c49c94"),
}


def _acs_rotation(lm: dict[str, np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """``R_acs_femur`` (3, 3), rows the femur ACS axes x, y, z in the femur mesh frame, and the
    ACS origin (3,) in that frame (mm; DESIGN.md Conventions)."""
    origin = 0.5 * (lm["medial_epicondyle"] + lm["lateral_epicondyle"])
    y = lm["hip_centre"] - origin
    y /= np.linalg.norm(y)
    z = lm["lateral_epicondyle"] - lm["medial_epicondyle"]
    z -= (z @ y) * y
    z /= np.linalg.norm(z)
    return np.stack([np.cross(y, z), y, z]), origin


def qc_figure(
    dest: Path,
    vertices: np.ndarray,
    selections: dict[str, SurfaceSelection],
    facets: dict[str, FacetFit],
    axes: dict[str, dict[str, list[float]]],
    landmarks: dict[str, np.ndarray],
    *,
    title: str,
) -> Path:
    """Three orthographic views (femur ACS) of the selections and the axes, as a PNG (atomic).

    Parameters
    ----------
    dest : Path
        The PNG to write.
    vertices : (V, 3) float
        Femur mesh vertices (femur mesh frame, mm).
    selections : dict of str to SurfaceSelection
        Per surface, the selected vertex ids (drawn).
    facets : dict of str to FacetFit
        Per surface, its fit (not drawn; kept for the call's symmetry with :func:`run`).
    axes : dict of str to dict
        :func:`~kneepipe.trochlea.axes.axes_from_facets` (femur mesh frame, mm).
    landmarks : dict of str to (3,) float
        Femur ``medial_epicondyle``, ``lateral_epicondyle``, ``hip_centre`` (femur mesh frame,
        mm), which define the ACS of the views.
    title : str
        The figure's title.

    Returns
    -------
    Path
        ``dest``.
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    R_acs_femur, origin_femur_mm = _acs_rotation(landmarks)
    to_acs = lambda p: (np.asarray(p, float) - origin_femur_mm) @ R_acs_femur.T  # noqa: E731
    v = to_acs(vertices)
    near = v[:, 1] < np.percentile(v[:, 1], 60) if len(v) > 100 else np.ones(len(v), bool)
    step = max(1, int(near.sum() // 6000))
    bg = v[near][::step]
    views = [
        ("anterior view", 2, 1, "z lateral (mm)", "y proximal (mm)"),
        ("lateral view", 0, 1, "x anterior (mm)", "y proximal (mm)"),
        ("distal view", 2, 0, "z lateral (mm)", "x anterior (mm)"),
    ]
    groups = [
        ("patellofemoral", ("hinge", "efc", "ffc")),
        ("tibiofemoral", ("tf_extension", "tf_flexion")),
    ]
    fig = Figure(figsize=(15, 10), dpi=100)
    FigureCanvasAgg(fig)
    for row, (group, keys) in enumerate(groups):
        handles = []
        for k, (name, i, j, xl, yl) in enumerate(views):
            ax = fig.add_subplot(2, 3, 3 * row + k + 1)
            ax.scatter(bg[:, i], bg[:, j], s=0.3, c="0.8", rasterized=True)
            for sname, sel in selections.items():
                key, _, side = sname.rpartition("_")
                if key not in keys:
                    continue
                col = _COLOURS[key][0 if side == "medial" else 1]
                p = v[sel.vertex_ids]
                h = ax.scatter(
                    p[:, i],
                    p[:, j],
                    s=1.0,
                    c=col,
                    alpha=0.4,
                    rasterized=True,
                    label=f"{sname} ({sel.source}, n={len(sel.vertex_ids)})",
                )
                if k == 0:
                    handles.append(h)
            for aname, entry in axes.items():
                if aname not in keys:
                    continue
                a, b = to_acs(entry["medial_centre"]), to_acs(entry["lateral_centre"])
                d = b - a
                ends = np.stack([a - 0.3 * d, b + 0.3 * d])
                (h,) = ax.plot(
                    ends[:, i],
                    ends[:, j],
                    "-",
                    c=_COLOURS[aname][0],
                    lw=1.5,
                    label=f"{aname} axis (medial -> lateral centre)",
                )
                ax.plot([a[i], b[i]], [a[j], b[j]], "o", c=_COLOURS[aname][0], ms=4)
                if k == 0:
                    handles.append(h)
            ax.set_title(f"{group}: {name}")
            ax.set_xlabel(xl)
            ax.set_ylabel(yl)
            ax.set_aspect("equal", adjustable="datalim")
        fig.legend(
            handles=handles,
            loc="upper center",
            ncol=4,
            fontsize=7,
            markerscale=4,
            bbox_to_anchor=(0.5, 0.545 - 0.48 * row),
        )
    fig.suptitle(title + "  (femur ACS from the landmarks; grey: distal femur)")
    fig.subplots_adjust(left=0.05, right=0.98, bottom=0.12, top=0.93, wspace=0.25, hspace=0.72)
    return write_figure(dest, fig, "png")


__all__ = [
    "PER_SUBJECT",
    "STAGE",
    "SurfaceError",
    "fit_points",
    "inputs",
    "outputs",
    "qc_figure",
    "run",
    "select_and_fit",
    "settings",
]
_ = AXIS_SURFACES  # re-exported name used by the docstring table
