"""Patellofemoral (PF) models closed by a rigid patellar tendon: hinge and moving axis (ma).

Both place the patella as ``T_femur_patella = A(s) @ Rx(phi) @ C(s)`` (:mod:`kneepipe.models.axis`;
femur mesh frame, mm). The one PF degree of freedom ``phi`` is fixed by the rigid patellar tendon
(AnyBody's ``AnyKinPLine`` + length driver; research/joint-models.md §2.1): the patella's
``tendon_origin`` landmark ``p`` must stay at distance ``L`` from the tibia's ``tuberosity``
landmark ``q`` after the TF model has placed the tibia.

Closed form (research §2.2). In the axis frame, ``r = C(s) p`` moves on a circle about x:
``Rx(phi) r``. With ``qa = inv(A(s)) q``,
``|Rx(phi) r - qa|^2 = L^2`` becomes ``M cos(phi) + N sin(phi) + K = 0`` with
``M = -2 (r_y qa_y + r_z qa_z)``, ``N = -2 (r_y qa_z - r_z qa_y)``,
``K = (r_x - qa_x)^2 + r_y^2 + r_z^2 + qa_y^2 + qa_z^2 - L^2``; roots ``atan2(N, M) +/- beta``.

Root choice: the branch sign (+ or -) is fixed at calibration as the one that gives ``phi = 0`` at
the EOS_0 pose (the measured patella), and kept for every flexion. ``atan2(N, M)`` and ``beta``
are both continuous in the flexion while a root exists, so the prediction is continuous with the
calibration pose; the other branch is the patella flipped to the far side of the plane through the
axis and the tuberosity, never used. For the moving axis the EOS_90 pose must lie on the same
branch (else calibration fails with a clear error). Where ``|K| > hypot(M, N)`` the circle misses
the tendon sphere and :class:`~kneepipe.models.base.NoTendonRootError` names the flexions.

Tendon length (documented choice):
- hinge: ``L`` = the length measured at EOS_0 (measured tibia and patella poses), constant.
- ma with ``moving_axis_offset='interpolate'``: ``L(s) = (1 - s) L_0 + s L_90``, the lengths
  measured at EOS_0 and EOS_90, on the same schedule ``s`` as the axis (so constant outside the
  calibration range). This is what makes both calibration poses reproducible: a rigid tendon of
  one length cannot pass through two measured poses whose tendon lengths differ (registration
  noise, or tendon strain). The variation is what the data say, typically a few tenths of a mm.
- ma with 'fixed': ``L = L_0`` constant (EOS_90 is a prediction in that variant).

Axes (fits.json, femur mesh frame): hinge = 'hinge' (centres of the medial and lateral trochlear
cylinder fits); ma = 'efc' at the extension pose -> 'ffc' at the flexion pose. Each axis frame has
x from the medial to the lateral centre and its roll fixed by the femur ACS y axis.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from .axis import AxisJoint, axis_frame_from_points, solve_sinusoid, wrap_near
from .base import CalibrationData, FloatArray, ModelError, NoTendonRootError, PFModel


def tendon_length_from_poses(
    T_femur_patella: ArrayLike,
    T_femur_tibia: ArrayLike,
    tendon_origin_patella: ArrayLike,
    tuberosity_tibia: ArrayLike,
) -> FloatArray:
    """Patellar tendon length: |patella origin - tibial insertion| in the femur frame.

    Parameters
    ----------
    T_femur_patella, T_femur_tibia : (n, 4, 4) float
        Patella and tibia mesh frames -> femur mesh frame, mm.
    tendon_origin_patella : (3,) float
        Tendon origin, patella mesh frame, mm.
    tuberosity_tibia : (3,) float
        Tendon insertion, tibia mesh frame, mm.

    Returns
    -------
    (n,) float
        Length per pose (mm).
    """
    T_femur_patella = np.asarray(T_femur_patella, dtype=float).reshape(-1, 4, 4)
    T_femur_tibia = np.asarray(T_femur_tibia, dtype=float).reshape(-1, 4, 4)
    p = (
        T_femur_patella[:, :3, :3] @ np.asarray(tendon_origin_patella, dtype=float)
        + T_femur_patella[:, :3, 3]
    )
    q = (
        T_femur_tibia[:, :3, :3] @ np.asarray(tuberosity_tibia, dtype=float)
        + T_femur_tibia[:, :3, 3]
    )
    return np.linalg.norm(p - q, axis=-1)


class _TendonPF(PFModel):
    """PF joint on an :class:`AxisJoint` closed by a rigid (or scheduled-length) tendon.

    Parameters
    ----------
    joint : AxisJoint
        Patella in the femur mesh frame (axis frames, offsets, schedule).
    tendon_origin_patella : (3,) float
        Patella mesh frame, mm.
    tuberosity_tibia : (3,) float
        Tibia mesh frame, mm.
    length0_mm, length1_mm : float
        Tendon length at ``s = 0`` and ``s = 1`` (equal for a rigid tendon).
    branch : {1, -1}
        Root branch ``phi = atan2(N, M) + branch * beta`` (fixed at calibration).
    """

    def __init__(
        self,
        joint: AxisJoint,
        tendon_origin_patella: ArrayLike,
        tuberosity_tibia: ArrayLike,
        length0_mm: float,
        length1_mm: float,
        branch: int,
    ) -> None:
        if branch not in (1, -1):
            raise ValueError(f"branch must be +1 or -1, got {branch!r}")
        self.joint = joint
        self.p_patella = np.asarray(tendon_origin_patella, dtype=float).reshape(3)
        self.q_tibia = np.asarray(tuberosity_tibia, dtype=float).reshape(3)
        self.length0_mm = float(length0_mm)
        self.length1_mm = float(length1_mm)
        self.branch = int(branch)

    # ---- geometry ------------------------------------------------------------------------
    def tendon_length_mm(self, tf_flexion_deg: ArrayLike) -> FloatArray:
        """Imposed tendon length (n,) mm at driving TF flexions (deg)."""
        s = self.joint.schedule(tf_flexion_deg)
        return (1.0 - s) * self.length0_mm + s * self.length1_mm

    def _frames_and_length(
        self, tf_flexion_deg: FloatArray
    ) -> tuple[FloatArray, FloatArray, FloatArray]:
        """``A`` (n, 4, 4), ``C`` (n, 4, 4) and the tendon length ``L`` (n,) mm at TF flexions."""
        s = self.joint.schedule(tf_flexion_deg)
        A, C = self.joint.frames(s)
        L = (1.0 - s) * self.length0_mm + s * self.length1_mm
        return A, C, L

    def _sinusoid(
        self, tf_flexion_deg: FloatArray, T_femur_tibia: FloatArray
    ) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray, np.ndarray]:
        A, C, L = self._frames_and_length(tf_flexion_deg)
        r = C[:, :3, :3] @ self.p_patella + C[:, :3, 3]  # origin at phi = 0, axis frame
        q = T_femur_tibia[:, :3, :3] @ self.q_tibia + T_femur_tibia[:, :3, 3]  # femur frame
        qa = np.einsum("nji,nj->ni", A[:, :3, :3], q - A[:, :3, 3])  # axis frame
        M = -2.0 * (r[:, 1] * qa[:, 1] + r[:, 2] * qa[:, 2])
        N = -2.0 * (r[:, 1] * qa[:, 2] - r[:, 2] * qa[:, 1])
        K = (
            (r[:, 0] - qa[:, 0]) ** 2
            + r[:, 1] ** 2 + r[:, 2] ** 2 + qa[:, 1] ** 2 + qa[:, 2] ** 2
            - L**2
        )
        alpha, beta, valid = solve_sinusoid(M, N, K)
        return A, C, alpha, beta, valid

    def pose(
        self, tf_flexion_deg: ArrayLike, T_femur_tibia: ArrayLike, *, on_no_root: str = "raise"
    ) -> FloatArray:
        """Patella poses ``T_femur_patella`` (n, 4, 4) (see :meth:`PFModel.pose`).

        ``on_no_root='nan'`` returns NaN poses where the tendon cannot be closed instead of
        raising (used for figure curves).
        """
        th = np.atleast_1d(np.asarray(tf_flexion_deg, dtype=float))
        T_femur_tibia = np.asarray(T_femur_tibia, dtype=float).reshape(-1, 4, 4)
        if T_femur_tibia.shape[0] != th.shape[0]:
            raise ValueError(
                f"T_femur_tibia must have shape ({th.shape[0]}, 4, 4), got {T_femur_tibia.shape}"
            )
        if on_no_root not in ("raise", "nan"):
            raise ValueError(f"on_no_root must be 'raise' or 'nan', got {on_no_root!r}")
        A, C, alpha, beta, valid = self._sinusoid(th, T_femur_tibia)
        if not np.all(valid) and on_no_root == "raise":
            raise NoTendonRootError(self.name, th[~valid])
        phi = wrap_near(alpha + self.branch * beta, 0.0)
        out = AxisJoint.compose(A, phi, C)
        out[~valid] = np.nan
        return out

    # ---- calibration helpers ---------------------------------------------------------------
    @staticmethod
    def _branch_at(
        model: _TendonPF, th: float, T_femur_tibia: FloatArray, phi_expected: float, where: str
    ) -> int:
        _A, _C, alpha, beta, valid = model._sinusoid(np.array([th]), T_femur_tibia[None])
        if not valid[0]:  # cannot happen for a measured pose (it IS a root); numerical guard
            raise NoTendonRootError(model.name, [th], detail=f" at the calibration pose {where}")
        err_plus = abs(wrap_near(alpha[0] + beta[0] - phi_expected, 0.0))
        err_minus = abs(wrap_near(alpha[0] - beta[0] - phi_expected, 0.0))
        return 1 if err_plus <= err_minus else -1

    @staticmethod
    def _root_separation_deg(
        model: _TendonPF, th: FloatArray, T_femur_tibia: FloatArray
    ) -> FloatArray:
        """Angle (deg) between the two tendon roots ``alpha +- beta`` at each flexion."""
        _A, _C, _alpha, beta, _valid = model._sinusoid(np.asarray(th, float), T_femur_tibia)
        two_b = np.mod(2.0 * np.degrees(beta), 360.0)
        return np.minimum(two_b, 360.0 - two_b)

    def params(self) -> dict[str, Any]:
        return {
            "joint": self.joint.to_dict(),
            "tendon_origin_patella_mm": self.p_patella.tolist(),
            "tuberosity_tibia_mm": self.q_tibia.tolist(),
            "tendon_length0_mm": self.length0_mm,
            "tendon_length1_mm": self.length1_mm,
            "branch": self.branch,
        }

    @classmethod
    def from_params(cls, params: dict[str, Any]) -> _TendonPF:
        return cls(
            AxisJoint.from_dict(params["joint"]),
            params["tendon_origin_patella_mm"],
            params["tuberosity_tibia_mm"],
            params["tendon_length0_mm"],
            params["tendon_length1_mm"],
            int(params["branch"]),
        )


def _tendon_points(data: CalibrationData) -> tuple[FloatArray, FloatArray]:
    return data.landmark("patella", "tendon_origin"), data.landmark("tibia", "tuberosity")


class PFHinge(_TendonPF):
    """PF hinge on the trochlear 'hinge' axis; rigid tendon of the EOS_0 length."""

    name = "hinge"

    @classmethod
    def calibrate(cls, data: CalibrationData, **options: Any) -> PFHinge:
        """Build from fits axis 'hinge', the tendon landmarks and the measured EOS_0 poses."""
        A = axis_frame_from_points(
            *data.axis("hinge", "the PF hinge"), data.T_femur_acs[:3, 1]
        )
        return cls.calibrate_on_axis(data, A)

    @classmethod
    def calibrate_on_axis(cls, data: CalibrationData, A: FloatArray) -> PFHinge:
        """The hinge on axis frame ``A`` (4, 4) (femur mesh frame, mm) anchored on the measured
        extension pose, rigid tendon of its length (see :meth:`calibrate`)."""
        i = data.i_ext
        p, q = _tendon_points(data)
        joint = AxisJoint.hinge(A, data.T_femur_patella[i], data.tf_flexion_deg[i])
        L0 = float(
            tendon_length_from_poses(data.T_femur_patella[i], data.T_femur_tibia[i], p, q)[0]
        )
        model = cls(joint, p, q, L0, L0, 1)
        model.branch = cls._branch_at(
            model, data.tf_flexion_deg[i], data.T_femur_tibia[i], 0.0, data.extension_pose
        )
        return model


class PFMovingAxis(_TendonPF):
    """PF moving axis 'efc' -> 'ffc', linear in TF flexion from EOS_0 to EOS_90, fixed outside."""

    name = "ma"

    @classmethod
    def calibrate(
        cls, data: CalibrationData, *, moving_axis_offset: str = "interpolate", **options: Any
    ) -> PFMovingAxis:
        """Build from fits axes 'efc', 'ffc', the tendon landmarks and both calibration poses.

        Raises
        ------
        MissingCalibrationData
            If an axis or landmark is absent.
        ModelError
            If the EOS_90 patella lies on the other tendon branch than EOS_0 (it would be flipped).
        """
        up = data.T_femur_acs[:3, 1]
        A0 = axis_frame_from_points(*data.axis("efc", "the PF moving axis 'ma'"), up)
        A1 = axis_frame_from_points(*data.axis("ffc", "the PF moving axis 'ma'"), up)
        return cls.calibrate_on_axes(data, A0, A1, moving_axis_offset, "PF moving axis")

    @classmethod
    def calibrate_on_axes(
        cls,
        data: CalibrationData,
        A0: FloatArray,
        A1: FloatArray,
        moving_axis_offset: str,
        label: str,
    ) -> PFMovingAxis:
        """The moving axis ``A0`` -> ``A1`` (axis frames (4, 4), femur mesh frame, mm) calibrated
        on the two calibration poses (see :meth:`calibrate`); ``label`` names it in errors."""
        i0, i1 = data.i_ext, data.i_flex
        p, q = _tendon_points(data)
        joint = AxisJoint.moving_axis(
            A0, A1, data.T_femur_patella[i0], data.T_femur_patella[i1],
            data.tf_flexion_deg[i0], data.tf_flexion_deg[i1], offset=moving_axis_offset,
        )
        L = tendon_length_from_poses(
            data.T_femur_patella[[i0, i1]], data.T_femur_tibia[[i0, i1]], p, q
        )
        L1 = float(L[1]) if moving_axis_offset == "interpolate" else float(L[0])
        model = cls(joint, p, q, float(L[0]), L1, 1)
        b0 = cls._branch_at(
            model, data.tf_flexion_deg[i0], data.T_femur_tibia[i0], 0.0, data.extension_pose
        )
        model.branch = b0
        if moving_axis_offset == "interpolate":
            b1 = cls._branch_at(
                model, data.tf_flexion_deg[i1], data.T_femur_tibia[i1], joint.phi1_rad,
                data.flexion_pose,
            )
            if b1 != b0:
                sep = cls._root_separation_deg(
                    model, data.tf_flexion_deg[[i0, i1]], data.T_femur_tibia[[i0, i1]]
                )
                raise ModelError(
                    f"{label}: the {data.flexion_pose} patella lies on the other "
                    f"rigid-tendon branch than {data.extension_pose} (flipped about the plane of "
                    f"the PF axis and the tuberosity). The two tendon roots are {sep[0]:.0f} deg "
                    f"apart at {data.extension_pose} and {sep[1]:.0f} deg at "
                    f"{data.flexion_pose}: a small angle means the tendon is nearly tangent to "
                    "the patella's circle there and the branch is ill-defined (the model cannot "
                    "pass through both poses; seen on synthetic subjects even with the true "
                    "poses and axes); otherwise check the registered patella poses and the "
                    "tendon landmarks",
                    data.subject,
                )
        return model

