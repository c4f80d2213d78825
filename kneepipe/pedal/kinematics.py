"""Crank and pedal kinematics of one steady cycle, and the closed-chain leg angles they imply.

Angles (deg):

- crank angle ``theta``: 0 with the right crank arm vertical up (the paper's Fig. 3), positive in
  the pedaling direction (``crank_angle`` of :mod:`kneepipe.pedal.model`); the left crank is at
  ``theta + 180``.
- seat-frame crank angle ``theta_s = theta - theta_tdc``: 0 with the crank arm pointing at the
  hip (the recumbent "top dead centre"), so upright-pedaling patterns carry over.
- pedal angle ``phi``: the foot's heel-to-toe line (calcn x axis, projected on the sagittal
  plane) measured from the hip-to-crank direction turned +90 deg (the recumbent equivalent of
  "horizontal forward"), positive with the toes turned towards the crank (the upright
  "toe down").

No recumbent pedal-angle data ship with kneepipe (the paper tracked measured ones, its ref.
[36]). :class:`PedalProfile` is a one-harmonic curve ``phi = mean + amplitude cos(theta_s -
phase)``; the defaults give the 37 deg range of the paper's data (Table 1's normaliser) with the
toes most towards the crank at ``theta_s = 330 deg`` (late upstroke) and the heel lowest half a
cycle later, the usual shape of upright ankling; documented as an assumption in docs/pedal.md.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import pandas as pd
from numpy.typing import ArrayLike
from scipy.optimize import least_squares

from .model import CRANK, CRANK_COORDINATE, SIDES, SeatGeometry


@dataclass(frozen=True)
class PedalProfile:
    """The prescribed pedal angle over the crank cycle (see the module docstring).

    Attributes
    ----------
    mean_deg, amplitude_deg, phase_deg : float
        ``phi(theta_s) = mean + amplitude * cos(theta_s - phase)`` (deg).
    """

    mean_deg: float = 40.0
    amplitude_deg: float = 18.5
    phase_deg: float = 330.0

    def angle_deg(self, theta_s_deg: ArrayLike) -> np.ndarray:
        """(n,) pedal angle (deg) at seat-frame crank angles (deg)."""
        th = np.radians(np.asarray(theta_s_deg, dtype=float) - self.phase_deg)
        return self.mean_deg + self.amplitude_deg * np.cos(th)


def tdc_deg(seat: SeatGeometry) -> float:
    """Crank angle (deg, [0, 360)) at which the right crank arm points at the hip.

    Parameters
    ----------
    seat : SeatGeometry
        The seat and crank placement (m).

    Returns
    -------
    float
        Top dead centre of the right crank (deg).
    """
    dx, dy = seat.crank_from_hip_m
    # crank arm direction at theta: (sin theta, cos theta); pointing at the hip: -(dx, dy)
    return float(np.degrees(np.arctan2(-dx, -dy)) % 360.0)


def _reference_angle(seat: SeatGeometry) -> float:
    """Angle (rad, about ground z) of the hip-to-crank direction turned +90 deg."""
    dx, dy = seat.crank_from_hip_m
    return float(np.arctan2(dy, dx) + np.pi / 2)


def _vec(v: Any) -> np.ndarray:
    return np.array([v.get(0), v.get(1), v.get(2)])


class _Chain:
    """One leg's closed chain: hip, knee and ankle angles for a crank and pedal angle."""

    def __init__(self, model: Any, state: Any, seat: SeatGeometry, side: str) -> None:
        self.model, self.state, self.side = model, state, side
        cs = model.getCoordinateSet()
        self.coords = [cs.get(f"{j}_{side}") for j in ("hip_flexion", "knee_angle", "ankle_angle")]
        self.pedal = model.getBodySet().get(f"pedal_{side}")
        self.crank = model.getBodySet().get(CRANK)
        arm = seat.crank_length_m * (1.0 if side == "r" else -1.0)
        self.arm_v = type(self.pedal.getPositionInGround(state))(0.0, arm, 0.0)  # a Vec3
        self.ref = _reference_angle(seat)

    def _set(self, q: np.ndarray) -> None:
        for c, v in zip(self.coords, q, strict=True):
            c.setValue(self.state, float(v), False)
        self.model.realizePosition(self.state)

    def residual(self, q: np.ndarray, phi_rad: float) -> np.ndarray:
        """(3,) spindle x, y gap (m) and pedal-angle error (rad)."""
        self._set(q)
        spindle = _vec(self.crank.findStationLocationInGround(self.state, self.arm_v))
        p = _vec(self.pedal.getPositionInGround(self.state))
        Rp = self.pedal.getTransformInGround(self.state).R()
        x_axis = np.array([Rp.get(0, 0), Rp.get(1, 0)])
        foot = np.arctan2(x_axis[1], x_axis[0])
        err = np.angle(np.exp(1j * ((self.ref - foot) - phi_rad)))
        return np.array([p[0] - spindle[0], p[1] - spindle[1], err])

    def solve(self, phi_rad: float, guess: np.ndarray) -> np.ndarray:
        sol = least_squares(
            self.residual, guess, args=(phi_rad,), xtol=1e-14, ftol=1e-14, gtol=1e-14, method="lm"
        )
        return sol.x


def assemble_cycle(
    model: Any,
    seat: SeatGeometry,
    crank_deg: ArrayLike,
    profile: PedalProfile | None = None,
) -> pd.DataFrame:
    """The leg angles that close both chains at each crank angle.

    Parameters
    ----------
    model : opensim.Model
        From :func:`kneepipe.pedal.model.build_pedal_model` (its state is changed).
    seat : SeatGeometry
        The geometry the model was built with.
    crank_deg : (n,) float
        Crank angles (deg), in order (each solution starts from the previous one).
    profile : PedalProfile, optional

    Returns
    -------
    DataFrame
        One row per crank angle: ``crank_deg``, the pedal angles ``pedal_r_deg``,
        ``pedal_l_deg``, every model coordinate in radians (``crank_angle``,
        ``hip_flexion_<s>``, ``knee_angle_<s>``, ``ankle_angle_<s>``) and ``constraint_error``
        (the largest position-constraint error OpenSim reports there, m).
    """
    profile = profile or PedalProfile()
    state = model.initSystem()
    chains = {s: _Chain(model, state, seat, s) for s in SIDES}
    crank = model.getCoordinateSet().get(CRANK_COORDINATE)
    guess = {s: np.radians([60.0, -90.0, 0.0]) for s in SIDES}
    rows = []
    tdc = tdc_deg(seat)
    for th in np.asarray(crank_deg, dtype=float):
        crank.setValue(state, float(np.radians(th)), False)
        row: dict[str, float] = {"crank_deg": float(th), CRANK_COORDINATE: float(np.radians(th))}
        for s in SIDES:
            th_s = th - tdc + (180.0 if s == "l" else 0.0)
            phi = float(profile.angle_deg(th_s))
            q = chains[s].solve(np.radians(phi), guess[s])
            guess[s] = q
            row[f"pedal_{s}_deg"] = phi
            for c, v in zip(chains[s].coords, q, strict=True):
                row[c.getName()] = float(v)
        for s in SIDES:
            chains[s]._set(np.array([row[c.getName()] for c in chains[s].coords]))
        qerr = state.getQErr()
        row["constraint_error"] = float(max(abs(qerr.get(i)) for i in range(qerr.size())))
        rows.append(row)
    return pd.DataFrame(rows)
