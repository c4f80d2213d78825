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
1b. Per-side gap (:func:`side_region`). The medial and the lateral part (rule 2) are selected
   against their OWN smallest gap: a side's vertex is kept when its distance is at most the
   smallest distance of that side's facing vertices + ``gap_margin_mm``. Each facet carries its
   own cartilage, and a patella riding laterally at EOS_0, or a tibia in slight varus at
   EOS_90, is several mm farther from one facet than from the other; against the pose's
   single smallest gap that facet got few or no vertices, and widening the margin for it also
   grew the other side onto flat surfaces (on the sample cohort: tf_flexion patches reaching
   the posterior metaphysis, radii 70-1150 mm). A side whose closest facing vertex lies more
   than ``SIDE_GAP_SEARCH_MM`` (8 mm) + the largest margin above the pose's gap faces nothing.
1c. Widening by area (``select_surfaces(min_area_mm2=..., margin_steps_mm=...)``). THE ORDER,
   shared with the synthetic truth (:func:`kneepipe.synth.truth.select_patch`, on dense exact
   samples): for each side on its own, at each margin in turn (``gap_margin_mm``, then the
   wider ``margin_steps_mm``),
   (i) select the side at that margin (rules 1b, 3; for the hinge: its union over the hinge
       poses), (ii) apply the condylar arc window (rule 5, tf surfaces only; always applied),
       (iii) refine on dense samples (rule 6, when enabled), and only then (iv) measure the
       patch's area; stop at the first margin whose patch covers ``min_area_mm2`` (stage:
       ``MIN_PATCH_AREA_MM2`` = 150 mm^2), else keep the widest. With the dense refinement a
       widened patch is then cut back to the margin at which it just covers the area (its
       samples closest to the facing bone, :func:`area_margin`), between the last margin
       that fell short and the first that did not: jumping to the next margin step made the
       patch change discontinuously with the poses (on the 100-subject cohort 18 of 200 truth
       EFC sides were widened and 26 more lay within 50 mm^2 of the threshold; on S004 the
       stage widened the lateral EFC side to 4 mm and the truth did not, 1,451 against 796
       samples and 3.8 mm between their facet centres at the same, true, poses; on 40
       subjects of that cohort the cut-back changed the number of EFC and FFC axes missing
       2 deg / 1 mm by at most one: it removes a discontinuity, not the main error). The area
       is that of the dense patch (rule 6: samples x area per sample), without the
       refinement that of the vertices (:func:`vertex_areas`; no cut-back there). The
       criterion is an area, not a vertex count, so that it does not depend on the mesh
       resolution. Without the dense refinement a side must also have ``min_points``
       vertices, so that a fit to the vertices can run; with it (the stage) only the area
       counts (on sample S03 the vertex count alone widened a registered
       tf_extension side from 2.5 to 4 mm and moved its axis by 9 deg).
