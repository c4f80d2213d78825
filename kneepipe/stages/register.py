"""Stage 2, ``kneepipe register``: 6-DoF pose of every bone in every pose from biplanar outlines.

Reads (per subject)
    ``import/<s>/<bone>.ply`` (canonical meshes, bone-mesh frame, mm), ``import/<s>/landmarks.json``
    (for the TF flexion of the plausibility check),
    ``import/<s>/outlines.json`` (``{"outlines": {pose: {view: {bone: {"closed", "polylines"}}}}}``,
    detector mm at the isocentre plane) and, when present, the user's initial poses
    ``<subjects.root>/<s>/init/<pose>.json``: ``{"bones": {bone: {"T_world_bone": 4x4}}}`` (a
    previous register output works as is) or ``{"bones": {bone: 4x4}}``.
Writes (atomically)
    ``register/<s>/<pose>.json`` = ``{"bones": {bone: {"T_world_bone", "views": {view: {"rms_mm",
    "p95_mm", "n_points"}}, "iterations", "converged", "seconds", "flagged", "init",
    "flag_reasons", "uncertainty", "competitor"}}, "checks": {...}, "missing": {bone: reason}}``
    and QC overlays
    ``register/<s>/qc/<pose>_<view>.png``
    (every bone's traced outline over its projected outline at the found pose; RMS per bone in
    the title). ``register/summary.csv`` is rewritten from every subject's files by
    :func:`kneepipe.io.register_summary.write_summary` (called by ``kneepipe run`` once every
    subject is done).

Initial pose per bone (``registration.init``)
    ``file``: the init file must exist and hold the bone (else InputError); register from it
    (:func:`kneepipe.registration.register_from`: refinement with restarts that guard against
    the near-symmetric minima of the patella).
    ``auto``: the init file's pose when the file holds the bone (if refining from it does not
    converge within ``flag_rms_mm``, the automatic search runs too and the lower cost wins,
    ``init`` = ``file+auto``), else automatic
    (:func:`kneepipe.registration.auto_register`). Poses are processed in order of nominal
    flexion and the previous pose's unflagged result of the same bone is an extra automatic
    candidate (its orientation, translation re-solved from the outlines), always refined.

Uncertainty
    ``uncertainty`` = ``{"vertex_rms_mm", "rotation_sd_deg", "translation_sd_mm"}``: the pose
    covariance of the final fit (:func:`kneepipe.registration.pose_covariance`, whitened by the
    estimated outline error model) summarised as the predicted RMS vertex displacement, the SD
    about the least determined rotation axis and the largest SD of the centroid; null when the
    Jacobian is singular. ``summary.csv`` carries the first two.

Flagging (never passed on silently)
    ``flagged`` is true when the fit did not converge, when any view's RMS exceeds
    ``registration.flag_rms_mm``, when a view's outline is missing (the bone is then registered
    with the other view alone), when the registration is ``ambiguous``, or when the pose's
    bones are not placed as a knee's; ``flag_reasons`` says which. A bone with no outline in
    either view is listed under ``missing`` instead of ``bones``. A flagged bone is never the
    next pose's neighbour candidate.

    Ambiguity (:mod:`kneepipe.registration.ambiguity`): ``competitor`` is the closest distinct
    competing minimum of the search (its ``T_world_bone``, ``cost``, ``cost_best``, ``z``,
    ``rotation_deg``, ``mtre_mm``, ``rms_mm``, ``ambiguous``) or null; ``z`` is the cost
    difference in SDs of its noise under the outline error model estimated from the fit, and
    ``z < 2`` flags the bone ``ambiguous``.

    Plausibility (:mod:`kneepipe.registration.plausibility`): the pose's ``checks`` entry holds
    each bone's ``contacts`` with the femur (``gap_mm``, ``penetration_mm``), the measured
    ``tf_flexion_deg`` (from the canonical landmarks' ACS; a ``note`` when they cannot give it)
    and the pose's ``nominal_flexion_deg``. Interpenetration, a bone gap out of the
    physiological range, or a TF flexion far from the nominal one flags the bone concerned.

Outline points: traced polylines are resampled every ``registration.point_spacing_mm`` (1.0 mm)
along their arc (:func:`kneepipe.registration.view_from_polylines`, which keeps the arc order for
the correlated outline error model).

Outline error model (``registration.estimate_outline_error``, default true): the search and
refinement above fit with independent errors (Huber); the pose found is then re-fitted with the
outline error correlation along the arc estimated from that fit's residuals
(:func:`kneepipe.registration.refine_correlated`, feasible generalised least squares), which
keeps the first fit when the residuals are not correlated. A fixed model
(``registration.outline_error_correlation_mm > 0``) is used throughout instead.
"""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Any

