"""Levenberg-Marquardt refinement of one bone's pose against both views' traced outlines.

Problem: generalised (correlated-error) robust least squares over the 6 pose parameters,

    ``C(T) = 1/2 sum_views || W_view psi(r_view(T)) ||^2``  (mm^2)

with ``r`` the point-to-outline residuals of :mod:`kneepipe.registration.cost` of the traced
points of each view, ``psi`` the Huber pseudo-residual of scale ``k = robust_scale_mm``
(``psi(r) = r`` for ``|r| <= k``, else ``sign(r) sqrt(2 k |r| - k^2)``, so that ``psi^2 / 2`` is
the Huber loss) and ``W_view`` the whitening matrix of the outline error model
(:meth:`kneepipe.registration.cost.ViewData.whitener`: error correlated along the traced arc with
Gaussian correlation length ``error_correlation_mm`` carrying ``error_correlated_fraction`` of
the variance, the rest independent per point). With ``W = I`` (correlation 0) this is the plain
Huber M-estimator, the default.

Measured on the synthetic cohort's default noise model (kneepipe.synth.imaging.NoiseModel:
0.15 mm white + 0.3 mm correlated over 6 mm + pixel quantisation), 10-30 noise realisations per
bone-pose started from the truth: the pose error is variance, not bias (mean errors 0.1 deg and
0.05 mm against SDs of 0.3-0.7 deg about a long bone's axis and 2-5 deg for the patella's
weakest rotation; noise-free outlines recover the pose to 0.01 mm), and its size is the
sandwich covariance ``(J^T J)^-1 J^T Sigma J (J^T J)^-1`` of independent-error least squares
under correlated outline error. The generalised least squares bound ``(J^T Sigma^-1 J)^-1``
would halve it, but whitening with the generator's own correlation model (or an exponential
one, or 5 mm / 0.5) did not: the realised error on polyline outlines of a faceted mesh has
short-scale structure the Gaussian model lacks, and the whitened fit lost 20-100 % in
translation SD for at most 10-25 % in rotation SD. So the model is off by default and kept as
an option (``registration.outline_error_correlation_mm``) for outlines whose error is known to
follow it.

Each evaluation recomputes the projected outline and the traced -> outline matches at the trial
pose, so ``C`` is a proper function of the pose and a step is accepted only if it lowers ``C``.

Step: Gauss-Newton with IRLS weights ``w = min(1, k / |r|)`` (Huber), whitened,
``Jw = W diag(sqrt(w)) J``, ``rw = W diag(sqrt(w)) r``, and Marquardt's scaled damping,
``(A + lambda diag(A)) delta = -g`` with ``A = Jw^T Jw``, ``g = Jw^T rw``; lambda /3 after an
accepted step, x8 after a rejected one.

Stopping rule (documented in the register JSON as ``converged``)
------------------------------------------------------------------
The size of a step is the largest displacement it gives any point of the bone,
``|nu| + |omega| * radius`` (mm, ``radius`` = largest vertex distance from the centroid).

* converged: an accepted step moved the bone less than ``tolerance_mm``, or the damped step was
  rejected while already smaller than ``tolerance_mm`` (no step that matters lowers the cost: a
  local minimum to within the tolerance), or the last step (accepted or rejected) changed the
  cost by less than ``FTOL = 1e-4`` of its value: the matches of noisy traced points to a
  polyline outline make the cost piecewise smooth with near-equal minima about 0.1 mm apart
  along weakly determined directions (measured on the patella), and polishing below that level
  costs as many evaluations as the whole descent without making the pose more accurate;
* not converged: ``max_iterations`` LM iterations (accepted steps) or ``3 * max_iterations``
  cost evaluations were used up first.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ..geometry.silhouette import SilhouetteMesh
from .cost import Residuals, ViewData, apply_increment, huber_weights, outline_residuals

FloatArray = NDArray[np.float64]
FTOL = 1e-4
#: Default outline error model (study.yaml ``registration.outline_error_correlation_mm`` and
#: ``registration.outline_error_correlated_fraction``): off, see the module docstring.
ERROR_CORRELATION_MM = 0.0
ERROR_CORRELATED_FRACTION = 0.75


def whitened(
    res: Residuals,
    views: Sequence[ViewData],
    robust_scale_mm: float,
    error_correlation_mm: float,
    error_correlated_fraction: float,
) -> tuple[FloatArray, FloatArray | None, float]:
    """Whitened, IRLS-weighted residuals and Jacobian for the step, and the cost (module docstring).

    Returns
    -------
    rw : (N,) float
        ``W sqrt(w) r`` per view, stacked (mm), with ``w = min(1, k / |r|)`` the IRLS weights of
        the Huber loss.
    Jw : (N, 6) float or None
        ``W diag(sqrt(w)) J`` (None when ``res.J`` is None). ``Jw^T Jw delta = -Jw^T rw`` is the
        IRLS Gauss-Newton step (with ``W = I`` exactly the step of the plain Huber fit).
    cost : float
        ``||W psi(r)||^2 / 2`` (mm^2).
    """
    k = float(robust_scale_mm)
    r = res.r
    a = np.abs(r)
    out = a > k
    psi = r.copy()
    psi[out] = np.sign(r[out]) * np.sqrt(2.0 * k * a[out] - k * k)
    sw = np.sqrt(huber_weights(r, k))
    rs = sw * r
    Js = None if res.J is None else res.J * sw[:, None]
    rw = np.empty_like(r)
    Jw = None if Js is None else np.empty_like(Js)
    cost = 0.0
    for v, sl in zip(views, res.view_slices, strict=True):
        W = v.whitener(error_correlation_mm, error_correlated_fraction)
        if W is None:
            rw[sl] = rs[sl]
            cost += 0.5 * float(psi[sl] @ psi[sl])
            if Jw is not None:
                Jw[sl] = Js[sl]
        else:
            rw[sl] = W @ rs[sl]
            wp = W @ psi[sl]
            cost += 0.5 * float(wp @ wp)
            if Jw is not None:
                Jw[sl] = W @ Js[sl]
    return rw, Jw, cost


@dataclass(frozen=True)
class ViewFit:
    """Fit statistics of one view: traced-point to projected-outline distances (mm)."""

    rms_mm: float
    p95_mm: float
    n_points: int


@dataclass
class RegistrationResult:
    """Outcome of a registration.

    Attributes
    ----------
    T_world_bone : (4, 4) float
        Found pose, bone-mesh frame -> world, mm.
    iterations : int
        Accepted LM steps (for a multi-start search: along the winning start's chain).
    evaluations : int
        Outline/residual evaluations (each recomputes the silhouette in every view).
    converged : bool
        The stopping rule of the module docstring was met.
    cost : float
        Final cost ``C`` of the module docstring (mm^2; the Huber loss summed over traced points
        when the outline error model is off).
    views : dict of str to ViewFit
        Per-view RMS, 95th percentile and number of traced points.
    init : str
        How the start was obtained (``file``, ``auto``, ``neighbour``, ``given``).
    """

    T_world_bone: FloatArray
    iterations: int
    converged: bool
    cost: float
    views: dict[str, ViewFit]
    evaluations: int = 0
    init: str = "given"
    info: dict = field(default_factory=dict)

    @property
    def rms_mm(self) -> float:
        """RMS over all traced points of all views (mm)."""
        n = sum(v.n_points for v in self.views.values())
        s = sum(v.rms_mm**2 * v.n_points for v in self.views.values())
        return float(np.sqrt(s / max(n, 1)))


def view_fits(res: Residuals, views: Sequence[ViewData]) -> dict[str, ViewFit]:
    """Per-view RMS and 95th percentile of ``|r|`` (mm) at one evaluation."""
    out = {}
    for v, sl in zip(views, res.view_slices, strict=True):
        a = np.abs(res.r[sl])
        out[v.name] = ViewFit(
            float(np.sqrt(np.mean(a * a))) if len(a) else float("nan"),
            float(np.percentile(a, 95)) if len(a) else float("nan"),
            len(a),
        )
    return out


def refine_pose(
    smesh: SilhouetteMesh,
    views: Sequence[ViewData],
    T_init: ArrayLike,
    *,
    max_iterations: int = 60,
    tolerance_mm: float = 1e-4,
    robust_scale_mm: float = 1.0,
    sample_mm: float = 0.25,
    cell_mm: float = 0.35,
    pre_align: bool = True,
    ftol: float = FTOL,
    error_correlation_mm: float = ERROR_CORRELATION_MM,
    error_correlated_fraction: float = ERROR_CORRELATED_FRACTION,
) -> RegistrationResult:
    """Refine a pose by Levenberg-Marquardt (see the module docstring).

    Parameters
    ----------
    smesh : SilhouetteMesh
        The bone (bone-mesh frame, mm).
    views : sequence of ViewData
        One or two views with traced points (detector mm).
    T_init : (4, 4) float
        Starting pose, bone-mesh -> world, mm.
    max_iterations : int
        Most accepted LM steps.
    tolerance_mm : float
        Step size (largest bone displacement, mm) below which the fit has converged.
    robust_scale_mm : float
        Huber scale (mm).
    sample_mm, cell_mm : float
        Outline sampling (:func:`kneepipe.geometry.silhouette.outline_from_mesh`).
    pre_align : bool
        First shift the start by a few translation-only 2-D ICP steps
        (:func:`kneepipe.registration.init.translate_to_outlines`), kept when it lowers the cost:
        widens the capture range in translation at the price of about two evaluations.
    ftol : float
        Relative cost change that counts as flat (stopping rule; default ``FTOL``). The automatic
        search uses 1e-3 for its many candidate refinements, then refines the winner with FTOL.
    error_correlation_mm, error_correlated_fraction : float
        Outline error model (:meth:`ViewData.whitener`); correlation 0 = independent errors.
        Views without ``polyline_id`` are never whitened.

    Returns
    -------
    RegistrationResult
    """
    if not views or any(len(v.points_uv_mm) == 0 for v in views):
        raise ValueError("views must be non-empty and every view needs traced points")
    if max_iterations < 1 or tolerance_mm <= 0 or robust_scale_mm <= 0:
        raise ValueError("need max_iterations >= 1, tolerance_mm > 0, robust_scale_mm > 0")
    if not (error_correlation_mm >= 0 and 0 <= error_correlated_fraction < 1):
        raise ValueError("need error_correlation_mm >= 0 and 0 <= error_correlated_fraction < 1")
    T = np.array(T_init, dtype=float)
    k = float(robust_scale_mm)
    wk = (k, float(error_correlation_mm), float(error_correlated_fraction))

    def evaluate(T_: FloatArray) -> tuple[Residuals, float, FloatArray, FloatArray, FloatArray]:
        c_ = T_[:3, :3] @ smesh.centre + T_[:3, 3]
        res_ = outline_residuals(smesh, T_, views, c_, sample_mm=sample_mm, cell_mm=cell_mm)
        rw_, Jw_, cost_ = whitened(res_, views, *wk)
        return res_, cost_, c_, rw_, Jw_

    res, cost, centre, rw, Jw = evaluate(T)
    n_eval, n_iter = 1, 0
    if pre_align:
        from .init import translate_to_outlines

        T_sh, _ = translate_to_outlines(smesh, views, T[:3, :3], t_start_mm=T[:3, 3])
        n_eval += 1
        try:
            res_sh, cost_sh, c_sh, rw_sh, Jw_sh = evaluate(T_sh)
        except ValueError:
            cost_sh = np.inf
        if cost_sh < cost:
            T, res, cost, centre, rw, Jw = T_sh, res_sh, cost_sh, c_sh, rw_sh, Jw_sh
    lam = 1e-3
    converged = False
    while n_iter < max_iterations and n_eval < 3 * max_iterations:
        A = Jw.T @ Jw
        g = Jw.T @ rw
        if not (np.all(np.isfinite(A)) and np.all(np.isfinite(g))):
            break
        dA = np.maximum(np.diag(A), 1e-9 * max(np.diag(A).max(), 1e-12))
        accepted = False
        move, flat = np.inf, False
        while n_eval < 3 * max_iterations:
            try:
                delta = np.linalg.solve(A + lam * np.diag(dA), -g)
            except np.linalg.LinAlgError:
                lam *= 8.0
                continue
            move = float(np.linalg.norm(delta[3:]) + np.linalg.norm(delta[:3]) * smesh.radius)
            T_try = apply_increment(T, delta, centre)
            n_eval += 1
            try:
                res_try, cost_try, c_try, rw_try, Jw_try = evaluate(T_try)
            except ValueError:  # the trial pose has no outline (or crosses the source): reject
                lam *= 8.0
                continue
            flat = abs(cost - cost_try) <= ftol * cost
            if cost_try < cost:
                T, res, cost, centre = T_try, res_try, cost_try, c_try
                rw, Jw = rw_try, Jw_try
                lam = max(lam / 3.0, 1e-9)
                accepted = True
                n_iter += 1
                break
            lam *= 8.0
            if move < tolerance_mm or flat:
                break
        if move < tolerance_mm or flat:
            converged = True
            break
        if not accepted:
            break
    return RegistrationResult(
        T_world_bone=T,
        iterations=n_iter,
        converged=converged,
        cost=cost,
        views=view_fits(res, views),
        evaluations=n_eval,
    )
