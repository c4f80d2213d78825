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
Huber M-estimator, what :func:`refine_pose` does by default; :func:`refine_correlated` re-fits its
result with the model estimated from the residuals. The options of every entry point are one
:class:`RefineOptions`.

Error model: the default is to fit with independent errors, estimate the error correlation from
that fit's residuals (:func:`estimate_error_model`) and re-fit locally with it when it is
correlated (:func:`refine_correlated`); a fixed model (``error_correlation_mm > 0``) remains an
option. Why: tracing error is correlated along the arc, and the pose error of the
independent-error fit is then the sandwich covariance ``(J^T J)^-1 J^T Sigma J (J^T J)^-1``,
largest about a long bone's axis; the generalised least-squares fit with the right model
reduces it. But a FIXED model is fragile when the error is in fact independent (the whitened
cost is flat along smooth misfits, so a distant start wanders to a wrong minimum), hence the
model is estimated, and the re-fit starts at the independent-error optimum. Whitening needs
residuals with ONE sign convention along the arc (:mod:`.cost` orients every normal outward).
The figures behind this are in CHANGELOG.md ("Module docstrings: measured figures moved
here").

Each evaluation recomputes the projected outline and the traced -> outline matches at the trial
pose, so ``C`` is a proper function of the pose and a step is accepted only if it lowers ``C``.

Step: without whitening, Gauss-Newton with IRLS weights ``w = min(1, k / |r|)`` (Huber),
``Jw = diag(sqrt(w)) J``, ``rw = diag(sqrt(w)) r``; with whitening, Gauss-Newton on the whitened
pseudo-residuals, ``rw = W psi(r)``, ``Jw = W diag(psi'(r)) J`` (whose gradient is that of ``C``;
IRLS weights inside ``W`` are not); Marquardt's scaled damping,
``(A + lambda diag(A)) delta = -g`` with ``A = Jw^T Jw``, ``g = Jw^T rw``; lambda /3 after an
accepted step, x8 after a rejected one.

Stopping rule (documented in the register JSON as ``converged``)
------------------------------------------------------------------
The size of a step is the largest displacement it gives any point of the bone,
``|nu| + |omega| * radius`` (mm, ``radius`` = largest vertex distance from the centroid).

* converged: an accepted step moved the bone less than ``tolerance_mm`` (default
  ``TOLERANCE_MM`` = 0.01 mm), or the damped step was rejected while already smaller than
  ``tolerance_mm`` (no step that matters lowers the cost: a local minimum to within the
  tolerance), or the last step (accepted or rejected) changed the cost by less than ``FTOL`` =
  1e-3 of its value. Why ``FTOL``: the matches of noisy traced points to a polyline outline make
  the cost piecewise smooth with near-equal minima about 0.1 mm apart along weakly determined
  directions, and polishing below that level costs as many evaluations as the whole descent
  without making the pose more accurate;
* converged without a trial: the decrease the local Gauss-Newton model promises for the next
  (damped) step, ``-(g . delta + delta . A delta / 2)``, is below ``FTOL`` of the model's cost
  ``|rw|^2 / 2``. Why: near the optimum the noisy matches make most trial steps fail by a few
  0.1 % of the cost, and without this test each fit spent several evaluations on rejected steps
  while lambda grew until the step fell below ``tolerance_mm``, for no gain in accuracy;
* not converged: ``max_iterations`` LM iterations (accepted steps) or ``3 * max_iterations``
  cost evaluations were used up first.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field, replace

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ..geometry.silhouette import SilhouetteMesh
from .cost import (
    Residuals,
    ViewData,
    apply_increment,
    huber_psi,
    huber_weights,
    outline_residuals,
)
from .placement import translate_to_outlines

FloatArray = NDArray[np.float64]
#: Stopping rule (module docstring): relative cost change that counts as flat, and the step
#: (largest bone displacement, mm) below which the fit has converged.
FTOL = 1e-3
TOLERANCE_MM = 1e-2
#: Default FIXED outline error model (study.yaml ``registration.outline_error_correlation_mm``
#: and ``registration.outline_error_correlated_fraction``): none, the model is estimated instead
#: (:func:`refine_correlated`, ``registration.estimate_outline_error``; module docstring).
ERROR_CORRELATION_MM = 0.0
ERROR_CORRELATED_FRACTION = 0.75


@dataclass(frozen=True)
class RefineOptions:
    """Options of one Levenberg-Marquardt refinement, shared by the registration entry points.

    :func:`refine_pose`, :func:`refine_correlated`,
    :func:`kneepipe.registration.auto_register`, :func:`kneepipe.registration.register_from`
    and :func:`kneepipe.registration.ambiguity.closest_competitor` take one of these; the
    defaults are those of study.yaml ``registration`` (``kneepipe.config.RegistrationSettings``).
    Validated on construction (ValueError naming the field).

    Attributes
    ----------
    max_iterations : int
        Most accepted LM steps (the fit also stops after ``3 * max_iterations`` evaluations).
    tolerance_mm : float
        Step size (largest displacement of any bone point, mm) below which the fit has
        converged (stopping rule of the module docstring; default ``TOLERANCE_MM``).
    robust_scale_mm : float
        Huber scale ``k`` of the cost (mm).
    ftol : float
        Relative cost change that counts as flat (stopping rule; default ``FTOL``). The
        automatic search stops its many candidate refinements at ``SEARCH_FTOL`` and refines the
        winner with this one.
    sample_mm, cell_mm : float
        Outline sampling of the projected mesh (mm;
        :func:`kneepipe.geometry.silhouette.outline_from_mesh`).
    error_correlation_mm : float
        Correlation length of the FIXED outline error model (mm, :meth:`ViewData.whitener`);
        0 (default ``ERROR_CORRELATION_MM``) = independent errors. Views without
        ``polyline_id`` are never whitened. :func:`refine_correlated` replaces both error-model
        fields by the model it estimates.
    error_correlated_fraction : float
        Fraction of the outline error variance that is correlated, in [0, 1).
    """

    max_iterations: int = 60
    tolerance_mm: float = TOLERANCE_MM
    robust_scale_mm: float = 1.0
    ftol: float = FTOL
    sample_mm: float = 0.25
    cell_mm: float = 0.35
    error_correlation_mm: float = ERROR_CORRELATION_MM
    error_correlated_fraction: float = ERROR_CORRELATED_FRACTION

    def __post_init__(self) -> None:
        checks = (
            ("max_iterations", self.max_iterations >= 1, ">= 1"),
            ("tolerance_mm", self.tolerance_mm > 0, "> 0"),
            ("robust_scale_mm", self.robust_scale_mm > 0, "> 0"),
            ("ftol", self.ftol >= 0, ">= 0"),
            ("sample_mm", self.sample_mm > 0, "> 0"),
            ("cell_mm", self.cell_mm > 0, "> 0"),
            ("error_correlation_mm", self.error_correlation_mm >= 0, ">= 0"),
            ("error_correlated_fraction", 0 <= self.error_correlated_fraction < 1, "in [0, 1)"),
        )
        for name, ok, need in checks:
            if not ok:
                raise ValueError(
                    f"RefineOptions.{name} must be {need}, got {getattr(self, name)!r}"
                )


#: The default options (study.yaml defaults), the default argument of every entry point.
DEFAULT_REFINE = RefineOptions()


def whitened(
    res: Residuals,
    views: Sequence[ViewData],
    robust_scale_mm: float,
    error_correlation_mm: float,
    error_correlated_fraction: float,
) -> tuple[FloatArray, FloatArray | None, float]:
    """Whitened, IRLS-weighted residuals and Jacobian for the step, and the cost (module docstring).

    Parameters
    ----------
    res : Residuals
        Residuals ``r`` (mm) and Jacobian ``J`` (mm per (rad, mm)) of every traced point, stacked
        per view (``view_slices``).
    views : sequence of ViewData
        The views, in the order of ``res.view_slices``.
    robust_scale_mm : float
        Huber scale ``k`` (mm).
    error_correlation_mm, error_correlated_fraction : float
        Outline error model of :meth:`ViewData.whitener` (correlation 0: not whitened).

    Returns
    -------
    rw : (N,) float
        Per view, stacked (mm): ``sqrt(w) r`` with ``w = min(1, k / |r|)`` the IRLS weights of
        the Huber loss when the view is not whitened, else ``W psi(r)``.
    Jw : (N, 6) float or None
        ``diag(sqrt(w)) J``, or ``W diag(psi'(r)) J`` when whitened (None when ``res.J`` is
        None). ``Jw^T Jw delta = -Jw^T rw`` is the Gauss-Newton step.
    cost : float
        ``||W psi(r)||^2 / 2`` (mm^2).
    """
    r = res.r
    psi, dpsi = huber_psi(r, robust_scale_mm)
    sw = np.sqrt(huber_weights(r, robust_scale_mm))
    rw = np.empty_like(r)
    Jw = None if res.J is None else np.empty_like(res.J)
    cost = 0.0
    for v, sl in zip(views, res.view_slices, strict=True):
        W = v.whitener(error_correlation_mm, error_correlated_fraction)
        if W is None:  # IRLS: sqrt(w) r, sqrt(w) J
            rw[sl] = sw[sl] * r[sl]
            cost += 0.5 * float(psi[sl] @ psi[sl])
            if Jw is not None:
                Jw[sl] = res.J[sl] * sw[sl, None]
        else:  # Gauss-Newton on the whitened pseudo-residuals: W psi, W diag(psi') J
            wp = W.apply(psi[sl])
            rw[sl] = wp
            cost += 0.5 * float(wp @ wp)
            if Jw is not None:
                Jw[sl] = W.apply(res.J[sl] * dpsi[sl, None])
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
    info : dict
        Diagnostics (e.g. ``error_model`` of :func:`refine_correlated`, search counts).
    covariance : (6, 6) float or None
        Covariance of the pose increment ``(omega (rad), nu (mm))`` about ``centre_world_mm``
        at the found pose (:func:`pose_covariance`); None when it is singular.
    centre_world_mm : (3,) float or None
        Rotation centre of ``covariance`` (the bone centroid at the found pose, world mm).
    residuals : Residuals or None
        The residuals at the found pose (reused by :func:`refine_correlated`).
    """

    T_world_bone: FloatArray
    iterations: int
    converged: bool
    cost: float
    views: dict[str, ViewFit]
    evaluations: int = 0
    init: str = "given"
    info: dict = field(default_factory=dict)
    covariance: FloatArray | None = None
    centre_world_mm: FloatArray | None = None
    residuals: Residuals | None = field(default=None, repr=False)

    @property
    def rms_mm(self) -> float:
        """RMS over all traced points of all views (mm)."""
        n = sum(v.n_points for v in self.views.values())
        s = sum(v.rms_mm**2 * v.n_points for v in self.views.values())
        return float(np.sqrt(s / max(n, 1)))


def view_fits(res: Residuals, views: Sequence[ViewData]) -> dict[str, ViewFit]:
    """Per-view RMS and 95th percentile of ``|r|`` at one evaluation.

    Parameters
    ----------
    res : Residuals
        Point-to-outline residuals (mm), stacked per view.
    views : sequence of ViewData
        The views, in the order of ``res.view_slices``.

    Returns
    -------
    dict of str to ViewFit
        By view name: RMS and 95th percentile (mm; NaN for a view without points) and the
        number of traced points.
    """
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
    options: RefineOptions = DEFAULT_REFINE,
    pre_align: bool = True,
    initial_residuals: Residuals | None = None,
) -> RegistrationResult:
    """Refine a pose by Levenberg-Marquardt (see the module docstring).

    Parameters
    ----------
    smesh : SilhouetteMesh
        The bone (bone-mesh frame, mm).
    views : sequence of ViewData
        One or two views with traced points (detector mm).
    T_init : (4, 4) float
        Starting pose ``T_world_bone``: bone-mesh frame -> world, mm.
    options : RefineOptions
        Iteration limits, stopping rule, Huber scale, outline sampling and the fixed outline
        error model (correlation 0 = independent errors).
    pre_align : bool
        First shift the start by a few translation-only 2-D ICP steps
        (:func:`kneepipe.registration.placement.translate_to_outlines`), kept when it lowers
        the cost: widens the capture range in translation at the price of about two evaluations.
    initial_residuals : Residuals, optional
        :func:`outline_residuals` (with Jacobian, same sampling) already computed at ``T_init``
        about its bone centroid, e.g. ``RegistrationResult.residuals`` of a previous fit: saves
        the first evaluation.

    Returns
    -------
    RegistrationResult
        ``T_world_bone`` the found pose (bone-mesh frame -> world, mm), with the stopping
        rule's ``converged``, the counts and the covariance of the final step.
    """
    if not views or any(len(v.points_uv_mm) == 0 for v in views):
        raise ValueError("views must be non-empty and every view needs traced points")
    T = np.array(T_init, dtype=float)
    max_iterations, tolerance_mm, ftol = options.max_iterations, options.tolerance_mm, options.ftol
    sample_mm, cell_mm = options.sample_mm, options.cell_mm
    k = float(options.robust_scale_mm)
    wk = (k, float(options.error_correlation_mm), float(options.error_correlated_fraction))

    def evaluate(
        T_: FloatArray, res_: Residuals | None = None
    ) -> tuple[Residuals, float, FloatArray, FloatArray, FloatArray]:
        c_ = T_[:3, :3] @ smesh.centre + T_[:3, 3]
        if res_ is None:
            res_ = outline_residuals(smesh, T_, views, c_, sample_mm=sample_mm, cell_mm=cell_mm)
        rw_, Jw_, cost_ = whitened(res_, views, *wk)
        return res_, cost_, c_, rw_, Jw_

    if initial_residuals is not None and initial_residuals.J is None:
        raise ValueError("initial_residuals needs its Jacobian")
    res, cost, centre, rw, Jw = evaluate(T, initial_residuals)
    n_eval, n_iter = (0 if initial_residuals is not None else 1), 0
    if pre_align:
        T_shifted, _ = translate_to_outlines(smesh, views, T[:3, :3], t_start_mm=T[:3, 3])
        n_eval += 1
        try:
            res_sh, cost_sh, c_sh, rw_sh, Jw_sh = evaluate(T_shifted)
        except ValueError:
            cost_sh = np.inf
        if cost_sh < cost:
            T, res, cost, centre, rw, Jw = T_shifted, res_sh, cost_sh, c_sh, rw_sh, Jw_sh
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
            # decrease the local (Gauss-Newton) model promises for this step: below ftol of the
            # model's cost no evaluation is needed to call the cost flat (module docstring)
            predicted = -float(g @ delta + 0.5 * delta @ (A @ delta))
            if predicted <= ftol * 0.5 * float(rw @ rw):
                flat = True
                break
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
        covariance=pose_covariance(Jw, rw),
        centre_world_mm=centre,
        residuals=res,
    )


def pose_covariance(Jw: FloatArray | None, rw: FloatArray) -> FloatArray | None:
    """Covariance of the pose increment from the (whitened) Jacobian at the optimum.

    ``Cov = s^2 (Jw^T Jw)^-1`` with ``s^2 = |rw|^2 / (N - 6)``, ``rw`` and ``Jw`` the weighted
    (or whitened) residuals and Jacobian of the last step (:func:`whitened`). This is the
    covariance of least squares when the error model of the fit is right: with the correlated
    re-fit (:func:`refine_correlated`) the whitening makes it so; a fit that assumed
    independent errors where they are correlated UNDER-states it (the sandwich term is
    missing).

    Parameters
    ----------
    Jw : (N, 6) float or None
        Weighted Jacobian (mm per (rad, mm)).
    rw : (N,) float
        Weighted residuals (mm).

    Returns
    -------
    (6, 6) float or None
        Of ``(omega (rad), nu (mm))`` about the bone centroid; None when ``Jw`` is None, there
        are at most six residuals or ``Jw^T Jw`` is singular.
    """
    if Jw is None or len(rw) <= 6:
        return None
    A = Jw.T @ Jw
    s2 = float(rw @ rw) / (len(rw) - 6)
    try:
        cov = s2 * np.linalg.inv(A)
    except np.linalg.LinAlgError:
        return None
    return cov if np.all(np.isfinite(cov)) else None


def pose_uncertainty(
    covariance: ArrayLike, vertices_world_mm: ArrayLike, centre_world_mm: ArrayLike
) -> dict[str, float]:
    """Summary of a pose covariance in the units of the accuracy figures.

    Parameters
    ----------
    covariance : (6, 6) float
        Of ``(omega (rad), nu (mm))`` about ``centre_world_mm`` (:func:`pose_covariance`).
    vertices_world_mm : (n, 3) float
        The bone's mesh vertices at the found pose (world, mm).
    centre_world_mm : (3,) float
        Rotation centre of the covariance (world, mm).

    Returns
    -------
    dict
        ``vertex_rms_mm``: predicted RMS displacement of the vertices (sqrt of the mean over
        vertices of ``E |dX|^2``, ``dX = omega x (X - c) + nu``; compare with mTRE, a mean
        displacement); ``rotation_sd_deg``: SD about the least well determined axis (largest
        principal SD of omega); ``translation_sd_mm``: largest principal SD of the centroid.
    """
    C = np.asarray(covariance, dtype=float)
    d = np.asarray(vertices_world_mm, dtype=float) - np.asarray(centre_world_mm, dtype=float)
    # E|omega x d + nu|^2 averaged over vertices = tr(C M), M = mean of [-[d]x, I]^T [-[d]x, I]
    D = d.T @ d / len(d)
    m = d.mean(axis=0)
    mx = np.array([[0.0, -m[2], m[1]], [m[2], 0.0, -m[0]], [-m[1], m[0], 0.0]])
    M = np.zeros((6, 6))
    M[:3, :3] = np.trace(D) * np.eye(3) - D
    M[:3, 3:] = mx
    M[3:, :3] = mx.T
    M[3:, 3:] = np.eye(3)
    return {
        "vertex_rms_mm": float(np.sqrt(max(np.trace(C @ M), 0.0))),
        "rotation_sd_deg": float(np.degrees(np.sqrt(max(np.linalg.eigvalsh(C[:3, :3])[-1], 0.0)))),
        "translation_sd_mm": float(np.sqrt(max(np.linalg.eigvalsh(C[3:, 3:])[-1], 0.0))),
    }


#: Correlation lengths (mm) among which :func:`estimate_error_model` chooses.
ESTIMATE_LENGTHS_MM = (3.0, 4.5, 6.0, 8.5, 12.0)
#: Arc lags (mm) whose residual autocorrelation :func:`estimate_error_model` fits: from 2 mm (the
#: resampling of a traced polyline correlates neighbouring points at shorter lags whatever the
#: tracing error) to 25 mm.
ESTIMATE_LAGS_MM = (2.0, 25.0)
#: Estimated correlated fraction below which the independent-error fit is kept.
ESTIMATE_MIN_FRACTION = 0.15
#: Largest correlated fraction used.
ESTIMATE_MAX_FRACTION = 0.9


def estimate_error_model(res: Residuals, views: Sequence[ViewData], robust_scale_mm: float) -> dict:
    """Correlated outline error model estimated from the residuals of a fit (feasible GLS).

    The residuals ``r`` (clipped at ``robust_scale_mm``) of every traced polyline of every view
    are pooled into an autocovariance ``c(d)`` over arc lags ``d`` (mm, binned to the nearest mm;
    point lag times the polyline's mean point spacing, wrapping on a closed outline). The model
    of :meth:`ViewData.whitener`, ``c(d) = s^2 f exp(-d^2 / (2 l^2))`` for ``d > 0`` and ``c(0)
    = s^2``, is fitted to ``c(d) / c(0)`` over ``ESTIMATE_LAGS_MM`` by least squares weighted by
    the number of pairs: ``f`` in closed form for each ``l`` of ``ESTIMATE_LENGTHS_MM``, the
    ``l`` of smallest residual kept, ``f`` clipped to ``[0, ESTIMATE_MAX_FRACTION]``.

    Parameters
    ----------
    res : Residuals
        Residuals (mm) at the fitted pose, stacked per view.
    views : sequence of ViewData
        The views, in the order of ``res.view_slices``; views without ``polyline_id``
        contribute nothing.
    robust_scale_mm : float
        Huber scale (mm): residuals are clipped to +-it.

    Returns
    -------
    dict
        ``correlation_mm`` (l, mm), ``correlated_fraction`` (f), ``sd_mm`` (s, mm) and
        ``n_points``; all zero but ``n_points`` when nothing could be estimated.
    """
    k = float(robust_scale_mm)
    lo, hi = ESTIMATE_LAGS_MM
    nbin = int(np.ceil(hi)) + 1
    ssum, npair = np.zeros(nbin), np.zeros(nbin)
    n_pts = 0
    for v, sl in zip(views, res.view_slices, strict=True):
        if v.polyline_id is None:
            continue
        r = np.clip(res.r[sl], -k, k)
        q = v.points_uv_mm
        for rows in v.polyline_rows():
            m = len(rows)
            if m < 2:
                continue
            n_pts += m
            rp = r[rows]
            step = float(np.mean(np.linalg.norm(np.diff(q[rows], axis=0), axis=1)))
            ssum[0] += float(rp @ rp)
            npair[0] += m
            closed = v.closed and m > 2
            max_lag = min(int(np.floor(hi / max(step, 1e-9))), (m // 2) if closed else m - 1)
            for lag in range(1, max_lag + 1):
                b = round(lag * step)
                if b < 1 or b >= nbin:
                    continue
                prod = rp * np.roll(rp, -lag) if closed else rp[:-lag] * rp[lag:]
                ssum[b] += float(prod.sum())
                npair[b] += len(prod)
    out = {"correlation_mm": 0.0, "correlated_fraction": 0.0, "sd_mm": 0.0, "n_points": n_pts}
    if npair[0] == 0 or ssum[0] <= 0:
        return out
    c0 = ssum[0] / npair[0]
    d = np.arange(nbin, dtype=float)
    use = (d >= lo) & (d <= hi) & (npair > 0)
    rho = np.where(npair > 0, ssum / np.maximum(npair, 1) / c0, 0.0)
    best = None
    for ell in ESTIMATE_LENGTHS_MM:
        g = np.exp(-0.5 * (d[use] / ell) ** 2)
        w = npair[use]
        f = float(np.sum(w * g * rho[use]) / max(np.sum(w * g * g), 1e-300))
        f = min(max(f, 0.0), ESTIMATE_MAX_FRACTION)
        sse = float(np.sum(w * (rho[use] - f * g) ** 2))
        if best is None or sse < best[0]:
            best = (sse, ell, f)
    out.update(correlation_mm=best[1], correlated_fraction=best[2], sd_mm=float(np.sqrt(c0)))
    return out


def refine_correlated(
    smesh: SilhouetteMesh,
    views: Sequence[ViewData],
    T_fit: ArrayLike,
    *,
    options: RefineOptions = DEFAULT_REFINE,
    residuals: Residuals | None = None,
) -> RegistrationResult:
    """Re-fit a converged independent-error pose with the outline error model estimated from it.

    Feasible generalised least squares: :func:`estimate_error_model` on the residuals at
    ``T_fit``, then :func:`refine_pose` from ``T_fit`` (no pre-alignment) with that model when
    its correlated fraction reaches ``ESTIMATE_MIN_FRACTION``; otherwise the independent-error
    fit at ``T_fit`` is returned as it is (evaluated once). Starting from the independent-error
    optimum keeps the search local: the whitened cost is flat along smooth misfits, which is
    right for correlated error but lets a distant start wander.

    Parameters
    ----------
    smesh : SilhouetteMesh
        The bone (bone-mesh frame, mm).
    views : sequence of ViewData
        One or two views with traced points (detector mm).
    T_fit : (4, 4) float
        Independent-error optimum ``T_world_bone`` (bone-mesh frame -> world, mm), e.g. from
        :func:`refine_pose`.
    options : RefineOptions
        As for :func:`refine_pose`; its error-model fields are replaced by the estimate.
    residuals : Residuals, optional
        The residuals at ``T_fit`` (``RegistrationResult.residuals`` of the fit that found it,
        same sampling): saves re-evaluating them.

    Returns
    -------
    RegistrationResult
        ``info["error_model"]`` holds the estimate and whether it was ``used``.
    """
    T = np.array(T_fit, dtype=float)
    c = T[:3, :3] @ smesh.centre + T[:3, 3]
    res = residuals
    computed = res is None or res.J is None
    if computed:
        res = outline_residuals(
            smesh, T, views, c, sample_mm=options.sample_mm, cell_mm=options.cell_mm
        )
    est = estimate_error_model(res, views, options.robust_scale_mm)
    used = est["correlated_fraction"] >= ESTIMATE_MIN_FRACTION
    if used:
        model = replace(
            options,
            error_correlation_mm=est["correlation_mm"],
            error_correlated_fraction=est["correlated_fraction"],
        )
        out = refine_pose(smesh, views, T, options=model, pre_align=False, initial_residuals=res)
    else:
        rw, Jw, cost = whitened(res, views, options.robust_scale_mm, 0.0, 0.0)
        out = RegistrationResult(
            T,
            0,
            True,
            cost,
            view_fits(res, views),
            evaluations=1 if computed else 0,
            covariance=pose_covariance(Jw, rw),
            centre_world_mm=c,
            residuals=res,
        )
    if used and computed:  # the evaluation above, outside refine_pose's count
        out.evaluations += 1
    out.info["error_model"] = {**est, "used": bool(used)}
    return out