import numpy as np
import trimesh

from .. import progress
from ..config import BONES, VIEWS, StudyConfig
from ..errors import InputError
from ..geometry.mesh import Surface
from ..geometry.projection import Projection, projection_from_geometry
from ..geometry.silhouette import SilhouetteMesh, outline_from_mesh
from ..geometry.transforms import check_transform
from ..interrupt import checkpoint
from ..io.artefacts import read_acs_frames, write_registered_pose
from ..io.atomic import write_figure
from ..io.canonical_outlines import read_canonical_outlines
from ..io.radiograph import Radiograph, read_radiograph
from ..kinematics.jcs import PF_MEASURES, measures_from_relative_poses, tf_flexion_deg
from ..log import get_logger
from ..paths import StudyPaths
from ..registration import (
    RefineOptions,
    RegistrationResult,
    ViewData,
    auto_register,
    pose_uncertainty,
    refine_correlated,
    register_from,
    view_from_polylines,
)
from ..registration.ambiguity import Z_AMBIGUOUS, closest_competitor
from ..registration.plausibility import contact, plausibility_flags
from .cache import StageConfig, stage_config

STAGE = "register"
PER_SUBJECT = True
log = get_logger("register")


#: The config fields this stage reads (its cache key; kneepipe.stages.cache).
READS = ("registration", "imaging", "poses", "kinematics.pf_translations")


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
    """Canonical meshes, outlines and landmarks, and any initial-pose files of the subject.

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
    files = [paths.canonical_mesh(subject, b) for b in BONES]
    files.append(paths.canonical_outlines(subject))
    files.append(paths.canonical_landmarks(subject))
    files += [
        p
        for p in (paths.inputs(subject).init_pose(pose) for pose in cfg.active_poses)
        if p.is_file()
    ]
    if cfg.registration.qc_figures:  # the radiographs the QC overlays are drawn on
        inp = paths.inputs(subject)
        for pose in cfg.active_poses:
            for view in VIEWS:
                image = inp.eos_radiograph(pose, view)
                grid = inp.eos_radiograph_grid(pose, view)
                files += [p for p in (image, grid) if p is not None and p.is_file()]
    return files


def outputs(cfg: StageConfig, paths: StudyPaths, subject: str) -> list[Path]:
    """One JSON per active pose, and the QC overlays when ``registration.qc_figures``.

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
    out = [paths.registered_pose(subject, p) for p in cfg.active_poses]
    if cfg.registration.qc_figures:
        out += [paths.register_qc(subject, p, v) for p in cfg.active_poses for v in VIEWS]
    return out


# ------------------------------------------------------------------------------------------
def _load_mesh(path: Path) -> SilhouetteMesh:
    if not path.is_file():
        raise InputError(path, "canonical mesh missing", "run `kneepipe import` first")
    try:
        mesh = trimesh.load(path, process=False, force="mesh")
        return SilhouetteMesh.from_trimesh(mesh)
    except (ValueError, OSError) as exc:
        raise InputError(path, f"cannot read the mesh: {exc}", "re-run `kneepipe import`") from exc


def _load_outlines(path: Path) -> dict:
    """``{pose: {view: {bone: {"closed", "polylines", ...}}}}`` of a canonical outlines.json."""
    return read_canonical_outlines(path).document()["outlines"]


