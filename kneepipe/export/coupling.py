"""A calibrated kneepipe TF model as the gait study's ``KneeCoupling`` (pure numerics, no OpenSim).

The gait study (:mod:`kneepipe.gait.osim_models`, docs/gait.md model KF-C) takes any knee as a
:class:`~kneepipe.gait.osim_models.KneeCoupling`: the pose of the tibia's joint frame ``C`` in the
femur's joint frame ``P`` as a function of the knee angle, composed as OpenSim's CustomJoint does
it (``rotation1`` about the flexion axis, then ``rotation2`` about y, ``rotation3`` about x,
body-fixed; translations in ``P``)::

    T_P_C(q) = Trans(t(q)) @ R(a, -q) @ Ry(r_y(q)) @ Rx(r_x(q)),     T_P_C(0) = I

with ``q`` the coupling's flexion (deg, positive in flexion; OpenSim's knee angle is ``-q``)
and ``a`` the flexion axis (unit, ``P`` axes).

The export tables (:mod:`kneepipe.export.tables`) give the tibia ACS in the femur ACS,
``T_facs_tacs(theta)``, on knots of the model's driving JCS flexion ``theta`` (rotations
``Rz(-a1) Rx(a2) Ry(a3)``). The conversion, for a RIGHT knee (kneepipe's analysis side):

- ``P`` = the femur ACS (origin the epicondyle midpoint, x anterior, y towards the hip, z
  lateral = right, the axes of OpenSim's ``femur_r``); ``C`` = the tibia-fixed frame that
  coincides with ``P`` at ``theta = 0``: ``T_P_C(theta) = T_facs_tacs(theta) @
  inv(T_facs_tacs(0))``, the tibia's displacement from its 0-deg pose, in femur ACS axes (m);
- the rotation is split as ``R(a, phi) Ry(r_y) Rx(r_x)`` with ``phi`` the root of
  ``[R(a, phi)^T R][1, 0] = 0`` (closed form) nearest ``-theta``; the coupling flexion is
  ``q = -phi`` (deg). With ``a`` = the femur ACS z (the JCS flexion axis, default) ``q`` is the
  ZYX Cardan flexion of the displacement, close to but not the same as the JCS flexion
  ``theta``; the rebuilt poses equal the model's to rounding (tested to 1e-9).
- a LEFT side in OpenSim's femur_l axes (z to the right = medial) is the mirror image about the
  sagittal plane: ``t_z``, ``r_y`` and ``r_x`` change sign (:func:`mirrored_coupling`).

In the gait model the coupling turns about the gait study's own calibrated knee axis and centre
(``derive_model``); the conversion's ``axis`` argument gives that axis in femur ACS axes so that
``r_y``, ``r_x`` are relative to it.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike
from scipy.spatial.transform import Rotation

from ..gait.osim_models import KneeCoupling
from ..geometry.transforms import invert_transform
from ..models.axis import solve_sinusoid
from ..models.base import FloatArray
from .tables import JointTable, joint_transform

#: Columns of the gait study's knee_coupling CSV (docs/gait.md).
COUPLING_COLUMNS = ("side", "flexion_deg", "tx_mm", "ty_mm", "tz_mm", "rot_y_deg", "rot_x_deg")


def _axis_rotation(axis: FloatArray, angle_rad: FloatArray) -> FloatArray:
    return Rotation.from_rotvec(axis[None] * np.asarray(angle_rad)[:, None]).as_matrix()


def knee_coupling_from_displacements(
    flexion_deg: ArrayLike, T_P_C: ArrayLike, axis: ArrayLike = (0.0, 0.0, 1.0),
    source: str = "",
) -> KneeCoupling:
    """Split tibial displacements into a :class:`KneeCoupling` (module docstring).

    Parameters
    ----------
    flexion_deg : (n,) float
        The model's driving flexion of each displacement (deg; only picks the root of ``phi``).
    T_P_C : (n, 4, 4) float
        The tibia's displacement from its 0-deg pose, femur ACS axes, METRES (identity at 0).
    axis : (3,) float
        The coupling's flexion axis in ``P`` (normalised here; default the femur ACS z).
    source : str
        Written into the coupling.

    Returns
    -------
    KneeCoupling
        ``flexion_deg = -phi`` (deg), ``translation_m`` (n, 3) m, ``rotation_deg`` (n, 2)
        ``(r_y, r_x)`` deg.

    Raises
    ------
    ValueError
        If no ``phi`` splits a rotation that way (the axis is too far from the motion's), or the
        coupling flexion is not increasing.
    """
    th = np.atleast_1d(np.asarray(flexion_deg, dtype=float))
    T = np.asarray(T_P_C, dtype=float).reshape(-1, 4, 4)
    a = np.asarray(axis, dtype=float)
    a = a / np.linalg.norm(a)
    R = T[:, :3, :3]
    phi = _phi_rad(th, R, a)
    Q = np.einsum("nji,njk->nik", _axis_rotation(a, phi), R)
    r_y = np.degrees(np.arctan2(-Q[:, 2, 0], Q[:, 0, 0]))
    r_x = np.degrees(np.arctan2(-Q[:, 1, 2], Q[:, 1, 1]))
    return KneeCoupling(-np.degrees(phi), T[:, :3, 3].copy(), np.column_stack([r_y, r_x]),
                        source)


def _phi_rad(th: FloatArray, R: FloatArray, a: FloatArray) -> FloatArray:
    """(n,) rad: the root ``phi`` of ``[R(a, phi)^T R][1, 0] = 0`` nearest ``-theta``."""
    w = R[:, :, 0]  # R e_x
    ey = np.array([0.0, 1.0, 0.0])
    # [R(a, phi)^T R][1, 0] = (R(a, phi) e_y) . w = M cos(phi) + N sin(phi) + K (Rodrigues)
    K = a[1] * (w @ a)
    M = w[:, 1] - K
    N = w @ np.cross(a, ey)
    alpha, beta, ok = solve_sinusoid(M, N, K)
    if not np.all(ok):
        raise ValueError("the flexion axis is too far from the motion's: no split "
                         "R(a, phi) Ry Rx at " + ", ".join(f"{t:g}" for t in th[~ok][:5]) + " deg")
    roots = np.stack([alpha + beta, alpha - beta])
    want = -np.radians(th)
    roots = want + np.angle(np.exp(1j * (roots - want)))  # each root wrapped next to -theta
    return roots[np.argmin(np.abs(roots - want), axis=0), np.arange(th.size)]


def knee_coupling_from_table(
    table: JointTable, axis: ArrayLike = (0.0, 0.0, 1.0), source: str = ""
) -> KneeCoupling:
    """The TF export table of a calibrated model (:func:`kneepipe.export.tables.knee_tables`,
    tibia ACS in femur ACS on flexion knots) as a :class:`KneeCoupling`.

    Knots where the model does not move on (the coupling flexion does not increase: the INT
    model is clamped outside its measured poses) are left out, the first of each run kept: a
    coupling is a function of its own flexion.

    Parameters
    ----------
    table : JointTable
        The TF table (knots in deg, rotations in rad, translations in m).
    axis : (3,) float
        The coupling's flexion axis in the femur ACS (default its z).
    source : str
        Written into the coupling.

    Returns
    -------
    KneeCoupling
        ``flexion_deg`` (deg), ``translation_m`` (k, 3) m and ``rotation_deg`` (k, 2) deg,
        relative to the 0-deg knot.

    Raises
    ------
    ValueError
        If 0 deg is not a knot (the coupling's zero), the coupling flexion decreases somewhere,
        or as :func:`knee_coupling_from_displacements`.
    """
    knots = np.asarray(table.knots_deg, dtype=float)
    zero = np.flatnonzero(np.abs(knots) < 1e-9)
    if zero.size == 0:
        raise ValueError("the coupling needs a knot at 0 deg (its zero); the table has "
                         f"{knots[0]:g}..{knots[-1]:g} deg")
    T = joint_transform(table.rotations_rad, table.translations_m)
    D = T @ invert_transform(T[zero[0]])
    q = _coupling_flexion_deg(knots, D, np.asarray(axis, dtype=float))
    if np.any(np.diff(q) < -1e-9):
        raise ValueError("the coupling flexion decreases along the knots: the model's rotation "
                         "is not monotone about the axis")
    keep = np.concatenate([[True], np.diff(q) > 1e-9])
    return knee_coupling_from_displacements(knots[keep], D[keep], axis, source)


def _coupling_flexion_deg(th: FloatArray, D: FloatArray, axis: FloatArray) -> FloatArray:
    """``q = -phi`` (deg) of the split of :func:`knee_coupling_from_displacements`."""
    a = axis / np.linalg.norm(axis)
    return -np.degrees(_phi_rad(th, D[:, :3, :3], a))


def displacements_from_coupling(
    coupling: KneeCoupling, axis: ArrayLike = (0.0, 0.0, 1.0)
) -> FloatArray:
    """(n, 4, 4) ``T_P_C`` (m) rebuilt from a coupling as OpenSim composes it (the inverse of
    :func:`knee_coupling_from_displacements`).

    Parameters
    ----------
    coupling : KneeCoupling
        The coupling (flexion and rotations in deg, translations in m).
    axis : (3,) float
        Its flexion axis in ``P`` (normalised here; default the femur ACS z).

    Returns
    -------
    (n, 4, 4) float
        ``T_P_C`` per coupling knot: rotation about ``axis`` by minus the flexion, then about y
        and x by ``rotation_deg``; translation ``translation_m`` (m).
    """
    a = np.asarray(axis, dtype=float)
    a = a / np.linalg.norm(a)
    q = np.asarray(coupling.flexion_deg, dtype=float)
    rot = (np.zeros((q.size, 2)) if coupling.rotation_deg is None
           else np.asarray(coupling.rotation_deg, dtype=float))
    R = (_axis_rotation(a, -np.radians(q))
         @ Rotation.from_euler("y", rot[:, :1], degrees=True).as_matrix()
         @ Rotation.from_euler("x", rot[:, 1:], degrees=True).as_matrix())
    out = np.tile(np.eye(4), (q.size, 1, 1))
    out[:, :3, :3] = R
    out[:, :3, 3] = np.asarray(coupling.translation_m, dtype=float)
    return out


def mirrored_coupling(coupling: KneeCoupling) -> KneeCoupling:
    """The coupling of the mirror-image (left) knee in the same femur axes: ``t_z``, ``r_y`` and
    ``r_x`` change sign, flexion and the sagittal translations do not.

    Parameters
    ----------
    coupling : KneeCoupling
        A right knee's coupling (deg, m).

    Returns
    -------
    KneeCoupling
        The left knee's, its ``source`` marked ``"mirrored to the left"``.
    """
    t = np.asarray(coupling.translation_m, dtype=float) * np.array([1.0, 1.0, -1.0])
    rot = None if coupling.rotation_deg is None else -np.asarray(coupling.rotation_deg)
    return KneeCoupling(np.asarray(coupling.flexion_deg), t, rot,
                        (coupling.source + ", mirrored to the left").lstrip(", "))


def coupling_rows(coupling: KneeCoupling, side: str) -> list[dict[str, float | str]]:
    """Rows of the gait study's knee_coupling CSV (:data:`COUPLING_COLUMNS`; mm, deg).

    Parameters
    ----------
    coupling : KneeCoupling
        The coupling (deg, m).
    side : str
        Written in each row's ``side`` (``"r"`` or ``"l"``).

    Returns
    -------
    list of dict
        One row per knot: ``side, flexion_deg, tx_mm, ty_mm, tz_mm, rot_y_deg, rot_x_deg``
        (zero rotations when the coupling has none).
    """
    rot = (np.zeros((len(coupling.flexion_deg), 2)) if coupling.rotation_deg is None
           else np.asarray(coupling.rotation_deg, dtype=float))
    t_mm = 1e3 * np.asarray(coupling.translation_m, dtype=float)
    return [
        {"side": side, "flexion_deg": float(f), "tx_mm": float(t[0]), "ty_mm": float(t[1]),
         "tz_mm": float(t[2]), "rot_y_deg": float(r[0]), "rot_x_deg": float(r[1])}
        for f, t, r in zip(coupling.flexion_deg, t_mm, rot, strict=True)
    ]
