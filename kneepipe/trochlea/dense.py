"""Selection rule 6: dense sampling of the selected faces, the points the cylinders are fitted to.

Everything is in the FEMUR MESH FRAME (mm); nothing here opens a file.

Rule 6 (:func:`dense_patch`)
    Mesh vertices resolve a patch boundary only to the edge length (3-3.6 mm on the synthetic
    sample's meshes: 30-60 vertices per facet). The faces around each side's selection and
    their one-ring are sampled on a barycentric grid thinned to one point per
    :data:`DENSE_SPACING_MM` cube (:func:`face_samples`: Phong tessellation, interpolated vertex
    normals), and rules 1-1b (the side's own smallest gap over the samples + the margin the
    vertex selection used, :mod:`.contact`) and 5 (:mod:`.window`) are applied again to the
    samples. This is the synthetic truth's procedure on the mesh instead of the exact surface.
    The sampled faces are those of the side's UNWINDOWED vertex selection, so that the window is
    referenced to the same region as in the truth: all the side's samples within the margin.
    The samples' closest-point queries stop at the side's vertex threshold +
    :data:`DENSE_CUT_SLACK_MM` (speed only: a pose is re-queried without the cut-off when its
    smallest sample distance + margin exceeds it, so the result never depends on it).

References
----------
Boubekeur, T. & Alexa, M. (2008). Phong tessellation. ACM Trans. Graph. 27(5), 141.

The history of the rule is in CHANGELOG.md, "Trochlea selection and fit rules: history".
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike

from ..geometry.mesh import Surface
from ._common import FloatArray, IntArray, unit_vector
from .contact import FACING_ANGLE_DEG, facing_distances
from .window import sagittal_window

#: Spacing of the dense face samples a selection is refined on before fitting (mm), rule 6.
DENSE_SPACING_MM = 0.5
#: Closest-point queries of the dense samples (rule 6) stop at the side's vertex threshold
#: at the pose + this (mm). Speed only: :func:`dense_patch` re-queries a pose without the
#: cut-off whenever its smallest sample distance + margin exceeds it.
DENSE_CUT_SLACK_MM = 1.0


def first_in_each_cell(cells: IntArray) -> IntArray:
    """Indices of the first row of each distinct row of ``cells``.

    The result of ``np.unique(cells, axis=0, return_index=True)`` (a stable sort: the first
    occurrence of each row), computed on one int64 key per row (the cell's index in the
    bounding box of the cells), several times faster than numpy's row-wise unique.

    Parameters
    ----------
    cells : (m, 3) int
        Integer cell indices of points (e.g. ``floor(points / spacing)``).

    Returns
    -------
    (k,) int
        The rows' indices into ``cells``, ascending, one per distinct cell.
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


def dense_patch(
    femur: Surface,
    ids: IntArray,
    facing: list[tuple[Surface, ArrayLike]],
    *,
    margin_mm: float,
    ml_dir: ArrayLike,
    s0: float | None,
    medial: bool,
    facing_angle_deg: float = FACING_ANGLE_DEG,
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
    for (other, T_femur_other), cut in zip(facing, cuts, strict=True):
        if cut is not None and not np.isfinite(cut):
            cut = None
        d, n_o = facing_distances(p, nv, other, T_femur_other, facing_angle_deg, cut)
        g = d.min() if len(d) else np.inf
        if cut is not None and not (np.isfinite(g) and g + margin_mm <= cut):
            d, n_o = facing_distances(p, nv, other, T_femur_other, facing_angle_deg, None)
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