def _load_init(path: Path) -> dict[str, np.ndarray]:
    """Bone -> T_world_bone (4, 4) from an initial-pose file (empty when absent)."""
    if not path.is_file():
        return {}
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
        bones = data.get("bones", data)
        out = {}
        for bone, entry in bones.items():
            if bone not in BONES:
                continue
            T = entry["T_world_bone"] if isinstance(entry, dict) else entry
            out[bone] = check_transform(T, f"{bone}.T_world_bone")
        return out
    except (ValueError, KeyError, TypeError, AttributeError) as exc:
        raise InputError(
            path,
            f"invalid initial pose file ({exc})",
            'write {"bones": {"femur": {"T_world_bone": [[...4x4...]]}}} (mm)',
            "bones",
        ) from exc


def _views_for(
    outlines: dict,
    pose: str,
    bone: str,
    projections: dict[str, Projection],
    spacing_mm: float = 1.0,
) -> tuple[list[ViewData], list[str]]:
    views, missing = [], []
    for view in VIEWS:
        entry = outlines.get(pose, {}).get(view, {}).get(bone)
        vd = None
        if entry:
            vd = view_from_polylines(
                view,
                projections[view],
                entry.get("polylines", []),
                bool(entry.get("closed", False)),
                spacing_mm,
            )
        if vd is None or len(vd.points_uv_mm) < 10:
            missing.append(view)
            continue
        views.append(vd)
    return views, missing


def _entry(
    res: RegistrationResult,
    seconds: float,
    missing_views: list[str],
    flag_rms: float,
    smesh: SilhouetteMesh,
) -> dict:
    reasons = []
    if not res.converged:
        reasons.append("not converged")
    for v, fit in res.views.items():
        if not fit.rms_mm <= flag_rms:
            reasons.append(f"{v} rms {fit.rms_mm:.2f} mm > {flag_rms:g} mm")
    reasons += [f"{v} outline missing" for v in missing_views]
    competitor = res.info.get("competitor")
    if competitor is not None and competitor.ambiguous:
        reasons.append(
            f"ambiguous: another minimum {competitor.rotation_deg:.0f} deg / "
            f"{competitor.mtre_mm:.1f} mm away costs {competitor.z:.1f} SD more "
            f"(< {Z_AMBIGUOUS:g}: the outlines cannot tell them apart)"
        )
    return {
        "T_world_bone": np.round(res.T_world_bone, 10).tolist(),
        "views": {
            v: {"rms_mm": round(f.rms_mm, 6), "p95_mm": round(f.p95_mm, 6), "n_points": f.n_points}
            for v, f in res.views.items()
        },
        "iterations": int(res.iterations),
        "converged": bool(res.converged),
        "seconds": round(seconds, 4),
        "flagged": bool(reasons),
        "init": res.init,
        "flag_reasons": reasons,
        "uncertainty": _uncertainty(res, smesh),
        "competitor": None if competitor is None else competitor.to_dict(),
    }


def _uncertainty(res: RegistrationResult, smesh: SilhouetteMesh) -> dict | None:
    """Predicted pose uncertainty of a fit (:func:`kneepipe.registration.pose_uncertainty`)."""
    if res.covariance is None or res.centre_world_mm is None:
        return None
    T = res.T_world_bone
    u = pose_uncertainty(
        res.covariance, smesh.vertices @ T[:3, :3].T + T[:3, 3], res.centre_world_mm
    )
    return {k: round(v, 6) for k, v in u.items()}


def _refine_options(reg: Any) -> RefineOptions:
    """The refinement options of study.yaml ``registration`` (``RegistrationSettings``)."""
    return RefineOptions(
        max_iterations=reg.max_iterations,
        tolerance_mm=reg.tolerance_mm,
        robust_scale_mm=reg.robust_scale_mm,
        error_correlation_mm=reg.outline_error_correlation_mm,
        error_correlated_fraction=reg.outline_error_correlated_fraction,
    )


