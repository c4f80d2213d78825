"""Functional (helical-axis) TF and PF hinges (issue 21; Ehrig 2006/2007, Woltring 1985).

The joint axis is not fitted to the bone shape (epicondyles, condylar or trochlear cylinders) but
to the measured motion of the bones, with :mod:`kneepipe.functional`
(research/joint-models.md section 5). Every model is an :class:`~kneepipe.models.axis.AxisJoint`
(``A @ Rx(phi) @ C``, femur mesh frame, mm) driven like the paper's models: the TF angle ``phi``
in closed form from the driving JCS flexion (deg), the PF angle by the rigid patellar tendon.

Axis frame of a functional axis (direction ``d`` and a point, femur mesh frame): ``x = d``
signed towards the femur ACS +z (lateral), origin where the axis crosses the femur ACS sagittal
plane (through the ACS origin, normal z), roll fixed by the femur ACS y (a hinge does not depend
on origin or roll; they only make the parameters readable).

TF (``T_femur_tibia`` from the measured TF poses):

- ``fha``: hinge on the finite helical axis (FHA) of the tibia between the two calibration poses
  (EOS_0 -> EOS_90), anchored on the EOS_0 tibia. EOS_0 is reproduced exactly and the EOS_90
  ROTATION exactly (it is a rotation about that axis by the JCS flexion change); its position
  misses by the helical slide along the axis.
- ``fhas``: the sliding functional knee: the same axis, plus a translation along it linear in TF
  flexion from 0 (EOS_0) to the measured slide (EOS_90), constant outside. Both calibration poses
  are reproduced exactly (an AxisJoint moving axis whose two axis frames are the same FHA).
- ``mfha``: hinge on the mean finite helical axis of ALL the poses (every pair, weighted by
  sin^2(angle/2), pairs under 5 deg dropped; Ehrig & Heller 2019), anchored on EOS_0.
  Calibrated on evaluation poses: evaluated leave-one-pose-out (:mod:`kneepipe.models.loo`).
- ``sara``: hinge on the SARA axis of all the poses (Ehrig et al. 2007; femur fixed, so the
  proximal poses are the identity), anchored on EOS_0; leave-one-pose-out.

PF (``T_femur_patella``; tendon landmarks patella.tendon_origin, tibia.tuberosity):

- ``fha``: the paper's PF hinge (rigid tendon of the EOS_0 length, anchored on the EOS_0 patella)
  on the patella's FHA between the calibration poses instead of the trochlear 'hinge' axis (the
  paper's future work, 000 Discussion). EOS_90 is reproduced only as far as its tendon length
  and slide match EOS_0's.
- ``fhas``: the same axis with the slide along it and the tendon length interpolated in TF
  flexion between the two calibration poses (the paper's PF moving-axis construction with both
  axes the FHA): both calibration poses are reproduced exactly with the measured tibia.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from ..functional import (
    axis_point_in_plane,
    finite_helical_axes,
    mean_finite_helical_axis,
    sara_axis,
)
from ..geometry.transforms import invert_transform
from .axis import AxisJoint, axis_frame_from_points, unit
from .base import CalibrationData, FloatArray, ModelError
from .loo import LeaveOneOutTF
from .pf import PFHinge, PFMovingAxis
from .tf import _AxisTF

#: Calibration pose pairs rotating less than this give no usable helical axis (deg).
MIN_HELICAL_ANGLE_DEG = 5.0


def functional_axis_frame(
    direction: FloatArray, point: FloatArray, T_femur_acs: FloatArray
) -> FloatArray:
    """Axis frame ``T_femur_axis`` of a functional axis (femur mesh frame, mm).

    Parameters
    ----------
    direction, point : (3,) float
        The axis line, femur mesh frame (mm).
    T_femur_acs : (4, 4) float
        Femur ACS in its mesh frame: x is signed towards its +z, the origin is where the axis
        crosses its sagittal plane, the roll is fixed by its y.

    Returns
    -------
    (4, 4) float
        ``T_femur_axis`` of :func:`kneepipe.models.axis.axis_frame_from_points` (x along the axis,
        lateral), femur mesh frame, mm.
    """
    z, y, o = T_femur_acs[:3, 2], T_femur_acs[:3, 1], T_femur_acs[:3, 3]
    d = unit(direction, "functional axis direction")
    d = -d if d @ z < 0 else d
    centre = axis_point_in_plane(point, d, o, z)
    return axis_frame_from_points(centre - d, centre + d, y)


def helical_axis_between(
    T_femur_bone_a: FloatArray, T_femur_bone_b: FloatArray, what: str
) -> tuple[FloatArray, ...]:
    """Finite helical axis of a bone moving from pose ``T_femur_bone_a`` to ``T_femur_bone_b``.

    Parameters
    ----------
    T_femur_bone_a, T_femur_bone_b : (4, 4) float
        The bone's mesh frame -> femur mesh frame (mm) at the two poses.
    what : str
        The bone, for the error message (``"the tibia"``).

    Returns
    -------
    direction (3,), point (3,) : float
        The axis line, femur mesh frame (mm).
    angle_deg, slide_mm : float
        Rotation about ``direction`` and translation along it.

    Raises
    ------
    ModelError
        If the rotation is under :data:`MIN_HELICAL_ANGLE_DEG` (no usable axis).
    """
    D = T_femur_bone_b @ invert_transform(T_femur_bone_a)
    fh = finite_helical_axes(D[None, :3, :3], D[None, :3, 3])
    angle = float(np.degrees(fh.angle[0]))
    if angle < MIN_HELICAL_ANGLE_DEG:
        raise ModelError(
            f"{what} rotates only {angle:.2f} deg between the calibration poses: no usable "
            f"helical axis (needs >= {MIN_HELICAL_ANGLE_DEG:g} deg)"
        )
    return fh.direction[0], fh.point[0], angle, float(fh.slide[0])


def _tf_calibration_axis(data: CalibrationData) -> FloatArray:
    d, p, _, _ = helical_axis_between(
        data.T_femur_tibia[data.i_ext], data.T_femur_tibia[data.i_flex], "the tibia"
    )
    return functional_axis_frame(d, p, data.T_femur_acs)


def _tf_hinge_on(A: FloatArray, data: CalibrationData) -> AxisJoint:
    i = data.i_ext
    return AxisJoint.hinge(A, data.T_femur_tibia[i], data.tf_flexion_deg[i])


class TFHelicalHinge(_AxisTF):
    """TF hinge on the tibia's finite helical axis between the calibration poses (``fha``)."""

    name = "fha"

    @classmethod
    def calibrate(cls, data: CalibrationData, **options: Any) -> TFHelicalHinge:
        """Build from the measured tibia at the two calibration poses (anchored on the first)."""
        return cls(_tf_hinge_on(_tf_calibration_axis(data), data), data.T_femur_acs,
                   data.T_tibia_acs)


