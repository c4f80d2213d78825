"""The Yamaguchi-Zajac / Delp coupled-translation TF knee (``delp``; issue 21, companion paper 001).

OpenSim's gait2392 ``knee_r`` (research/joint-models.md 4.1) is a planar knee: a CustomJoint whose
one coordinate ``q`` (``knee_angle_r``, rad, NEGATIVE in flexion) rotates the tibia about the femur
frame's z axis (lateral for a right knee) while the tibia origin translates in the femur's
sagittal plane along two SimmSpline curves ``tx(q)``, ``ty(q)`` (metres, femur frame: x anterior,
y superior; the femur frame origin is the hip centre)::

    T_femurframe_tibiaframe(q) = Trans(tx(q), ty(q), 0) @ Rz(q)

kneepipe's ``delp`` transplants that motion onto the subject:

- femur frame ``F`` (femur mesh frame, mm): the femur ACS axes (x anterior, y towards the hip,
  z lateral; left knees are mirrored at import) with the origin moved to the hip centre landmark
  (the femur ACS origin is the epicondyle midpoint, on the ACS y axis below the hip).
- scaling (stated, one factor): ``s = L_subject / L_generic`` with ``L_subject`` the subject's
  hip centre to epicondyle midpoint distance (mm) and ``L_generic = |(tx, ty)(0)|`` the generic
  model's hip centre to tibia origin distance at full extension (395.8 mm in gait2392). Both
  translation curves are multiplied by ``s`` (OpenSim scales per axis from markers; with one
  femoral length only, one factor).
- the tibia is anchored on its measured extension pose ``T_0`` at TF flexion ``theta_0`` (deg):
  ``T_femur_tibia(theta) = F @ G(theta) @ inv(G(theta_0)) @ inv(F) @ T_0`` with
  ``G(theta) = Trans(s tx(q), s ty(q), 0) @ Rz(q)``, ``q = -radians(theta)``. EOS_0 is reproduced
  exactly, and the JCS flexion equals the driving flexion exactly (a rotation about the femoral
  ML axis by ``theta - theta_0``; adduction and internal rotation keep their EOS_0 values).

The ``±k SD`` variant (``coupling_sd=k``, study.yaml ``models.coupling_sd``; the 001 paper's
sensitivity study varied the contact knee's coupled translations within the spread of Nisell's
contact data): OpenSim's curves carry no SD, so the SD of each translation curve ``c`` (tx, ty)
at knee angle ``q`` is taken as a stated fraction of its excursion from full extension,
``SD_c(q) = f |c(q) - c(0)|`` with ``f`` = :data:`COUPLING_SD_FRACTION` = 0.26, sized so that
with gait2392's curves the +/-2 SD variants move the generic tibia origin by 7.9 mm RMS over
0-120 deg, the difference 001 reports for its +/-2 SD variants. The variant is
``c_k(q) = c(q) + k f (c(q) - c(0))`` (the excursion scaled by ``1 + k f``; the sign of ``k``
follows the excursion's), then scaled and anchored on EOS_0 like the curves themselves:
EOS_0 and the driving flexion stay exact, ``k = 0`` is the model as given.

The spline knots come from the user's OpenSim model file at calibration (the calibrate stage
reads ``models.opensim_knee`` with :func:`kneepipe.io.opensim_knee.read_knee_translation_splines`);
nothing of the model is stored in kneepipe, only in the study's models.json. OpenSim evaluates a
SimmSpline as the Forsythe-Malcolm-Moler cubic (end conditions from third divided differences),
extrapolated linearly with the end slopes; :class:`FmmSpline` does the same.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from ..geometry.transforms import check_transform, invert_transform
from .base import CalibrationData, FloatArray, MissingCalibrationData, ModelError, TFModel


def fmm_spline_coefficients(x: ArrayLike, y: ArrayLike) -> tuple[FloatArray, ...]:
    """Cubic spline coefficients, Forsythe, Malcolm & Moler (1977) ``spline`` end conditions.

    Parameters
    ----------
    x : (n,) float
        Strictly increasing knots (n >= 2).
    y : (n,) float
        Values at the knots.

    Returns
    -------
    b, c, d : (n,) float
        ``S(t) = y_i + b_i u + c_i u^2 + d_i u^3`` with ``u = t - x_i`` on ``[x_i, x_{i+1}]``.
        Two knots give the straight line; with three the end corrections are zero (as in FMM).

    Notes
    -----
    The third derivative at each end equals that of the cubic through the four end knots (third
    divided differences); the tridiagonal system for the second derivatives is solved by
    elimination. This is the spline OpenSim's SimmSpline evaluates.
    """
    x = np.asarray(x, dtype=float)
    y = np.asarray(y, dtype=float)
    n = x.shape[0]
    if x.ndim != 1 or y.shape != x.shape or n < 2 or np.any(np.diff(x) <= 0):
        raise ValueError("spline knots must be strictly increasing, n >= 2, with one value each")
    if n == 2:
        slope = (y[1] - y[0]) / (x[1] - x[0])
        return np.full(2, slope), np.zeros(2), np.zeros(2)
    h = np.diff(x)
    secant = np.diff(y) / h
    diag = np.empty(n)
    rhs = np.empty(n)
    off = h.copy()  # super/sub-diagonal: h_i between unknowns i and i + 1
    diag[1:-1] = 2.0 * (h[:-1] + h[1:])
    rhs[1:-1] = secant[1:] - secant[:-1]
    diag[0], diag[-1] = -h[0], -h[-1]
    rhs[0] = rhs[-1] = 0.0
    if n > 3:
        third_0 = rhs[2] / (x[3] - x[1]) - rhs[1] / (x[2] - x[0])
        third_n = rhs[-2] / (x[-1] - x[-3]) - rhs[-3] / (x[-2] - x[-4])
        rhs[0] = third_0 * h[0] ** 2 / (x[3] - x[0])
        rhs[-1] = -third_n * h[-1] ** 2 / (x[-1] - x[-4])
    for i in range(1, n):  # forward elimination
        t = off[i - 1] / diag[i - 1]
        diag[i] -= t * off[i - 1]
        rhs[i] -= t * rhs[i - 1]
    sigma = np.empty(n)  # back substitution
    sigma[-1] = rhs[-1] / diag[-1]
    for i in range(n - 2, -1, -1):
        sigma[i] = (rhs[i] - off[i] * sigma[i + 1]) / diag[i]
    b = np.empty(n)
    c = 3.0 * sigma
    d = np.empty(n)
    b[:-1] = secant - h * (sigma[1:] + 2.0 * sigma[:-1])
    d[:-1] = (sigma[1:] - sigma[:-1]) / h
    b[-1] = secant[-1] + h[-1] * (sigma[-2] + 2.0 * sigma[-1])
    d[-1] = d[-2]
    return b, c, d


@dataclass(frozen=True)
class FmmSpline:
    """OpenSim SimmSpline: FMM cubic through the knots, linear with the end slope outside.

    Attributes
    ----------
    x, y : (n,) float
        Knots and values (any units; gait2392: rad and m).
    """

    x: FloatArray
    y: FloatArray

    def __post_init__(self) -> None:
        object.__setattr__(self, "x", np.asarray(self.x, dtype=float))
        object.__setattr__(self, "y", np.asarray(self.y, dtype=float))
        object.__setattr__(self, "_coef", fmm_spline_coefficients(self.x, self.y))

    def __call__(self, t: ArrayLike) -> FloatArray:
        """Values (m,) at ``t`` (m,)."""
        t = np.atleast_1d(np.asarray(t, dtype=float))
        b, c, d = self._coef  # type: ignore[attr-defined]
        i = np.clip(np.searchsorted(self.x, t, side="right") - 1, 0, len(self.x) - 2)
        u = t - self.x[i]
        inside = self.y[i] + u * (b[i] + u * (c[i] + u * d[i]))
        below = self.y[0] + (t - self.x[0]) * b[0]
        above = self.y[-1] + (t - self.x[-1]) * b[-1]
        return np.where(t < self.x[0], below, np.where(t > self.x[-1], above, inside))


#: SD of a coupling curve as a fraction of its excursion from full extension (module docstring).
COUPLING_SD_FRACTION = 0.26


def sd_variant(
    c: ArrayLike, c0: float, k: float, fraction: float = COUPLING_SD_FRACTION
) -> FloatArray:
    """The ``+/-k SD`` variant of a coupling curve (module docstring): ``c + k f (c - c0)``.

    Parameters
    ----------
    c : (n,) float
        The curve's values (any unit).
    c0 : float
        Its value at full extension (same unit).
    k : float
        Multiple of the SD (0: the curve itself).
    fraction : float
        ``f``, the SD as a fraction of the excursion ``|c - c0|``.

    Returns
    -------
    (n,) float
        The variant, same unit; equal to ``c0`` where ``c`` is.
    """
    g = k * fraction
    c = np.asarray(c, dtype=float)
    return c + g * (c - c0)


def _rz(q: FloatArray) -> FloatArray:
    c, s = np.cos(q), np.sin(q)
    R = np.zeros((q.shape[0], 3, 3))
    R[:, 0, 0], R[:, 0, 1], R[:, 1, 0], R[:, 1, 1], R[:, 2, 2] = c, -s, s, c, 1.0
    return R


class TFCoupledTranslation(TFModel):
    """The Yamaguchi-Zajac / Delp knee on the subject (``delp``; see the module docstring).

    Parameters
    ----------
    tx, ty : FmmSpline
        Generic tibia-origin translation curves of the knee angle (rad, negative in flexion), m.
    scale : float
        Subject / generic femoral length.
    T_femur_frame : (4, 4) float
        The generic femur frame in the femur mesh frame (femur ACS axes, hip centre origin; mm).
    T_femur_tibia_ref : (4, 4) float
        The measured tibia at the reference (extension) pose, femur mesh frame, mm.
    theta_ref_deg : float
        Its measured TF flexion (deg).
    coupling_sd : float
        ``k`` of the ``±k SD`` variant of the translation curves (0: as given).
    sd_fraction : float
        SD as a fraction of a curve's excursion from full extension.
    """

    name = "delp"

    def __init__(
        self,
        tx: FmmSpline,
        ty: FmmSpline,
        scale: float,
        T_femur_frame: ArrayLike,
        T_femur_tibia_ref: ArrayLike,
        theta_ref_deg: float,
        coupling_sd: float = 0.0,
        sd_fraction: float = COUPLING_SD_FRACTION,
    ) -> None:
        self.tx, self.ty = tx, ty
        self.coupling_sd = float(coupling_sd)
        self.sd_fraction = float(sd_fraction)
        if not np.isfinite(self.coupling_sd):
            raise ValueError(f"coupling_sd must be finite, got {coupling_sd!r}")
        self.scale = float(scale)
        self.F = check_transform(T_femur_frame, "T_femur_frame")
        self.T_femur_tibia_ref = check_transform(T_femur_tibia_ref, "T_femur_tibia_ref")
        self.theta_ref_deg = float(theta_ref_deg)
        G0_inv = invert_transform(self.generic_pose(np.array([self.theta_ref_deg]))[0])
        self._post = G0_inv @ invert_transform(self.F) @ self.T_femur_tibia_ref

    def generic_pose(self, tf_flexion_deg: ArrayLike) -> FloatArray:
        """``G(theta)`` (n, 4, 4): the scaled generic tibia frame in the femur frame (mm)."""
        q = -np.deg2rad(np.atleast_1d(np.asarray(tf_flexion_deg, dtype=float)))
        G = np.zeros((q.shape[0], 4, 4))
        G[:, :3, :3] = _rz(q)
        for row, curve in ((0, self.tx), (1, self.ty)):
            c = sd_variant(curve(q), curve(0.0), self.coupling_sd, self.sd_fraction)
            G[:, row, 3] = 1e3 * self.scale * c
        G[:, 3, 3] = 1.0
        return G

    def pose(self, tf_flexion_deg: ArrayLike) -> FloatArray:
        return self.F @ self.generic_pose(tf_flexion_deg) @ self._post

    @classmethod
    def calibrate(
        cls,
        data: CalibrationData,
        *,
        knee_splines: dict[str, Any] | None = None,
        coupling_sd: float = 0.0,
        **options: Any,
    ) -> TFCoupledTranslation:
        """Build from the femur landmarks, the extension pose and the generic splines.

        Parameters
        ----------
        data : CalibrationData
        knee_splines : dict, keyword-only
            ``{"tx": (x, y), "ty": (x, y)}``: knots (rad) and values (m) of the generic model's
            knee translation curves (the calibrate stage reads them from ``models.opensim_knee``).
        coupling_sd : float, keyword-only
            ``k`` of the ``±k SD`` variant of the curves (module docstring; 0: as given).

        Raises
        ------
        MissingCalibrationData
            No splines given, or a femur landmark absent.
        """
        if knee_splines is None:
            raise MissingCalibrationData(
                "TF model 'delp' needs the knee translation curves of an OpenSim model: set "
                "models.opensim_knee to e.g. gait2392_thelen2003muscle.osim",
                data.subject,
            )
        tx, ty = FmmSpline(*knee_splines["tx"]), FmmSpline(*knee_splines["ty"])
        hip = data.landmark("femur", "hip_centre")
        mid = 0.5 * (data.landmark("femur", "medial_epicondyle")
                     + data.landmark("femur", "lateral_epicondyle"))
        L_generic = 1e3 * float(np.hypot(tx(0.0)[0], ty(0.0)[0]))
        if L_generic < 1.0:
            raise ModelError("TF model 'delp': the generic knee translation at 0 deg is ~0")
        F = data.T_femur_acs.copy()
        F[:3, 3] = hip
        i = data.i_ext
        return cls(tx, ty, float(np.linalg.norm(hip - mid)) / L_generic, F,
                   data.T_femur_tibia[i], data.tf_flexion_deg[i], coupling_sd)

    def params(self) -> dict[str, Any]:
        return {
            "tx_knots_rad": self.tx.x.tolist(),
            "tx_m": self.tx.y.tolist(),
            "ty_knots_rad": self.ty.x.tolist(),
            "ty_m": self.ty.y.tolist(),
            "scale": self.scale,
            "T_femur_frame": self.F.tolist(),
            "T_femur_tibia_ref": self.T_femur_tibia_ref.tolist(),
            "theta_ref_deg": self.theta_ref_deg,
            "coupling_sd": self.coupling_sd,
            "sd_fraction": self.sd_fraction,
        }

    @classmethod
    def from_params(cls, params: dict[str, Any]) -> TFCoupledTranslation:
        return cls(
            FmmSpline(params["tx_knots_rad"], params["tx_m"]),
            FmmSpline(params["ty_knots_rad"], params["ty_m"]),
            params["scale"], params["T_femur_frame"], params["T_femur_tibia_ref"],
            params["theta_ref_deg"], params.get("coupling_sd", 0.0),
            params.get("sd_fraction", COUPLING_SD_FRACTION),
        )