def register_bone(
    smesh: SilhouetteMesh,
    views: list[ViewData],
    reg: Any,
    *,
    T_file: np.ndarray | None = None,
    T_neighbour: np.ndarray | None = None,
) -> RegistrationResult:
    """Register one bone in one pose following ``registration.init`` (see the module docstring).

    With ``registration.estimate_outline_error`` (and no fixed model) the pose found is then
    re-fitted with the outline error model estimated from its residuals
    (:func:`kneepipe.registration.refine_correlated`); iterations and evaluations add up.
    ``info["competitor"]`` is the closest competing minimum of the search
    (:func:`kneepipe.registration.ambiguity.closest_competitor`) or None.

    Parameters
    ----------
    smesh : SilhouetteMesh
        The bone's canonical mesh (bone mesh frame, mm).
    views : list of ViewData
        Its traced outline points in each view with an outline (detector mm at the isocentre).
    reg : RegistrationSettings
        The ``registration`` section of the study config.
    T_file : (4, 4) float, optional
        ``T_world_bone`` from the subject's initial-pose file (mm); with ``registration.init``
        ``auto`` a search replaces it when its fit is worse.
    T_neighbour : (4, 4) float, optional
        ``T_world_bone`` of the same bone in an already registered pose; its rotation seeds the
        search (used when there is no ``T_file``).

    Returns
    -------
    RegistrationResult
        ``T_world_bone`` (4, 4) (bone mesh frame to EOS world, mm), per-view residuals, cost,
        iterations, convergence, ``init`` and ``info``.
    """
    res = _register_independent(smesh, views, reg, T_file=T_file, T_neighbour=T_neighbour)
    options = _refine_options(reg)
    competitor = closest_competitor(smesh, views, res, res.info.get("minima", []), options=options)
    res.info.pop("minima", None)  # large; the competitor is what is kept
    res.info["competitor"] = competitor
    if not reg.estimate_outline_error or reg.outline_error_correlation_mm > 0:
        return res
    fine = refine_correlated(
        smesh, views, res.T_world_bone, options=options, residuals=res.residuals
    )
    fine.init = res.init
    fine.info["competitor"] = competitor
    fine.iterations += res.iterations
    fine.evaluations += res.evaluations
    fine.converged = fine.converged and res.converged
    return fine


def _register_independent(
    smesh: SilhouetteMesh,
    views: list[ViewData],
    reg: Any,
    *,
    T_file: np.ndarray | None = None,
    T_neighbour: np.ndarray | None = None,
) -> RegistrationResult:
    options = _refine_options(reg)
    if T_file is not None:
        res = register_from(smesh, views, T_file, options=options)
        res.init = "file"
        fits = res.converged and all(f.rms_mm <= reg.flag_rms_mm for f in res.views.values())
        if fits or reg.init == "file":
            return res
        # registration.init 'auto' with a file that does not lead to a fit: search as well
        alt = auto_register(
            smesh,
            views,
            n_starts=reg.n_starts,
            extra_rotations=[T_file[:3, :3]],
            flag_rms_mm=reg.flag_rms_mm,
            options=options,
        )
        alt.info["minima"] = alt.info.get("minima", []) + res.info.get("minima", [])
        if alt.cost < res.cost:
            alt.init = "file+auto"
            return alt
        res.info["minima"] = alt.info["minima"]
        return res
    extra = [] if T_neighbour is None else [T_neighbour[:3, :3]]
    return auto_register(
        smesh,
        views,
        n_starts=reg.n_starts,
        extra_rotations=extra,
        flag_rms_mm=reg.flag_rms_mm,
        options=options,
    )


