"""2D/3D registration of bone meshes to biplanar outlines: cost, optimiser, initialisation.

Pure functions and small dataclasses (no file I/O): :mod:`kneepipe.stages.register` reads the
files and calls these.

* :class:`ViewData` (traced points of one view) and :func:`outline_residuals`: the cost
  (:mod:`.cost`);
* :func:`refine_pose`: Levenberg-Marquardt with a documented stopping rule (:mod:`.optimise`);
* :func:`auto_register`: registration with no initial pose, :func:`register_from`: from a given
  start with restarts against near-symmetric minima (:mod:`.init`);
* :func:`points_from_polylines`: traced polylines -> evenly spaced points and open-end points.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .cost import Residuals, ViewData, apply_increment, huber_rho, huber_weights, outline_residuals
from .init import (
    auto_register,
    candidate_rotations,
    outline_direction_world,
    register_from,
    translate_to_outlines,
)
from .optimise import RegistrationResult, ViewFit, refine_pose, view_fits

__all__ = [
    "RegistrationResult",
    "Residuals",
    "ViewData",
    "ViewFit",
    "apply_increment",
    "auto_register",
    "candidate_rotations",
    "huber_rho",
    "huber_weights",
    "outline_direction_world",
    "outline_residuals",
    "points_from_polylines",
    "refine_pose",
    "register_from",
    "translate_to_outlines",
    "view_fits",
]


def points_from_polylines(
    polylines: list[ArrayLike], closed: bool, spacing_mm: float = 1.0
) -> tuple[NDArray[np.float64], NDArray[np.float64] | None]:
    """Resample traced polylines at an even arc spacing.

    Parameters
    ----------
    polylines : list of (k, 2) array-like
        Traced outline polylines, detector mm.
    closed : bool
        The outline is closed (one polyline, last point joined to the first).
    spacing_mm : float
        Arc spacing of the returned points (mm).

    Returns
    -------
    points_uv_mm : (n, 2) float
        Resampled points (every polyline's end points included).
    endpoints_uv_mm : (m, 2) float or None
        End points of the polylines of an OPEN outline; None when closed.
    """
    if spacing_mm <= 0:
        raise ValueError("spacing_mm must be positive")
    pts, ends = [], []
    for line in polylines:
        P = np.asarray(line, dtype=float).reshape(-1, 2)
        if len(P) == 0:
            continue
        if closed and len(P) > 2:
            P = np.vstack([P, P[:1]])
        if len(P) == 1:
            pts.append(P)
            ends.append(P[[0, 0]])
            continue
        s = np.r_[0.0, np.cumsum(np.linalg.norm(np.diff(P, axis=0), axis=1))]
        n = max(int(np.ceil(s[-1] / spacing_mm)), 1)
        t = np.linspace(0.0, s[-1], n + 1)
        if closed:
            t = t[:-1]
        pts.append(np.stack([np.interp(t, s, P[:, 0]), np.interp(t, s, P[:, 1])], axis=1))
        ends.append(P[[0, -1]])
    if not pts:
        return np.zeros((0, 2)), None
    return np.vstack(pts), (None if closed else np.vstack(ends))
