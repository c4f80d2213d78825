"""The crossed four-bar linkage knee in the sagittal plane (pure numpy; no OpenSim).

Formulation (research/joint-models.md 4.4): the anterior (ACL) and posterior (PCL) cruciate
ligaments are inextensible links between fixed attachments, femoral ``A`` (ACL) and ``B`` (PCL)
in the femur and tibial ``C`` (ACL) and ``D`` (PCL) in the tibia. With the femur as ground and
the tibia turned by the flexion angle ``theta`` (deg, positive in knee flexion = a rotation of
the tibia about the femur's lateral ``z`` axis by ``-theta``, the sign of gait2392's
``knee_angle_r``), the tibial translation follows from ``|A - C'| = L_ACL`` and
``|B - D'| = L_PCL``: ``C'`` lies on the circle about ``A`` of radius ``L_ACL`` and on the
circle about ``B - R(theta) (D - C)`` of radius ``L_PCL`` (a circle-circle intersection); the
crossed branch (segments ``AC`` and ``BD`` intersect) is kept. The instant centre of the tibia
relative to the femur is the crossing point of the two ligaments.

Frames and units: one knee frame ``K`` with the femur's axes (x anterior, y superior, z lateral
for a right knee), metres; the attachments are given in ``K`` with the knee extended
(``theta = 0``), where the tibia's copy of ``K`` coincides with the femur's. The linkage gives the
pose of the tibia's copy of ``K`` in the femur's: rotation ``Rz(-theta)`` and translation
``t(theta)`` with ``t(0) = 0``.

The default geometry (:data:`DEFAULT_FOURBAR`) is NOT a published one: the numeric attachment
coordinates of O'Connor et al. (1989) / van Dijk (1983), which the companion paper used, are not
available here (research/joint-models.md 4.4, "[unconfirmed]"). It is a plausible adult geometry
(ACL 41 mm, PCL 31 mm, femoral link 20 mm, tibial link 30 mm; femoral link about 33 deg to the
tibial plateau in extension) placed about the gait2392 epicondylar midpoint; pass measured
attachments for a subject.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

FloatArray = np.ndarray


@dataclass(frozen=True)
class FourBarGeometry:
    """Cruciate attachments of a crossed four-bar knee (knee frame ``K``, extension, m).

    Attributes
    ----------
    acl_femur, pcl_femur : (2,) float
        Femoral attachments ``A`` and ``B`` (x anterior, y superior; m).
    acl_tibia, pcl_tibia : (2,) float
        Tibial attachments ``C`` and ``D`` at full extension (same frame; m).
    source : str
        Where the numbers come from.
    """

    acl_femur: tuple[float, float]
    pcl_femur: tuple[float, float]
    acl_tibia: tuple[float, float]
    pcl_tibia: tuple[float, float]
    source: str = ""

    def points(self) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
        """``A, B, C, D`` as (2,) float arrays (m)."""
        return tuple(
            np.asarray(p, dtype=float)
            for p in (self.acl_femur, self.pcl_femur, self.acl_tibia, self.pcl_tibia)
        )  # type: ignore[return-value]

    def lengths(self) -> dict[str, float]:
        """Link lengths (m): ``acl`` = |AC|, ``pcl`` = |BD|, ``femur`` = |AB|, ``tibia`` = |CD|."""
        A, B, C, D = self.points()
        return {
            "acl": float(np.linalg.norm(A - C)),
            "pcl": float(np.linalg.norm(B - D)),
            "femur": float(np.linalg.norm(A - B)),
            "tibia": float(np.linalg.norm(C - D)),
        }


#: Illustrative geometry about the gait2392 epicondylar midpoint (see the module docstring).
DEFAULT_FOURBAR = FourBarGeometry(
    acl_femur=(-0.015, 0.005),
    pcl_femur=(0.002, -0.006),
    acl_tibia=(0.012, -0.026),
    pcl_tibia=(-0.018, -0.030),
    source="illustrative (not published): ACL 41 mm, PCL 31 mm, femoral link 20 mm, "
    "tibial link 30 mm, about the gait2392 epicondylar midpoint",
)


def _rot(theta_deg: FloatArray) -> FloatArray:
    """(n, 2, 2) rotation of the tibia in the femur: ``Rz(-theta)`` (flexion positive)."""
    a = -np.radians(theta_deg)
    c, s = np.cos(a), np.sin(a)
    return np.stack([np.stack([c, -s], -1), np.stack([s, c], -1)], -2)


def _cross_2d(u: FloatArray, v: FloatArray) -> FloatArray:
    return u[..., 0] * v[..., 1] - u[..., 1] * v[..., 0]


def _segments_cross(p1: FloatArray, p2: FloatArray, q1: FloatArray, q2: FloatArray) -> FloatArray:
    """(n,) bool: do segments p1-p2 and q1-q2 intersect (proper crossing)?"""
    d1 = _cross_2d(p2 - p1, q1 - p1)
    d2 = _cross_2d(p2 - p1, q2 - p1)
    d3 = _cross_2d(q2 - q1, p1 - q1)
    d4 = _cross_2d(q2 - q1, p2 - q1)
    return (d1 * d2 < 0) & (d3 * d4 < 0)


def _circle_candidates(geometry: FourBarGeometry, th: FloatArray) -> tuple[FloatArray, FloatArray]:
    """(R (n,2,2), both solutions for C' (2, n, 2)) of the closure at each flexion."""
    A, B, C, D = geometry.points()
    L_a, L_p = np.linalg.norm(A - C), np.linalg.norm(B - D)
    R = _rot(th)
    c2 = B - R @ (D - C)  # (n, 2): centre of the second circle for C'
    d_vec = c2 - A
    d = np.linalg.norm(d_vec, axis=1)
    a = (d**2 + L_a**2 - L_p**2) / (2 * d)
    h2 = L_a**2 - a**2
    if np.any(h2 < 0):
        raise ValueError(f"the four-bar cannot close at {th[h2 < 0][:5]} deg of flexion")
    e = d_vec / d[:, None]
    n = np.stack([-e[:, 1], e[:, 0]], axis=1)
    base = A + a[:, None] * e
    h = np.sqrt(h2)[:, None]
    return R, np.stack([base + h * n, base - h * n])


def _continuous_branch(
    geometry: FourBarGeometry, th: FloatArray, step_deg: float = 0.5
) -> FloatArray:
    """(n, 2) C' on the assembly branch continued from extension (C' = C at 0 deg)."""
    C = geometry.points()[2]
    out = np.empty((th.shape[0], 2))
    for sign in (1.0, -1.0):
        sel = th * sign >= 0
        if not np.any(sel):
            continue
        top = float(np.max(th[sel] * sign))
        grid = sign * np.linspace(0.0, top, max(2, int(np.ceil(top / step_deg)) + 1))
        _, cand = _circle_candidates(geometry, grid)
        prev = C
        path = np.empty((grid.shape[0], 2))
        for k in range(grid.shape[0]):
            j = int(np.argmin(np.linalg.norm(cand[:, k] - prev, axis=1)))
            path[k] = prev = cand[j, k]
        order = np.argsort(grid)
        for i in range(2):
            out[sel, i] = np.interp(th[sel], grid[order], path[order, i])
    return out


def fourbar_pose(geometry: FourBarGeometry, theta_deg: ArrayLike) -> tuple[FloatArray, FloatArray]:
    """Tibial pose of the four-bar knee at each flexion.

    Parameters
    ----------
    geometry : FourBarGeometry
    theta_deg : (n,) float
        Knee flexion (deg, positive in flexion).

    Returns
    -------
    R : (n, 2, 2) float
        Rotation of the tibia's copy of ``K`` in the femur's (``Rz(-theta)``).
    t : (n, 2) float
        Its translation (m, femur axes); ``t = 0`` at ``theta = 0``.

    Raises
    ------
    ValueError
        If the linkage cannot close at some flexion (the circles do not meet) or its crossed
        branch is lost.
    """
    th = np.atleast_1d(np.asarray(theta_deg, dtype=float))
    A, B, C, D = geometry.points()
    R, cand = _circle_candidates(geometry, th)
    path = _continuous_branch(geometry, th)
    pick = np.argmin(np.linalg.norm(cand - path[None], axis=2), axis=0)
    Cp = cand[pick, np.arange(th.shape[0])]
    t = Cp - np.einsum("nij,j->ni", R, C)
    if not np.all(_segments_cross(A, Cp, B, Cp + np.einsum("nij,j->ni", R, D - C))):
        raise ValueError("the four-bar's crossed branch is lost in the flexion range")
    return R, t


def instant_centre(geometry: FourBarGeometry, theta_deg: ArrayLike) -> FloatArray:
    """(n, 2) float: the crossing of the cruciates (m, knee frame of the femur)."""
    R, t = fourbar_pose(geometry, theta_deg)
    A, B, C, D = geometry.points()
    Cp = t + np.einsum("nij,j->ni", R, C)
    Dp = t + np.einsum("nij,j->ni", R, D)
    u, v = Cp - A, Dp - B
    # A + s u = B + r v
    s = _cross_2d(B - A, v) / _cross_2d(u, v)
    return A + s[:, None] * u


def fourbar_translation_curves(geometry: FourBarGeometry, theta_deg: ArrayLike) -> FloatArray:
    """(n, 2) float: the four-bar's tibial translation (m, femur axes) at each flexion (deg)."""
    return fourbar_pose(geometry, theta_deg)[1]