def run(cfg: StageConfig, paths: StudyPaths, subject: str) -> dict:
    """Register every bone of every active pose of one subject; write JSON and QC (atomic).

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
        ``registered`` (bone-poses registered), ``flagged`` (``"pose/bone"``) and ``seconds``
        (wall time).

    Raises
    ------
    InputError
        A canonical file is unusable, or ``registration.init`` is ``file`` and the initial-pose
        file lacks a bone.
    """
    t_start = time.perf_counter()
    reg = cfg.registration
    meshes = {b: _load_mesh(paths.canonical_mesh(subject, b)) for b in BONES}
    outlines_path = paths.canonical_outlines(subject)
    outlines = _load_outlines(outlines_path)
    projections = {v: projection_from_geometry(v, getattr(cfg.imaging, v)) for v in VIEWS}
    surfaces = {b: Surface(m.vertices, m.faces) for b, m in meshes.items()}
    acs = _acs_frames(paths, subject)
    previous: dict[str, np.ndarray] = {}
    flagged, n_done = [], 0
    for pose in cfg.active_poses:
        previous_before = dict(previous)
        init_path = paths.inputs(subject).init_pose(pose)
        init = _load_init(init_path)
        bones_out: dict[str, dict] = {}
        missing: dict[str, str] = {}
        fitted: dict[str, tuple[RegistrationResult, list[ViewData]]] = {}
        for bone in BONES:
            views, missing_views = _views_for(
                outlines, pose, bone, projections, reg.point_spacing_mm
            )
            if not views:
                missing[bone] = "no outline in either view"
                flagged.append(f"{pose}/{bone}")
                log.warning(
                    "%s %s %s: no outline in either view, not registered", subject, pose, bone
                )
                continue
            if reg.init == "file" and bone not in init:
                raise InputError(
                    init_path,
                    f"no initial pose for {bone} (registration.init is 'file')",
                    "add the bone to the file or set registration.init: auto",
                    f"bones.{bone}",
                )
            checkpoint()
            progress.emit("detail", STAGE, subject, f"{pose} {bone}")
            t0 = time.perf_counter()
            res = register_bone(
                meshes[bone], views, reg, T_file=init.get(bone), T_neighbour=previous.get(bone)
            )
            entry = _entry(
                res, time.perf_counter() - t0, missing_views, reg.flag_rms_mm, meshes[bone]
            )
            bones_out[bone] = entry
            fitted[bone] = (res, views)
            comp = entry["competitor"] or {}
            log.debug(
                "%s %s %s: init %s, %d iterations, %d evaluations, rms %s mm, converged %s, "
                "predicted SD %s deg, competitor z %s, %.2f s",
                subject, pose, bone, res.init, res.iterations, res.evaluations,
                "/".join(f"{v['rms_mm']:.3f}" for v in entry["views"].values()),
                res.converged, (entry["uncertainty"] or {}).get("rotation_sd_deg"),
                comp.get("z"), entry["seconds"],
            )  # fmt: skip
            n_done += 1
            if entry["flagged"]:
                flagged.append(f"{pose}/{bone}")
                log.warning(
                    "%s %s %s FLAGGED: %s", subject, pose, bone, "; ".join(entry["flag_reasons"])
                )
            else:
                previous[bone] = res.T_world_bone
        checks = _plausibility(pose, cfg.poses[pose].nominal_flexion_deg, bones_out, surfaces, acs)
        _record_pf_changes(bones_out, acs, cfg.kinematics.pf_translations)
        for bone, reasons in checks.pop("flags").items():
            entry = bones_out[bone]
            entry["flag_reasons"] += reasons
            if not entry["flagged"]:
                entry["flagged"] = True
                flagged.append(f"{pose}/{bone}")
                if bone in previous_before:  # not a neighbour candidate for the next pose
                    previous[bone] = previous_before[bone]
                else:
                    previous.pop(bone, None)
            log.warning("%s %s %s FLAGGED: %s", subject, pose, bone, "; ".join(reasons))
        doc: dict[str, Any] = {"bones": bones_out, "checks": checks}
        if missing:
            doc["missing"] = missing
        write_registered_pose(paths.registered_pose(subject, pose), doc)
        if reg.qc_figures:
            for view in VIEWS:
                _qc_figure(
                    paths.register_qc(subject, pose, view),
                    subject,
                    pose,
                    view,
                    meshes,
                    fitted,
                    projections[view],
                    bones_out,
                    _radiograph(paths, subject, pose, view),
                )
    return {
        "registered": n_done,
        "flagged": flagged,
        "seconds": round(time.perf_counter() - t_start, 2),
    }


def _acs_frames(paths: StudyPaths, subject: str) -> tuple[np.ndarray, np.ndarray, np.ndarray] | str:
    """(T_femur_acs, T_tibia_acs, T_patella_acs) from the canonical landmarks, or why they
    cannot be built."""
    try:
        return read_acs_frames(paths, subject)
    except InputError as exc:
        return str(exc)


