"""Femoral surface selection for the trochlear-facet and condylar cylinder fits.

Everything is in the FEMUR MESH FRAME (mm); poses enter as the relative pose of the facing bone
in the femur, ``T_femur_other = inv(T_world_femur) @ T_world_other``. Every knee is a right knee
(DESIGN.md); which side is medial comes from the caller's medial-to-lateral unit vector
``ml_dir`` (epicondyles). Nothing here opens a file.

Rules (the paper selected by hand in 3-Matic; these are kneepipe's automatic equivalents)
---------------------------------------------------------------------------------------
1. Contact region at one pose (:func:`facing_region`). Bone meshes never touch: 4-7 mm of
   cartilage lie between them, so a fixed "within 3 mm" rule selects nothing. The smallest
   bone-to-bone gap ``g`` at the pose is computed exactly (python-fcl), and a femoral vertex is
   selected when
   - its distance to the other bone's surface is at most ``g + gap_margin_mm``, and
   - it faces that surface: the angle between its outward normal and the direction to its
     closest point on the other bone is below ``facing_angle_deg``, and the outward normal of the
     other bone there points back (angle between it and the reverse direction below the same
     limit). This keeps the femoral articular surface that looks at the patella's (or tibia's)
     articular surface across the joint space and drops side walls and the patella's rim.
   When one side of a single-pose region has too few vertices, the margin may be widened in
   steps (``select_surfaces(min_points=..., margin_steps_mm=...)``).
2. Medial/lateral split (:func:`groove_position`). Seen along the mean outward normal ``u`` of
   the region (towards the patella), the trochlea is a valley running across ``ml_dir``. Each
   vertex gets an ML coordinate ``s = v . ml_dir``, a height ``h = v . u`` and a coordinate along
   the groove ``t = v . (u x ml_dir)``; the height is modelled as a profile in ``s`` (1 mm bins)
   plus a quadratic in ``t`` (the band's curvature along the groove), fitted jointly by least
   squares. The groove is the deepest bin of the profile inside the central part of the region
   (between its 15th and 85th ML percentiles), refined by a parabola through its neighbours;
   a run of EMPTY bins there (the region falls apart into two facets, or the intercondylar notch
   between the condyles) counts as deepest and its middle is taken. The split surface is the
   plane through that point normal to ``ml_dir``: medial = ``s < s_groove``. ONE plane per
   femur: it is located on the union of the patellar regions of all registered poses (the
   whole trochlea the patella visits) and then splits every patellar surface (hinge, efc, ffc),
   so that a one-sided contact at one pose (a patella riding laterally at EOS_0) cannot move
   it. If a union lies (almost, < 10 %) on one side of its plane, the femur's ML midline
   (``ml_midpoint``, the epicondyle midpoint) is used instead.
2b. The condyles are split at the intercondylar notch (:func:`notch_position`), located on the
   union of the tibial regions at the extension and flexion poses: the longest run of empty
   1 mm ML bins within ``NOTCH_SEARCH_MM`` (12 mm) of the epicondyle midpoint (no femoral
   surface faces the plateau over the notch), else the least-populated bin there. The
   trochlear valley rule (2) is not used for the condyles: against a flat plateau both condyles
   stand at the same height and the facing region has no valley; on the sample it put the
   split inside the medial condyle (lateral patches reaching 15 mm medial). Without
   ``ml_midpoint`` rule 2 is used.
3. Hinge region (:func:`union_of_regions`): the union over the hinge poses of the patellar
   contact regions (1). Which poses are hinge poses is the caller's choice
   (``select_surfaces(hinge_poses=...)``; the stage default is every registered pose, as the
   synthetic truth defines it; ``calibration`` keeps evaluation poses out of the hinge model).
4. Condyles: rule 1 with the tibia as the facing bone at the extension pose (EOS_0, distal
   condyles: ``tf_extension``) and at the flexion pose (EOS_90, posterior condyles:
   ``tf_flexion``), split by rule 2.
5. Condylar arc window (:func:`sagittal_window`; tf_extension and tf_flexion only, when the
   epicondylar midpoint is known). A convex condyle of sagittal radius ``R`` facing a (nearly
   flat) plateau lies within ``margin`` of its closest approach only over the half-angle
   ``acos(1 - margin / R)`` about its centre: 29 deg for R = 20 mm and a 2.5 mm margin, 40 deg
   for 10 mm at R = 42 mm. A flat or concave femoral surface can stay within the margin much
   farther: at the flexion pose the flat posterior metaphysis above the condyles and, at the
   extension pose, the notch walls face the plateau within a few mm (seen on the synthetic
   sample: tf_flexion strips reaching 35 mm proximal, whose ML-constrained circle radius was
   150-1000 mm). So each side of a condylar region keeps only the vertices whose sagittal
   angle about the epicondylar axis (through ``ml_midpoint`` along ``ml_dir``) is within
   ``TF_WINDOW_DEG`` (45 deg) of that side's closest-approach vertex. A side that would fall
   below ``min_points`` keeps its unwindowed vertices (recorded in ``info``).
6. A user selection (vertex ids of the canonical femur mesh, or a patch mesh in its frame)
   replaces the automatic one for that surface (:func:`vertex_ids_from_patch`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ..geometry.mesh import Surface, distances_to_posed_surface, min_gap

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]

#: Half-width of the condylar arc window about the epicondylar axis (deg), rule 5.
TF_WINDOW_DEG = 45.0
#: Half-width of the notch search about the epicondyle midpoint (mm), rule 2b.
NOTCH_SEARCH_MM = 12.0


@dataclass(frozen=True)
class ContactRegion:
    """Femoral vertices facing another bone at one pose (femur mesh frame, mm).

    Attributes
    ----------
    vertex_ids : (k,) int
        Selected femur vertex ids, ascending.
    distance_mm : (k,) float
        Their distances to the other bone's surface (mm).
    min_gap_mm : float
        Smallest bone-to-bone gap at this pose (mm; 0 = touching or interpenetrating).
    threshold_mm : float
        ``min_gap_mm + gap_margin_mm``, the distance cut-off used (mm).
    """

    vertex_ids: IntArray
    distance_mm: FloatArray
    min_gap_mm: float
    threshold_mm: float


def unit_vector(v: ArrayLike, name: str) -> FloatArray:
    """``v / |v|`` for a finite non-zero (3,) vector, else ValueError naming ``name``."""
    v = np.asarray(v, dtype=float)
    if v.shape != (3,) or not np.all(np.isfinite(v)) or np.linalg.norm(v) == 0:
        raise ValueError(f"{name} must be a finite non-zero (3,) vector, got {v!r}")
    return v / np.linalg.norm(v)


def facing_region(
    femur: Surface,
    other: Surface,
    T_femur_other: ArrayLike,
    *,
    gap_margin_mm: float,
    facing_angle_deg: float = 60.0,
) -> ContactRegion:
    """Femoral vertices facing the other bone within (smallest gap + margin): rule 1.

    Parameters
    ----------
    femur : Surface
        Femur mesh (femur mesh frame, mm).
    other : Surface
        Patella or tibia mesh (its own mesh frame, mm).
    T_femur_other : (4, 4) float
        Pose of the other bone in the femur frame.
    gap_margin_mm : float
        Margin above the smallest gap (mm), ``trochlea.gap_margin_mm``.
    facing_angle_deg : float
        Largest angle between a normal and the line to the facing point (deg).

    Returns
    -------
    ContactRegion
        Possibly empty (``vertex_ids`` of length 0).
    """
    if not gap_margin_mm >= 0:
        raise ValueError(f"gap_margin_mm must be >= 0, got {gap_margin_mm}")
    gap, _, _ = min_gap(femur, other, T_femur_other)
    threshold = gap + float(gap_margin_mm)
    d, closest, normal_other = distances_to_posed_surface(
        femur.vertices, other, T_femur_other, max_distance_mm=threshold
    )
    near = np.flatnonzero(np.isfinite(d))
    cos_lim = np.cos(np.radians(facing_angle_deg))
    n_f = femur.vertex_normals[near]
    n_o = normal_other[near]
    to_other = closest[near] - femur.vertices[near]
    length = np.linalg.norm(to_other, axis=1)
    # Where the bones touch (length ~ 0) the direction is undefined: use the other normal.
    u = np.where(length[:, None] > 1e-9, to_other / np.maximum(length, 1e-300)[:, None], -n_o)
    facing = (np.einsum("ij,ij->i", n_f, u) >= cos_lim) & (
        np.einsum("ij,ij->i", n_o, -u) >= cos_lim
    )
    ids = near[facing]
    return ContactRegion(
        vertex_ids=ids.astype(np.int64),
        distance_mm=d[ids],
        min_gap_mm=gap,
        threshold_mm=threshold,
    )


def groove_position(
    points: ArrayLike,
    normals: ArrayLike,
    ml_dir: ArrayLike,
    *,
    bin_mm: float = 1.0,
    central: tuple[float, float] = (15.0, 85.0),
) -> float:
    """ML coordinate of the trochlear groove (or intercondylar notch) of a region: rule 2.

    Parameters
    ----------
    points : (k, 3) float
        Region vertices (femur mesh frame, mm).
    normals : (k, 3) float
        Their outward unit normals.
    ml_dir : (3,) float
        Medial-to-lateral direction (unit after normalisation).
    bin_mm : float
        Width of the ML profile bins (mm).
    central : (2,) float
        Percentiles of ``s`` bounding the search (the groove is not at the region's edge).

    Returns
    -------
    float
        ``s_groove`` such that medial vertices have ``points @ ml_dir < s_groove`` (mm).

    Raises
    ------
    ValueError
        Fewer than 10 points or mismatched shapes.
    """
    p = np.asarray(points, dtype=float)
    nrm = np.asarray(normals, dtype=float)
    if p.ndim != 2 or p.shape[1] != 3 or nrm.shape != p.shape:
        raise ValueError(f"points and normals must both be (k, 3), got {p.shape} and {nrm.shape}")
    if len(p) < 10:
        raise ValueError(f"too few points to locate the groove: {len(p)} < 10")
    m = unit_vector(ml_dir, "ml_dir")
    u = nrm.mean(axis=0)
    u = u - (u @ m) * m
    if np.linalg.norm(u) < 1e-9:
        raise ValueError("region normals average to the ML direction; cannot define the groove")
    u /= np.linalg.norm(u)
    g = np.cross(u, m)
    s, h, t = p @ m, p @ u, p @ g
    lo, hi = np.percentile(s, central)
    edges = np.arange(s.min(), s.max() + bin_mm, bin_mm)
    nb = max(len(edges) - 1, 1)
    b = np.clip(np.searchsorted(edges, s, side="right") - 1, 0, nb - 1)
    centres = edges[:nb] + 0.5 * bin_mm
    occupied = np.bincount(b, minlength=nb) > 0
    col = (np.cumsum(occupied) - 1)[b]  # design-matrix column of each point's bin
    k = int(occupied.sum())
    tc = t - t.mean()
    trend = np.column_stack([tc, tc**2])
    # Normal equations of h ~ profile[bin] + c1 t + c2 t^2, assembled blockwise (a dense
    # (k_points, n_bins + 2) least-squares solve is needlessly slow).
    N = np.zeros((k + 2, k + 2))
    N[np.arange(k), np.arange(k)] = np.bincount(col, minlength=k)
    for j in range(2):
        N[:k, k + j] = N[k + j, :k] = np.bincount(col, trend[:, j], minlength=k)
    N[k:, k:] = trend.T @ trend
    rhs = np.concatenate([np.bincount(col, h, minlength=k), trend.T @ h])
    beta = np.linalg.lstsq(N, rhs, rcond=None)[0]
    profile = np.full(nb, -np.inf)  # empty bins are "deepest": a gap between facets
    profile[occupied] = beta[:k]
    inside = (centres >= lo) & (centres <= hi)
    if not inside.any():
        return float(np.median(s))
    empty = inside & ~occupied
    if empty.any():
        # Longest run of empty central bins; its middle.
        idx = np.flatnonzero(empty)
        runs = np.split(idx, np.flatnonzero(np.diff(idx) > 1) + 1)
        run = max(runs, key=len)
        return float(0.5 * (centres[run[0]] + centres[run[-1]]))
    cand = np.flatnonzero(inside)
    j = cand[np.argmin(profile[cand])]
    if 0 < j < nb - 1 and occupied[j - 1] and occupied[j + 1]:
        y0, y1, y2 = profile[j - 1], profile[j], profile[j + 1]
        denom = y0 - 2 * y1 + y2
        if denom > 0:
            return float(centres[j] + 0.5 * bin_mm * (y0 - y2) / denom)
    return float(centres[j])


def split_medial_lateral(
    points: ArrayLike, ml_dir: ArrayLike, s_groove: float
) -> NDArray[np.bool_]:
    """Medial mask (k,) bool: ``points @ ml_dir < s_groove`` (femur mesh frame, mm)."""
    m = unit_vector(ml_dir, "ml_dir")
    return np.asarray(points, dtype=float) @ m < s_groove


def union_of_regions(
    ids_by_pose: list[IntArray],
    medial_by_pose: list[NDArray[np.bool_]],
    score_by_pose: list[FloatArray],
) -> tuple[IntArray, NDArray[np.bool_]]:
    """Union of per-pose regions with one side label per vertex: rule 3.

    Parameters
    ----------
    ids_by_pose : list of (k_p,) int
        Femur vertex ids selected at each pose.
    medial_by_pose : list of (k_p,) bool
        Their medial flags at that pose.
    score_by_pose : list of (k_p,) float
        Distance above that pose's smallest gap (mm); the lowest score decides the side.

    Returns
    -------
    ids : (k,) int
        Sorted unique vertex ids.
    medial : (k,) bool
        Side of each (from the pose where it was closest).
    """
    if not ids_by_pose:
        return np.zeros(0, dtype=np.int64), np.zeros(0, dtype=bool)
    ids = np.concatenate([np.asarray(i, dtype=np.int64) for i in ids_by_pose])
    med = np.concatenate([np.asarray(m, dtype=bool) for m in medial_by_pose])
    score = np.concatenate([np.asarray(s, dtype=float) for s in score_by_pose])
    order = np.lexsort((score, ids))  # by id, then best score first
    ids, med = ids[order], med[order]
    first = np.ones(len(ids), dtype=bool)
    first[1:] = ids[1:] != ids[:-1]
    return ids[first], med[first]


def vertex_ids_from_patch(
    femur: Surface,
    patch_vertices: ArrayLike,
    patch_faces: ArrayLike | None = None,
    *,
    tolerance_mm: float = 0.25,
) -> IntArray:
    """Femur vertex ids lying on a user's patch (a hand selection exported as a mesh).

    Parameters
    ----------
    femur : Surface
        Canonical femur mesh (femur mesh frame, mm).
    patch_vertices : (m, 3) float
        Patch vertices in the same frame (mm).
    patch_faces : (f, 3) int, optional
        Patch triangles. Without them (a point cloud), femur vertices within ``tolerance_mm``
        of a patch vertex are taken; with them, femur vertices within ``tolerance_mm`` of the
        patch surface (so a remeshed patch also works).
    tolerance_mm : float
        Distance tolerance (mm).

    Returns
    -------
    (k,) int
        Sorted femur vertex ids.
    """
    pv = np.asarray(patch_vertices, dtype=float)
    if pv.ndim != 2 or pv.shape[1] != 3 or len(pv) == 0:
        raise ValueError(f"patch_vertices must be a non-empty (m, 3) array, got {pv.shape}")
    if patch_faces is None or len(np.asarray(patch_faces)) == 0:
        hits = femur.kdtree.query_ball_point(pv, r=tolerance_mm)
        ids = np.unique(np.concatenate([np.asarray(h, dtype=np.int64) for h in hits]))
        return ids
    patch = Surface(pv, patch_faces)
    d, _, _ = patch.closest_points(femur.vertices, max_distance_mm=tolerance_mm)
    return np.flatnonzero(np.isfinite(d)).astype(np.int64)


@dataclass(frozen=True)
class SurfaceSelection:
    """Femur vertex ids of one named surface and how they were chosen.

    Attributes
    ----------
    vertex_ids : (k,) int
        Femur vertex ids (canonical femur mesh), ascending.
    source : str
        ``"auto"`` (rules 1-4) or ``"user"`` (rule 5).
    poses : tuple of str
        Poses the selection came from (empty for user selections).
    info : dict
        JSON-able diagnostics: per pose ``min_gap_mm``, ``threshold_mm``, ``groove_s_mm``.
    """

    vertex_ids: IntArray
    source: str
    poses: tuple[str, ...]
    info: dict


def _split_plane(
    femur: Surface, regions: list[ContactRegion], ml_dir: FloatArray, fallback_s: float | None
) -> float | None:
    """Groove (or notch) ML coordinate of the union of regions; fallback when it is one-sided."""
    ids = np.unique(np.concatenate([r.vertex_ids for r in regions])) if regions else np.zeros(0)
    ids = ids.astype(np.int64)
    if len(ids) < 10:
        return fallback_s
    pts = femur.vertices[ids]
    s0 = groove_position(pts, femur.vertex_normals[ids], ml_dir)
    s = pts @ ml_dir
    if fallback_s is not None and min((s < s0).mean(), (s >= s0).mean()) < 0.1:
        return fallback_s  # the union covers one side only: use the anatomical midline
    return s0


def sagittal_window(
    points: ArrayLike,
    distance_mm: ArrayLike,
    ml_dir: ArrayLike,
    axis_point: ArrayLike,
    window_deg: float = TF_WINDOW_DEG,
) -> NDArray[np.bool_]:
    """Mask (k,) of the points within ``window_deg`` of the closest-approach point: rule 5.

    Parameters
    ----------
    points : (k, 3) float
        One side of a condylar region (femur mesh frame, mm).
    distance_mm : (k,) float
        Their distances to the facing bone (mm); the smallest marks the closest approach.
    ml_dir : (3,) float
        Medial-to-lateral direction (the axis of the sagittal angle).
    axis_point : (3,) float
        A point of the epicondylar axis (mm), e.g. the epicondyle midpoint.
    window_deg : float
        Half-width of the window (deg).

    Returns
    -------
    (k,) bool
        True where the sagittal angle about the axis differs from that of the closest point by
        at most ``window_deg`` (all True for an empty input).
    """
    p = np.asarray(points, dtype=float)
    d = np.asarray(distance_mm, dtype=float)
    if len(p) == 0:
        return np.zeros(0, dtype=bool)
    m = unit_vector(ml_dir, "ml_dir")
    e1 = np.cross(m, np.eye(3)[int(np.argmin(np.abs(m)))])
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(m, e1)
    q = p - np.asarray(axis_point, dtype=float)
    ang = np.arctan2(q @ e2, q @ e1)
    ref = ang[int(np.argmin(d))]
    delta = np.angle(np.exp(1j * (ang - ref)))
    return np.abs(np.degrees(delta)) <= window_deg


def _windowed(
    femur: Surface,
    reg: ContactRegion,
    med: NDArray[np.bool_],
    ml_dir: FloatArray,
    axis_point: FloatArray | None,
    min_points: int,
    window_deg: float,
) -> tuple[ContactRegion, NDArray[np.bool_], dict]:
    """Rule 5 on each side of a condylar region; a side left too small stays unwindowed."""
    if axis_point is None or len(reg.vertex_ids) == 0:
        return reg, med, {"window_deg": None}
    keep = np.ones(len(reg.vertex_ids), dtype=bool)
    dropped = {}
    for side, mask in (("medial", med), ("lateral", ~med)):
        idx = np.flatnonzero(mask)
        if len(idx) == 0:
            continue
        ok = sagittal_window(
            femur.vertices[reg.vertex_ids[idx]],
            reg.distance_mm[idx],
            ml_dir,
            axis_point,
            window_deg,
        )
        if ok.sum() < max(min_points, 1):
            dropped[side] = 0
            continue
        keep[idx[~ok]] = False
        dropped[side] = int((~ok).sum())
    out = ContactRegion(
        vertex_ids=reg.vertex_ids[keep],
        distance_mm=reg.distance_mm[keep],
        min_gap_mm=reg.min_gap_mm,
        threshold_mm=reg.threshold_mm,
    )
    return out, med[keep], {"window_deg": window_deg, "window_dropped": dropped}


def notch_position(
    points: ArrayLike,
    ml_dir: ArrayLike,
    s_mid: float,
    *,
    search_mm: float = NOTCH_SEARCH_MM,
    bin_mm: float = 1.0,
) -> float:
    """ML coordinate of the intercondylar notch in a condylar contact region: rule 2b.

    Parameters
    ----------
    points : (k, 3) float
        Union of the tibial contact regions (femur mesh frame, mm).
    ml_dir : (3,) float
        Medial-to-lateral direction.
    s_mid : float
        ML coordinate of the femur's midline (epicondyle midpoint, mm).
    search_mm : float
        Half-width of the search interval about ``s_mid`` (mm).
    bin_mm : float
        Bin width of the ML histogram (mm).

    Returns
    -------
    float
        Middle of the longest run of empty bins within ``s_mid +- search_mm`` (the notch:
        no femoral surface faces the plateau there), the one nearest ``s_mid`` on ties; the
        least-populated bin when no bin is empty; ``s_mid`` when the region has no points there.
    """
    m = unit_vector(ml_dir, "ml_dir")
    s = np.asarray(points, dtype=float) @ m
    edges = np.arange(s_mid - search_mm, s_mid + search_mm + 1e-9, bin_mm)
    counts, _ = np.histogram(s, bins=edges)
    centres = 0.5 * (edges[:-1] + edges[1:])
    if counts.sum() == 0:
        return float(s_mid)
    empty = np.flatnonzero(counts == 0)
    if len(empty):
        runs = np.split(empty, np.flatnonzero(np.diff(empty) > 1) + 1)
        run = max(runs, key=lambda r: (len(r), -abs(centres[r].mean() - s_mid)))
        return float(centres[run].mean())
    low = np.flatnonzero(counts == counts.min())
    return float(centres[low[np.argmin(np.abs(centres[low] - s_mid))]])


def _notch_plane(
    femur: Surface, regions: list[ContactRegion], ml_dir: FloatArray, s_mid: float | None
) -> float | None:
    """Notch ML coordinate of the union of condylar regions (rule 2b); rule 2 without a midline."""
    if s_mid is None:
        return _split_plane(femur, regions, ml_dir, None)
    ids = np.unique(np.concatenate([r.vertex_ids for r in regions])) if regions else np.zeros(0)
    if len(ids) < 10:
        return s_mid
    return notch_position(femur.vertices[ids.astype(np.int64)], ml_dir, s_mid)


def _sides(femur: Surface, reg: ContactRegion, ml_dir: FloatArray, s0: float | None):
    if s0 is None:
        return np.zeros(len(reg.vertex_ids), dtype=bool)
    return split_medial_lateral(femur.vertices[reg.vertex_ids], ml_dir, s0)


def _widened(
    femur: Surface,
    other: Surface,
    T: ArrayLike,
    reg: ContactRegion,
    margin: float,
    ml_dir: FloatArray,
    s0: float | None,
    margins_mm: tuple[float, ...],
    facing_angle_deg: float,
    min_points: int,
) -> tuple[ContactRegion, NDArray[np.bool_], float]:
    """The region at the first margin giving both sides ``min_points`` vertices (rule 1)."""
    med = _sides(femur, reg, ml_dir, s0)
    for wider in margins_mm:
        if min(int(med.sum()), int((~med).sum())) >= min_points:
            break
        reg = facing_region(femur, other, T, gap_margin_mm=wider, facing_angle_deg=facing_angle_deg)
        margin = wider
        med = _sides(femur, reg, ml_dir, s0)
    return reg, med, float(margin)


def _info(reg: ContactRegion, s0: float | None, margin: float) -> dict:
    return {
        "min_gap_mm": reg.min_gap_mm,
        "gap_margin_mm": margin,
        "threshold_mm": reg.threshold_mm,
        "groove_s_mm": s0,
        "n_vertices": len(reg.vertex_ids),
    }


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
    facing_angle_deg: float = 60.0,
    hinge_poses: list[str] | None = None,
    min_points: int = 0,
    margin_steps_mm: tuple[float, ...] = (),
    ml_midpoint: ArrayLike | None = None,
    tf_window_deg: float = TF_WINDOW_DEG,
) -> dict[str, SurfaceSelection]:
    """All automatic selections (rules 1-4 of the module docstring).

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
        ``trochlea.gap_margin_mm``.
    facing_angle_deg : float
        Facing tolerance of rule 1 (deg).
    hinge_poses : list of str, optional
        Poses whose contact regions form the hinge union (default: every pose given).
    min_points : int
        With ``margin_steps_mm``: when the medial or lateral part of a single-pose region
        (efc, ffc, tf_extension, tf_flexion) has fewer vertices, the margin is widened to the
        next step (e.g. a patella riding laterally at EOS_0 faces only the lateral facet); the
        hinge union is widened the same way (all its poses together). The margin used is in
        ``info``.
    margin_steps_mm : tuple of float
        Wider margins to try in order (only those above ``gap_margin_mm``).
    ml_midpoint : (3,) float, optional
        A point of the femur's ML midline (e.g. the epicondyle midpoint, mm): the split plane
        when a union of regions lies on one side only, and the point of the epicondylar axis
        of the condylar arc window (rule 5; without it no window is applied).
    tf_window_deg : float
        Half-width of the condylar arc window (deg), rule 5.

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
    wider = tuple(sorted(x for x in margin_steps_mm if x > base))
    out: dict[str, SurfaceSelection] = {}

    # Patellofemoral: regions at every pose, ONE groove plane from their union (rule 2).
    pf = {
        pose: facing_region(
            femur, patella, T, gap_margin_mm=base, facing_angle_deg=facing_angle_deg
        )
        for pose, T in T_femur_patella_by_pose.items()
    }
    s_pf = _split_plane(femur, list(pf.values()), m, fallback)
    hinge_regions = {p: pf[p] for p in T_femur_patella_by_pose if p in hinge_set}
    hinge_margin = base
    for wider_margin in (None, *wider):
        if wider_margin is not None:
            hinge_margin = wider_margin
            hinge_regions = {
                p: facing_region(
                    femur,
                    patella,
                    T_femur_patella_by_pose[p],
                    gap_margin_mm=wider_margin,
                    facing_angle_deg=facing_angle_deg,
                )
                for p in hinge_regions
            }
        hinge_ids, hinge_med = union_of_regions(
            [r.vertex_ids for r in hinge_regions.values()],
            [_sides(femur, r, m, s_pf) for r in hinge_regions.values()],
            [r.distance_mm - r.min_gap_mm for r in hinge_regions.values()],
        )
        if min(int(hinge_med.sum()), int((~hinge_med).sum())) >= min_points:
            break
    hinge_info = {p: _info(r, s_pf, hinge_margin) for p, r in hinge_regions.items()}
    for key, pose in (("efc", extension_pose), ("ffc", flexion_pose)):
        reg, med, margin = _widened(
            femur,
            patella,
            T_femur_patella_by_pose[pose],
            pf[pose],
            base,
            m,
            s_pf,
            wider,
            facing_angle_deg,
            min_points,
        )
        for side, mask in (("medial", med), ("lateral", ~med)):
            out[f"{key}_{side}"] = SurfaceSelection(
                reg.vertex_ids[mask], "auto", (pose,), {pose: _info(reg, s_pf, margin)}
            )
    poses = tuple(hinge_regions)
    for side, mask in (("medial", hinge_med), ("lateral", ~hinge_med)):
        out[f"hinge_{side}"] = SurfaceSelection(hinge_ids[mask], "auto", poses, hinge_info)

    # Tibiofemoral: distal and posterior condyles, one notch plane from their union.
    if tibia is not None:
        tf_poses = [p for p in (extension_pose, flexion_pose) if p in T_femur_tibia_by_pose]
        tf = {
            p: facing_region(
                femur,
                tibia,
                T_femur_tibia_by_pose[p],
                gap_margin_mm=base,
                facing_angle_deg=facing_angle_deg,
            )
            for p in tf_poses
        }
        s_tf = _notch_plane(femur, list(tf.values()), m, fallback)
        for key, pose in (("tf_extension", extension_pose), ("tf_flexion", flexion_pose)):
            if pose not in tf:
                continue
            reg, med, margin = _widened(
                femur,
                tibia,
                T_femur_tibia_by_pose[pose],
                tf[pose],
                base,
                m,
                s_tf,
                wider,
                facing_angle_deg,
                min_points,
            )
            reg, med, win = _windowed(
                femur,
                reg,
                med,
                m,
                None if ml_midpoint is None else np.asarray(ml_midpoint, dtype=float),
                min_points,
                tf_window_deg,
            )
            info = {pose: {**_info(reg, s_tf, margin), **win}}
            for side, mask in (("medial", med), ("lateral", ~med)):
                out[f"{key}_{side}"] = SurfaceSelection(reg.vertex_ids[mask], "auto", (pose,), info)
    order = ["hinge", "efc", "ffc", "tf_extension", "tf_flexion"]
    return {
        f"{k}_{s}": out[f"{k}_{s}"]
        for k in order
        for s in ("medial", "lateral")
        if f"{k}_{s}" in out
    }
