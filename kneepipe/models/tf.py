"""Tibiofemoral (TF) models: hinge, moving axis (ma), interpolated (int).

All poses are ``T_femur_tibia`` (tibia mesh frame -> femur mesh frame, mm). The driving variable is
the Grood & Suntay JCS TF flexion (deg, positive in knee flexion; DESIGN.md Conventions):
``flexion = atan2(y_T . x_F, y_T . y_F)`` with ``x_F``, ``y_F`` the femur ACS axes and ``y_T`` the
tibia ACS long axis, i.e. the Cardan angle about the femoral ML axis e1 = z_F (minus the
research notes' ``a``, §3.3). For the hinge and the moving axis the joint angle ``phi`` (rotation
about the axis, :mod:`kneepipe.models.axis`) is solved IN CLOSED FORM so that the model's JCS
flexion equals the driving flexion exactly: the tibia's y axis moves on a cone about the joint
axis, so ``X(phi) cos(theta) - Y(phi) sin(theta) = 0`` is a sinusoid in ``phi`` with two roots;
the root with the right sign (``X sin + Y cos > 0``; the other root is flexion + 180 deg) and
nearest the calibrated (theta, phi) line is taken.

- ``hinge``: axis through the femoral epicondyle landmarks (femur mesh frame; the femur is the
  parent, so "at EOS_0" only concerns the tibia offset), anchored on the measured EOS_0 tibia
  pose (phi = 0 there): EOS_0 is reproduced exactly, every other pose is a prediction.
- ``ma``: extension and flexion axes from the condylar fits (fits.json axes 'tf_extension' and
  'tf_flexion'), moving linearly in TF flexion between the measured flexions of EOS_0 and EOS_90,
  fixed outside. With ``moving_axis_offset='interpolate'`` both calibration poses are reproduced
  exactly; with 'fixed' only EOS_0 (research/joint-models.md §1.3 Option A).
- ``int``: the measured TF poses, piecewise in TF flexion (translation linear, rotation slerp),
  clamped outside the measured range; every measured pose reproduced exactly. Between knots its
  JCS flexion is close to, not exactly, the driving flexion (slerp is not linear in the Cardan
  angle).
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from ..geometry.transforms import check_transform, piecewise_interpolate_transforms
from .axis import AxisJoint, axis_frame_from_points, solve_sinusoid, wrap_near
from .base import CalibrationData, FloatArray, ModelError, TFFlexionUnreachable, TFModel


def tf_flexion_deg_from_pose(
    T_femur_tibia: ArrayLike, T_femur_acs: ArrayLike, T_tibia_acs: ArrayLike
) -> FloatArray:
    """JCS TF flexion (deg, positive in knee flexion) of relative tibia poses.

    Parameters
    ----------
    T_femur_tibia : (n, 4, 4) float
        Tibia mesh frame -> femur mesh frame.
    T_femur_acs, T_tibia_acs : (4, 4) float
        Femur and tibia ACS in their mesh frames.

    Returns
    -------
    (n,) float
        ``atan2(y_T . x_F, y_T . y_F)`` in degrees (rotation about the femoral ML axis).
    """
    T = np.asarray(T_femur_tibia, dtype=float).reshape(-1, 4, 4)
    R_f = np.asarray(T_femur_acs, dtype=float)[:3, :3]
    y_t = np.asarray(T_tibia_acs, dtype=float)[:3, 1]
    y_T_facs = np.einsum("ji,njk,k->ni", R_f, T[:, :3, :3], y_t)
    return np.rad2deg(np.arctan2(y_T_facs[:, 0], y_T_facs[:, 1]))


class _AxisTF(TFModel):
    """Shared machinery of the TF hinge and moving axis: closed-form phi for a JCS flexion."""

    def __init__(self, joint: AxisJoint, T_femur_acs: ArrayLike, T_tibia_acs: ArrayLike) -> None:
        self.joint = joint
        self.T_femur_acs = check_transform(T_femur_acs, "T_femur_acs")
        self.T_tibia_acs = check_transform(T_tibia_acs, "T_tibia_acs")
        self._x_f = self.T_femur_acs[:3, 0]
        self._y_f = self.T_femur_acs[:3, 1]
        self._y_t = self.T_tibia_acs[:3, 1]
        # d(flexion)/d(phi) is about -(axis . z_F): a right-handed turn about a lateral axis
        # extends the knee. Used only to extrapolate the root-picking guess.
        u = joint.T_parent_axis0[:3, 0]
        self._slope = -1.0 if u @ self.T_femur_acs[:3, 2] >= 0 else 1.0

    def pose(self, tf_flexion_deg: ArrayLike) -> FloatArray:
        th_deg = np.atleast_1d(np.asarray(tf_flexion_deg, dtype=float))
        A, C = self.joint.frames(self.joint.schedule(th_deg))
        phi = self.phi_rad(th_deg, A, C)
        return AxisJoint.compose(A, phi, C)

    def phi_rad(self, th_deg: FloatArray, A: FloatArray, C: FloatArray) -> FloatArray:
        """Joint angle (n,) rad giving JCS flexion ``th_deg`` (n,) for frames A(s), C(s)."""
        v = C[:, :3, :3] @ self._y_t  # tibia long axis in the axis frame at phi = 0
        xa = np.einsum("nji,j->ni", A[:, :3, :3], self._x_f)  # femur x in the axis frame
        ya = np.einsum("nji,j->ni", A[:, :3, :3], self._y_f)

        def coeffs(w: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
            # w . Rx(phi) v = a + b cos(phi) + c sin(phi)
            a = v[:, 0] * w[:, 0]
            b = v[:, 1] * w[:, 1] + v[:, 2] * w[:, 2]
            c = v[:, 1] * w[:, 2] - v[:, 2] * w[:, 1]
            return a, b, c

        aX, bX, cX = coeffs(xa)
        aY, bY, cY = coeffs(ya)
        th = np.deg2rad(th_deg)
        ct, st = np.cos(th), np.sin(th)
        alpha, beta, valid = solve_sinusoid(bX * ct - bY * st, cX * ct - cY * st, aX * ct - aY * st)
        if not np.all(valid):
            raise TFFlexionUnreachable(
                f"TF model '{self.name}': the joint axis cannot reach JCS flexion "
                f"{', '.join(f'{t:.1f}' for t in th_deg[~valid][:8])} deg (axis too far from "
                "the femoral medio-lateral axis); check the epicondyle landmarks / condylar fits"
            )
        roots = np.stack([alpha + beta, alpha - beta])  # (2, n)
        X = aX + bX * np.cos(roots) + cX * np.sin(roots)
        Y = aY + bY * np.cos(roots) + cY * np.sin(roots)
        right_sign = X * st + Y * ct > 0
        nominal = self.joint.nominal_phi_rad(th_deg, self._slope)
        dist = np.abs(wrap_near(roots, nominal) - nominal) + np.where(right_sign, 0.0, 10.0)
        pick = np.argmin(dist, axis=0)
        phi = roots[pick, np.arange(th.shape[0])]
        return wrap_near(phi, nominal)

    def params(self) -> dict[str, Any]:
        return {
            "joint": self.joint.to_dict(),
            "T_femur_acs": self.T_femur_acs.tolist(),
            "T_tibia_acs": self.T_tibia_acs.tolist(),
        }

    @classmethod
    def from_params(cls, params: dict[str, Any]) -> _AxisTF:
        return cls(
            AxisJoint.from_dict(params["joint"]), params["T_femur_acs"], params["T_tibia_acs"]
        )


class TFHinge(_AxisTF):
    """TF hinge through the femoral epicondyles, anchored on the measured EOS_0 tibia pose."""

    name = "hinge"

    @classmethod
    def calibrate(cls, data: CalibrationData, **options: Any) -> TFHinge:
        """Build from landmarks femur.medial_epicondyle / lateral_epicondyle and pose EOS_0."""
        A = axis_frame_from_points(
            data.landmark("femur", "medial_epicondyle"),
            data.landmark("femur", "lateral_epicondyle"),
            data.T_femur_acs[:3, 1],
        )
        i = data.i_ext
        joint = AxisJoint.hinge(A, data.T_femur_tibia[i], data.tf_flexion_deg[i])
        return cls(joint, data.T_femur_acs, data.T_tibia_acs)


class TFMovingAxis(_AxisTF):
    """TF moving axis: 'tf_extension' -> 'tf_flexion' axis between the EOS_0 and EOS_90 flexions."""

    name = "ma"

    @classmethod
    def calibrate(
        cls, data: CalibrationData, *, moving_axis_offset: str = "interpolate", **options: Any
    ) -> TFMovingAxis:
        """Build from fits.json axes 'tf_extension', 'tf_flexion' and the two calibration poses.

        Raises
        ------
        MissingCalibrationData
            If either condylar axis is absent from the fits.
        """
        up = data.T_femur_acs[:3, 1]
        A0 = axis_frame_from_points(*data.axis("tf_extension", "the TF moving axis 'ma'"), up)
        A1 = axis_frame_from_points(*data.axis("tf_flexion", "the TF moving axis 'ma'"), up)
        i0, i1 = data.i_ext, data.i_flex
        joint = AxisJoint.moving_axis(
            A0, A1, data.T_femur_tibia[i0], data.T_femur_tibia[i1],
            data.tf_flexion_deg[i0], data.tf_flexion_deg[i1], offset=moving_axis_offset,
        )
        return cls(joint, data.T_femur_acs, data.T_tibia_acs)


class TFInterpolated(TFModel):
    """Measured TF poses, piecewise linear in TF flexion (slerp rotation), clamped outside.

    Parameters
    ----------
    knots_deg : (k,) float
        Measured TF flexions, strictly increasing (deg).
    T_femur_tibia_knots : (k, 4, 4) float
        Measured tibia poses at the knots (femur mesh frame, mm).
    pose_names : sequence of str
        The pose of each knot (for models.json).
    """

    name = "int"

    def __init__(
        self, knots_deg: ArrayLike, T_femur_tibia_knots: ArrayLike, pose_names: list[str]
    ) -> None:
        self.knots_deg = np.asarray(knots_deg, dtype=float)
        self.T_knots = check_transform(T_femur_tibia_knots, "T_femur_tibia_knots")
        self.pose_names = list(pose_names)
        if self.knots_deg.ndim != 1 or self.knots_deg.shape[0] < 2:
            raise ModelError("the interpolated TF model needs at least two measured poses")
        if np.any(np.diff(self.knots_deg) <= 0):
            raise ModelError(
                "the interpolated TF model needs distinct measured TF flexions; got "
                + ", ".join(
                    f"{p}={t:.2f}" for p, t in zip(self.pose_names, self.knots_deg, strict=True)
                )
            )

    @classmethod
    def calibrate(cls, data: CalibrationData, **options: Any) -> TFInterpolated:
        """Knots at the measured TF flexion of every pose in ``data``."""
        order = np.argsort(data.tf_flexion_deg, kind="stable")
        try:
            return cls(
                data.tf_flexion_deg[order],
                data.T_femur_tibia[order],
                [data.pose_names[i] for i in order],
            )
        except ModelError as err:
            raise err.with_subject(data.subject) from None

    def pose(self, tf_flexion_deg: ArrayLike) -> FloatArray:
        return piecewise_interpolate_transforms(self.knots_deg, self.T_knots, tf_flexion_deg)

    def params(self) -> dict[str, Any]:
        return {
            "poses": self.pose_names,
            "knots_deg": self.knots_deg.tolist(),
            "T_femur_tibia_knots": self.T_knots.tolist(),
        }

    @classmethod
    def from_params(cls, params: dict[str, Any]) -> TFInterpolated:
        return cls(params["knots_deg"], params["T_femur_tibia_knots"], params["poses"])