def _record_pf_changes(
    bones_out: dict[str, dict],
    acs: tuple[np.ndarray, np.ndarray, np.ndarray] | str,
    pf_translations: str,
) -> None:
    """What the femur's or the patella's competing minimum would change in the six PF measures.

    Adds ``competitor["pf_change"]`` (alternative minus registered, mm / deg) and, on an
    ambiguous bone, the two largest changes to its ``ambiguous`` reason: what the person who
    reads the flag needs to judge whether it matters for the study.
    """
    if isinstance(acs, str) or not {"femur", "patella", "tibia"} <= set(bones_out):
        return
    T_world_by_bone = {b: np.asarray(e["T_world_bone"], dtype=float) for b, e in bones_out.items()}

    def pf(T_world: dict[str, np.ndarray]) -> np.ndarray:
        T_femur_world = np.linalg.inv(T_world["femur"])
        m = measures_from_relative_poses(
            T_femur_world @ T_world["tibia"], T_femur_world @ T_world["patella"], *acs,
            pf_translations=pf_translations,
        )[0]
        return m[: len(PF_MEASURES)]

    base = pf(T_world_by_bone)
    for bone in ("femur", "patella"):
        comp = bones_out[bone].get("competitor")
        if not comp or comp.get("T_world_bone") is None:
            continue
        alt = pf({**T_world_by_bone, bone: np.asarray(comp["T_world_bone"], dtype=float)})
        change = alt - base
        angular = np.isin(PF_MEASURES, ("flexion", "rotation", "tilt"))
        change[angular] = (change[angular] + 180.0) % 360.0 - 180.0
        comp["pf_change"] = {
            m: round(float(d), 3) for m, d in zip(PF_MEASURES, change, strict=True)
        }
        reasons = bones_out[bone]["flag_reasons"]
        for i, r in enumerate(reasons):
            if r.startswith("ambiguous"):
                top = np.argsort(-np.abs(change))[:2]
                what = ", ".join(
                    f"{PF_MEASURES[j]} by {change[j]:+.1f} {'mm' if j < 3 else 'deg'}" for j in top
                )
                reasons[i] = f"{r}; the other minimum would change {what}"


def _plausibility(
    pose: str,
    nominal_flexion_deg: float,
    bones_out: dict[str, dict],
    surfaces: dict[str, Surface],
    acs: tuple[np.ndarray, np.ndarray, np.ndarray] | str,
) -> dict[str, Any]:
    """The pose's ``checks`` entry (bone contacts, TF flexion) and its ``flags`` per bone."""
    if "femur" not in bones_out:
        return {"flags": {}, "note": "femur not registered: no plausibility check"}
    T_world_femur = np.asarray(bones_out["femur"]["T_world_bone"])
    contacts = {
        b: contact(
            surfaces["femur"], surfaces[b], T_world_femur, np.asarray(bones_out[b]["T_world_bone"])
        )
        for b in ("patella", "tibia")
        if b in bones_out
    }
    tf_flex = None
    out: dict[str, Any] = {}
    if "tibia" in bones_out and not isinstance(acs, str):
        T_world_tibia = np.asarray(bones_out["tibia"]["T_world_bone"])
        T_femur_tibia = np.linalg.inv(T_world_femur) @ T_world_tibia
        tf_flex = float(tf_flexion_deg(T_femur_tibia[None], acs[0], acs[1])[0])
    elif isinstance(acs, str):
        out["note"] = f"TF flexion not checked: {acs}"
    out.update(
        contacts={
            b: {"gap_mm": round(c.gap_mm, 3), "penetration_mm": round(c.penetration_mm, 3)}
            for b, c in contacts.items()
        },
        tf_flexion_deg=None if tf_flex is None else round(tf_flex, 3),
        nominal_flexion_deg=nominal_flexion_deg,
    )
    out["flags"] = plausibility_flags(contacts, tf_flex, nominal_flexion_deg)
    return out


