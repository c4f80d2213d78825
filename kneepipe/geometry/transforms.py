"""Rigid transforms as 4x4 homogeneous matrices.

Naming follows ``T_<to>_<from>``: ``T_world_femur`` maps femur-mesh coordinates into the EOS world
frame, ``p_world = T_world_femur @ p_femur``. Stacks carry a leading axis, ``(n, 4, 4)``. All
functions are vectorised over leading axes and never modify their inputs. Angles are radians
inside this module; files store degrees.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.spatial.transform import Rotation, Slerp

FloatArray = NDArray[np.float64]


def check_transform(T: ArrayLike, name: str = "T") -> FloatArray:
    """Validate a (..., 4, 4) rigid transform and return it as float64.

    Parameters
    ----------
    T : (..., 4, 4) array-like
        Transform(s) ``T_<to>_<from>`` (mm).
    name : str
        The argument's name, for the error message.

    Returns
    -------
    (..., 4, 4) float
        ``T`` as a float64 array (not a copy when it already is one).

    Raises
    ------
    ValueError
        If the shape is wrong, the last row is not (0, 0, 0, 1), the values are not finite, or the
        rotation block is not a proper rotation (orthonormal, det +1) to 1e-6.
    """
    T = np.asarray(T, dtype=float)
    if T.shape[-2:] != (4, 4):
        raise ValueError(f"{name} must have shape (..., 4, 4), got {T.shape}")
    if not np.all(np.isfinite(T)):
        raise ValueError(f"{name} contains NaN or inf")
    if not np.allclose(T[..., 3, :], [0.0, 0.0, 0.0, 1.0], atol=1e-9):
        raise ValueError(f"{name} last row must be (0, 0, 0, 1)")
    R = T[..., :3, :3]
    RtR = np.einsum("...ji,...jk->...ik", R, R)
    if not np.allclose(RtR, np.eye(3), atol=1e-6) or not np.all(np.linalg.det(R) > 0):
        raise ValueError(f"{name} rotation block is not a proper rotation (orthonormal, det +1)")
    return T


def make_transform(R: ArrayLike, t: ArrayLike) -> FloatArray:
    """Build rigid transforms from rotations and translations.

    Parameters
    ----------
    R : (..., 3, 3) float
        Rotation blocks ``R_<to>_<from>``.
    t : (..., 3) float
        Translations: the ``<from>`` origin in the ``<to>`` frame (mm). Leading axes broadcast
        with those of ``R``.

    Returns
    -------
    (..., 4, 4) float
        ``[[R, t], [0, 1]]``; nothing is validated.
    """
    R = np.asarray(R, dtype=float)
    t = np.asarray(t, dtype=float)
    shape = np.broadcast_shapes(R.shape[:-2], t.shape[:-1])
    T = np.zeros((*shape, 4, 4))
    T[..., :3, :3] = R
    T[..., :3, 3] = t
    T[..., 3, 3] = 1.0
    return T


def invert_transform(T: ArrayLike) -> FloatArray:
    """Inverse of rigid transforms, using ``R^T`` rather than a general inverse.

    Parameters
    ----------
    T : (..., 4, 4) float
        Rigid transform(s) ``T_<to>_<from>`` (mm).

    Returns
    -------
    (..., 4, 4) float
        ``T_<from>_<to> = [[R^T, -R^T t], [0, 1]]``.
    """
    T = np.asarray(T, dtype=float)
    R = T[..., :3, :3]
    t = T[..., :3, 3]
    Rt = np.swapaxes(R, -1, -2)
    return make_transform(Rt, -np.einsum("...ij,...j->...i", Rt, t))


def apply_transform(T: ArrayLike, points: ArrayLike) -> FloatArray:
    """Apply transform(s) to points.

    Parameters
    ----------
    T : (4, 4) or (..., 4, 4) float
        Transform(s) ``T_<to>_<from>``.
    points : (n, 3) or (..., n, 3) float
        Points in the ``<from>`` frame.

    Returns
    -------
    (..., n, 3) float
        Points in the ``<to>`` frame.
    """
    T = np.asarray(T, dtype=float)
    p = np.asarray(points, dtype=float)
    return np.einsum("...ij,...nj->...ni", T[..., :3, :3], p) + T[..., None, :3, 3]


def rotate_vectors(T: ArrayLike, vectors: ArrayLike) -> FloatArray:
    """Rotate direction vectors by the rotation block of a transform (no translation).

    Parameters
    ----------
    T : (4, 4) or (..., 4, 4) float
        Transform(s) ``T_<to>_<from>``.
    vectors : (n, 3) or (..., n, 3) float
        Directions in the ``<from>`` frame (any unit).

    Returns
    -------
    (..., n, 3) float
        The directions in the ``<to>`` frame, lengths unchanged.
    """
    T = np.asarray(T, dtype=float)
    return np.einsum("...ij,...nj->...ni", T[..., :3, :3], np.asarray(vectors, dtype=float))


def relative_transform(T_world_a: ArrayLike, T_world_b: ArrayLike) -> FloatArray:
    """Pose of B in A: ``T_a_b = inv(T_world_a) @ T_world_b`` (vectorised).

    Parameters
    ----------
    T_world_a, T_world_b : (..., 4, 4) float
        Poses of frames A and B in one world (mm); leading axes broadcast.

    Returns
    -------
    (..., 4, 4) float
        ``T_a_b``: B coordinates -> A coordinates (mm).
    """
    return invert_transform(T_world_a) @ np.asarray(T_world_b, dtype=float)


def rot_x(angle_rad: ArrayLike) -> FloatArray:
    """Right-handed rotation matrices about +x.

    Parameters
    ----------
    angle_rad : float or (...,) float
        Rotation angle(s), rad (positive counter-clockwise looking down +x).

    Returns
    -------
    (..., 3, 3) float
    """
    return _elementary(angle_rad, 0)


def rot_y(angle_rad: ArrayLike) -> FloatArray:
    """Right-handed rotation matrices about +y.

    Parameters
    ----------
    angle_rad : float or (...,) float
        Rotation angle(s), rad (positive counter-clockwise looking down +y).

    Returns
    -------
    (..., 3, 3) float
    """
    return _elementary(angle_rad, 1)


def rot_z(angle_rad: ArrayLike) -> FloatArray:
    """Right-handed rotation matrices about +z.

    Parameters
    ----------
    angle_rad : float or (...,) float
        Rotation angle(s), rad (positive counter-clockwise looking down +z).

    Returns
    -------
    (..., 3, 3) float
    """
    return _elementary(angle_rad, 2)


def _elementary(angle_rad: ArrayLike, axis: int) -> FloatArray:
    a = np.asarray(angle_rad, dtype=float)
    c, s = np.cos(a), np.sin(a)
    R = np.zeros((*a.shape, 3, 3))
    i, j = [(1, 2), (2, 0), (0, 1)][axis]
    R[..., axis, axis] = 1.0
    R[..., i, i] = c
    R[..., j, j] = c
    R[..., i, j] = -s
    R[..., j, i] = s
    return R


def axis_angle_matrix(axis: ArrayLike, angle_rad: ArrayLike) -> FloatArray:
    """Rotation matrices by ``angle_rad`` about ``axis``, right-handed.

    Parameters
    ----------
    axis : (..., 3) float
        Rotation axes (normalised here; any non-zero length).
    angle_rad : float or (...,) float
        Angles, rad; broadcast against the leading axes of ``axis``.

    Returns
    -------
    (..., 3, 3) float
    """
    axis = np.asarray(axis, dtype=float)
    axis = axis / np.linalg.norm(axis, axis=-1, keepdims=True)
    rotvec = axis * np.asarray(angle_rad, dtype=float)[..., None]
    flat = rotvec.reshape(-1, 3)
    return Rotation.from_rotvec(flat).as_matrix().reshape(*rotvec.shape[:-1], 3, 3)


def rotation_angle_rad(R: ArrayLike) -> FloatArray:
    """Angle of rotation matrices, robust near 0 and pi.

    Parameters
    ----------
    R : (..., 3, 3) float
        Rotation matrices (any frames).

    Returns
    -------
    (...,) float
        Angle in [0, pi] (rad), from ``atan2(|skew(R)| / 2, (tr R - 1) / 2)``, which is accurate
        at both ends unlike ``arccos`` of the trace.
    """
    R = np.asarray(R, dtype=float)
    # atan2 of |sin| and cos is accurate at both ends, unlike arccos of the trace alone.
    skew = np.stack(
        [R[..., 2, 1] - R[..., 1, 2], R[..., 0, 2] - R[..., 2, 0], R[..., 1, 0] - R[..., 0, 1]],
        axis=-1,
    )
    sin_a = 0.5 * np.linalg.norm(skew, axis=-1)
    cos_a = 0.5 * (np.trace(R, axis1=-2, axis2=-1) - 1.0)
    return np.arctan2(sin_a, cos_a)


def interpolate_transforms(T0: ArrayLike, T1: ArrayLike, s: ArrayLike) -> FloatArray:
    """Interpolate between two transforms: translation linear, rotation slerp.

    Parameters
    ----------
    T0, T1 : (4, 4) float
        End transforms (same frames).
    s : (n,) float
        Interpolation parameters; 0 gives ``T0``, 1 gives ``T1`` exactly. Values outside 0..1
        extrapolate (callers clamp when the model says so).

    Returns
    -------
    (n, 4, 4) float
    """
    T0 = np.asarray(T0, dtype=float)
    T1 = np.asarray(T1, dtype=float)
    s = np.atleast_1d(np.asarray(s, dtype=float))
    rel = Rotation.from_matrix(T0[:3, :3].T @ T1[:3, :3]).as_rotvec()
    R = T0[:3, :3] @ Rotation.from_rotvec(s[:, None] * rel).as_matrix()
    t = (1.0 - s)[:, None] * T0[:3, 3] + s[:, None] * T1[:3, 3]
    out = make_transform(R, t)
    # Exact end points: slerp by rotvec reproduces T0/T1 to rounding only.
    out[s == 0.0] = T0
    out[s == 1.0] = T1
    return out


def piecewise_interpolate_transforms(
    x_knots: ArrayLike, T_knots: ArrayLike, x: ArrayLike
) -> FloatArray:
    """Piecewise interpolation of a transform sequence, clamped outside the knots.

    Translation is piecewise linear, rotation piecewise slerp (scipy ``Slerp``) in ``x``.

    Parameters
    ----------
    x_knots : (k,) float
        Strictly increasing knot positions (e.g. TF flexion, deg).
    T_knots : (k, 4, 4) float
        Transforms at the knots.
    x : (n,) float
        Query positions; values outside ``[x_knots[0], x_knots[-1]]`` are clamped.

    Returns
    -------
    (n, 4, 4) float
        Exactly ``T_knots[i]`` at ``x == x_knots[i]``.
    """
    xk = np.asarray(x_knots, dtype=float)
    Tk = np.asarray(T_knots, dtype=float)
    if xk.ndim != 1 or len(xk) < 2 or np.any(np.diff(xk) <= 0):
        raise ValueError("x_knots must be strictly increasing with at least two knots")
    xq = np.clip(np.atleast_1d(np.asarray(x, dtype=float)), xk[0], xk[-1])
    R = Slerp(xk, Rotation.from_matrix(Tk[:, :3, :3]))(xq).as_matrix()
    t = np.stack([np.interp(xq, xk, Tk[:, i, 3]) for i in range(3)], axis=-1)
    out = make_transform(R, t)
    idx = np.searchsorted(xk, xq)
    exact = (idx < len(xk)) & (xk[np.minimum(idx, len(xk) - 1)] == xq)
    out[exact] = Tk[idx[exact]]
    return out


def transform_from_params(params: ArrayLike) -> FloatArray:
    """Transforms from 6-vectors of rotation vector and translation.

    Parameters
    ----------
    params : (..., 6) float
        ``(rotation vector (3), rad; translation (3), mm)``.

    Returns
    -------
    (..., 4, 4) float
        ``[[R(rotvec), t], [0, 1]]``.
    """
    p = np.asarray(params, dtype=float)
    flat = p.reshape(-1, 6)
    R = Rotation.from_rotvec(flat[:, :3]).as_matrix()
    return make_transform(R, flat[:, 3:]).reshape(*p.shape[:-1], 4, 4)


def params_from_transform(T: ArrayLike) -> FloatArray:
    """Inverse of :func:`transform_from_params`.

    Parameters
    ----------
    T : (..., 4, 4) float
        Rigid transforms (mm).

    Returns
    -------
    (..., 6) float
        ``(rotation vector (3), rad, norm <= pi; translation (3), mm)``.
    """
    T = np.asarray(T, dtype=float)
    flat = T.reshape(-1, 4, 4)
    rv = Rotation.from_matrix(flat[:, :3, :3]).as_rotvec()
    return np.concatenate([rv, flat[:, :3, 3]], axis=-1).reshape(*T.shape[:-2], 6)


def mirror_matrix(axis: int = 2) -> FloatArray:
    """The 4x4 reflection that negates one coordinate of a mesh frame.

    Parameters
    ----------
    axis : int
        Coordinate to negate (0, 1, 2 = x, y, z); kneepipe mirrors left knees in z.

    Returns
    -------
    (4, 4) float
        ``diag(1, 1, 1, 1)`` with -1 at ``(axis, axis)`` (det -1: not a rigid transform).
    """
    M = np.eye(4)
    M[axis, axis] = -1.0
    return M
