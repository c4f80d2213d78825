"""Selection rule 5: the condylar arc window about the epicondylar axis.

Everything is in the FEMUR MESH FRAME (mm). Applied to the condylar surfaces (tf_extension,
tf_flexion) when the epicondyle midpoint is known; nothing here opens a file.

Rule 5 (:func:`sagittal_window`)
    A convex condyle of sagittal radius ``R`` facing a (nearly flat) plateau lies within
    ``margin`` of its closest approach only over the half-angle ``acos(1 - margin / R)`` about
    its centre: 27.6 deg for R = 22 mm and a 2.5 mm margin, 36 deg for R = 13 mm. A flat or
    concave femoral surface can stay within the margin much farther: at flexion the posterior
    metaphysis above the condyles, at extension the notch walls face the plateau within a few
    mm. So each side of a condylar region keeps only the points whose sagittal angle about the
    epicondylar axis (through the epicondyle midpoint along ``ml_dir``) is within
    :data:`TF_WINDOW_DEG` of the direction the plateau faces: minus the mean outward normal of
    the tibia at the side's closest points (not the closest point itself, which jumps between
    near-equal distance minima of a mesh). The window is applied at every margin before the
    area test (rule 1c, :mod:`.area`) and, with the dense refinement (rule 6, :mod:`.dense`),
    to the samples.

The history of the rule is in CHANGELOG.md, "Trochlea selection and fit rules: history".
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike

from ._common import BoolArray, unit_vector

#: Half-width of the condylar arc window about the epicondylar axis (deg), rule 5.
TF_WINDOW_DEG = 30.0


def sagittal_window(
    points: ArrayLike,
    distance_mm: ArrayLike,
    ml_dir: ArrayLike,
    axis_point: ArrayLike,
    window_deg: float = TF_WINDOW_DEG,
    facing_normals: ArrayLike | None = None,
) -> BoolArray:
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