_COLOURS = {"femur": "tab:blue", "tibia": "tab:green", "patella": "tab:red"}


def draw_radiograph(ax: Any, radiograph: Radiograph) -> None:
    """Draw ``radiograph`` on matplotlib axes in detector mm (u right, v up), grey, windowed
    to its 1-99.5 % values, under anything drawn later.

    Parameters
    ----------
    ax : matplotlib.axes.Axes
        Axes whose data coordinates are detector mm.
    radiograph : Radiograph
        The view's image and its pixel-to-mm placement.
    """
    low, high = radiograph.display_window()
    ax.imshow(radiograph.image, cmap="gray", vmin=low, vmax=high, origin="upper",
              extent=radiograph.extent_mm, interpolation="antialiased", zorder=0)


def _radiograph(paths: StudyPaths, subject: str, pose: str, view: str) -> Radiograph | None:
    """The view's radiograph for the QC overlay, or None when the subject has none."""
    inp = paths.inputs(subject)
    image = inp.eos_radiograph(pose, view)
    if image is None:
        return None
    return read_radiograph(image, inp.eos_radiograph_grid(pose, view))


def _qc_figure(
    dest: Path,
    subject: str,
    pose: str,
    view: str,
    meshes: dict[str, SilhouetteMesh],
    fitted: dict[str, tuple[RegistrationResult, list[ViewData]]],
    projection: Projection,
    entries: dict[str, dict],
    radiograph: Radiograph | None = None,
) -> None:
    """Per bone: the projected outer outline at the found pose (light, solid) under the traced
    points (dark, dots), and the outline RMS; flagged bones are named with their reasons. With
    a radiograph, drawn on it (grey, windowed to its 1-99.5 % values)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.5, 9), dpi=100)
    if radiograph is not None:
        draw_radiograph(ax, radiograph)
    lines = []
    for bone, (res, views) in fitted.items():
        colour = _COLOURS[bone]
        ol = outline_from_mesh(meshes[bone], res.T_world_bone, projection)
        ax.plot(ol.uv_mm[:, 0], ol.uv_mm[:, 1], ".", ms=1.2, color=colour, alpha=0.25,
                label=f"{bone}: projected at the registered pose")  # fmt: skip
        vd = next((v for v in views if v.name == view), None)
        flag = entries[bone]["flagged"]
        if vd is not None:
            ax.plot(vd.points_uv_mm[:, 0], vd.points_uv_mm[:, 1], "o", ms=1.4, mfc="none",
                    mec=colour, mew=0.6, label=f"{bone}: traced")  # fmt: skip
            fit = res.views[view]
            lines.append(
                f"{bone}: RMS {fit.rms_mm:.2f} mm, p95 {fit.p95_mm:.2f} mm"
                + ("  FLAGGED" if flag else "")
            )
        else:
            lines.append(f"{bone}: no outline in this view" + ("  FLAGGED" if flag else ""))
    if radiograph is not None:
        ax.autoscale(False)  # the outlines, not the whole image, set the view
        drawn = [line.get_xydata() for line in ax.lines]
        if drawn:
            xy = np.vstack(drawn)
            lo, hi = xy.min(axis=0) - 10.0, xy.max(axis=0) + 10.0
            ax.set_xlim(lo[0], hi[0])
            ax.set_ylim(lo[1], hi[1])
        lines.append(f"image: {radiograph.source.name}" + "".join(
            f"; {note}" for note in radiograph.notes))
    ax.set_aspect("equal")
    ax.set_xlabel("u (mm, isocentre plane)", fontsize=10)
    ax.set_ylabel("v (mm)", fontsize=10)
    ax.set_title(f"{subject} {pose} {view}", fontsize=12)
    ax.grid(True, lw=0.3, alpha=0.4)
    if fitted:
        ax.legend(fontsize=8, loc="upper right", markerscale=4, framealpha=0.8)
    fig.text(0.02, 0.01, "\n".join(lines), fontsize=9, family="monospace", va="bottom")
    fig.subplots_adjust(bottom=0.05 + 0.025 * len(lines), top=0.95)
    write_figure(dest, fig)
    plt.close(fig)


