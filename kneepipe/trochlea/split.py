"""Selection rules 2 and 2b: the medial/lateral split at the trochlear groove and the notch.

Everything is in the FEMUR MESH FRAME (mm). Every knee is a right knee (DESIGN.md); which side
is medial comes from the caller's medial-to-lateral unit vector ``ml_dir`` (epicondyles): a
point ``v`` is medial when ``v . ml_dir < s0`` for the split's ML coordinate ``s0``. Nothing
here opens a file.

Rule 2, the trochlear groove (:func:`groove_position`)
    Seen along the mean outward normal ``u`` of the region (towards the patella), the trochlea
    is a valley running across ``ml_dir``. Each point gets an ML coordinate ``s = v . ml_dir``,
    a height ``h = v . u`` and a coordinate along the groove ``t = v . (u x ml_dir)``; the
    height is modelled as a profile in ``s`` (bins of 1 mm, or the median mesh edge length when
    that is coarser, :func:`profile_bin_mm`: sparse bins would be empty by sampling alone) plus
    a quadratic in ``t`` (the band's curvature along the groove), fitted jointly by least
    squares. The groove is the deepest bin of the profile inside the central part of the region
    (between its 15th and 85th ML percentiles), refined by a parabola through its neighbours; a
    run of EMPTY bins there (the region falls apart into two facets) counts as deepest and its
    middle is taken. ONE split plane per femur, normal to ``ml_dir``
    (:func:`split_plane`): it is located on the union of the patellar regions of all
    registered poses (the whole trochlea the patella visits), so that a one-sided contact at one
    pose cannot move it, and located again on the union of the per-side regions (rule 1b) at
    the first plane, whose two facets are then both fully represented. If a union lies (almost,
    < 10 %) on one side of its plane, the femur's ML midline (the epicondyle midpoint) is used.
Rule 2b, the intercondylar notch (:func:`notch_position`, :func:`notch_plane`)
    The condyles are split at the notch, located on the union of the tibial regions at the
    extension and flexion poses: the longest run of empty 1 mm ML bins within
    :data:`NOTCH_SEARCH_MM` of the epicondyle midpoint (no femoral surface faces the plateau
    over the notch), else the least-populated bin there. The valley rule 2 is not used for the
    condyles: against a flat plateau both condyles stand at the same height and the facing
    region has no valley. Without the midline rule 2 is used. Both condylar surfaces also keep
    out of the NOTCH BAND (``kneepipe.trochlea.selection._notch_band``): the ML gap between the
    two tf_flexion patches at the first margin (each side within its own gap, windowed, dense),
    from the most lateral medial point to the most medial lateral point. At extension the
    femoral surface over the notch's anterior end faces the tibial eminence within the margin,
    so without the band the extension regions run continuously across the midline and which
    condyle that strip joins depends on the split's exact position; it is not condylar
    articular surface.

The history of these rules is in CHANGELOG.md, "Trochlea selection and fit rules: history".
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike

from ..geometry.mesh import Surface
from ._common import BoolArray, FloatArray, unit_vector
from .contact import ContactRegion, pose_gap_region, side_region
from .dense import face_samples

#: Half-width of the notch search about the epicondyle midpoint (mm), rule 2b.
NOTCH_SEARCH_MM = 12.0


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


def split_medial_lateral(points: ArrayLike, ml_dir: ArrayLike, s_groove: float) -> BoolArray:
    """Which points lie medial of the split plane ``ml_dir . v = s_groove``.

    Parameters
    ----------
    points : (k, 3) float
        Points (femur mesh frame, mm).
    ml_dir : (3,) float
        Medial-to-lateral direction (femur mesh frame; normalised here).
    s_groove : float
        ML coordinate of the split plane (mm).

    Returns
    -------
    (k,) bool
        True where ``points @ ml_dir < s_groove`` (medial).
    """
    m = unit_vector(ml_dir, "ml_dir")
    return np.asarray(points, dtype=float) @ m < s_groove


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


def split_plane(
    femur: Surface,
    regions: list[ContactRegion],
    ml_dir: FloatArray,
    fallback_s: float | None,
    dense_spacing_mm: float | None = None,
) -> float | None:
    """Groove (or notch) ML coordinate of the union of regions, by rule 2's profile.

    Parameters
    ----------
    femur : Surface
        Femur mesh (femur mesh frame, mm).
    regions : list of ContactRegion
        The regions whose union is profiled (femur vertex ids).
    ml_dir : (3,) float
        Unit medial-to-lateral direction (femur mesh frame).
    fallback_s : float or None
        ML coordinate of the femur's midline (mm): returned when the union has fewer than 10
        vertices or lies (almost, < 10 %) on one side of the groove found.
    dense_spacing_mm : float, optional
        Build the profile on face samples of the union at this spacing (rule 6,
        :func:`~kneepipe.trochlea.dense.face_samples`) in 1 mm bins; otherwise on the vertices
        in :func:`profile_bin_mm` bins.

    Returns
    -------
    float or None
        The split's ML coordinate ``s0`` (medial: ``v . ml_dir < s0``, mm); None when the union
        has fewer than 10 vertices and there is no fallback.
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


