"""The crossed four-bar linkage knee: planar kinematics, its fit to TF poses, the TF model.

One module for both users of the linkage: the pedaling study (:mod:`kneepipe.pedal.model`, the
illustrative geometry :data:`DEFAULT_FOURBAR` in metres) and the subject-specific TF model
``fourbar`` of the model registry (attachments fitted to the subject's EOS TF poses, mm).

Linkage (research/joint-models.md 4.4; O'Connor et al. 1989)
    The anterior (ACL) and posterior (PCL) cruciate ligaments are inextensible links between
    fixed attachments: femoral ``A`` (ACL) and ``B`` (PCL), tibial ``C`` (ACL) and ``D`` (PCL).
    With the femur as ground and the tibia turned by the flexion ``theta`` (deg, positive in knee
    flexion = a rotation of the tibia about the knee frame's ``z`` axis by ``-theta``, the sign of
    gait2392's ``knee_angle_r`` and of the Grood & Suntay TF flexion), the tibial translation
    follows from ``|A - C'| = L_ACL`` and ``|B - D'| = L_PCL``: ``C'`` lies on the circle about
    ``A`` of radius ``L_ACL`` and on the circle about ``B - R(theta) (D - C)`` of radius
    ``L_PCL``. Of the two intersections, the ASSEMBLY MODE of the reference configuration is
    kept (the side of the line from ``A`` to that second centre on which ``C`` lies at
    ``theta = 0``; the mode cannot change without passing a toggle position, where the circles
    touch), and the linkage must be CROSSED there (segments ``AC'`` and ``BD'`` intersect). The
    instant centre of the tibia relative to the femur is the crossing point of the two ligaments.

Frames and units
    One knee frame ``K``; 2-D coordinates ``(x, y)`` in its sagittal plane (normal ``z``). The
    attachments are given in ``K`` at the REFERENCE configuration ``theta = 0``, where the tibia's
    copy of ``K`` coincides with the femur's. :func:`fourbar_pose` gives the pose of the tibia's
    copy of ``K`` in the femur's: rotation ``Rz(-theta)`` and translation ``t(theta)`` with
    ``t(0) = 0``. Any length unit (the pedal uses m, the TF model mm).

    The TF model ``fourbar`` puts ``K`` on the femur ACS (DESIGN.md Conventions): origin the
    epicondyle midpoint, x anterior, y towards the hip centre, z lateral (the femoral ML axis,
    e1 of the Grood & Suntay JCS, i.e. the TF flexion axis). The sagittal plane of the linkage
    is the femur ACS x-y plane; its reference configuration is the measured extension pose
    (EOS_0) at its measured flexion ``theta_0``, and the linkage is driven by
    ``theta - theta_0``. See :class:`TFFourBar`.

The default geometry (:data:`DEFAULT_FOURBAR`) is NOT a published one: the numeric attachment
coordinates of O'Connor et al. (1989) / van Dijk (1983), which the companion paper used, are not
available here (research/joint-models.md 4.4, "[unconfirmed]"). It is a plausible adult geometry
(ACL 41 mm, PCL 31 mm, femoral link 20 mm, tibial link 30 mm; femoral link about 33 deg to the
tibial plateau in extension) placed about the gait2392 epicondylar midpoint. The TF model uses it,
scaled by the subject's epicondylar width and placed at the subject's centre of rotation, only as
the prior of its fit (docs/method.md "The crossed four-bar TF model").
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike
from scipy.optimize import least_squares

from ..geometry.transforms import check_transform, invert_transform
from .base import CalibrationData, FloatArray, ModelError, TFFlexionUnreachable, TFModel
from .loo import LeaveOneOutTF


@dataclass(frozen=True)
class FourBarGeometry:
    """Cruciate attachments of a crossed four-bar knee (knee frame ``K``, reference pose).

    Attributes
    ----------
    acl_femur, pcl_femur : (2,) float
        Femoral attachments ``A`` and ``B`` (x anterior, y superior; any length unit).
    acl_tibia, pcl_tibia : (2,) float
        Tibial attachments ``C`` and ``D`` at the reference configuration (same frame, unit).
    source : str
        Where the numbers come from.
    """

    acl_femur: tuple[float, float]
    pcl_femur: tuple[float, float]
    acl_tibia: tuple[float, float]
    pcl_tibia: tuple[float, float]
    source: str = ""

    def points(self) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
        """``A, B, C, D`` as (2,) float arrays."""
        return tuple(
            np.asarray(p, dtype=float)
            for p in (self.acl_femur, self.pcl_femur, self.acl_tibia, self.pcl_tibia)
        )  # type: ignore[return-value]

    def as_vector(self) -> FloatArray:
        """(8,) float: ``A, B, C, D`` concatenated (the fit's unknowns)."""
        return np.concatenate(self.points())

    @classmethod
    def from_vector(cls, x: ArrayLike, source: str = "") -> FourBarGeometry:
        """Inverse of :meth:`as_vector`."""
        v = np.asarray(x, dtype=float).reshape(8)
        return cls(*(tuple(float(c) for c in v[2 * i : 2 * i + 2]) for i in range(4)),
                   source=source)  # type: ignore[arg-type]

    def lengths(self) -> dict[str, float]:
        """Link lengths: ``acl`` = |AC|, ``pcl`` = |BD|, ``femur`` = |AB|, ``tibia`` = |CD|."""
        A, B, C, D = self.points()
        return {
            "acl": float(np.linalg.norm(A - C)),
            "pcl": float(np.linalg.norm(B - D)),
            "femur": float(np.linalg.norm(A - B)),
            "tibia": float(np.linalg.norm(C - D)),
        }


#: Illustrative geometry about the gait2392 epicondylar midpoint, metres (module docstring).
DEFAULT_FOURBAR = FourBarGeometry(
    acl_femur=(-0.015, 0.005),
    pcl_femur=(0.002, -0.006),
    acl_tibia=(0.012, -0.026),
    pcl_tibia=(-0.018, -0.030),
    source="illustrative (not published): ACL 41 mm, PCL 31 mm, femoral link 20 mm, "
    "tibial link 30 mm, about the gait2392 epicondylar midpoint",
)


def _rot(theta_deg: FloatArray) -> FloatArray:
    """(n, 2, 2) rotation of the tibia in the femur: ``Rz(-theta)`` (flexion positive)."""
    a = -np.radians(theta_deg)
    c, s = np.cos(a), np.sin(a)
    return np.stack([np.stack([c, -s], -1), np.stack([s, c], -1)], -2)


def _cross_2d(u: FloatArray, v: FloatArray) -> FloatArray:
    return u[..., 0] * v[..., 1] - u[..., 1] * v[..., 0]


def _segments_cross(p1: FloatArray, p2: FloatArray, q1: FloatArray, q2: FloatArray) -> FloatArray:
    """(n,) bool: do segments p1-p2 and q1-q2 intersect (proper crossing)?"""
    d1 = _cross_2d(p2 - p1, q1 - p1)
    d2 = _cross_2d(p2 - p1, q2 - p1)
    d3 = _cross_2d(q2 - q1, p1 - q1)
    d4 = _cross_2d(q2 - q1, p2 - q1)
    return (d1 * d2 < 0) & (d3 * d4 < 0)


def _closure_batch(V: FloatArray, th: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
    """The linkages ``V`` (b, 4, 2) (rows ``A, B, C, D``) closed at flexions ``th`` (n,) deg, each
    in its reference assembly mode.

    Returns ``R`` (n, 2, 2), ``C'`` (b, n, 2) and ``h2`` (b, n): the squared half-chord of the two
    circles (negative where the linkage cannot close; ``C'`` then uses ``h = 0``).
    """
    A, B, C, D = V[:, 0], V[:, 1], V[:, 2], V[:, 3]
    L_a2 = np.sum((A - C) ** 2, axis=1)[:, None]
    L_p2 = np.sum((B - D) ** 2, axis=1)[:, None]
    R = _rot(th)
    c2 = B[:, None] - np.einsum("nij,bj->bni", R, D - C)  # centre of the second circle for C'
    d_vec = c2 - A[:, None]
    d = np.linalg.norm(d_vec, axis=2)
    d = np.where(d > 0, d, np.finfo(float).tiny)
    a = (d**2 + L_a2 - L_p2) / (2 * d)
    h2 = L_a2 - a**2
    e = d_vec / d[..., None]
    n = np.stack([-e[..., 1], e[..., 0]], axis=-1)
    # assembly mode of the reference: the side of the line A -> c2(0) on which C lies
    mode = np.where(_cross_2d(B - D + C - A, C - A) >= 0, 1.0, -1.0)[:, None, None]
    Cp = A[:, None] + a[..., None] * e + mode * np.sqrt(np.maximum(h2, 0.0))[..., None] * n
    return R, Cp, h2


def _closure(
    points: tuple[FloatArray, ...], th: FloatArray
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """One linkage ``(A, B, C, D)`` closed at ``th`` (n,) deg: ``R`` (n, 2, 2), ``C'`` (n, 2),
    ``h2`` (n,) (:func:`_closure_batch`)."""
    R, Cp, h2 = _closure_batch(np.stack(points)[None], th)
    return R, Cp[0], h2[0]


def fourbar_pose(geometry: FourBarGeometry, theta_deg: ArrayLike) -> tuple[FloatArray, FloatArray]:
    """Tibial pose of the four-bar knee at each flexion.

    Parameters
    ----------
    geometry : FourBarGeometry
        Attachments at the reference configuration (``theta = 0``), knee frame ``K``.
    theta_deg : (n,) float
        Knee flexion from the reference configuration (deg, positive in flexion).

    Returns
    -------
    R : (n, 2, 2) float
        Rotation of the tibia's copy of ``K`` in the femur's (``Rz(-theta)``).
    t : (n, 2) float
        Its translation (femur axes, the unit of ``geometry``); ``t = 0`` at ``theta = 0``.

    Raises
    ------
    ValueError
        If the linkage cannot close at some flexion (the circles do not meet), or is not
        crossed there (segments ``AC'`` and ``BD'`` do not intersect).
    """
    th = np.atleast_1d(np.asarray(theta_deg, dtype=float))
    pts = geometry.points()
    A, B, C, D = pts
    R, Cp, h2 = _closure(pts, th)
    if np.any(h2 < 0):
        raise ValueError(f"the four-bar cannot close at {th[h2 < 0][:5]} deg of flexion")
    t = Cp - np.einsum("nij,j->ni", R, C)
    Dp = Cp + np.einsum("nij,j->ni", R, D - C)
    crossed = _segments_cross(A, Cp, B, Dp)
    if not np.all(crossed):
        raise ValueError(
            f"the four-bar is not crossed at {th[~crossed][:5]} deg of flexion (the crossed "
            "branch is lost)"
        )
    return R, t


def instant_centre(geometry: FourBarGeometry, theta_deg: ArrayLike) -> FloatArray:
    """The crossing of the cruciates (instant centre of the four-bar) at each flexion.

    Parameters
    ----------
    geometry : FourBarGeometry
        Attachments at the reference configuration, knee frame ``K`` (femur ACS x-y).
    theta_deg : (n,) float
        Flexion from the reference configuration (deg, positive in flexion).

    Returns
    -------
    (n, 2) float
        The intersection of the lines ``A C'`` and ``B D'`` (femur's knee frame ``K``, the unit of
        ``geometry``).
    """
    R, t = fourbar_pose(geometry, theta_deg)
    A, B, C, D = geometry.points()
    Cp = t + np.einsum("nij,j->ni", R, C)
    Dp = t + np.einsum("nij,j->ni", R, D)
    u, v = Cp - A, Dp - B
    # A + s u = B + r v
    s = _cross_2d(B - A, v) / _cross_2d(u, v)
    return A + s[:, None] * u


def fourbar_translation_curves(geometry: FourBarGeometry, theta_deg: ArrayLike) -> FloatArray:
    """The four-bar's tibial translation at each flexion.

    Parameters
    ----------
    geometry : FourBarGeometry
        Attachments at the reference configuration, knee frame ``K``.
    theta_deg : (n,) float
        Flexion from the reference configuration (deg).

    Returns
    -------
    (n, 2) float
        ``t`` of :func:`fourbar_pose`: translation of the tibia's copy of ``K`` in femur axes
        (x anterior, y superior; the unit of ``geometry``), 0 at ``theta = 0``.
    """
    return fourbar_pose(geometry, theta_deg)[1]


# --------------------------------------------------------------------------------------------
# Least-squares fit of the attachments to measured planar poses
# --------------------------------------------------------------------------------------------
#: The fitted ligaments must cross at least this far (mm) from their attachments.
FOURBAR_CROSSING_MARGIN_MM = 2.0
#: Shortest femoral and tibial links as fractions of the prior's (:func:`fit_fourbar_attachments`).
FOURBAR_MIN_LINK_FRACTION = 0.25
#: Cap on the optimiser's function evaluations.
FOURBAR_MAX_NFEV = 3000
#: Weight of the validity penalties against the data residuals (both mm).
_VALIDITY_WEIGHT = 10.0


def _data_residuals_batch(
    X: FloatArray, th: FloatArray, p_ref: FloatArray, p: FloatArray
) -> FloatArray:
    """(b, 2 m) :func:`fourbar_point_residuals` of the linkages ``X`` (b, 8)."""
    V = X.reshape(-1, 4, 2)
    R, Cp, _ = _closure_batch(V, th)
    model = np.einsum("nij,j->ni", R, p_ref)[None] + Cp - np.einsum("nij,bj->bni", R, V[:, 2])
    return (model - p[None]).reshape(V.shape[0], -1)


def _smooth_hinge(z: FloatArray, tau: float = 0.5) -> FloatArray:
    """``max(0, z)`` with the kink rounded over ``0 < z < tau`` (mm): 0 for ``z <= 0``,
    ``z^2 / (2 tau)`` up to ``tau``, then ``z - tau / 2`` (continuous slope, so Gauss-Newton
    converges on an active penalty; exactly zero where the linkage is valid)."""
    return np.where(z <= 0.0, 0.0, np.where(z < tau, z * z / (2.0 * tau), z - 0.5 * tau))


def _validity_residuals_batch(X: FloatArray, th: FloatArray, margin: float,
                              min_links: tuple[float, float]) -> FloatArray:
    """(b, 5 g + 2) :func:`fourbar_validity_residuals` of the linkages ``X`` (b, 8)."""
    V = X.reshape(-1, 4, 2)
    A, B, C, D = V[:, 0], V[:, 1], V[:, 2], V[:, 3]
    R, Cp, h2 = _closure_batch(V, th)
    Dp = Cp + np.einsum("nij,bj->bni", R, D - C)
    u, w = Cp - A[:, None], Dp - B[:, None]
    den = _cross_2d(u, w)
    den = np.where(np.abs(den) > 1e-12, den, 1e-12)
    L_u, L_w = np.linalg.norm(u, axis=2), np.linalg.norm(w, axis=2)
    BA = (B - A)[:, None]
    s = _cross_2d(BA, w) / den * L_u  # mm along the ACL from A to the crossing
    r = _cross_2d(BA, u) / den * L_w  # mm along the PCL from B to the crossing
    out = [np.sqrt(np.maximum(-h2, 0.0))]
    for q, L in ((s, L_u), (r, L_w)):
        out += [_smooth_hinge(margin - q), _smooth_hinge(q - (L - margin))]
    links = [_smooth_hinge(min_links[0] - np.linalg.norm(A - B, axis=1))[:, None],
             _smooth_hinge(min_links[1] - np.linalg.norm(C - D, axis=1))[:, None]]
    return np.concatenate(out + links, axis=1)


def fourbar_point_residuals(
    x: ArrayLike, theta_deg: ArrayLike, point_ref: ArrayLike, points: ArrayLike
) -> FloatArray:
    """Model minus measured position of one tibial point at each pose (the fit's data term).

    Parameters
    ----------
    x : (8,) float
        Attachments ``A, B, C, D`` at the reference configuration (knee frame ``K``; mm).
    theta_deg : (m,) float
        Flexion of each pose from the reference configuration (deg).
    point_ref : (2,) float
        The tibial point at the reference configuration (``K``; mm).
    points : (m, 2) float
        Its measured positions at the poses (``K``; mm).

    Returns
    -------
    (2 m,) float
        ``(R p_ref + t) - p`` per pose (mm), the linkage closed with ``h = 0`` where it cannot
        close (:func:`fourbar_validity_residuals` penalises that).
    """
    th = np.atleast_1d(np.asarray(theta_deg, dtype=float))
    return _data_residuals_batch(
        np.asarray(x, dtype=float).reshape(1, 8), th, np.asarray(point_ref, dtype=float),
        np.asarray(points, dtype=float).reshape(-1, 2),
    )[0]


def fourbar_validity_residuals(
    x: ArrayLike,
    theta_deg: ArrayLike,
    margin: float = FOURBAR_CROSSING_MARGIN_MM,
    min_links: tuple[float, float] = (0.0, 0.0),
) -> FloatArray:
    """Penalties (mm) that are zero where the linkage closes, is crossed and is not degenerate.

    Parameters
    ----------
    x : (8,) float
        Attachments ``A, B, C, D`` (knee frame ``K``, reference configuration; mm).
    theta_deg : (g,) float
        Flexions from the reference configuration at which the linkage must be valid (deg).
    margin : float
        The ligaments must cross at least ``margin`` (mm) from either end of each.
    min_links : (float, float)
        Shortest femoral link ``|AB|`` and tibial link ``|CD|`` (mm): shorter links make the
        linkage a hinge (both ligaments through one point), not a four-bar.

    Returns
    -------
    (5 g + 2,) float
        Per flexion: ``sqrt(max(-h2, 0))`` (the closure deficit, mm); per flexion, four
        one-sided penalties ``max(0, margin - s)``, ``max(0, s - (L - margin))`` for the
        crossing point's distance ``s`` along the ACL (length ``L``) and along the PCL; then
        ``max(0, min_link - link)`` for the femoral and the tibial link (each ``max`` with its
        kink rounded over 0.5 mm, :func:`_smooth_hinge`).
    """
    th = np.atleast_1d(np.asarray(theta_deg, dtype=float))
    return _validity_residuals_batch(
        np.asarray(x, dtype=float).reshape(1, 8), th, float(margin), min_links
    )[0]


@dataclass(frozen=True)
class FourBarFit:
    """Result of :func:`fit_fourbar_attachments`.

    Attributes
    ----------
    geometry : FourBarGeometry
        Fitted attachments (knee frame ``K``, reference configuration, mm).
    rms_mm : float
        RMS of the data residuals (mm) at the fit poses.
    singular_values : (8,) float
        Singular values of the Jacobian of the DATA residuals (mm per mm, descending; zeros
        padded where there are fewer residuals than unknowns) at the solution: the number of
        clearly non-zero values is the number of attachment directions the poses determine.
    success : bool
        The optimiser's convergence flag.
    """

    geometry: FourBarGeometry
    rms_mm: float
    singular_values: FloatArray
    success: bool


def fit_fourbar_attachments(
    theta_deg: ArrayLike,
    point_ref: ArrayLike,
    points: ArrayLike,
    prior: FourBarGeometry,
    weight: float,
    *,
    valid_theta_deg: ArrayLike | None = None,
    x0: ArrayLike | None = None,
) -> FourBarFit:
    """Least-squares attachments of a crossed four-bar, Tikhonov-regularised towards a prior.

    Minimises ``sum_k |p_model(theta_k) - p_k|^2 + weight^2 |x - x_prior|^2`` (mm^2), plus the
    validity penalties (:func:`fourbar_validity_residuals`, weight 10), over the
    eight attachment coordinates ``x`` with :func:`scipy.optimize.least_squares` (TRF), starting
    from ``x0`` (default: the prior).

    Parameters
    ----------
    theta_deg : (m,) float
        Flexion of each fit pose from the reference configuration (deg).
    point_ref : (2,) float
        A tibial point at the reference configuration (``K``; mm).
    points : (m, 2) float
        Its measured positions at the fit poses (``K``; mm).
    prior : FourBarGeometry
        The geometry the fit is pulled towards (``K``, reference configuration, mm).
    weight : float
        Dimensionless prior weight (>= 0): ``0`` is the plain least-squares fit (determined only
        with ``m >= 4`` poses; with fewer, the solution is the one the optimiser reaches from
        ``x0`` in the family of exact fits).
    valid_theta_deg : (g,) float, optional, keyword-only
        Flexions from the reference (deg) where the linkage must close and be crossed
        (:func:`fourbar_validity_residuals`, weighted 10 against the data); default the fit
        poses and the reference.
    x0 : (8,) float, optional, keyword-only
        Start of the optimiser.

    Returns
    -------
    FourBarFit

    Notes
    -----
    With the rotation of every pose given (the driving flexion), one pose gives two residuals:
    4 poses besides the reference give 8 residuals for the 8 unknowns (the finite Burmester
    solutions of the two dyads), 3 poses leave a 2-dimensional family of exact fits.
    """
    if not np.isfinite(weight) or weight < 0:
        raise ValueError(f"weight must be finite and >= 0, got {weight!r}")
    th = np.atleast_1d(np.asarray(theta_deg, dtype=float))
    p_ref = np.asarray(point_ref, dtype=float).reshape(2)
    p = np.asarray(points, dtype=float).reshape(-1, 2)
    if p.shape[0] != th.shape[0]:
        raise ValueError(f"points must have shape ({th.shape[0]}, 2), got {p.shape}")
    x_prior = prior.as_vector()
    grid = (np.concatenate([[0.0], th]) if valid_theta_deg is None
            else np.atleast_1d(np.asarray(valid_theta_deg, dtype=float)))
    lengths = prior.lengths()
    min_links = (FOURBAR_MIN_LINK_FRACTION * lengths["femur"],
                 FOURBAR_MIN_LINK_FRACTION * lengths["tibia"])

    def batch(X: FloatArray) -> FloatArray:  # (b, 8) -> (b, residuals)
        return np.concatenate([
            _data_residuals_batch(X, th, p_ref, p),
            _VALIDITY_WEIGHT * _validity_residuals_batch(X, grid, FOURBAR_CROSSING_MARGIN_MM,
                                                         min_links),
            weight * (X - x_prior),
        ], axis=1)

    def jac(x: FloatArray) -> FloatArray:  # forward differences, all columns in one batch
        h = 1e-7 * np.maximum(1.0, np.abs(x))
        F = batch(np.vstack([x, x + np.diag(h)]))
        return ((F[1:] - F[0]) / h[:, None]).T

    start = x_prior if x0 is None else np.asarray(x0, dtype=float).reshape(8)
    sol = least_squares(lambda x: batch(x[None])[0], start, jac=jac, method="trf",
                        xtol=1e-10, ftol=1e-10, gtol=1e-10, max_nfev=FOURBAR_MAX_NFEV)
    m = th.shape[0]
    J = sol.jac[: 2 * m]
    sv = np.zeros(8)
    s = np.linalg.svd(J, compute_uv=False)
    sv[: s.size] = s[:8]
    data = sol.fun[: 2 * m]
    return FourBarFit(
        geometry=FourBarGeometry.from_vector(sol.x, source="least squares"),
        rms_mm=float(np.sqrt(np.mean(data**2))) if m else 0.0,
        singular_values=sv,
        success=bool(sol.success),
    )


# --------------------------------------------------------------------------------------------
# The TF model
# --------------------------------------------------------------------------------------------
#: Epicondylar width (mm) for which :data:`DEFAULT_FOURBAR` is taken to hold (an assumption
#: stated, not a source value: a typical adult transepicondylar width); the prior is scaled by
#: the subject's width over this one.
FOURBAR_REFERENCE_WIDTH_MM = 80.0

#: Default prior weight (dimensionless) of the ``fourbar`` fit, chosen by the leave-one-pose-out
#: error on the synthetic cohort (docs/method.md "The crossed four-bar";
#: tests/benchmarks/bench_fourbar.py).
FOURBAR_PRIOR_WEIGHT = 0.03

#: TF flexion range (deg) over which a calibrated linkage must close and stay crossed.
FOURBAR_CHECK_RANGE_DEG = (-10.0, 120.0)


def _planar_lift(R2: FloatArray, t2: FloatArray) -> FloatArray:
    """(n, 4, 4): rotation about z ``R2`` (n, 2, 2) and translation ``t2`` (n, 2) in x-y."""
    n = R2.shape[0]
    P = np.zeros((n, 4, 4))
    P[:, :2, :2] = R2
    P[:, 2, 2] = P[:, 3, 3] = 1.0
    P[:, :2, 3] = t2
    return P


def finite_centre_2d(R2: FloatArray, p_from: FloatArray, p_to: FloatArray) -> FloatArray:
    """The fixed point of the planar motion ``p -> R2 p + t`` taking ``p_from`` to ``p_to``.

    Parameters
    ----------
    R2 : (2, 2) float
        The motion's rotation; must not be the identity (a pure translation has no centre).
    p_from, p_to : (2,) float
        One point before and after the motion (any one frame and unit).

    Returns
    -------
    (2,) float
        ``c`` with ``R2 (p_from - c) + c = p_to`` (same frame and unit).
    """
    return np.linalg.solve(np.eye(2) - R2, p_to - R2 @ p_from)


def fourbar_prior(data: CalibrationData, placement: str = "centre") -> FourBarGeometry:
    """The prior geometry of one subject (knee frame ``K`` = femur ACS, mm, at EOS_0).

    :data:`DEFAULT_FOURBAR` (m) in mm, scaled by ``s = W / FOURBAR_REFERENCE_WIDTH_MM`` with
    ``W`` the subject's epicondylar width (femur landmarks, mm), and posed at the measured
    extension flexion ``theta_0`` by its own kinematics (the tibial attachments move with the
    generic tibia from 0 deg to ``theta_0``).

    Parameters
    ----------
    data : CalibrationData
        The subject's measured poses, femur landmarks and ACS frames.
    placement : {"centre", "epicondyles"}
        ``'centre'`` (default): the whole linkage translated so that its finite centre of rotation
        between the measured flexions of the two calibration poses (EOS_0, EOS_90) is the
        subject's (of the tibia ACS origin's motion between those poses, femur ACS x-y): the
        generic shape, placed where the subject's knee turns. Uses the calibration poses only.
        ``'epicondyles'``: as the generic model has it, about the epicondyle midpoint.

    Returns
    -------
    FourBarGeometry
        Attachments in ``K`` (mm) at the extension pose; ``source`` records scale and shift.

    Raises
    ------
    ModelError
        ``'centre'`` with calibration poses less than 5 deg of flexion apart.
    """
    if placement not in ("centre", "epicondyles"):
        raise ValueError(f"placement must be 'centre' or 'epicondyles', got {placement!r}")
    width = float(np.linalg.norm(data.landmark("femur", "lateral_epicondyle")
                                 - data.landmark("femur", "medial_epicondyle")))
    s = 1e3 * width / FOURBAR_REFERENCE_WIDTH_MM
    A, B, C, D = (s * q for q in DEFAULT_FOURBAR.points())
    generic = FourBarGeometry(tuple(A), tuple(B), tuple(C), tuple(D))  # type: ignore[arg-type]
    i0, i1 = data.i_ext, data.i_flex
    th0, th1 = float(data.tf_flexion_deg[i0]), float(data.tf_flexion_deg[i1])
    R, t = fourbar_pose(generic, [th0, th1])
    C0, D0 = R[0] @ C + t[0], R[0] @ D + t[0]
    v = np.zeros(2)
    if placement == "centre" and abs(th1 - th0) < 5.0:
        raise ModelError(
            f"TF model 'fourbar': the calibration poses differ by {abs(th1 - th0):.1f} deg of "
            "flexion, too little to place the prior at the knee's centre of rotation"
        )
    if placement == "centre":
        pts = tibia_points_in_knee_frame(data)[:, :2]
        R01 = R[1] @ R[0].T  # the rotation from th0 to th1, Rz(-(th1 - th0))
        subject = finite_centre_2d(R01, pts[i0], pts[i1])
        p = np.zeros(2)  # any point of the generic tibia: its path gives the generic's centre
        generic_c = finite_centre_2d(R01, R[0] @ p + t[0], R[1] @ p + t[1])
        v = subject - generic_c
    return FourBarGeometry(*(tuple(q + v) for q in (A, B, C0, D0)),  # type: ignore[arg-type]
                           source=f"DEFAULT_FOURBAR x {s / 1e3:.4f} (epicondylar width "
                           f"{width:.1f} mm / {FOURBAR_REFERENCE_WIDTH_MM:g} mm), placed by "
                           f"{placement} (shift {v[0]:.2f}, {v[1]:.2f} mm)")


def tibia_points_in_knee_frame(data: CalibrationData) -> FloatArray:
    """The tibia ACS origin at each measured pose, in the femur ACS.

    Parameters
    ----------
    data : CalibrationData
        ``T_femur_tibia`` (k, 4, 4), ``T_femur_acs`` and ``T_tibia_acs`` (mesh frames, mm).

    Returns
    -------
    (k, 3) float
        Points in the femur ACS (the knee frame ``K``; mm).
    """
    o_t = data.T_tibia_acs[:, 3]
    T_acs_femur = invert_transform(data.T_femur_acs)
    return np.einsum("ij,njk,k->ni", T_acs_femur, data.T_femur_tibia, o_t)[:, :3]


class TFFourBar(TFModel):
    """Crossed four-bar TF knee fitted to the subject's TF poses (one fit; see the module).

    ``T_femur_tibia(theta) = K @ P(theta - theta_0) @ inv(K) @ T_0`` with ``K`` the femur ACS
    (femur mesh frame, mm), ``P`` the linkage's planar pose (rotation ``Rz(-(theta - theta_0))``
    about the femur ACS z, translation in its x-y plane) and ``T_0`` the measured extension pose
    at flexion ``theta_0``: EOS_0 is reproduced exactly, the JCS flexion equals the driving
    flexion exactly, adduction and internal rotation keep their EOS_0 values (a planar knee).

    Parameters
    ----------
    geometry : FourBarGeometry
        Attachments in ``K`` at the reference configuration (mm).
    T_femur_acs : (4, 4) float
        ``K``: the femur ACS in the femur mesh frame.
    T_femur_tibia_ref : (4, 4) float
        The measured tibia at the extension pose (femur mesh frame, mm).
    theta_ref_deg : float
        Its measured TF flexion (deg).
    prior : FourBarGeometry or None
        The prior the fit was pulled towards (kept for models.json).
    weight : float
        The prior weight used.
    singular_values : (8,) float or None
        Of the data Jacobian at the fit (mm/mm).
    rms_mm : float
        Data residual RMS at the fit poses (mm).
    """

    name = "fourbar"

    def __init__(
        self,
        geometry: FourBarGeometry,
        T_femur_acs: ArrayLike,
        T_femur_tibia_ref: ArrayLike,
        theta_ref_deg: float,
        *,
        prior: FourBarGeometry | None = None,
        weight: float = FOURBAR_PRIOR_WEIGHT,
        singular_values: ArrayLike | None = None,
        rms_mm: float = float("nan"),
    ) -> None:
        self.geometry = geometry
        self.K = check_transform(T_femur_acs, "T_femur_acs")
        self.T_femur_tibia_ref = check_transform(T_femur_tibia_ref, "T_femur_tibia_ref")
        self.theta_ref_deg = float(theta_ref_deg)
        self.prior = prior
        self.weight = float(weight)
        self.singular_values = (None if singular_values is None
                                else np.asarray(singular_values, dtype=float))
        self.rms_mm = float(rms_mm)
        self._post = invert_transform(self.K) @ self.T_femur_tibia_ref

    def planar_pose(self, tf_flexion_deg: ArrayLike) -> FloatArray:
        """``P`` (n, 4, 4): the tibia's copy of ``K`` in the femur's (mm)."""
        th = np.atleast_1d(np.asarray(tf_flexion_deg, dtype=float))
        try:
            R, t = fourbar_pose(self.geometry, th - self.theta_ref_deg)
        except ValueError as exc:
            raise TFFlexionUnreachable(f"TF model 'fourbar': {exc}") from None
        return _planar_lift(R, t)

    def pose(self, tf_flexion_deg: ArrayLike) -> FloatArray:
        return self.K @ self.planar_pose(tf_flexion_deg) @ self._post

    @classmethod
    def calibrate(
        cls, data: CalibrationData, *, fourbar_prior_weight: float = FOURBAR_PRIOR_WEIGHT,
        fourbar_prior_placement: str = "centre", **options: Any,
    ) -> TFFourBar:
        """Fit the attachments to every pose of ``data`` (the extension pose is the reference).

        Parameters
        ----------
        data : CalibrationData
            Landmarks femur.medial_epicondyle / lateral_epicondyle (prior scale) and the TF
            poses; the data term is the tibia ACS origin in the femur ACS x-y plane at every
            pose other than the extension pose.
        fourbar_prior_weight : float, keyword-only
            Prior weight (:func:`fit_fourbar_attachments`).
        fourbar_prior_placement : {'centre', 'epicondyles'}, keyword-only
            Where the prior linkage sits (:func:`fourbar_prior`).

        Raises
        ------
        ModelError
            If the fitted linkage does not close, or is not crossed, over
            :data:`FOURBAR_CHECK_RANGE_DEG`.
        """
        prior = fourbar_prior(data, fourbar_prior_placement)
        pts = tibia_points_in_knee_frame(data)[:, :2]
        i0 = data.i_ext
        others = [i for i in range(len(data.pose_names)) if i != i0]
        th0 = float(data.tf_flexion_deg[i0])
        lo, hi = FOURBAR_CHECK_RANGE_DEG
        fit = fit_fourbar_attachments(
            data.tf_flexion_deg[others] - th0, pts[i0], pts[others], prior, fourbar_prior_weight,
            valid_theta_deg=np.arange(lo, hi + 0.5, 10.0) - th0,
        )
        model = cls(fit.geometry, data.T_femur_acs, data.T_femur_tibia[i0], th0, prior=prior,
                    weight=fourbar_prior_weight, singular_values=fit.singular_values,
                    rms_mm=fit.rms_mm)
        try:
            fourbar_pose(fit.geometry, np.arange(lo, hi + 0.5, 1.0) - th0)
        except ValueError as exc:
            raise ModelError(
                f"TF model 'fourbar': the fitted linkage fails over {lo:g}..{hi:g} deg ({exc}); "
                "a larger models fourbar prior weight keeps it nearer the generic geometry"
            ) from None
        return model

    def params(self) -> dict[str, Any]:
        def pts(g: FourBarGeometry) -> dict[str, list[float]]:
            return {k: list(getattr(g, k)) for k in
                    ("acl_femur", "pcl_femur", "acl_tibia", "pcl_tibia")}

        return {
            "frame": "femur ACS (x anterior, y to the hip, z lateral), mm, at the extension pose",
            "attachments_mm": pts(self.geometry),
            "link_lengths_mm": self.geometry.lengths(),
            "prior_mm": None if self.prior is None else pts(self.prior),
            "prior_source": None if self.prior is None else self.prior.source,
            "prior_weight": self.weight,
            "singular_values": (None if self.singular_values is None
                                else self.singular_values.tolist()),
            "rms_mm": self.rms_mm,
            "T_femur_acs": self.K.tolist(),
            "T_femur_tibia_ref": self.T_femur_tibia_ref.tolist(),
            "theta_ref_deg": self.theta_ref_deg,
        }

    @classmethod
    def from_params(cls, params: dict[str, Any]) -> TFFourBar:
        def geo(d: dict[str, Any], source: str = "") -> FourBarGeometry:
            return FourBarGeometry(*(tuple(d[k]) for k in
                                     ("acl_femur", "pcl_femur", "acl_tibia", "pcl_tibia")),
                                   source=source)  # type: ignore[arg-type]

        prior = params.get("prior_mm")
        return cls(
            geo(params["attachments_mm"], "least squares"), params["T_femur_acs"],
            params["T_femur_tibia_ref"], params["theta_ref_deg"],
            prior=None if prior is None else geo(prior, params.get("prior_source") or ""),
            weight=params["prior_weight"], singular_values=params.get("singular_values"),
            rms_mm=params.get("rms_mm", float("nan")),
        )


class TFFourBarLeaveOneOut(LeaveOneOutTF):
    """``fourbar``: :class:`TFFourBar` fitted to all poses, evaluated leave-one-pose-out (the
    fit uses the evaluation poses; :mod:`kneepipe.models.loo`)."""

    fit = TFFourBar