2. Medial/lateral split (:func:`groove_position`). Seen along the mean outward normal ``u`` of
   the region (towards the patella), the trochlea is a valley running across ``ml_dir``. Each
   vertex gets an ML coordinate ``s = v . ml_dir``, a height ``h = v . u`` and a coordinate along
   the groove ``t = v . (u x ml_dir)``; the height is modelled as a profile in ``s`` (bins of
   1 mm or the median mesh edge length, whichever is larger: :func:`profile_bin_mm`; with 1 mm
   bins on the sample's 3-3.6 mm meshes most bins were empty by sampling and the empty-run rule
   put S03's groove 2.5 mm lateral, tilting its medial facet axes by 7-13 deg)
   plus a quadratic in ``t`` (the band's curvature along the groove), fitted jointly by least
   squares. The groove is the deepest bin of the profile inside the central part of the region
   (between its 15th and 85th ML percentiles), refined by a parabola through its neighbours;
   a run of EMPTY bins there (the region falls apart into two facets, or the intercondylar notch
   between the condyles) counts as deepest and its middle is taken. The split surface is the
   plane through that point normal to ``ml_dir``: medial = ``s < s_groove``. ONE plane per
   femur: it is located on the union of the patellar regions of all registered poses (the
   whole trochlea the patella visits) and then splits every patellar surface (hinge, efc, ffc),
   so that a one-sided contact at one pose (a patella riding laterally at EOS_0) cannot move
   it; it is located twice, the second time on the union of the per-side regions (rule 1b) at
   the first plane, whose two facets are then both fully represented. If a union lies
   (almost, < 10 %) on one side of its plane, the femur's ML midline (``ml_midpoint``, the
   epicondyle midpoint) is used instead.
2b. The condyles are split at the intercondylar notch (:func:`notch_position`), located on the
   union of the tibial regions at the extension and flexion poses: the longest run of empty
   1 mm ML bins within ``NOTCH_SEARCH_MM`` (12 mm) of the epicondyle midpoint (no femoral
   surface faces the plateau over the notch), else the least-populated bin there. The
   trochlear valley rule (2) is not used for the condyles: against a flat plateau both condyles
   stand at the same height and the facing region has no valley; on the sample it put the
   split inside the medial condyle (lateral patches reaching 15 mm medial). Without
   ``ml_midpoint`` rule 2 is used.
   The condyles lie either side of the notch: the NOTCH BAND (:func:`_notch_band`, with
   ``ml_midpoint``) is the ML gap between the two tf_flexion patches at the first margin
   (each side within its own gap, rule 1b, windowed, rule 5, dense, rule 6): from the most
   lateral medial point to the most medial lateral point. Both condylar surfaces exclude it
   (medial ``s < lo``, lateral ``s >= hi``). At flexion the plateau faces the posterior
   condyles on either side of the open notch; at extension the femoral surface over the notch's
   anterior end faces the tibial eminence within the margin, so the extension regions ran
   continuously across the midline (synthetic sample S03, cohort S05, S06, S09, S10), and which
   condyle the midline strip joined depended on the split's exact position: 1.2 mm of split
   difference moved a tf_extension centre by 2-4 mm (10-50 deg of axis error). That strip is
   not condylar articular surface.
3. Hinge region: per side, the union over the hinge poses of the per-side patellar contact
   regions (1-1b; a vertex belongs to the side it lies on, rule 2, whichever pose selected it),
   widened as one (1c). Which poses are hinge poses is the caller's choice
   (``select_surfaces(hinge_poses=...)``; the stage default is every registered pose, as the
   synthetic truth defines it; ``calibration`` keeps evaluation poses out of the hinge model).
4. Condyles: rules 1-1c with the tibia as the facing bone at the extension pose (EOS_0, distal
   condyles: ``tf_extension``) and at the flexion pose (EOS_90, posterior condyles:
   ``tf_flexion``), split by rule 2.
5. Condylar arc window (:func:`sagittal_window`; tf_extension and tf_flexion only, when the
   epicondylar midpoint is known). A convex condyle of sagittal radius ``R`` facing a (nearly
   flat) plateau lies within ``margin`` of its closest approach only over the half-angle
   ``acos(1 - margin / R)`` about its centre: 27 deg for R = 22 mm and a 2.5 mm margin, 36 deg
   for R = 13 mm. A flat or concave femoral surface can stay within the margin much farther:
   at the flexion pose the posterior metaphysis above the condyles and, at the extension pose,
   the notch walls face the plateau within a few mm (seen on the synthetic sample: tf_flexion
   strips reaching 35 mm proximal, radii 150-1000 mm). So each side of a condylar region keeps
   only the vertices whose sagittal angle about the epicondylar axis (through ``ml_midpoint``
   along ``ml_dir``) is within ``TF_WINDOW_DEG`` (30 deg) of the direction the plateau faces:
   minus the mean outward normal of the tibia at the side's closest points. (Centred on the
   closest vertex instead, the window followed whichever of two near-equal distance minima a
   mesh happened to sample: on sample S03 the medial closest point lay on the flat
   condyle-metaphysis transition at 40 deg proximal of the condylar contact, giving truth
   radii of 400 mm.) The window is applied at every margin before the area test (rule 1c);
   with the dense refinement the samples are windowed, and the vertex ids (which only seed
   the sampled faces) keep their unwindowed set when the window would leave none.
