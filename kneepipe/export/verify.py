"""OpenSim round trip of an exported model: load it, drive the knee coordinate, and compare the
bones' poses with kneepipe's model (used by the tests and ``tests/benchmarks/bench_export.py``).

Errors are measured where they matter, at the child bone's ACS origin (in the knee): the distance
(mm) between the two placements of that point in the femur frame, and the angle (deg) of the
relative rotation.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike
from scipy.spatial.transform import Rotation

from ..models.base import FloatArray, KneeModel
from .tables import model_poses


def pose_errors(
    T_femur_child_a: ArrayLike, T_femur_child_b: ArrayLike, T_child_acs: ArrayLike
) -> tuple[FloatArray, FloatArray]:
    """Per-pose (mm at the child ACS origin, deg) differences of two pose series (n, 4, 4), mm.

    Parameters
    ----------
    T_femur_child_a, T_femur_child_b : (n, 4, 4) float
        Two series of child mesh frame -> femur mesh frame poses (mm).
    T_child_acs : (4, 4) float
        The child's ACS in its mesh frame (mm).

    Returns
    -------
    distance_mm : (n,) float
        Distance between the two ACS origins (mm).
    angle_deg : (n,) float
        Angle of the relative rotation of the two ACS (deg).
    """
    A = np.asarray(T_femur_child_a, dtype=float) @ np.asarray(T_child_acs, dtype=float)
    B = np.asarray(T_femur_child_b, dtype=float) @ np.asarray(T_child_acs, dtype=float)
    dist = np.linalg.norm(A[:, :3, 3] - B[:, :3, 3], axis=1)
    rel = np.swapaxes(A[:, :3, :3], 1, 2) @ B[:, :3, :3]
    return dist, np.degrees(Rotation.from_matrix(rel).magnitude())


def load_osim(path: str | Path) -> tuple[Any, Any]:
    """(model, state) of an .osim file after ``initSystem`` (OpenSim's errors propagate).

    Parameters
    ----------
    path : str or Path
        An ``.osim`` file.

    Returns
    -------
    model : opensim.Model
        The loaded model.
    state : opensim.State
        Its state after ``initSystem``.

    Raises
    ------
    OpenSimMissing
        The opensim package is not installed.
    """
    from ..gait.osim_models import require_opensim

    osim = require_opensim()
    osim.Logger.setLevelString("error")
    try:
        model = osim.Model(str(path))
    finally:
        osim.Logger.setLevelString("warn")
    state = model.initSystem()
    return model, state


@dataclass(frozen=True)
class RoundTrip:
    """Largest errors of one exported model against kneepipe's model (mm, deg)."""

    knots_mm: float
    knots_deg: float
    between_mm: float
    between_deg: float
    n_knots: int
    n_between: int


def round_trip(
    model: Any, state: Any, knee: KneeModel, knots_deg: ArrayLike, T_tibia_acs: ArrayLike,
    T_patella_acs: ArrayLike,
) -> RoundTrip:
    """Drive an exported OpenSim model to every knot and to every midpoint between knots and
    compare the tibia and patella with ``knee`` (the worse of the two bones).

    Parameters
    ----------
    model, state
        From :func:`load_osim`.
    knee : KneeModel
        The kneepipe model it was exported from.
    knots_deg : (n,) float
        The spline knots (driving TF flexion, deg).
    T_tibia_acs, T_patella_acs : (4, 4) float
        ACS in the tibia and patella mesh frames (mm).

    Returns
    -------
    RoundTrip
        Largest distance (mm, at the ACS origin) and angle (deg) over both bones, at the knots
        and between them, and how many of each were compared.
    """
    from .opensim import poses_in_femur

    knots = np.asarray(knots_deg, dtype=float)
    mids = 0.5 * (knots[1:] + knots[:-1])
    out = []
    for th in (knots, mids):
        T_femur_tibia_osim, T_femur_patella_osim = poses_in_femur(model, state, th)
        T_femur_tibia_knee, T_femur_patella_knee = model_poses(knee, th)
        dt, at = pose_errors(T_femur_tibia_osim, T_femur_tibia_knee, T_tibia_acs)
        dp, ap = pose_errors(T_femur_patella_osim, T_femur_patella_knee, T_patella_acs)
        out.append((float(max(dt.max(), dp.max())), float(max(at.max(), ap.max()))))
    return RoundTrip(out[0][0], out[0][1], out[1][0], out[1][1], len(knots), len(mids))
