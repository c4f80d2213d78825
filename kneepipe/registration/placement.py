"""Placing a bone of given orientation onto its traced outlines, without an optimiser.

Steps 3-4 of the automatic initialisation (:mod:`kneepipe.registration.init`): the height from
the traced outline's extent (anchored at the closed end of an open outline), the horizontal
position from the traced against the projected extent in the same rows, then a few
translation-only ICP steps in 2-D; the score is the mean of ``min(d, 5 mm)^2`` over the traced
points. Also the refinement's pre-alignment (:func:`kneepipe.registration.optimise.refine_pose`
with ``pre_align``). Frames and units as in :mod:`kneepipe.registration.cost`.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.spatial import cKDTree

from ..geometry.silhouette import SilhouetteMesh, outline_from_mesh
from .cost import ViewData

FloatArray = NDArray[np.float64]
#: Distance cap of the placement score (mm).
_SCORE_CAP_MM = 5.0


def open_end_gap_uv(view: ViewData) -> FloatArray | None:
    """End points of the widest gap between the traced polyline ends.

    A long bone's cut end leaves the widest gap of its traced outline (the shaft's projected
    width, 25-35 mm); stretches missing where two bones overlap leave narrower ones (4-15 mm in
    the synthetic noise model) and must not be taken for it (the mean of all ends can point the
    shaft the wrong way when several ends lie on the joint line). Gaps pair each polyline end
    with the nearest end of another polyline, nearest pairs first; a single polyline's gap lies
    between its own two ends. ``endpoints_uv_mm`` holds (start, end) of each polyline in turn, as
    :func:`kneepipe.registration.view_from_polylines` writes it (an odd count: every end is
    treated as its own polyline).

    Parameters
    ----------
    view : ViewData
        One view's traced points and polyline end points (detector mm).

    Returns
    -------
    (2, 2) float or None
        The gap's two end points ``(u, v)`` (detector mm); None when the outline is closed.
    """
    e = view.endpoints_uv_mm
    if e is None or len(e) < 2:
        return None
    e = np.asarray(e, dtype=float)
    owner = np.arange(len(e)) // 2 if len(e) % 2 == 0 else np.arange(len(e))
    D = np.linalg.norm(e[:, None] - e[None], axis=-1)
    D[np.eye(len(e), dtype=bool)] = np.inf
    if owner.max() > 0:
        D[owner[:, None] == owner[None]] = np.inf
    gaps = []
    while np.isfinite(D).any():
        i, j = np.unravel_index(np.argmin(D), D.shape)
        gaps.append((D[i, j], i, j))
        D[[i, j], :] = np.inf
        D[:, [i, j]] = np.inf
    if not gaps:
        return None
    _, i, j = max(gaps)
    return e[[i, j]]


def _extent(x: FloatArray) -> tuple[float, float]:
    return float(x.min()), float(x.max())


def _open_ends(view: ViewData, tol_mm: float = 3.0) -> tuple[bool, bool]:
    """(bottom_open, top_open): does the open end (:func:`open_end_gap_uv`) lie at the low /
    high end of the traced extent."""
    e = open_end_gap_uv(view)
    if e is None:
        return False, False
    lo, hi = _extent(view.points_uv_mm[:, 1])
    return bool(np.any(e[:, 1] < lo + tol_mm)), bool(np.any(e[:, 1] > hi - tol_mm))


def translate_to_outlines(
    smesh: SilhouetteMesh,
    views: Sequence[ViewData],
    R_world_bone: ArrayLike,
    *,
    icp_steps: int = 8,
    sample_mm: float = 0.5,
    cell_mm: float = 0.7,
    t_start_mm: ArrayLike | None = None,
) -> tuple[FloatArray, float]:
    """Place a bone of given orientation onto the traced outlines (steps 3-4 of
    :mod:`kneepipe.registration.init`).

    Parameters
    ----------
    smesh : SilhouetteMesh
    views : sequence of ViewData
    R_world_bone : (3, 3) float
        Candidate orientation.
    icp_steps : int
        Translation-only 2-D ICP steps.
    sample_mm, cell_mm : float
        Outline sampling for the search (coarser than the refinement's).
    t_start_mm : (3,) float, optional
        Start from this translation (world, mm) instead of steps 1-3 (only the 2-D ICP runs).

    Returns
    -------
    T_world_bone : (4, 4) float
    score_mm2 : float
        Mean of ``min(d, 5 mm)^2`` over all traced points (lower is better).
    """
    R = np.asarray(R_world_bone, dtype=float)
    # 1. bone centre below the centre of the traced extents
    g = np.zeros(3)
    zs = []
    for v in views:
        (u0, u1), (v0, v1) = _extent(v.points_uv_mm[:, 0]), _extent(v.points_uv_mm[:, 1])
        g[v.projection.horizontal_axis] = 0.5 * (u0 + u1)
        zs.append(0.5 * (v0 + v1))
    g[2] = float(np.mean(zs))
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = g - R @ smesh.centre if t_start_mm is None else np.asarray(t_start_mm, dtype=float)
    outlines = [
        outline_from_mesh(smesh, T, v.projection, sample_mm=sample_mm, cell_mm=cell_mm)
        for v in views
    ]
    if any(len(o.uv_mm) == 0 for o in outlines):
        return T, np.inf
    # magnification of a horizontal shift at the bone's depth
    c_world = T[:3, 3] + R @ smesh.centre
    mags = []
    for v in views:
        if v.projection.kind == "parallel":
            mags.append(1.0)
        else:
            f = v.projection.source_isocentre_mm
            mags.append(f / (f + c_world[v.projection.depth_axis]))
    # 2. height: anchor at the closed end of each traced outline
    dz = []
    for v, o in zip(views, outlines, strict=True):
        tv, pv = _extent(v.points_uv_mm[:, 1]), _extent(o.uv_mm[:, 1])
        bottom_open, top_open = _open_ends(v)
        if top_open and not bottom_open:
            dz.append(tv[0] - pv[0])
        elif bottom_open and not top_open:
            dz.append(tv[1] - pv[1])
        else:
            dz.append(0.5 * (tv[0] + tv[1]) - 0.5 * (pv[0] + pv[1]))
    shift = np.zeros(3)
    shift[2] = float(np.mean(dz)) if t_start_mm is None else 0.0
    # 3. horizontal: centre of the traced u extent vs the projected one in the same rows
    for v, o, m in zip(views, outlines, mags, strict=True) if t_start_mm is None else ():
        tv = _extent(v.points_uv_mm[:, 1])
        pv = o.uv_mm[:, 1] + shift[2]
        sel = (pv >= tv[0]) & (pv <= tv[1])
        pu = o.uv_mm[sel, 0] if np.count_nonzero(sel) > 3 else o.uv_mm[:, 0]
        tu = _extent(v.points_uv_mm[:, 0])
        shift[v.projection.horizontal_axis] = (
            0.5 * (tu[0] + tu[1]) - 0.5 * (pu.min() + pu.max())
        ) / m
    # 4. translation-only ICP in 2-D
    trees = [cKDTree(o.uv_mm) for o in outlines]
    for _ in range(icp_steps):
        sum_dz, n_dz = 0.0, 0
        upd = np.zeros(3)
        for v, o, tr, m in zip(views, outlines, trees, mags, strict=True):
            off = np.array([m * shift[v.projection.horizontal_axis], shift[2]])
            q = v.points_uv_mm - off
            d, j = tr.query(q, k=1)
            keep = d <= max(3.0 * np.median(d), 2.0)
            diff = (q - o.uv_mm[j])[keep]
            if len(diff) == 0:
                continue
            upd[v.projection.horizontal_axis] = float(np.mean(diff[:, 0])) / m
            sum_dz += float(np.sum(diff[:, 1]))
            n_dz += len(diff)
        upd[2] = sum_dz / max(n_dz, 1)
        shift += upd
        if np.linalg.norm(upd) < 0.05:
            break
    total, n = 0.0, 0
    for v, tr, m in zip(views, trees, mags, strict=True):
        off = np.array([m * shift[v.projection.horizontal_axis], shift[2]])
        d, _ = tr.query(v.points_uv_mm - off, k=1)
        total += float(np.sum(np.minimum(d, _SCORE_CAP_MM) ** 2))
        n += len(d)
    T[:3, 3] += shift
    return T, total / max(n, 1)
