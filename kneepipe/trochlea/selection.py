"""Femoral surface selection for the trochlear-facet and condylar cylinder fits: the rules in order.

Everything is in the FEMUR MESH FRAME (mm); poses enter as the relative pose of the facing bone
in the femur, ``T_femur_other = inv(T_world_femur) @ T_world_other``. Every knee is a right knee
(DESIGN.md); which side is medial comes from the caller's medial-to-lateral unit vector
``ml_dir`` (epicondyles). Nothing here opens a file.

The paper selected the surfaces by hand in 3-Matic; these are kneepipe's automatic equivalents,
one module per rule, and :func:`select_surfaces` applies them in order:

====  ===================================================  ==============================
rule  what                                                 module
====  ===================================================  ==============================
1     femoral vertices facing the other bone within        :mod:`.contact`
      (smallest gap + margin) at one pose
1b    each side (medial, lateral) against its own gap      :mod:`.contact`
1c    a side patch below an area is widened                :mod:`.area`
2     medial/lateral split at the trochlear groove         :mod:`.split`
2b    the condyles split at the intercondylar notch        :mod:`.split`
3     hinge: per side, the union over the hinge poses      :mod:`.contact`
4     condyles: the tibia as the facing bone at the        this module
      extension pose (distal condyles, ``tf_extension``)
      and the flexion pose (posterior, ``tf_flexion``)
5     condylar arc window about the epicondylar axis       :mod:`.window`
6     dense sampling of the selected faces                 :mod:`.dense`
7     a user selection replaces the automatic one          :mod:`.user`
====  ===================================================  ==============================

Which poses are hinge poses is the caller's choice (``select_surfaces(hinge_poses=...)``; the
stage default is every registered pose, as the synthetic truth defines it; ``calibration``
keeps evaluation poses out of the hinge model). The patellar surfaces (hinge, efc, ffc) share
ONE groove plane per femur (rule 2) and the condylar surfaces one notch plane and notch band
(rule 2b).

The history of the rules (what each replaced and what that was measured to change, on the
sample and the cohorts) is in CHANGELOG.md, "Trochlea selection and fit rules: history".
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
from numpy.typing import ArrayLike

from ..geometry.mesh import Surface
from ._common import BoolArray, FloatArray, IntArray, unit_vector
from .area import MARGIN_STEPS_MM, MIN_PATCH_AREA_MM2, area_margin, vertex_areas
from .contact import (
    FACING_ANGLE_DEG,
    SIDE_GAP_SEARCH_MM,
    ContactRegion,
    facing_mask,
    facing_region,
    pose_gap_region,
    side_region,
    side_union,
)
from .dense import (
    DENSE_CUT_SLACK_MM,
    DENSE_SPACING_MM,
    dense_patch,
    face_samples,
    first_in_each_cell,
)
from .split import (
    NOTCH_SEARCH_MM,
    groove_plane,
    groove_position,
    medial_mask,
    notch_plane,
    notch_position,
    profile_bin_mm,
    split_medial_lateral,
)
from .user import vertex_ids_from_patch
from .window import TF_WINDOW_DEG, sagittal_window


@dataclass(frozen=True)
class SurfaceSelection:
    """Femur vertex ids of one named surface and how they were chosen.

    Attributes
    ----------
    vertex_ids : (k,) int
        Femur vertex ids (canonical femur mesh), ascending.
    source : str
        ``"auto"`` (rules 1-6) or ``"user"`` (rule 7).
    poses : tuple of str
        Poses the selection came from (empty for user selections).
    info : dict
        JSON-able diagnostics: per pose ``min_gap_mm``, ``groove_s_mm``, ``gap_margin_mm`` and
        per side (``"medial"``, ``"lateral"``) the entries of :func:`_info` (None, never inf,
        for a side facing nothing) plus, for windowed / refined surfaces, ``window_deg``,
        ``window_dropped``, ``n_dense``, ``dense_area_mm2``.
    dense_points, dense_normals : (n, 3) float, optional
        The same rules applied to dense samples of the mesh faces around the selection
        (:func:`dense_patch`, rule 6): the points the cylinder is fitted to, when present.
    dense_excess : (n,) float, optional
        Each dense point's distance above its side's smallest gap (mm; the smallest over the
        poses): the selection margin at which it joins the patch.
    """

    vertex_ids: IntArray
    source: str
    poses: tuple[str, ...]
    info: dict
    dense_points: FloatArray | None = None
    dense_normals: FloatArray | None = None
    dense_excess: FloatArray | None = None


def _finite_or_none(x: float | None) -> float | None:
    """``float(x)``, or None (JSON null) for None and non-finite values (a side facing nothing)."""
    return None if x is None or not np.isfinite(x) else float(x)


def _info(
    reg: ContactRegion,
    pose_gap: float,
    s0: float | None,
    margin: float,
    area: FloatArray,
) -> dict:
    """JSON-able diagnostics of one side of one pose (``SurfaceSelection.info[pose][side]``).

    Parameters
    ----------
    reg : ContactRegion
        The side's region at the pose (:func:`side_region`).
    pose_gap : float
        The pose's smallest bone-to-bone gap (mm).
    s0 : float or None
        Split plane (``ml_dir . v``, femur mesh frame, mm).
    margin : float
        Margin used (mm).
    area : (n_vertices,) float
        Area represented by each femur vertex (mm^2, :func:`vertex_areas`).

    Returns
    -------
    dict
        ``min_gap_mm``, ``side_gap_mm``, ``gap_margin_mm``, ``threshold_mm``, ``groove_s_mm``
        (mm), ``n_vertices``, ``area_mm2``. A side that faces nothing at the pose has no gap:
        its ``side_gap_mm`` and ``threshold_mm`` are None (JSON null), never inf.
    """
    return {
        "min_gap_mm": _finite_or_none(pose_gap),
        "side_gap_mm": _finite_or_none(reg.min_gap_mm),
        "gap_margin_mm": float(margin),
        "threshold_mm": _finite_or_none(reg.threshold_mm),
        "groove_s_mm": _finite_or_none(s0),
        "n_vertices": len(reg.vertex_ids),
        "area_mm2": float(area[reg.vertex_ids].sum()),
    }


def _notch_band(
    femur: Surface,
    wide: ContactRegion,
    tibia: Surface,
    T_femur_tibia: ArrayLike,
    ml_dir: FloatArray,
    s0: float,
    margin_mm: float,
    facing_angle_deg: float,
    dense_spacing_mm: float | None,
    window: tuple[FloatArray, float] | None,
) -> tuple[float, float]:
    """The notch band ``(lo, hi)`` of rule 2b: the ML gap between the two sides of the
    flexion-pose tibial region, each side within its own smallest gap + ``margin_mm`` (rule 1b)
    and the condylar arc window (rule 5, ``window`` = (axis point, half-width deg)), on dense
    samples (rule 6) when ``dense_spacing_mm`` is given, else on vertices: the tf_flexion
    patches at the first margin. ``lo`` is the most lateral medial point, ``hi`` the most
    medial lateral point; ``(s0, s0)`` when a side is empty."""
    medial = medial_mask(femur, wide, ml_dir, s0)
    ends = []
    for is_medial, mask in ((True, medial), (False, ~medial)):
        reg = side_region(wide, mask, margin_mm)
        if len(reg.vertex_ids) == 0:
            return (s0, s0)
        if dense_spacing_mm:
            pts, _, _, _ = dense_patch(
                femur,
                reg.vertex_ids,
                [(tibia, T_femur_tibia)],
                margin_mm=margin_mm,
                ml_dir=ml_dir,
                s0=s0,
                medial=is_medial,
                facing_angle_deg=facing_angle_deg,
                window=window,
                spacing_mm=dense_spacing_mm,
                max_distance_mm=[reg.threshold_mm + DENSE_CUT_SLACK_MM],
            )
        else:
            pts = femur.vertices[reg.vertex_ids]
            if window is not None:
                ok = sagittal_window(
                    pts, reg.distance_mm, ml_dir, window[0], window[1], reg.facing_normal
                )
                pts = pts[ok]
        if len(pts) == 0:
            return (s0, s0)
        s = pts @ ml_dir
        ends.append(float(s.max()) if is_medial else float(s.min()))
    lo, hi = ends
    return (lo, hi) if lo < hi else (s0, s0)


@dataclass(frozen=True)
class _Rules:
    """What one :func:`select_surfaces` call applies to every surface (femur mesh frame, mm).

    Attributes
    ----------
    femur : Surface
        Femur mesh.
    ml_dir : (3,) float
        Unit medial-to-lateral direction.
    margins_mm : tuple of float
        The base margin, then the wider margin steps in ascending order (mm), rule 1c.
    facing_angle_deg : float
        Facing tolerance of rule 1 (deg).
    window_deg : float
        Half-width of the condylar arc window (deg), rule 5.
    dense_spacing_mm : float or None
        Spacing of the dense refinement (mm), rule 6; None or 0: no refinement.
    min_area_mm2 : float
        Area a side patch must cover (mm^2), rule 1c.
    min_points : int
        Without the dense refinement, fewest vertices of a side patch, rule 1c.
    vertex_area_mm2 : (n_vertices,) float
        Area each femur vertex represents (mm^2, :func:`~kneepipe.trochlea.area.vertex_areas`).
    """

    femur: Surface
    ml_dir: FloatArray
    margins_mm: tuple[float, ...]
    facing_angle_deg: float
    window_deg: float
    dense_spacing_mm: float | None
    min_area_mm2: float
    min_points: int
    vertex_area_mm2: FloatArray


class _SidePatch(NamedTuple):
    """One side of one surface as rule 1c leaves it (femur mesh frame, mm)."""

    vertex_ids: IntArray  # the reported selection (windowed)
    regions: dict[str, ContactRegion]  # the side's region at each pose, at ``margin_mm``
    margin_mm: float  # the margin used
    extra: dict  # window and dense diagnostics for SurfaceSelection.info
    dense_points: FloatArray | None
    dense_normals: FloatArray | None
    dense_excess: FloatArray | None


def _wide_regions(
    femur: Surface,
    other: Surface,
    T_femur_other_by_pose: dict[str, ArrayLike],
    poses: list[str],
    search_mm: float,
    facing_angle_deg: float,
) -> dict[str, ContactRegion]:
    """Each pose's facing region within ``search_mm`` of its smallest gap (rule 1), from which
    the side regions of rule 1b are cut."""
    return {
        p: facing_region(
            femur,
            other,
            T_femur_other_by_pose[p],
            gap_margin_mm=search_mm,
            facing_angle_deg=facing_angle_deg,
        )
        for p in poses
    }


def _side_vertices(
    rules: _Rules,
    wides: dict[str, ContactRegion],
    masks: dict[str, BoolArray],
    margin_mm: float,
    window_point: FloatArray | None,
) -> tuple[IntArray, dict[str, ContactRegion], IntArray, dict]:
    """The side's vertex ids at ``margin_mm`` (rules 1b, 3, 5), its regions, the unwindowed ids
    that seed the dense samples (rule 6) and the window diagnostics."""
    ids, regs = side_union(wides, masks, margin_mm)
    seed, extra = ids, {}
    if window_point is not None and len(ids):
        ((_, reg),) = regs.items()
        ok = sagittal_window(
            rules.femur.vertices[reg.vertex_ids],
            reg.distance_mm,
            rules.ml_dir,
            window_point,
            rules.window_deg,
            facing_normals=reg.facing_normal,
        )
        # The dense samples are windowed in dense_patch, seeded by the unwindowed side; the
        # reported ids keep their unwindowed set if the window leaves no vertex.
        if ok.any() or not rules.dense_spacing_mm:
            ids = reg.vertex_ids[ok]
        extra = {
            "window_deg": rules.window_deg,
            "window_dropped": int(len(reg.vertex_ids) - len(ids)),
        }
    return ids, regs, seed, extra


def _widened_side(
    rules: _Rules,
    wides: dict[str, ContactRegion],
    masks: dict[str, BoolArray],
    *,
    medial: bool,
    s0: float | None,
    window_point: FloatArray | None,
    other: Surface,
    T_femur_other_by_pose: dict[str, ArrayLike],
) -> _SidePatch:
    """One side of a surface, widened by area (rule 1c, :mod:`.area`).

    At each margin: select (1b, 3), window (5), refine (6), THEN test the area: with the dense
    refinement that of the refined patch (as the truth measures it), without it that of the
    vertices (and their count, for a fit to them). A widened dense patch is then cut back to
    the margin at which it covers the area. ``s0`` is the side's split (``ml_dir . v``, mm).
    """
    poses = tuple(wides)
    margins = rules.margins_mm
    previous = margins[0]
    for margin in margins:
        ids, regs, seed, extra = _side_vertices(rules, wides, masks, margin, window_point)
        dp = dn = excess = None
        if rules.dense_spacing_mm:
            patch_area = 0.0
            if len(seed):
                # speed only: no sample beyond this is kept (see dense_patch)
                cuts = [regs[p].threshold_mm + DENSE_CUT_SLACK_MM for p in poses]
                dp, dn, app, excess = dense_patch(
                    rules.femur,
                    seed,
                    [(other, T_femur_other_by_pose[p]) for p in poses],
                    margin_mm=margin,
                    ml_dir=rules.ml_dir,
                    s0=s0,
                    medial=medial,
                    facing_angle_deg=rules.facing_angle_deg,
                    window=None if window_point is None else (window_point, rules.window_deg),
                    spacing_mm=rules.dense_spacing_mm,
                    max_distance_mm=cuts,
                )
                patch_area = len(dp) * app
                if patch_area >= rules.min_area_mm2 and margin > margins[0]:
                    cut = area_margin(excess, app, rules.min_area_mm2, previous)
                    if cut < margin:
                        margin = cut
                        inside = excess <= cut
                        dp, dn, excess = dp[inside], dn[inside], excess[inside]
                        patch_area = len(dp) * app
                        ids, regs, _, extra = _side_vertices(
                            rules, wides, masks, margin, window_point
                        )
            extra.update(n_dense=0 if dp is None else len(dp), dense_area_mm2=patch_area)
            enough = patch_area >= rules.min_area_mm2
        else:
            enough = (
                rules.vertex_area_mm2[ids].sum() >= rules.min_area_mm2
                and len(ids) >= rules.min_points
            )
        if enough:
            break
        previous = margin
    return _SidePatch(ids, regs, margin, extra, dp, dn, excess)


def _surface(
    rules: _Rules,
    key: str,
    wides: dict[str, ContactRegion],
    s0: float | None,
    window_point: FloatArray | None,
    other: Surface,
    T_femur_other_by_pose: dict[str, ArrayLike],
    band: tuple[float, float] | None = None,
) -> dict[str, SurfaceSelection]:
    """Both sides of surface ``key`` (rules 1b-6): ``{"<key>_medial": ..., "<key>_lateral": ...}``.

    ``s0`` is the split plane (``ml_dir . v``, mm; None: no split, every vertex lateral);
    ``band`` (condyles, rule 2b) the notch band: medial is ``s < band[0]``, lateral
    ``s >= band[1]`` (default: both ``s0``). ``window_point`` (condyles, rule 5) is a point of
    the epicondylar axis (mm). The two sides share one ``info`` dict.
    """
    poses = tuple(wides)
    lo, hi = (s0, s0) if band is None else band
    med = {p: medial_mask(rules.femur, w, rules.ml_dir, lo) for p, w in wides.items()}
    lat = {p: ~medial_mask(rules.femur, w, rules.ml_dir, hi) for p, w in wides.items()}
    if s0 is None:
        lat = {p: ~med[p] for p in poses}
    info: dict = {p: {} for p in poses}
    out: dict[str, SurfaceSelection] = {}
    for side in ("medial", "lateral"):
        patch = _widened_side(
            rules,
            wides,
            med if side == "medial" else lat,
            medial=side == "medial",
            s0=lo if side == "medial" else hi,
            window_point=window_point,
            other=other,
            T_femur_other_by_pose=T_femur_other_by_pose,
        )
        extra = patch.extra
        if band is not None:
            extra["notch_band_mm"] = [float(lo), float(hi)]
        for p, r in patch.regions.items():
            info[p][side] = {
                **_info(r, wides[p].min_gap_mm, s0, patch.margin_mm, rules.vertex_area_mm2),
                **extra,
            }
        out[f"{key}_{side}"] = SurfaceSelection(
            patch.vertex_ids,
            "auto",
            poses,
            info,
            patch.dense_points,
            patch.dense_normals,
            patch.dense_excess,
        )
    # back-compatible flat keys: the pose's smallest gap, the split and the widest margin
    for p in poses:
        sides = info[p]
        info[p].update(
            min_gap_mm=_finite_or_none(wides[p].min_gap_mm),
            groove_s_mm=_finite_or_none(s0),
            gap_margin_mm=max(sides["medial"]["gap_margin_mm"], sides["lateral"]["gap_margin_mm"]),
        )
    return out


def select_surfaces(
    femur: Surface,
    patella: Surface,
    tibia: Surface | None,
    T_femur_patella_by_pose: dict[str, ArrayLike],
    T_femur_tibia_by_pose: dict[str, ArrayLike],
    *,
    extension_pose: str,
    flexion_pose: str,
    ml_dir: ArrayLike,
    gap_margin_mm: float,
    facing_angle_deg: float = FACING_ANGLE_DEG,
    hinge_poses: list[str] | None = None,
    min_points: int = 0,
    margin_steps_mm: tuple[float, ...] = (),
    min_area_mm2: float = 0.0,
    ml_midpoint: ArrayLike | None = None,
    tf_window_deg: float = TF_WINDOW_DEG,
    dense_spacing_mm: float | None = None,
    side_gap_search_mm: float = SIDE_GAP_SEARCH_MM,
    notch_search_mm: float = NOTCH_SEARCH_MM,
) -> dict[str, SurfaceSelection]:
    """All automatic selections: rules 1-6 of the module docstring, in order.

    Parameters
    ----------
    femur, patella, tibia : Surface
        Bone meshes in their own mesh frames (mm); ``tibia`` may be None (no condyle surfaces).
    T_femur_patella_by_pose : dict of str to (4, 4) float
        Patella pose in the femur frame at every pose with a registration; must include
        ``extension_pose`` and ``flexion_pose``. All of them locate the trochlear groove.
    T_femur_tibia_by_pose : dict of str to (4, 4) float
        Tibia pose in the femur frame; the extension and flexion poses are used.
    extension_pose, flexion_pose : str
        Calibration poses (EOS_0 and EOS_90 by default).
    ml_dir : (3,) float
        Medial-to-lateral direction (femur mesh frame).
    gap_margin_mm : float
        ``trochlea.gap_margin_mm``: margin above each side's smallest gap (mm).
    facing_angle_deg : float
        Facing tolerance of rule 1 (deg).
    hinge_poses : list of str, optional
        Poses whose contact regions form the hinge union (default: every pose given).
    min_points : int
        With ``margin_steps_mm`` and without ``dense_spacing_mm``: a side patch with fewer
        vertices (after the window) is widened (rule 1c), so that a fit to the vertices can
        run.
    margin_steps_mm : tuple of float
        Wider margins to try in order (only those above ``gap_margin_mm``).
    min_area_mm2 : float
        With ``margin_steps_mm``: a side patch covering less area (mm^2) after the window and
        the dense refinement is widened (rule 1c).
    ml_midpoint : (3,) float, optional
        A point of the femur's ML midline (e.g. the epicondyle midpoint, mm): the split plane
        when a union of regions lies on one side only, and the point of the epicondylar axis
        of the condylar arc window (rule 5; without it no window is applied).
    tf_window_deg : float
        Half-width of the condylar arc window (deg), rule 5.
    dense_spacing_mm : float, optional
        When given, each selection is also refined on dense face samples at this spacing
        (rule 6, :func:`dense_patch`; ``SurfaceSelection.dense_points``).
    side_gap_search_mm : float
        A side whose closest facing vertex lies more than this (plus the widest margin) above
        the pose's smallest gap faces nothing at that pose (mm), rule 1b.
    notch_search_mm : float
        Half-width of the notch search about ``ml_midpoint`` (mm), rule 2b.

    Returns
    -------
    dict of str to SurfaceSelection
        Keys ``hinge_medial`` ... ``tf_flexion_lateral`` (see ``axes.SURFACE_NAMES``); a surface
        whose region is empty is returned with zero ids (the fit then reports too few points).
        ``info[pose]["groove_s_mm"]`` is the split plane (``ml_dir . v`` of the plane, mm).
    """
    m = unit_vector(ml_dir, "ml_dir")
    for pose in (extension_pose, flexion_pose):
        if pose not in T_femur_patella_by_pose:
            raise ValueError(f"T_femur_patella_by_pose has no pose {pose!r}")
    hinge_set = set(T_femur_patella_by_pose) if hinge_poses is None else set(hinge_poses)
    missing = hinge_set - set(T_femur_patella_by_pose)
    if missing:
        raise ValueError(f"hinge_poses {sorted(missing)} are not in T_femur_patella_by_pose")
    fallback = None if ml_midpoint is None else float(np.asarray(ml_midpoint, float) @ m)
    base = float(gap_margin_mm)
    margins = (base, *sorted(x for x in margin_steps_mm if x > base))
    search = side_gap_search_mm + margins[-1]
    rules = _Rules(
        femur=femur,
        ml_dir=m,
        margins_mm=margins,
        facing_angle_deg=facing_angle_deg,
        window_deg=tf_window_deg,
        dense_spacing_mm=dense_spacing_mm,
        min_area_mm2=min_area_mm2,
        min_points=min_points,
        vertex_area_mm2=vertex_areas(femur),
    )
    out: dict[str, SurfaceSelection] = {}

    # Patellofemoral: regions at every pose, ONE groove plane from their union (rule 2).
    pf_poses = list(T_femur_patella_by_pose)
    pf = _wide_regions(femur, patella, T_femur_patella_by_pose, pf_poses, search, facing_angle_deg)
    s_pf = groove_plane(femur, list(pf.values()), m, base, fallback, dense_spacing_mm)
    for key, wides in (
        ("efc", {extension_pose: pf[extension_pose]}),
        ("ffc", {flexion_pose: pf[flexion_pose]}),
        ("hinge", {p: pf[p] for p in pf_poses if p in hinge_set}),
    ):
        out |= _surface(rules, key, wides, s_pf, None, patella, T_femur_patella_by_pose)

    # Tibiofemoral: distal and posterior condyles, one notch plane from their union (rule 2b).
    if tibia is not None:
        tf_poses = [p for p in (extension_pose, flexion_pose) if p in T_femur_tibia_by_pose]
        tf = _wide_regions(femur, tibia, T_femur_tibia_by_pose, tf_poses, search, facing_angle_deg)
        s_tf = notch_plane(
            femur,
            [pose_gap_region(w, base) for w in tf.values()],
            m,
            fallback,
            search_mm=notch_search_mm,
        )
        band = None
        if s_tf is not None and flexion_pose in tf and ml_midpoint is not None:
            band = _notch_band(
                femur,
                tf[flexion_pose],
                tibia,
                T_femur_tibia_by_pose[flexion_pose],
                m,
                s_tf,
                base,
                facing_angle_deg,
                dense_spacing_mm,
                (np.asarray(ml_midpoint, float), tf_window_deg),
            )
        window_point = None if ml_midpoint is None else np.asarray(ml_midpoint, dtype=float)
        for key, pose in (("tf_extension", extension_pose), ("tf_flexion", flexion_pose)):
            if pose in tf:
                out |= _surface(
                    rules,
                    key,
                    {pose: tf[pose]},
                    s_tf,
                    window_point,
                    tibia,
                    T_femur_tibia_by_pose,
                    band,
                )
    order = ["hinge", "efc", "ffc", "tf_extension", "tf_flexion"]
    return {
        f"{k}_{s}": out[f"{k}_{s}"]
        for k in order
        for s in ("medial", "lateral")
        if f"{k}_{s}" in out
    }


__all__ = [
    "DENSE_CUT_SLACK_MM",
    "DENSE_SPACING_MM",
    "FACING_ANGLE_DEG",
    "MARGIN_STEPS_MM",
    "MIN_PATCH_AREA_MM2",
    "NOTCH_SEARCH_MM",
    "SIDE_GAP_SEARCH_MM",
    "TF_WINDOW_DEG",
    "ContactRegion",
    "SurfaceSelection",
    "area_margin",
    "dense_patch",
    "face_samples",
    "facing_mask",
    "facing_region",
    "first_in_each_cell",
    "groove_position",
    "notch_position",
    "profile_bin_mm",
    "sagittal_window",
    "select_surfaces",
    "side_region",
    "split_medial_lateral",
    "unit_vector",
    "vertex_areas",
    "vertex_ids_from_patch",
]
