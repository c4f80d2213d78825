"""One joint formulation for hinges and moving axes (DESIGN.md "The six paper models").

A joint places a child bone in its parent's mesh frame as

    T_parent_child(theta, phi) = A(s) @ Rx(phi) @ C(s)

- ``A(s)`` (``T_parent_axis``) is the axis frame on the parent: origin on the joint axis, x along
  the axis (medial -> lateral, i.e. to the right for a right knee), y and z completing a
  right-handed frame.
- ``Rx(phi)`` is the right-handed rotation by ``phi`` (rad) about that axis; it is the joint's one
  degree of freedom, solved by the caller (TF: JCS flexion; PF: rigid tendon).
- ``C(s)`` (``T_axis_child``) is the child's offset in the axis frame.
- ``s`` is the axis schedule. A hinge has ``s = 0`` always. A moving axis has
  ``s = clip((theta - theta_0) / (theta_1 - theta_0), 0, 1)`` with ``theta`` the driving TF flexion
  (deg) and ``theta_0``, ``theta_1`` the MEASURED TF flexions of the two calibration poses
  (EOS_0, EOS_90), so the axis is fixed outside that range. ``A(s)`` interpolates origin linearly
  and frame by slerp; ``C(s)`` likewise.

Calibration anchoring (research/joint-models.md §1.3):

- ``offset="interpolate"`` (Option B-like, the default): ``C_0`` and ``C_1`` are computed from the
  two measured calibration poses, so both are reproduced EXACTLY (with ``phi = 0`` at the first and
  ``phi = phi_1`` at the second) whenever the caller's phi-solver returns those values there. The
  two axes ``A_0``, ``A_1`` stay the anatomical fits (they are not forced to be images of one
  child-fixed axis); the offset absorbs the difference.
- ``offset="fixed"`` (Option A): ``C(s) = C_0``; only the first pose is reproduced; the second is a
  prediction.

``phi_1`` is the twist about x of ``inv(A_1) @ T_1 @ inv(C_0)`` (swing-twist decomposition), so
that ``C_1`` is as close to ``C_0`` as one rotation about the axis allows and ``C(s)`` carries only
the small residual, not the flexion itself.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.spatial.transform import Rotation

from ..geometry.transforms import check_transform, interpolate_transforms, invert_transform

FloatArray = NDArray[np.float64]

OFFSET_MODES = ("interpolate", "fixed")


def unit(v: ArrayLike, name: str = "vector") -> FloatArray:
    """Normalise vectors.

    Parameters
    ----------
    v : (..., 3) float
        Vectors (any frame and unit).
    name : str
        What ``v`` is, for the error message.

    Returns
    -------
    (..., 3) float
        Unit vectors, same frame.

    Raises
    ------
    ValueError
        A vector shorter than 1e-12 (naming ``name``).
    """
    v = np.asarray(v, dtype=float)
    n = np.linalg.norm(v, axis=-1, keepdims=True)
    if np.any(n < 1e-12):
        raise ValueError(f"{name} has zero length")
    return v / n


def axis_frame_from_points(
    medial_point: ArrayLike, lateral_point: ArrayLike, up_parent: ArrayLike
) -> FloatArray:
    """Axis frame ``T_parent_axis`` (4, 4) of the line through two points.

    Parameters
    ----------
    medial_point, lateral_point : (3,) float
        Two points on the axis (e.g. medial and lateral cylinder centres), parent mesh frame, mm.
    up_parent : (3,) float
        Reference direction (parent mesh frame) used to fix the roll of the frame, e.g. the femur
        ACS y axis (towards the hip). Must not be parallel to the axis.

    Returns
    -------
    (4, 4) float
        Origin = midpoint of the two points; x = unit(lateral - medial); y = ``up_parent``
        orthogonalised to x; z = x cross y.
    """
    m = np.asarray(medial_point, dtype=float).reshape(3)
    lat = np.asarray(lateral_point, dtype=float).reshape(3)
    x = unit(lat - m, "axis (lateral - medial point)")
    up = np.asarray(up_parent, dtype=float).reshape(3)
    y = up - (up @ x) * x
    if np.linalg.norm(y) < 1e-6 * max(np.linalg.norm(up), 1e-12):
        raise ValueError("up_parent is parallel to the axis; cannot fix the axis frame roll")
    y = unit(y)
    z = np.cross(x, y)
    T = np.eye(4)
    T[:3, 0], T[:3, 1], T[:3, 2], T[:3, 3] = x, y, z, 0.5 * (m + lat)
    return T


def rx_transforms(phi_rad: ArrayLike) -> FloatArray:
    """Right-handed rotations about +x, as 4x4 transforms with no translation.

    Parameters
    ----------
    phi_rad : float or (n,) float
        Angles, rad (positive counter-clockwise looking down +x).

    Returns
    -------
    (n, 4, 4) float
        ``Rx(phi)`` (the axis-frame rotation of :class:`AxisJoint`).
    """
    phi = np.atleast_1d(np.asarray(phi_rad, dtype=float))
    c, s = np.cos(phi), np.sin(phi)
    T = np.zeros((phi.shape[0], 4, 4))
    T[:, 0, 0] = 1.0
    T[:, 1, 1] = c
    T[:, 1, 2] = -s
    T[:, 2, 1] = s
    T[:, 2, 2] = c
    T[:, 3, 3] = 1.0
    return T


def twist_about_x_rad(R: ArrayLike) -> float:
    """Twist angle about +x of a rotation (swing-twist decomposition).

    Parameters
    ----------
    R : (3, 3) float
        A rotation matrix.

    Returns
    -------
    float
        ``2 atan2(q_x, q_w)`` of its quaternion, wrapped to [-pi, pi) (rad).
    """
    qx, _qy, _qz, qw = Rotation.from_matrix(np.asarray(R, dtype=float)).as_quat()
    twist = 2.0 * np.arctan2(qx, qw)
    return float((twist + np.pi) % (2.0 * np.pi) - np.pi)


def solve_sinusoid(
    M: ArrayLike, N: ArrayLike, K: ArrayLike
) -> tuple[FloatArray, FloatArray, NDArray[np.bool_]]:
    """Both roots of ``M cos(phi) + N sin(phi) + K = 0`` (vectorised).

    Parameters
    ----------
    M, N, K : (n,) float

    Returns
    -------
    alpha : (n,) float
        ``atan2(N, M)`` (rad); the roots are ``alpha + beta`` and ``alpha - beta``.
    beta : (n,) float
        ``arccos(-K / hypot(M, N))`` in 0..pi (clipped where there is no root).
    valid : (n,) bool
        True where a real root exists, ``|K| <= hypot(M, N)`` (1e-12 relative slack for the
        tangent case).
    """
    M = np.asarray(M, dtype=float)
    N = np.asarray(N, dtype=float)
    K = np.asarray(K, dtype=float)
    amp = np.hypot(M, N)
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio = np.where(amp > 0, -K / amp, np.inf)
    valid = np.abs(ratio) <= 1.0 + 1e-12
    alpha = np.arctan2(N, M)
    beta = np.arccos(np.clip(ratio, -1.0, 1.0))
    return alpha, beta, valid


def wrap_near(phi: ArrayLike, ref: ArrayLike) -> FloatArray:
    """``phi`` shifted by multiples of 2 pi to lie within pi of ``ref``.

    Parameters
    ----------
    phi, ref : float or (n,) float
        Angles (rad); broadcast.

    Returns
    -------
    (n,) float
        ``ref + ((phi - ref + pi) mod 2 pi) - pi`` (rad), in ``[ref - pi, ref + pi)``.
    """
    phi = np.asarray(phi, dtype=float)
    ref = np.asarray(ref, dtype=float)
    return ref + (phi - ref + np.pi) % (2.0 * np.pi) - np.pi


@dataclass(frozen=True)
class AxisJoint:
    """``T_parent_child = A(s) @ Rx(phi) @ C(s)`` (see the module docstring).

    Attributes
    ----------
    T_parent_axis0, T_parent_axis1 : (4, 4) float
        Axis frames (parent mesh frame, mm) at ``s = 0`` and ``s = 1``; equal for a hinge.
    T_axis_child0, T_axis_child1 : (4, 4) float
        Child offsets in the axis frame at ``s = 0`` and ``s = 1``.
    theta0_deg, theta1_deg : float
        Driving TF flexion (deg) at ``s = 0`` and ``s = 1``. For a hinge both are the calibration
        flexion and ``s`` is always 0.
    phi0_rad, phi1_rad : float
        The joint angle that reproduces the calibration pose(s) (``phi0_rad = 0`` by construction).
    moving : bool
        False for a hinge (``s = 0`` for every ``theta``).
    """

    T_parent_axis0: FloatArray
    T_parent_axis1: FloatArray
    T_axis_child0: FloatArray
    T_axis_child1: FloatArray
    theta0_deg: float
    theta1_deg: float
    phi0_rad: float = 0.0
    phi1_rad: float = 0.0
    moving: bool = False

    # ---- construction --------------------------------------------------------------------
    @classmethod
    def hinge(
        cls, T_parent_axis: ArrayLike, T_parent_child_ref: ArrayLike, theta_ref_deg: float
    ) -> AxisJoint:
        """A hinge anchored so that ``phi = 0`` reproduces ``T_parent_child_ref`` exactly.

        Parameters
        ----------
        T_parent_axis : (4, 4) float
            Axis frame, parent mesh frame (mm).
        T_parent_child_ref : (4, 4) float
            Measured child pose in the parent mesh frame at the calibration pose.
        theta_ref_deg : float
            Measured TF flexion (deg) of the calibration pose.
        """
        A = check_transform(T_parent_axis, "T_parent_axis")
        T_parent_child_ref = check_transform(T_parent_child_ref, "T_parent_child_ref")
        C = invert_transform(A) @ T_parent_child_ref
        th = float(theta_ref_deg)
        return cls(A, A.copy(), C, C.copy(), th, th, 0.0, 0.0, moving=False)

    @classmethod
    def moving_axis(
        cls,
        T_parent_axis0: ArrayLike,
        T_parent_axis1: ArrayLike,
        T_parent_child0: ArrayLike,
        T_parent_child1: ArrayLike,
        theta0_deg: float,
        theta1_deg: float,
        *,
        offset: str,
    ) -> AxisJoint:
        """A moving axis calibrated on two measured poses.

        Parameters
        ----------
        T_parent_axis0, T_parent_axis1 : (4, 4) float
            Axis frames at the extension (``s = 0``) and flexion (``s = 1``) calibration poses,
            parent mesh frame (mm).
        T_parent_child0, T_parent_child1 : (4, 4) float
            Measured child poses in the parent mesh frame at those poses.
        theta0_deg, theta1_deg : float
            Measured TF flexion (deg) of the two calibration poses; must differ by > 1 deg.
        offset : {'interpolate', 'fixed'}
            'interpolate': C(s) between two calibrated offsets, both poses reproduced exactly.
            'fixed': C(s) = C_0, only the first pose is reproduced.
        """
        if offset not in OFFSET_MODES:
            raise ValueError(f"offset must be one of {OFFSET_MODES}, got {offset!r}")
        th0, th1 = float(theta0_deg), float(theta1_deg)
        if not np.isfinite(th0) or not np.isfinite(th1) or abs(th1 - th0) < 1.0:
            raise ValueError(
                "moving axis needs calibration poses at distinct TF flexions (>= 1 deg apart), "
                f"got {th0:.3f} and {th1:.3f} deg"
            )
        A0 = check_transform(T_parent_axis0, "T_parent_axis0")
        A1 = check_transform(T_parent_axis1, "T_parent_axis1")
        T0 = check_transform(T_parent_child0, "T_parent_child0")
        T1 = check_transform(T_parent_child1, "T_parent_child1")
        C0 = invert_transform(A0) @ T0
        G1 = invert_transform(A1) @ T1  # = Rx(phi1) @ C1
        phi1 = twist_about_x_rad(G1[:3, :3] @ C0[:3, :3].T)
        if offset == "interpolate":
            C1 = rx_transforms([-phi1])[0] @ G1
        else:
            C1 = C0.copy()
        return cls(A0, A1, C0, C1, th0, th1, 0.0, phi1, moving=True)

    # ---- evaluation ----------------------------------------------------------------------
    def schedule(self, tf_flexion_deg: ArrayLike) -> FloatArray:
        """Axis schedule s (n,) in 0..1 from the driving TF flexion (deg); 0 for a hinge."""
        th = np.atleast_1d(np.asarray(tf_flexion_deg, dtype=float))
        if not self.moving:
            return np.zeros_like(th)
        return np.clip((th - self.theta0_deg) / (self.theta1_deg - self.theta0_deg), 0.0, 1.0)

    def frames(self, s: ArrayLike) -> tuple[FloatArray, FloatArray]:
        """``A(s)`` and ``C(s)``, each (n, 4, 4), for schedule values ``s`` (n,) in 0..1."""
        s = np.atleast_1d(np.asarray(s, dtype=float))
        if not self.moving:
            n = s.shape[0]
            return (
                np.broadcast_to(self.T_parent_axis0, (n, 4, 4)).copy(),
                np.broadcast_to(self.T_axis_child0, (n, 4, 4)).copy(),
            )
        A = interpolate_transforms(self.T_parent_axis0, self.T_parent_axis1, s)
        C = interpolate_transforms(self.T_axis_child0, self.T_axis_child1, s)
        return A, C

    @staticmethod
    def compose(A: FloatArray, phi_rad: ArrayLike, C: FloatArray) -> FloatArray:
        """``A @ Rx(phi) @ C`` for stacks A, C (n, 4, 4) and phi (n,) rad."""
        return A @ rx_transforms(phi_rad) @ C

    def nominal_phi_rad(self, tf_flexion_deg: ArrayLike, slope: float) -> FloatArray:
        """A continuous first guess of phi (rad) used only to pick between two roots.

        Linear through the calibrated (theta, phi) values; ``slope`` (rad per rad of flexion)
        is used outside them and for a hinge.
        """
        th = np.atleast_1d(np.asarray(tf_flexion_deg, dtype=float))
        if not self.moving:
            return self.phi0_rad + slope * np.deg2rad(th - self.theta0_deg)
        lo, hi = sorted([(self.theta0_deg, self.phi0_rad), (self.theta1_deg, self.phi1_rad)])
        inside = lo[1] + (hi[1] - lo[1]) * (th - lo[0]) / (hi[0] - lo[0])
        below = lo[1] + slope * np.deg2rad(th - lo[0])
        above = hi[1] + slope * np.deg2rad(th - hi[0])
        return np.where(th < lo[0], below, np.where(th > hi[0], above, inside))

    # ---- serialisation -------------------------------------------------------------------
    def to_dict(self) -> dict[str, Any]:
        """JSON-able parameters (mm, deg)."""
        return {
            "moving": self.moving,
            "T_parent_axis0": self.T_parent_axis0.tolist(),
            "T_parent_axis1": self.T_parent_axis1.tolist(),
            "T_axis_child0": self.T_axis_child0.tolist(),
            "T_axis_child1": self.T_axis_child1.tolist(),
            "theta0_deg": self.theta0_deg,
            "theta1_deg": self.theta1_deg,
            "phi0_deg": float(np.rad2deg(self.phi0_rad)),
            "phi1_deg": float(np.rad2deg(self.phi1_rad)),
        }

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> AxisJoint:
        """Inverse of :meth:`to_dict`."""
        return cls(
            check_transform(d["T_parent_axis0"], "T_parent_axis0"),
            check_transform(d["T_parent_axis1"], "T_parent_axis1"),
            check_transform(d["T_axis_child0"], "T_axis_child0"),
            check_transform(d["T_axis_child1"], "T_axis_child1"),
            float(d["theta0_deg"]),
            float(d["theta1_deg"]),
            float(np.deg2rad(d["phi0_deg"])),
            float(np.deg2rad(d["phi1_deg"])),
            moving=bool(d["moving"]),
        )