class TFSlidingHelicalHinge(_AxisTF):
    """The sliding functional knee (``fhas``): ``fha`` plus the helical slide along its axis."""

    name = "fhas"

    @classmethod
    def calibrate(cls, data: CalibrationData, **options: Any) -> TFSlidingHelicalHinge:
        """Build from the two calibration poses; both are reproduced exactly."""
        A = _tf_calibration_axis(data)
        i0, i1 = data.i_ext, data.i_flex
        joint = AxisJoint.moving_axis(
            A, A, data.T_femur_tibia[i0], data.T_femur_tibia[i1],
            data.tf_flexion_deg[i0], data.tf_flexion_deg[i1], offset="interpolate",
        )
        return cls(joint, data.T_femur_acs, data.T_tibia_acs)


class _TFMeanHelicalHingeFit(_AxisTF):
    name = "mfha"

    @classmethod
    def calibrate(cls, data: CalibrationData, **options: Any) -> _TFMeanHelicalHingeFit:
        T = data.T_femur_tibia
        try:
            mean = mean_finite_helical_axis(
                T[:, :3, :3], T[:, :3, 3], pairs="all", min_angle_deg=MIN_HELICAL_ANGLE_DEG
            )
        except ValueError as exc:
            raise ModelError(f"TF mean helical axis 'mfha': {exc}") from None
        A = functional_axis_frame(mean.direction, mean.point, data.T_femur_acs)
        return cls(_tf_hinge_on(A, data), data.T_femur_acs, data.T_tibia_acs)


class _TFSaraHingeFit(_AxisTF):
    name = "sara"

    @classmethod
    def calibrate(cls, data: CalibrationData, **options: Any) -> _TFSaraHingeFit:
        T = data.T_femur_tibia
        k = T.shape[0]
        sara = sara_axis(np.broadcast_to(np.eye(3), (k, 3, 3)), np.zeros((k, 3)),
                         T[:, :3, :3], T[:, :3, 3])
        A = functional_axis_frame(sara.direction, sara.point, data.T_femur_acs)
        return cls(_tf_hinge_on(A, data), data.T_femur_acs, data.T_tibia_acs)


class TFMeanHelicalHinge(LeaveOneOutTF):
    """TF hinge on the mean finite helical axis of all poses (``mfha``; leave-one-pose-out)."""

    name = "mfha"
    fit = _TFMeanHelicalHingeFit


class TFSaraHinge(LeaveOneOutTF):
    """TF hinge on the SARA axis of all poses (``sara``; leave-one-pose-out)."""

    name = "sara"
    fit = _TFSaraHingeFit


def _pf_calibration_axis(data: CalibrationData) -> FloatArray:
    d, p, _, _ = helical_axis_between(
        data.T_femur_patella[data.i_ext], data.T_femur_patella[data.i_flex], "the patella"
    )
    return functional_axis_frame(d, p, data.T_femur_acs)


class PFHelicalHinge(PFHinge):
    """PF hinge on the patella's finite helical axis between the calibration poses (``fha``)."""

    name = "fha"

    @classmethod
    def calibrate(cls, data: CalibrationData, **options: Any) -> PFHelicalHinge:
        """Build from the measured patella at the calibration poses and the tendon landmarks."""
        return cls.calibrate_on_axis(data, _pf_calibration_axis(data))


class PFSlidingHelicalHinge(PFMovingAxis):
    """PF functional hinge with slide and tendon length between the calibration poses (``fhas``)."""

    name = "fhas"

    @classmethod
    def calibrate(cls, data: CalibrationData, **options: Any) -> PFSlidingHelicalHinge:
        """Build from both calibration poses (reproduced exactly with the measured tibia).

        Raises
        ------
        ModelError
            If the flexion-pose patella lies on the other tendon branch (as for ``ma``).
        """
        A = _pf_calibration_axis(data)
        return cls.calibrate_on_axes(data, A, A, "interpolate", "PF sliding helical hinge")