6. Dense refinement (:func:`dense_patch`, ``select_surfaces(dense_spacing_mm=...)``; the
   stage uses ``DENSE_SPACING_MM`` = 0.5 mm). Mesh vertices resolve a patch boundary only to
   the edge length (3-3.6 mm on the synthetic sample: 30-60 vertices per facet). The faces
   around each side's selection (and their one-ring) are sampled on a barycentric grid thinned
   to one point per 0.5 mm cube, with interpolated vertex normals, and rules 1-1b (the side's
   own smallest gap over the samples + the margin the vertex selection used) and 5 are applied
   again to the samples; the cylinder is fitted to them (the vertex ids stay the selection
   reported and drawn). This is the synthetic truth's procedure on the mesh instead of the
   exact surface; on the sample it brought the EFC errors from 3-5 deg / 2-3 mm to 0.2-0.7 deg.
   The samples' closest-point queries stop at the side's vertex threshold +
   ``DENSE_CUT_SLACK_MM`` (speed only: a pose is re-queried without the cut-off when its
   smallest sample distance + margin exceeds it, so the result never depends on it).
   The sampled faces are those of the side's UNWINDOWED vertex selection, so that the window
   (rule 5) is referenced to the same region as in the truth, all the side's samples within
   the margin (seeded by the windowed vertices, the reference followed the previous window:
   2 deg off on sample S03, whose tf_flexion radii were then 2-4 mm larger than the truth's).
7. A user selection (vertex ids of the canonical femur mesh, or a patch mesh in its frame)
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
TF_WINDOW_DEG = 30.0
#: Half-width of the notch search about the epicondyle midpoint (mm), rule 2b.
NOTCH_SEARCH_MM = 12.0
#: A side whose closest facing vertex lies more than this above the pose's smallest gap (plus
#: the largest margin) does not face the other bone at that pose (mm), rule 1b.
SIDE_GAP_SEARCH_MM = 8.0
#: Spacing of the dense face samples a selection is refined on before fitting (mm), rule 6.
DENSE_SPACING_MM = 0.5
#: Default smallest area of a side patch before its margin is widened (mm^2), rule 1c.
MIN_PATCH_AREA_MM2 = 150.0
#: Closest-point queries of the dense samples (rule 6) stop at the side's vertex threshold
#: at the pose + this (mm). Speed only: :func:`dense_patch` re-queries a pose without the
#: cut-off whenever its smallest sample distance + margin exceeds it.
DENSE_CUT_SLACK_MM = 1.0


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
    facing_normal : (k, 3) float, optional
        Outward unit normal of the other bone at each vertex's closest point (femur frame).
    """

    vertex_ids: IntArray
    distance_mm: FloatArray
    min_gap_mm: float
    threshold_mm: float
    facing_normal: FloatArray | None = None


def unit_vector(v: ArrayLike, name: str) -> FloatArray:
    """``v / |v|`` for a finite non-zero (3,) vector, else ValueError naming ``name``."""
    v = np.asarray(v, dtype=float)
    if v.shape != (3,) or not np.all(np.isfinite(v)) or np.linalg.norm(v) == 0:
        raise ValueError(f"{name} must be a finite non-zero (3,) vector, got {v!r}")
    return v / np.linalg.norm(v)


def facing_mask(
    points: ArrayLike,
    normals: ArrayLike,
    closest: ArrayLike,
    other_normals: ArrayLike,
    facing_angle_deg: float,
) -> NDArray[np.bool_]:
    """The facing test of rule 1 (shared by the stage's vertex and dense selections and the truth).

    Parameters
    ----------
    points : (k, 3) float
        Femoral points (any one frame, mm).
    normals : (k, 3) float
        Their outward unit normals (same frame).
    closest : (k, 3) float
        Each point's closest point on the other bone (same frame, mm).
    other_normals : (k, 3) float
        Outward unit normal of the other bone at ``closest`` (same frame).
    facing_angle_deg : float
        Largest angle (deg) between ``normals`` and the direction ``u`` from the point to its
        closest point, and between ``other_normals`` and ``-u``.

    Returns
    -------
    (k,) bool
        True where both angles are within the limit. Where the two points coincide (touching
        bones, ``|closest - point| <= 1e-9`` mm) ``u`` is undefined and ``-other_normals`` is
        used.
    """
    p = np.asarray(points, dtype=float)
    n_f = np.asarray(normals, dtype=float)
    n_o = np.asarray(other_normals, dtype=float)
    to = np.asarray(closest, dtype=float) - p
    length = np.linalg.norm(to, axis=1)
    u = np.where(length[:, None] > 1e-9, to / np.maximum(length, 1e-300)[:, None], -n_o)
    cos_lim = np.cos(np.radians(facing_angle_deg))
    return (np.einsum("ij,ij->i", n_f, u) >= cos_lim) & (np.einsum("ij,ij->i", n_o, -u) >= cos_lim)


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
    facing = facing_mask(
        femur.vertices[near],
        femur.vertex_normals[near],
        closest[near],
        normal_other[near],
        facing_angle_deg,
    )
    ids = near[facing]
    return ContactRegion(
        vertex_ids=ids.astype(np.int64),
        distance_mm=d[ids],
        min_gap_mm=gap,
        threshold_mm=threshold,
        facing_normal=normal_other[ids],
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


def profile_bin_mm(femur: Surface) -> float:
    """ML bin width of the groove profile on mesh vertices: rule 2.

    Parameters
    ----------
    femur : Surface
        Femur mesh (femur mesh frame, mm).

    Returns
    -------
    float
        1 mm, or the median edge length of the mesh (mm) when it is coarser: with 3-4 mm edges
        most 1 mm bins are empty by sampling alone and the empty-run rule then places the
        groove at random. (The dense refinement, rule 6, bins its face samples at 1 mm.)
    """
    e = femur.faces[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2)
    length = np.linalg.norm(femur.vertices[e[:, 0]] - femur.vertices[e[:, 1]], axis=1)
    return max(1.0, float(np.median(length)))


def _split_plane(
    femur: Surface,
    regions: list[ContactRegion],
    ml_dir: FloatArray,
    fallback_s: float | None,
    dense_spacing_mm: float | None = None,
) -> float | None:
    """Groove (or notch) ML coordinate of the union of regions; fallback when it is one-sided.

    With ``dense_spacing_mm`` the profile is built on face samples of the union (rule 6,
    :func:`face_samples`) in 1 mm bins; otherwise on the vertices in :func:`profile_bin_mm`
    bins.
    """
    ids = np.unique(np.concatenate([r.vertex_ids for r in regions])) if regions else np.zeros(0)
    ids = ids.astype(np.int64)
    if len(ids) < 10:
        return fallback_s
    if dense_spacing_mm:
        pts, nrm, _ = face_samples(femur, ids, dense_spacing_mm)
        s0 = groove_position(pts, nrm, ml_dir, bin_mm=1.0)
    else:
        pts, nrm = femur.vertices[ids], femur.vertex_normals[ids]
        s0 = groove_position(pts, nrm, ml_dir, bin_mm=profile_bin_mm(femur))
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
    facing_normals: ArrayLike | None = None,
) -> NDArray[np.bool_]:
    """Mask (k,) of the points within ``window_deg`` of sagittal angle of a reference: rule 5.

    The reference is the direction the plateau faces (minus the mean of ``facing_normals``)
    when they are given (the stage and the truth), else the closest-approach point (the
    smallest ``distance_mm``). Angles are about the axis through ``axis_point`` along
    ``ml_dir`` (femur mesh frame).

    Parameters
    ----------
    points : (k, 3) float
        One side of a condylar region (femur mesh frame, mm).
    distance_mm : (k,) float
        Their distances to the facing bone (mm); without ``facing_normals`` the smallest marks
        the reference (the closest approach).
    ml_dir : (3,) float
        Medial-to-lateral direction (the axis of the sagittal angle).
    axis_point : (3,) float
        A point of the epicondylar axis (mm), e.g. the epicondyle midpoint.
    window_deg : float
        Half-width of the window (deg).
    facing_normals : (k, 3) float, optional
        Outward normals of the facing bone (tibia) at the points' closest points. When given,
        the window is centred on the direction the plateau faces: the sagittal angle of minus
        their mean (rule 5), not on the closest point.

    Returns
    -------
    (k,) bool
        True where the sagittal angle about the axis differs from the reference angle by at
        most ``window_deg`` (all True for an empty input).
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
    if facing_normals is not None:
        u = -np.asarray(facing_normals, dtype=float).mean(axis=0)
        ref = np.arctan2(u @ e2, u @ e1)
    else:
        ref = ang[int(np.argmin(d))]
    delta = np.angle(np.exp(1j * (ang - ref)))
    return np.abs(np.degrees(delta)) <= window_deg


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
    medial = _sides(femur, wide, ml_dir, s0)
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


def _sides(
    femur: Surface, reg: ContactRegion, ml_dir: FloatArray, s0: float | None
) -> NDArray[np.bool_]:
    """Medial mask of a region's vertices at the split ``s0`` (all False without a split)."""
    if s0 is None:
        return np.zeros(len(reg.vertex_ids), dtype=bool)
    return split_medial_lateral(femur.vertices[reg.vertex_ids], ml_dir, s0)


def vertex_areas(femur: Surface) -> FloatArray:
    """Area represented by each vertex (mm^2): a third of the area of each incident face."""
    tri = femur.vertices[femur.faces]
    a = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    return np.bincount(femur.faces.ravel(), np.repeat(a / 3.0, 3), minlength=len(femur.vertices))


def side_region(wide: ContactRegion, mask: NDArray[np.bool_], margin_mm: float) -> ContactRegion:
    """One side of a pose's facing region within (that side's smallest gap + margin): rule 1b.

    Parameters
    ----------
    wide : ContactRegion
        Facing vertices of the pose within a wide distance (``SIDE_GAP_SEARCH_MM`` above the
        pose's smallest gap plus the largest margin).
    mask : (k,) bool
        The side's vertices among ``wide.vertex_ids``.
    margin_mm : float
        Margin above the side's smallest gap (mm).

    Returns
    -------
    ContactRegion
        ``min_gap_mm`` is the SIDE's smallest vertex distance (inf when the side faces nothing).
    """
    ids, d = wide.vertex_ids[mask], wide.distance_mm[mask]
    fn = None if wide.facing_normal is None else wide.facing_normal[mask]
    if len(d) == 0:
        return ContactRegion(ids, d, float("inf"), float("inf"), fn)
    g = float(d.min())
    keep = d <= g + margin_mm
    return ContactRegion(
        ids[keep], d[keep], g, g + float(margin_mm), None if fn is None else fn[keep]
    )


def _side_union(
    wides: dict[str, ContactRegion], masks: dict[str, NDArray[np.bool_]], margin_mm: float
) -> tuple[IntArray, dict[str, ContactRegion]]:
    """One side's regions at each pose within its own gap + ``margin_mm`` (rule 1b) and the
    union of their vertex ids (ascending; for the hinge over the hinge poses, rule 3)."""
    regs = {p: side_region(w, masks[p], margin_mm) for p, w in wides.items()}
    ids = (
        np.unique(np.concatenate([r.vertex_ids for r in regs.values()]))
        if regs
        else np.zeros(0, np.int64)
    ).astype(np.int64)
    return ids, regs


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


def first_in_each_cell(cells: IntArray) -> IntArray:
    """Indices (sorted) of the first row of each distinct row of ``cells`` (m, 3) int.

    ``np.unique(cells, axis=0, return_index=True)`` (a stable sort: the first occurrence of
    each row), computed on one int64 key per row (the cell's index in the bounding box of the
    cells), which is several times faster than numpy's row-wise unique; the same indices.
    """
    cells = np.asarray(cells, dtype=np.int64)
    if len(cells) == 0:
        return np.zeros(0, dtype=np.int64)
    lo = cells.min(axis=0)
    span = cells.max(axis=0) - lo + 1
    if float(span[0]) * float(span[1]) * float(span[2]) >= 2.0**62:  # key would overflow
        _, first = np.unique(cells, axis=0, return_index=True)
        return np.sort(first)
    c = cells - lo
    key = (c[:, 0] * span[1] + c[:, 1]) * span[2] + c[:, 2]
    _, first = np.unique(key, return_index=True)
    return np.sort(first)


def face_samples(
    femur: Surface,
    ids: ArrayLike,
    spacing_mm: float = DENSE_SPACING_MM,
    rings: int = 0,
) -> tuple[FloatArray, FloatArray, float]:
    """Even samples of the mesh faces touching ``ids`` (plus ``rings`` one-rings), rule 6.

    Barycentric grids (points at most 0.7 spacing apart) thinned to one per ``spacing_mm``
    cube; Phong tessellation with shape factor 1/2 (Boubekeur & Alexa 2008): each flat sample
    is averaged with its projection onto the three vertices' tangent planes. Flat samples lie on
    the chords, inside a convex surface by ~ R theta^2 / 2 (theta = half the angle an edge
    subtends), the projections outside by as much: the mean is exact on a sphere or cylinder
    to fourth order. Normals are the interpolated vertex normals.

    Parameters
    ----------
    femur : Surface
        Femur mesh (femur mesh frame, mm).
    ids : (k,) int
        Femur vertex ids whose incident faces are sampled.
    spacing_mm : float
        Sample spacing (mm): one sample per cube of this size.
    rings : int
        Number of one-rings of faces added around those faces.

    Returns
    -------
    points : (n, 3) float
        Samples (femur mesh frame, mm).
    normals : (n, 3) float
        Interpolated outward unit vertex normals at the samples (femur mesh frame).
    area_per_sample_mm2 : float
        Area of the sampled faces over the number of samples (mm^2; 0 without samples).
    """
    faces = femur.faces
    vm = np.zeros(len(femur.vertices), dtype=bool)
    vm[np.asarray(ids, dtype=np.int64)] = True
    fm = vm[faces].any(axis=1)
    for _ in range(rings):
        vm[faces[fm].ravel()] = True
        fm = vm[faces].any(axis=1)
    sel = faces[fm]
    if len(sel) == 0:
        return np.zeros((0, 3)), np.zeros((0, 3)), 0.0
    tri, ntri = femur.vertices[sel], femur.vertex_normals[sel]
    face_area = (
        0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1).sum()
    )
    longest = np.linalg.norm(tri - np.roll(tri, 1, axis=1), axis=2).max(axis=1)
    n_sub = np.maximum(np.ceil(longest / (0.7 * spacing_mm)).astype(int), 1)
    pts, nrm = [], []
    for n in np.unique(n_sub):
        i, j = np.meshgrid(np.arange(n + 1), np.arange(n + 1), indexing="ij")
        ok = i + j <= n
        w = np.stack([i[ok], j[ok], n - i[ok] - j[ok]], axis=-1) / n
        t, tn = tri[n_sub == n], ntri[n_sub == n]
        lin = np.einsum("mk,fkd->fmd", w, t)
        off = np.einsum("fmkd,fkd->fmk", lin[:, :, None, :] - t[:, None, :, :], tn)
        proj = lin - np.einsum("mk,fmk,fkd->fmd", w, off, tn)
        pts.append((0.5 * (lin + proj)).reshape(-1, 3))
        nrm.append(np.einsum("mk,fkd->fmd", w, tn).reshape(-1, 3))
    p, nv = np.concatenate(pts), np.concatenate(nrm)
    first = first_in_each_cell(np.floor(p / spacing_mm).astype(np.int64))
    p, nv = p[first], nv[first]
    nv /= np.maximum(np.linalg.norm(nv, axis=1, keepdims=True), 1e-12)
    return p, nv, float(face_area / len(p))


def _facing_distances(
    points: FloatArray,
    normals: FloatArray,
    other: Surface,
    T_femur_other: ArrayLike,
    facing_angle_deg: float,
    max_distance_mm: float | None,
) -> tuple[FloatArray, FloatArray]:
    """Distance (mm; inf where not facing, rule 1, or beyond ``max_distance_mm``) of femoral
    points to the posed other bone, and its outward normal there (femur frame; NaN beyond the
    cut-off)."""
    d, closest, n_o = distances_to_posed_surface(
        points, other, T_femur_other, max_distance_mm=max_distance_mm
    )
    near = np.flatnonzero(np.isfinite(d))
    ok = np.zeros(len(d), dtype=bool)
    ok[near] = facing_mask(points[near], normals[near], closest[near], n_o[near], facing_angle_deg)
    return np.where(ok, d, np.inf), n_o


def dense_patch(
    femur: Surface,
    ids: IntArray,
    facing: list[tuple[Surface, ArrayLike]],
    *,
    margin_mm: float,
    ml_dir: ArrayLike,
    s0: float | None,
    medial: bool,
    facing_angle_deg: float = 60.0,
    window: tuple[FloatArray, float] | None = None,
    spacing_mm: float = DENSE_SPACING_MM,
    max_distance_mm: list[float | None] | None = None,
) -> tuple[FloatArray, FloatArray, float, FloatArray]:
    """Rules 1-1b and 5 re-applied to dense samples of the faces around a selection: rule 6.

    Parameters
    ----------
    femur : Surface
        Femur mesh (femur mesh frame, mm).
    ids : (k,) int
        A side's selected vertex ids; the faces touching them and their one-ring are sampled.
    facing : list of (Surface, (4, 4) float)
        The facing bone and its pose in the femur frame at each pose of the surface.
    margin_mm : float
        Margin above the side's smallest gap (the margin the vertex selection used, mm).
    ml_dir : (3,) float
        Medial-to-lateral direction.
    s0 : float or None
        Split plane (``ml_dir . v``, mm); None keeps every sample.
    medial : bool
        Which side of the split the samples must lie on.
    facing_angle_deg : float
        Facing tolerance (deg).
    window : (axis_point, half_width_deg), optional
        Condylar arc window (rule 5) about the epicondylar axis through ``axis_point``.
    spacing_mm : float
        Sample spacing (mm).
    max_distance_mm : list of (float or None), optional
        Per entry of ``facing``, a cut-off of the closest-point queries (mm; speed only): the
        stage passes the side's vertex threshold at that pose + ``DENSE_CUT_SLACK_MM``. A
        sample is kept only within the side's smallest sample distance + ``margin_mm``; when
        that exceeds the cut-off (or no facing sample lies within it) the pose is queried
        again without one, so the result never depends on it.

    Returns
    -------
    points, normals : (n, 3) float
        Selected samples and their interpolated outward unit normals (femur mesh frame).
    area_per_sample_mm2 : float
        Area of the sampled faces over the number of samples (the patch area is
        ``len(points) * area_per_sample_mm2``).
    excess : (n,) float
        Each kept sample's distance above the side's smallest sample distance (mm; the
        smallest over the poses), from which rule 1c finds its area margin.
    """
    m = unit_vector(ml_dir, "ml_dir")
    p, nv, app = face_samples(femur, ids, spacing_mm, rings=1)
    if len(p) == 0:
        return p, nv, app, np.zeros(0)
    if s0 is not None:
        side = (p @ m < s0) if medial else (p @ m >= s0)
        p, nv = p[side], nv[side]
    cuts = max_distance_mm if max_distance_mm is not None else [None] * len(facing)
    excess, normals_o = [], []
    for (other, T), cut in zip(facing, cuts, strict=True):
        if cut is not None and not np.isfinite(cut):
            cut = None
        d, n_o = _facing_distances(p, nv, other, T, facing_angle_deg, cut)
        g = d.min() if len(d) else np.inf
        if cut is not None and not (np.isfinite(g) and g + margin_mm <= cut):
            d, n_o = _facing_distances(p, nv, other, T, facing_angle_deg, None)
            g = d.min() if len(d) else np.inf
        excess.append(d - g if np.isfinite(g) else d)
        normals_o.append(n_o)
    if not excess:
        return np.zeros((0, 3)), np.zeros((0, 3)), app, np.zeros(0)
    E = np.stack(excess)
    best = E.min(axis=0)
    keep = best <= margin_mm
    if window is not None and keep.any():
        idx = np.flatnonzero(keep)
        k = np.argmin(E[:, idx], axis=0)
        fn = np.stack(normals_o)[k, idx]
        ok = sagittal_window(p[idx], best[idx], m, window[0], window[1], facing_normals=fn)
        keep[idx[~ok]] = False
    return p[keep], nv[keep], app, best[keep]


def area_margin(
    excess_mm: ArrayLike, area_per_point_mm2: float, min_area_mm2: float, floor_mm: float
) -> float:
    """Smallest margin (mm), at least ``floor_mm``, whose points cover ``min_area_mm2`` (rule 1c).

    Parameters
    ----------
    excess_mm : (n,) float
        Each point's distance above its side's smallest gap (mm).
    area_per_point_mm2 : float
        Surface area one point stands for (mm^2).
    min_area_mm2 : float
        Area to cover (mm^2).
    floor_mm : float
        The margin is never below this (the previous margin tried).

    Returns
    -------
    float
        The excess of the k-th closest point, ``k = ceil(min_area / area per point)``; the
        largest excess when there are fewer points (mm).
    """
    e = np.sort(np.asarray(excess_mm, dtype=float))
    if len(e) == 0 or area_per_point_mm2 <= 0:
        return float(floor_mm)
    k = int(np.ceil(min_area_mm2 / area_per_point_mm2))
    return float(max(floor_mm, e[min(k, len(e)) - 1]))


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
    min_area_mm2: float = 0.0,
    ml_midpoint: ArrayLike | None = None,
    tf_window_deg: float = TF_WINDOW_DEG,
    dense_spacing_mm: float | None = None,
) -> dict[str, SurfaceSelection]:
    """All automatic selections (rules 1-5 of the module docstring).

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
    search = SIDE_GAP_SEARCH_MM + margins[-1]
    area = vertex_areas(femur)
    out: dict[str, SurfaceSelection] = {}

    def wide_regions(other: Surface, T_by_pose: dict, poses: list[str]) -> dict:
        return {
            p: facing_region(
                femur, other, T_by_pose[p], gap_margin_mm=search, facing_angle_deg=facing_angle_deg
            )
            for p in poses
        }

    def at_pose_gap(w: ContactRegion) -> ContactRegion:
        keep = w.distance_mm <= w.min_gap_mm + base
        return ContactRegion(
            w.vertex_ids[keep], w.distance_mm[keep], w.min_gap_mm, w.min_gap_mm + base
        )

    def emit(
        key: str,
        wides: dict[str, ContactRegion],
        s0: float | None,
        window_point: FloatArray | None,
        other: Surface,
        T_by_pose: dict[str, ArrayLike],
        band: tuple[float, float] | None = None,
    ) -> None:
        """Select, window and refine both sides of surface ``key`` (rules 1b-6) into ``out``.

        ``band`` (condyles, rule 2b): the notch band; medial is ``s < band[0]``, lateral
        ``s >= band[1]`` (default: both ``s0``)."""
        poses = tuple(wides)
        lo, hi = (s0, s0) if band is None else band
        med = {p: _sides(femur, w, m, lo) for p, w in wides.items()}
        lat = {p: ~_sides(femur, w, m, hi) for p, w in wides.items()}
        if s0 is None:
            lat = {p: ~med[p] for p in poses}
        info: dict = {p: {} for p in poses}
        for side in ("medial", "lateral"):
            masks = {p: (med[p] if side == "medial" else lat[p]) for p in poses}
            side_s0 = lo if side == "medial" else hi

            def vertices_at(
                margin: float, masks: dict[str, NDArray[np.bool_]]
            ) -> tuple[IntArray, dict, IntArray, dict]:
                """The side's vertex ids at ``margin`` (rules 1b, 3, 5), its regions, the
                unwindowed ids that seed the dense samples (rule 6) and window diagnostics."""
                ids, regs = _side_union(wides, masks, margin)
                seed, extra = ids, {}
                if window_point is not None and len(ids):
                    ((_, reg),) = regs.items()
                    ok = sagittal_window(
                        femur.vertices[reg.vertex_ids],
                        reg.distance_mm,
                        m,
                        window_point,
                        tf_window_deg,
                        facing_normals=reg.facing_normal,
                    )
                    # The dense samples are windowed in dense_patch, seeded by the unwindowed
                    # side; the reported ids keep their unwindowed set if the window leaves
                    # no vertex.
                    if ok.any() or not dense_spacing_mm:
                        ids = reg.vertex_ids[ok]
                    extra = {
                        "window_deg": tf_window_deg,
                        "window_dropped": int(len(reg.vertex_ids) - len(ids)),
                    }
                return ids, regs, seed, extra

            # Rule 1c: at each margin select (1b, 3), window (5), refine (6), THEN test the
            # area: with the dense refinement that of the refined patch (as the truth measures
            # it), without it that of the vertices (and their count, for a fit to them). A
            # widened dense patch is then cut back to the margin at which it covers the area.
            previous = margins[0]
            for margin in margins:
                ids, regs, seed, extra = vertices_at(margin, masks)
                dp = dn = excess = None
                if dense_spacing_mm:
                    patch_area = 0.0
                    if len(seed):
                        # speed only: no sample beyond this is kept (see dense_patch)
                        cuts = [regs[p].threshold_mm + DENSE_CUT_SLACK_MM for p in poses]
                        dp, dn, app, excess = dense_patch(
                            femur,
                            seed,
                            [(other, T_by_pose[p]) for p in poses],
                            margin_mm=margin,
                            ml_dir=m,
                            s0=side_s0,
                            medial=side == "medial",
                            facing_angle_deg=facing_angle_deg,
                            window=None if window_point is None else (window_point, tf_window_deg),
                            spacing_mm=dense_spacing_mm,
                            max_distance_mm=cuts,
                        )
                        patch_area = len(dp) * app
                        if patch_area >= min_area_mm2 and margin > margins[0]:
                            cut = area_margin(excess, app, min_area_mm2, previous)
                            if cut < margin:
                                margin = cut
                                inside = excess <= cut
                                dp, dn, excess = dp[inside], dn[inside], excess[inside]
                                patch_area = len(dp) * app
                                ids, regs, _, extra = vertices_at(margin, masks)
                    extra.update(n_dense=0 if dp is None else len(dp), dense_area_mm2=patch_area)
                    enough = patch_area >= min_area_mm2
                else:
                    enough = area[ids].sum() >= min_area_mm2 and len(ids) >= min_points
                if enough:
                    break
                previous = margin
            if band is not None:
                extra["notch_band_mm"] = [float(lo), float(hi)]
            for p, r in regs.items():
                info[p][side] = {**_info(r, wides[p].min_gap_mm, s0, margin, area), **extra}
            out[f"{key}_{side}"] = SurfaceSelection(ids, "auto", poses, info, dp, dn, excess)
        # back-compatible flat keys: the pose's smallest gap, the split and the widest margin
        for p in poses:
            sides = info[p]
            info[p].update(
                min_gap_mm=_finite_or_none(wides[p].min_gap_mm),
                groove_s_mm=_finite_or_none(s0),
                gap_margin_mm=max(
                    sides["medial"]["gap_margin_mm"], sides["lateral"]["gap_margin_mm"]
                ),
            )

    # Patellofemoral: regions at every pose, ONE groove plane from their union (rule 2).
    pf_poses = list(T_femur_patella_by_pose)
    pf = wide_regions(patella, T_femur_patella_by_pose, pf_poses)
    s_pf = _split_plane(femur, [at_pose_gap(w) for w in pf.values()], m, fallback, dense_spacing_mm)
    # Rule 2, second pass: relocate the groove on the union of the PER-SIDE regions (rule 1b).
    # Against each pose's single smallest gap a patella riding laterally selects mostly the
    # lateral facet, which shifts the central search interval of the profile laterally (on
    # sample S03 the groove moved 5 mm with 5-6 deg of patellar registration error).
    if s_pf is not None:
        per_side = []
        for w in pf.values():
            med = _sides(femur, w, m, s_pf)
            per_side += [side_region(w, med, base), side_region(w, ~med, base)]
        s_pf = _split_plane(femur, per_side, m, fallback, dense_spacing_mm)
    Tp = T_femur_patella_by_pose
    emit("efc", {extension_pose: pf[extension_pose]}, s_pf, None, patella, Tp)
    emit("ffc", {flexion_pose: pf[flexion_pose]}, s_pf, None, patella, Tp)
    emit("hinge", {p: pf[p] for p in pf_poses if p in hinge_set}, s_pf, None, patella, Tp)

    # Tibiofemoral: distal and posterior condyles, one notch plane from their union.
    if tibia is not None:
        tf_poses = [p for p in (extension_pose, flexion_pose) if p in T_femur_tibia_by_pose]
        tf = wide_regions(tibia, T_femur_tibia_by_pose, tf_poses)
        s_tf = _notch_plane(femur, [at_pose_gap(w) for w in tf.values()], m, fallback)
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
                None if ml_midpoint is None else (np.asarray(ml_midpoint, float), tf_window_deg),
            )
        wp = None if ml_midpoint is None else np.asarray(ml_midpoint, dtype=float)
        for key, pose in (("tf_extension", extension_pose), ("tf_flexion", flexion_pose)):
            if pose in tf:
                emit(key, {pose: tf[pose]}, s_tf, wp, tibia, T_femur_tibia_by_pose, band)
    order = ["hinge", "efc", "ffc", "tf_extension", "tf_flexion"]
    return {
        f"{k}_{s}": out[f"{k}_{s}"]
        for k in order
        for s in ("medial", "lateral")
        if f"{k}_{s}" in out
    }
