"""2D/3D registration of bone meshes to biplanar outlines: cost, optimiser, initialisation.

Pure functions and small dataclasses (no file I/O): :mod:`kneepipe.stages.register` reads the
files and calls these.

* :class:`ViewData` (traced points of one view) and :func:`outline_residuals`: the cost
  (:mod:`.cost`);
* :func:`refine_pose`: Levenberg-Marquardt with a documented stopping rule (:mod:`.optimise`),
  its options (iterations, tolerance, Huber scale, outline error model) one
  :class:`RefineOptions` shared by every entry point;
  :func:`refine_correlated`: the final re-fit with the outline error correlation estimated from
  the residuals (:func:`estimate_error_model`; feasible generalised least squares);
* :func:`auto_register`: registration with no initial pose, :func:`register_from`: from a given
  start with restarts against near-symmetric minima (:mod:`.init`);
* :func:`points_from_polylines`: traced polylines -> evenly spaced points and open-end points;
  :func:`view_from_polylines`: the same as a :class:`ViewData` that keeps the arc order (needed
  by the correlated outline error model).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike

from ..geometry.projection import Projection
from .cost import Residuals, ViewData, apply_increment, huber_psi, huber_weights, outline_residuals
from .init import (
    auto_register,
    candidate_rotations,
    outline_direction_world,
    register_from,
)
from .optimise import (
    ERROR_CORRELATED_FRACTION,
    ERROR_CORRELATION_MM,
    RefineOptions,
    RegistrationResult,
    ViewFit,
    estimate_error_model,
    pose_covariance,
    pose_uncertainty,
    refine_correlated,
    refine_pose,
    view_fits,
    whitened,
)
from .placement import translate_to_outlines

__all__ = [
    "ERROR_CORRELATED_FRACTION",
    "ERROR_CORRELATION_MM",
    "RefineOptions",
    "RegistrationResult",
    "Residuals",
    "ViewData",
    "ViewFit",
    "apply_increment",
    "auto_register",
    "candidate_rotations",
    "estimate_error_model",
    "huber_psi",
    "huber_weights",
    "outline_direction_world",
    "outline_residuals",
    "points_from_polylines",
    "pose_covariance",
    "pose_uncertainty",
    "refine_correlated",
    "refine_pose",
    "register_from",
    "translate_to_outlines",
    "view_fits",
    "view_from_polylines",
    "whitened",
]


def points_from_polylines(
    polylines: list[ArrayLike], closed: bool, spacing_mm: float = 1.0, *, with_ids: bool = False
) -> tuple:
    """Resample traced polylines at an even arc spacing.

    Parameters
    ----------
    polylines : list of (k, 2) array-like
        Traced outline polylines, detector mm.
    closed : bool
        The outline is closed (one polyline, last point joined to the first).
    spacing_mm : float
        Arc spacing of the returned points (mm).
    with_ids : bool
        Also return the polyline index of every point.

    Returns
    -------
    points_uv_mm : (n, 2) float
        Resampled points (every polyline's end points included).
    endpoints_uv_mm : (m, 2) float or None
        End points of the polylines of an OPEN outline; None when closed.
    polyline_id : (n,) int
        Only with ``with_ids``: index (among the non-empty polylines) of each point's polyline.
    """
    if spacing_mm <= 0:
        raise ValueError("spacing_mm must be positive")
    pts, ends, ids = [], [], []
    for line in polylines:
        P = np.asarray(line, dtype=float).reshape(-1, 2)
        if len(P) == 0:
            continue
        if closed and len(P) > 2:
            P = np.vstack([P, P[:1]])
        if len(P) == 1:
            pts.append(P)
            ends.append(P[[0, 0]])
            ids.append(np.full(1, len(ids), dtype=np.int64))
            continue
        s = np.r_[0.0, np.cumsum(np.linalg.norm(np.diff(P, axis=0), axis=1))]
        n = max(int(np.ceil(s[-1] / spacing_mm)), 1)
        t = np.linspace(0.0, s[-1], n + 1)
        if closed:
            t = t[:-1]
        pts.append(np.stack([np.interp(t, s, P[:, 0]), np.interp(t, s, P[:, 1])], axis=1))
        ends.append(P[[0, -1]])
        ids.append(np.full(len(t), len(ids), dtype=np.int64))
    if not pts:
        out: tuple = (np.zeros((0, 2)), None)
        return (*out, np.zeros(0, dtype=np.int64)) if with_ids else out
    out = (np.vstack(pts), (None if closed else np.vstack(ends)))
    return (*out, np.concatenate(ids)) if with_ids else out


def view_from_polylines(
    name: str,
    projection: Projection,
    polylines: list[ArrayLike],
    closed: bool,
    spacing_mm: float = 1.0,
) -> ViewData:
    """:class:`ViewData` of one view's traced polylines, resampled by :func:`points_from_polylines`.

    Parameters
    ----------
    name : str
        View name.
    projection : Projection
    polylines : list of (k, 2) array-like
        Traced outline polylines, detector mm (isocentre plane).
    closed : bool
        The outline is one closed polyline.
    spacing_mm : float
        Arc spacing of the points (mm).

    Returns
    -------
    ViewData
        With ``polyline_id`` and ``closed`` set, so that the outline error model can whiten the
        residuals along the arc (:meth:`ViewData.whitener`).
    """
    pts, ends, ids = points_from_polylines(polylines, closed, spacing_mm, with_ids=True)
    return ViewData(name, projection, pts, ends, ids, bool(closed and len(np.unique(ids)) == 1))