def notch_plane(
    femur: Surface,
    regions: list[ContactRegion],
    ml_dir: FloatArray,
    s_mid: float | None,
    *,
    search_mm: float = NOTCH_SEARCH_MM,
) -> float | None:
    """Notch ML coordinate of the union of the condylar (tibial) regions: rule 2b.

    Parameters
    ----------
    femur : Surface
        Femur mesh (femur mesh frame, mm).
    regions : list of ContactRegion
        The tibial regions at the extension and flexion poses (femur vertex ids).
    ml_dir : (3,) float
        Unit medial-to-lateral direction (femur mesh frame).
    s_mid : float or None
        ML coordinate of the femur's midline (epicondyle midpoint, mm); None: rule 2's groove
        profile (:func:`split_plane`) is used instead.
    search_mm : float
        Half-width of the notch search about ``s_mid`` (mm, :func:`notch_position`).

    Returns
    -------
    float or None
        The notch's ML coordinate (mm, :func:`notch_position`); ``s_mid`` when the union has
        fewer than 10 vertices; None only without ``s_mid`` and with too few vertices.
    """
    if s_mid is None:
        return split_plane(femur, regions, ml_dir, None)
    ids = np.unique(np.concatenate([r.vertex_ids for r in regions])) if regions else np.zeros(0)
    if len(ids) < 10:
        return s_mid
    return notch_position(femur.vertices[ids.astype(np.int64)], ml_dir, s_mid, search_mm=search_mm)


def medial_mask(
    femur: Surface, reg: ContactRegion, ml_dir: FloatArray, s0: float | None
) -> BoolArray:
    """Which of a region's vertices lie medial of the split ``s0``.

    Parameters
    ----------
    femur : Surface
        Femur mesh (femur mesh frame, mm).
    reg : ContactRegion
        A region of femur vertex ids.
    ml_dir : (3,) float
        Unit medial-to-lateral direction (femur mesh frame).
    s0 : float or None
        ML coordinate of the split (mm); None: no split.

    Returns
    -------
    (k,) bool
        Per vertex of ``reg``, True when medial (``v . ml_dir < s0``); all False without a split.
    """
    if s0 is None:
        return np.zeros(len(reg.vertex_ids), dtype=bool)
    return split_medial_lateral(femur.vertices[reg.vertex_ids], ml_dir, s0)


def groove_plane(
    femur: Surface,
    wides: list[ContactRegion],
    ml_dir: FloatArray,
    margin_mm: float,
    fallback_s: float | None,
    dense_spacing_mm: float | None = None,
) -> float | None:
    """The femur's ONE trochlear split plane, located twice on the patellar regions: rule 2.

    First on the union of each pose's region within its smallest gap + ``margin_mm``, then on
    the union of the per-side regions (rule 1b) at that first plane: against a pose's single
    smallest gap a patella riding laterally selects mostly the lateral facet, which shifts the
    profile's central search interval laterally.

    Parameters
    ----------
    femur : Surface
        Femur mesh (femur mesh frame, mm).
    wides : list of ContactRegion
        Each patellar pose's wide facing region (:func:`~kneepipe.trochlea.contact.facing_region`).
    ml_dir : (3,) float
        Unit medial-to-lateral direction (femur mesh frame).
    margin_mm : float
        Margin above the pose's (side's) smallest gap (mm).
    fallback_s : float or None
        ML coordinate of the femur's midline (mm), used when a union is one-sided.
    dense_spacing_mm : float, optional
        Locate the groove on face samples at this spacing (rule 6) instead of the vertices.

    Returns
    -------
    float or None
        The split's ML coordinate ``s0`` (medial: ``v . ml_dir < s0``, mm); None when the
        regions have fewer than 10 vertices and there is no fallback.
    """
    s0 = split_plane(
        femur, [pose_gap_region(w, margin_mm) for w in wides], ml_dir, fallback_s, dense_spacing_mm
    )
    if s0 is None:
        return None
    per_side = []
    for w in wides:
        med = medial_mask(femur, w, ml_dir, s0)
        per_side += [side_region(w, med, margin_mm), side_region(w, ~med, margin_mm)]
    return split_plane(femur, per_side, ml_dir, fallback_s, dense_spacing_mm)
