"""Predicted uncertainty of the trochlear and condylar axes, for an honest axis warning.

Everything is in the FEMUR MESH FRAME (mm); angles in files and results are in degrees.
Nothing here opens a file or runs the selection: the caller re-runs its own contact selection
and facet fit at the poses :func:`sigma_point_poses` gives and hands the facet centres back.

Two sources of axis error are propagated, each into a covariance of the facet centres:

(A) **Registration.** The facing bone's relative pose at the axis's pose is perturbed by
    +/- 1 SD about each of three orthogonal rotation axes (through the bone's vertex centroid)
    and along each of three translations (:func:`sigma_point_poses`; the register stage's
    ``uncertainty.rotation_sd_deg`` and ``translation_sd_mm`` are the LARGEST principal SDs, so
    an isotropic set is a conservative stand-in for the full covariance). The selection and the
    fit are re-run at each of the 12 poses; half the difference of each +/- pair is that
    axis's linearised response (central differences, :func:`covariance_from_sigma_points`).
    Selection is discontinuous in the pose (patch boundaries, the area rule), and a central
    difference over +/- 1 SD sees those jumps where a derivative would not.
(B) **The fit, with correlated residuals** (:func:`facet_centre_covariance`). A facet's
    residuals about its cylinder are correlated along the patch (mesh faceting, the surface
    not being exactly the fitted surface of revolution), so the Gauss-Newton covariance of
    the fit, which assumes independent residuals, is several times too small. The residuals'
    spatial autocorrelation is modelled as ``f exp(-d^2 / (2 l^2))`` (a white nugget ``1 -
    f`` and a Gaussian correlated part; :func:`residual_correlation`) and the centre covariance
    is the sandwich ``H^-1 J^T W Sigma W J H^-1``.

:func:`axis_error_sd` turns a covariance of the two centres into predicted RMS errors in the
units of the axis targets (direction deg, facet centre mm, line mm), and :func:`axis_warning`
gives the probability that the axis misses the 2 deg / 1 mm tolerance
(:func:`miss_probability`), and :func:`axis_warning` words a warning above a chosen one.

Measured (``tests/benchmarks/bench_axis_uncertainty.py`` on the 100-subject cohort, seed 11,
registered poses; factors and threshold chosen on S001-S050, figures held out on S051-S100):
the registration SDs need a factor :data:`K_REGISTRATION` (1.06: median realised patella
rotation error at EOS_0 / EOS_90 over the SD, 1.63, against the isotropic sigma-point model's
median angle, 1.54 SD); the correlation-aware fit covariance over-predicts the error against
the truth about six-fold (the residual field it sees, the patch's misfit to a surface of
revolution, is shared by the truth's fit of the same surface), so it takes
:data:`K_FIT` (0.17). With P(miss) > :data:`P_WARN` (0.2), A+B OR the stage's existing
warnings and registration flags left, held out, 0 of 27 EFC misses of 2 deg / 1 mm unwarned
(today 5) and 5 of 21 FFC misses (today 13), at false alarms on 18 of 23 good EFC axes (today
10) and 17 of 29 good FFC axes (today 6); every gross failure warned. The predicted error
ranks the realised EFC error well (Spearman 0.73) but the FFC error poorly (0.26): the FFC's
remaining misses come from the constrained circle fits of short distal arcs, whose radius
differs from the truth's by several of its SDs, which neither source here explains.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.spatial import cKDTree

from ..geometry.fits import HUBER_K
from ..geometry.transforms import axis_angle_matrix
from .axes import CONSTRAINED_RADIUS_DEGREE, FacetFit, sagittal_points

FloatArray = NDArray[np.float64]

#: Factor of the register stage's rotation and translation SDs (calibrated, module docstring).
K_REGISTRATION = 1.06
#: Factor of the correlation-aware fit SD (calibrated, module docstring).
K_FIT = 0.17
#: Warn when the predicted probability of missing 2 deg / 1 mm exceeds this.
P_WARN = 0.2
#: Number of sigma points of :func:`sigma_point_poses`: +/- each of 3 rotations, 3 translations.
N_SIGMA_POINTS = 12
#: Correlation lengths (mm) among which :func:`residual_correlation` chooses.
CORRELATION_LENGTHS_MM: tuple[float, ...] = tuple(np.round(np.geomspace(0.5, 12.0, 22), 3))
#: :func:`residual_correlation` fits the correlogram up to the first lag whose correlation is
#: below this (its head, where the fit's absorption of long wavelengths biases it least).
HEAD_CORRELATION = 0.3
#: Largest number of patch points used for the correlated part of the sandwich covariance
#: (a random subsample beyond it; the correlated part does not depend on the point density).
MAX_SANDWICH_POINTS = 1000


def sigma_point_poses(
    T_femur_bone: ArrayLike,
    centre_bone_mm: ArrayLike,
    rotation_sd_deg: float,
    translation_sd_mm: float,
) -> FloatArray:
    """Perturbed relative poses of a bone: +/- 1 SD about and along each femur-frame axis.

    Parameters
    ----------
    T_femur_bone : (4, 4) float
        Pose of the facing bone (patella or tibia) in the femur mesh frame (mm).
    centre_bone_mm : (3,) float
        Centre of the rotations in the bone's own mesh frame (mm): its vertex centroid, the
        point whose SD the register stage reports as ``translation_sd_mm``.
    rotation_sd_deg : float
        Rotation SD (deg), applied about each axis of the femur frame in turn (right-handed,
        active: the bone turns about the centre, the femur stays).
    translation_sd_mm : float
        Translation SD (mm) of the centre, applied along each femur-frame axis in turn.

    Returns
    -------
    (12, 4, 4) float
        ``T_femur_bone`` perturbed, in the order ``+rx, -rx, +ry, -ry, +rz, -rz, +tx, -tx,
        +ty, -ty, +tz, -tz`` (pairs: :func:`covariance_from_sigma_points`).

    Raises
    ------
    ValueError
        A pose that is not (4, 4), or a negative or non-finite SD.
    """
    T = np.asarray(T_femur_bone, dtype=float)
    if T.shape != (4, 4):
        raise ValueError(f"T_femur_bone must be (4, 4), got {T.shape}")
    for name, v in (("rotation_sd_deg", rotation_sd_deg), ("translation_sd_mm", translation_sd_mm)):
        if not (np.isfinite(v) and v >= 0):
            raise ValueError(f"{name} must be finite and >= 0, got {v}")
    c_femur = T[:3, :3] @ np.asarray(centre_bone_mm, dtype=float) + T[:3, 3]
    out = np.repeat(T[None], N_SIGMA_POINTS, axis=0)
    eye = np.eye(3)
    for i in range(3):
        for j, sign in enumerate((1.0, -1.0)):
            R = axis_angle_matrix(eye[i], sign * np.radians(rotation_sd_deg))
            D = np.eye(4)
            D[:3, :3] = R
            D[:3, 3] = c_femur - R @ c_femur
            out[2 * i + j] = D @ T
            out[6 + 2 * i + j, :3, 3] = T[:3, 3] + sign * translation_sd_mm * eye[i]
    return out


def covariance_from_sigma_points(values: ArrayLike, *, pairs: int | None = None) -> FloatArray:
    """Covariance of a quantity from its values at +/- sigma-point pairs (central differences).

    Parameters
    ----------
    values : (2 k, m) float
        The quantity (e.g. two facet centres stacked, m = 6, mm) at the sigma points, in
        +/- pairs (rows ``2 i`` and ``2 i + 1``; :func:`sigma_point_poses`).
    pairs : int, optional
        Use only the first ``pairs`` pairs (e.g. 3: the rotations alone). Default: all.

    Returns
    -------
    (m, m) float
        ``sum_i d_i d_i^T`` with ``d_i = (v_{2i} - v_{2i+1}) / 2``: the linearised covariance
        for independent unit-SD perturbations along the sigma axes (units of ``values``
        squared).

    Raises
    ------
    ValueError
        An odd number of rows or non-finite values.
    """
    v = np.asarray(values, dtype=float)
    if v.ndim != 2 or len(v) % 2 or not np.all(np.isfinite(v)):
        raise ValueError(f"values must be a finite (2 k, m) array, got shape {v.shape}")
    d = 0.5 * (v[0::2] - v[1::2])
    if pairs is not None:
        d = d[:pairs]
    return d.T @ d


@dataclass(frozen=True)
class AxisErrorSD:
    """Predicted RMS errors of one axis (the quantities the 2 deg / 1 mm target is set on).

    Attributes
    ----------
    direction_deg : float
        RMS angle between the estimated and the true medial-to-lateral direction (deg).
    centre_mm : float
        RMS displacement of the worse of the two facet centres (mm).
    line_mm : float
        RMS offset of the axis line, perpendicular to it, at the worse facet centre (mm).
    """

    direction_deg: float
    centre_mm: float
    line_mm: float

    def ratio(self, tolerance_deg: float = 2.0, tolerance_mm: float = 1.0) -> float:
        """Largest predicted RMS error in units of its tolerance (direction or centre)."""
        return max(self.direction_deg / tolerance_deg, self.centre_mm / tolerance_mm)


def axis_error_sd(
    medial_centre: ArrayLike, lateral_centre: ArrayLike, covariance: ArrayLike
) -> AxisErrorSD:
    """Predicted RMS direction, centre and line errors of an axis from its centres' covariance.

    Parameters
    ----------
    medial_centre, lateral_centre : (3,) float
        The axis's facet centres (femur mesh frame, mm).
    covariance : (6, 6) float
        Covariance of ``(medial_centre, lateral_centre)`` stacked (mm^2).

    Returns
    -------
    AxisErrorSD
        Linear propagation: with ``L = |lateral - medial|`` and ``P`` the projector normal to
        the axis, the direction's angular variance is ``tr(P (C_mm + C_ll - C_ml - C_lm) P)
        / L^2`` (rad^2), a centre's ``tr(C_cc)`` and the line's at a centre ``tr(P C_cc P)``.
    """
    m = np.asarray(medial_centre, dtype=float)
    lat = np.asarray(lateral_centre, dtype=float)
    C = np.asarray(covariance, dtype=float)
    if C.shape != (6, 6):
        raise ValueError(f"covariance must be (6, 6), got {C.shape}")
    d = lat - m
    length = float(np.linalg.norm(d))
    if not length > 0:
        raise ValueError("medial and lateral centres coincide")
    a = d / length
    P = np.eye(3) - np.outer(a, a)
    Cmm, Cll, Cml = C[:3, :3], C[3:, 3:], C[:3, 3:]
    Cd = Cmm + Cll - Cml - Cml.T
    direction = np.sqrt(max(np.trace(P @ Cd @ P), 0.0)) / length
    centre = np.sqrt(max(np.trace(Cmm), np.trace(Cll), 0.0))
    line = np.sqrt(max(np.trace(P @ Cmm @ P), np.trace(P @ Cll @ P), 0.0))
    return AxisErrorSD(float(np.degrees(direction)), float(centre), float(line))


def axis_error_from_sources(
    medial_centre: ArrayLike,
    lateral_centre: ArrayLike,
    *,
    sigma_centres: ArrayLike | None = None,
    fit_covariances: tuple[ArrayLike, ArrayLike] | None = None,
    k_registration: float = K_REGISTRATION,
    k_fit: float = K_FIT,
) -> AxisErrorSD:
    """Predicted RMS errors of an axis from (A) sigma-point centres and (B) fit covariances.

    Parameters
    ----------
    medial_centre, lateral_centre : (3,) float
        The axis's facet centres at the registered poses (femur mesh frame, mm).
    sigma_centres : (2 k, 6) float, optional
        Both centres stacked (medial, lateral) after the selection and fit re-run at each
        sigma point of :func:`sigma_point_poses` (+/- pairs, mm). None: (A) left out.
    fit_covariances : ((3, 3), (3, 3)) float, optional
        The medial and lateral facet-centre covariances of (B)
        (:attr:`FitCentreCovariance.correlated`, mm^2), independent of each other. None: left
        out.
    k_registration, k_fit : float
        Factors of the registration SDs (A) and of the fit SDs (B), calibrated on a cohort
        (the covariances are scaled by their squares); default :data:`K_REGISTRATION`,
        :data:`K_FIT`.

    Returns
    -------
    AxisErrorSD
        Of ``k_registration^2 C_A + k_fit^2 C_B`` (:func:`axis_error_sd`).
    """
    C = np.zeros((6, 6))
    if sigma_centres is not None:
        C += k_registration**2 * covariance_from_sigma_points(sigma_centres)
    if fit_covariances is not None:
        C[:3, :3] += k_fit**2 * np.asarray(fit_covariances[0], dtype=float)
        C[3:, 3:] += k_fit**2 * np.asarray(fit_covariances[1], dtype=float)
    return axis_error_sd(medial_centre, lateral_centre, C)


def miss_probability(
    sd: AxisErrorSD, *, tolerance_deg: float = 2.0, tolerance_mm: float = 1.0
) -> float:
    """Probability that an axis misses its tolerance under its predicted Gaussian errors.

    Parameters
    ----------
    sd : AxisErrorSD
        Predicted RMS errors (:func:`axis_error_sd`).
    tolerance_deg, tolerance_mm : float
        The axis targets: direction (deg) and worst facet centre (mm).

    Returns
    -------
    float
        ``1 - (1 - P_dir) (1 - P_centre)``: the direction error taken as a 2-D isotropic angle
        (Rayleigh, ``P_dir = exp(-t^2 / (2 s^2))`` with ``s = direction_deg / sqrt(2)``), the
        worse centre's as a 3-D isotropic displacement (chi with 3 degrees of freedom, ``s =
        centre_mm / sqrt(3)``), the two independent.
    """
    from scipy.stats import chi2

    s_dir = max(sd.direction_deg / np.sqrt(2.0), 1e-12)
    s_c = max(sd.centre_mm / np.sqrt(3.0), 1e-12)
    p_dir = float(np.exp(-0.5 * (tolerance_deg / s_dir) ** 2))
    p_c = float(chi2.sf((tolerance_mm / s_c) ** 2, 3))
    return 1.0 - (1.0 - p_dir) * (1.0 - p_c)


def axis_warning(
    axis: str,
    sd: AxisErrorSD,
    *,
    p_warn: float,
    tolerance_deg: float = 2.0,
    tolerance_mm: float = 1.0,
) -> str | None:
    """A warning when an axis more likely than ``p_warn`` misses its tolerance.

    Parameters
    ----------
    axis : str
        Axis name (``"efc"``, ...), the start of the message.
    sd : AxisErrorSD
        Predicted RMS errors (:func:`axis_error_sd`).
    p_warn : float
        Largest accepted :func:`miss_probability` (e.g. 0.2).
    tolerance_deg, tolerance_mm : float
        The axis targets (deg, mm).

    Returns
    -------
    str or None
        ``"<axis>: predicted RMS error ..."``, or None when within the threshold.
    """
    p = miss_probability(sd, tolerance_deg=tolerance_deg, tolerance_mm=tolerance_mm)
    if p <= p_warn:
        return None
    return (
        f"{axis}: predicted RMS error {sd.direction_deg:.1f} deg / {sd.centre_mm:.1f} mm "
        f"(facet centre; line {sd.line_mm:.1f} mm): a {p:.0%} chance of missing "
        f"{tolerance_deg:g} deg / {tolerance_mm:g} mm; the axis is poorly pinned by its poses "
        "and patches"
    )


# ------------------------------------------------------------------------------------------
# (B) the fit with correlated residuals
# ------------------------------------------------------------------------------------------
def residual_correlation(
    points: ArrayLike,
    residuals: ArrayLike,
    *,
    lengths_mm: tuple[float, ...] = CORRELATION_LENGTHS_MM,
    bin_mm: float = 0.5,
    max_points: int = 1000,
    seed: int = 0,
) -> tuple[float, float]:
    """Correlated fraction and length of a patch's residual field (Gaussian model).

    Parameters
    ----------
    points : (n, 3) float
        Patch points (mm).
    residuals : (n,) float
        Their residuals about the fitted surface (mm).
    lengths_mm : tuple of float
        Candidate correlation lengths (mm).
    bin_mm : float
        Lag bin width (mm) of the empirical correlogram.
    max_points : int
        Random subsample size beyond which the correlogram is estimated on a subsample.
    seed : int
        Seed of that subsample (deterministic).

    Returns
    -------
    fraction : float
        ``f`` in [0, 1]: the correlated share of the residual variance.
    length_mm : float
        ``l`` (mm) of ``rho(d) = f exp(-d^2 / (2 l^2))`` for ``d > 0``.

    Notes
    -----
    The correlogram ``c(d) = mean(r_i r_j) / mean(r^2)`` over point pairs binned by distance,
    from the first bin above 0 up to the first lag where ``c < HEAD_CORRELATION``; for each
    ``l`` the ``f`` of least squares (weighted by the pair counts) in closed form, the ``l`` of
    smallest residual kept. A fit absorbs the long wavelengths of the residual field, so the
    correlogram's tail is biased low; on synthetic fields of known length (the unit test) the
    head gives the length within about 25 %.
    """
    p = np.asarray(points, dtype=float)
    r = np.asarray(residuals, dtype=float)
    if len(p) != len(r) or len(p) < 10:
        raise ValueError("points and residuals must have the same length, at least 10")
    if len(p) > max_points:
        pick = np.random.default_rng(seed).choice(len(p), max_points, replace=False)
        p, r = p[pick], r[pick]
    var = float(np.mean(r**2))
    if not var > 0:
        return 0.0, float(lengths_mm[0])
    tree = cKDTree(p)
    pairs = tree.query_pairs(3.0 * max(lengths_mm), output_type="ndarray")
    if len(pairs) == 0:
        return 0.0, float(lengths_mm[0])
    d = np.linalg.norm(p[pairs[:, 0]] - p[pairs[:, 1]], axis=1)
    prod = r[pairs[:, 0]] * r[pairs[:, 1]]
    b = np.floor(d / bin_mm).astype(int)
    keep = b >= 1  # the first bin holds the near-duplicate dense samples
    count = np.bincount(b[keep])
    total = np.bincount(b[keep], prod[keep])
    ok = count > 0
    lag = (np.arange(len(count)) + 0.5) * bin_mm
    c, w, lag = total[ok] / count[ok] / var, count[ok].astype(float), lag[ok]
    # the head of the correlogram only: a fit absorbs the residual field's long wavelengths,
    # which pulls its tail (and a fit of all lags) low
    below = np.flatnonzero(c < HEAD_CORRELATION)
    if len(below):
        c, w, lag = c[: below[0] + 1], w[: below[0] + 1], lag[: below[0] + 1]
    best = (np.inf, 0.0, float(lengths_mm[0]))
    for ell in lengths_mm:
        g = np.exp(-(lag**2) / (2.0 * ell**2))
        f = float(np.clip(np.sum(w * g * c) / max(np.sum(w * g * g), 1e-300), 0.0, 1.0))
        sse = float(np.sum(w * (c - f * g) ** 2))
        if sse < best[0]:
            best = (sse, f, float(ell))
    return best[1], best[2]


def _perp_basis(a: FloatArray) -> tuple[FloatArray, FloatArray]:
    e1 = np.cross(a, np.eye(3)[np.argmin(np.abs(a))])
    e1 /= np.linalg.norm(e1)
    return e1, np.cross(a, e1)


def _facet_model(
    points: FloatArray, all_points: FloatArray, fit: FacetFit
) -> tuple[FloatArray, Callable[[FloatArray], FloatArray], Callable[[FloatArray], FloatArray]]:
    """Parameter vector at the fit (zeros), residual function and centre function of a facet.

    Free cylinder: ``(u1, u2, w1, w2, dr)``, the axis point moved in the plane normal to the
    axis, the axis tilted, the radius changed. ML-constrained: ``(u1, u2, b_0..b_d)``, the
    centre moved in the sagittal plane, the radius profile's coefficients (degree ``d`` as
    fitted). The centre is the point of the axis nearest the centroid of ``all_points``.
    """
    cyl = fit.cylinder
    x0 = np.asarray(cyl.point, dtype=float)
    a0 = np.asarray(cyl.direction, dtype=float)
    e1, e2 = _perp_basis(a0)
    centroid = all_points.mean(axis=0)
    if fit.fit == "ml_constrained":
        degree = 0 if any("degree 0" in w for w in cyl.warnings) else CONSTRAINED_RADIUS_DEGREE
        t = (points - points.mean(axis=0)) @ a0
        B = np.column_stack([(t / max(np.abs(t).max(), 1e-9)) ** j for j in range(degree + 1)])
        dist = np.linalg.norm(np.cross(points - x0, a0), axis=1)
        beta = np.linalg.lstsq(B, dist, rcond=None)[0]

        def residual(th: FloatArray) -> FloatArray:
            x = x0 + th[0] * e1 + th[1] * e2
            return np.linalg.norm(np.cross(points - x, a0), axis=1) - B @ (beta + th[2:])

        def centre(th: FloatArray) -> FloatArray:
            x = x0 + th[0] * e1 + th[1] * e2
            return x + ((centroid - x) @ a0) * a0

        return np.zeros(2 + B.shape[1]), residual, centre

    def axis(th: FloatArray) -> tuple[FloatArray, FloatArray]:
        a = a0 + th[2] * e1 + th[3] * e2
        return x0 + th[0] * e1 + th[1] * e2, a / np.linalg.norm(a)

    def residual(th: FloatArray) -> FloatArray:
        x, a = axis(th)
        return np.linalg.norm(np.cross(points - x, a), axis=1) - (cyl.radius + th[4])

    def centre(th: FloatArray) -> FloatArray:
        x, a = axis(th)
        return x + ((centroid - x) @ a) * a

    return np.zeros(5), residual, centre


def _jacobian(
    fn: Callable[[FloatArray], FloatArray], th: FloatArray, h: float = 1e-5
) -> FloatArray:
    cols = []
    for k in range(len(th)):
        dt = np.zeros_like(th)
        dt[k] = h
        cols.append((fn(th + dt) - fn(th - dt)) / (2.0 * h))
    return np.column_stack(cols)


@dataclass(frozen=True)
class FitCentreCovariance:
    """Facet-centre covariance of one fit (femur mesh frame, mm^2).

    Attributes
    ----------
    independent : (3, 3) float
        The Gauss-Newton covariance, residuals independent (what the fit itself reports).
    correlated : (3, 3) float
        The sandwich covariance under the estimated residual correlation.
    fraction, length_mm : float
        The residual correlation model (:func:`residual_correlation`).
    n_effective : float
        ``n * tr(independent) / tr(correlated)``: the number of independent points the patch
        is worth for its centre.
    """

    independent: FloatArray
    correlated: FloatArray
    fraction: float
    length_mm: float
    n_effective: float


def facet_centre_covariance(
    points: ArrayLike,
    normals: ArrayLike,
    ml_dir: ArrayLike,
    fit: FacetFit,
    *,
    robust: bool = True,
    constrained_max_normal_tilt_deg: float | None = None,
    min_points: int = 30,
    seed: int = 0,
) -> FitCentreCovariance:
    """Correlation-aware covariance of a facet centre from its patch and its fit: (B).

    Parameters
    ----------
    points, normals : (n, 3) float
        The patch as fitted (femur mesh frame, mm) and its outward unit normals.
    ml_dir : (3,) float
        Unit medial-to-lateral direction.
    fit : FacetFit
        The facet's fit (:func:`kneepipe.trochlea.axes.fit_facet`): free or ML-constrained.
    robust : bool
        The fit was Huber-robust (``trochlea.robust``): the residuals are Huber-weighted.
    constrained_max_normal_tilt_deg : float, optional
        The ML-constrained fit's rim trim (:func:`kneepipe.trochlea.axes.sagittal_points`, the
        condylar facets): the residuals are those of the points it kept.
    min_points : int
        As the fit's (for the trim).
    seed : int
        Seed of the subsamples (deterministic).

    Returns
    -------
    FitCentreCovariance

    Notes
    -----
    With ``J`` the residuals' Jacobian in the fit's parameters (central differences),
    ``W`` the Huber weights, ``H = J^T W J`` and ``s^2 = sum(w r^2) / (n - k)``, the
    independent covariance of the parameters is ``s^2 H^-1`` and the correlated one
    ``s^2 [(1 - f) H^-1 + f H^-1 J^T W R W J H^-1]`` with ``R_ij = exp(-d_ij^2 / (2 l^2))``
    (the correlated part on a subsample of at most :data:`MAX_SANDWICH_POINTS` points, on
    which ``H`` is recomputed); the centre's is ``G C G^T`` with ``G`` its Jacobian.
    """
    p_all = np.asarray(points, dtype=float)
    nrm = np.asarray(normals, dtype=float)
    m = np.asarray(ml_dir, dtype=float)
    p = p_all
    if fit.fit == "ml_constrained":
        p = sagittal_points(p_all, nrm, m, constrained_max_normal_tilt_deg, min_points)
    th, residual, centre = _facet_model(p, p_all, fit)
    r = residual(th)
    J = _jacobian(residual, th)
    G = _jacobian(centre, th)
    if robust:
        scale = max(1.4826 * float(np.median(np.abs(r))), 1e-9)
        w = np.minimum(1.0, HUBER_K * scale / np.maximum(np.abs(r), 1e-300))
    else:
        w = np.ones(len(r))
    s2 = float(np.sum(w * r**2)) / max(len(r) - len(th), 1)
    Hinv = np.linalg.pinv((J * w[:, None]).T @ J)
    C_ind = s2 * Hinv
    f, ell = residual_correlation(p, r * np.sqrt(w), seed=seed)
    idx = np.arange(len(p))
    if len(p) > MAX_SANDWICH_POINTS:
        idx = np.sort(np.random.default_rng(seed).choice(len(p), MAX_SANDWICH_POINTS, False))
    Js, ws, ps = J[idx], w[idx], p[idx] - p[idx].mean(axis=0)
    Hs_inv = np.linalg.pinv((Js * ws[:, None]).T @ Js)
    sq = np.einsum("ij,ij->i", ps, ps)
    D2 = np.maximum(sq[:, None] + sq[None, :] - 2.0 * ps @ ps.T, 0.0)
    WJ = Js * ws[:, None]
    M = WJ.T @ (np.exp(-D2 / (2.0 * ell**2)) @ WJ)
    C_cor = s2 * ((1.0 - f) * Hinv + f * Hs_inv @ M @ Hs_inv)
    ind, cor = G @ C_ind @ G.T, G @ C_cor @ G.T
    n_eff = len(p) * float(np.trace(ind)) / max(float(np.trace(cor)), 1e-300)
    return FitCentreCovariance(ind, cor, f, ell, n_eff)


__all__ = [
    "K_FIT",
    "K_REGISTRATION",
    "N_SIGMA_POINTS",
    "P_WARN",
    "AxisErrorSD",
    "FitCentreCovariance",
    "axis_error_from_sources",
    "axis_error_sd",
    "axis_warning",
    "covariance_from_sigma_points",
    "facet_centre_covariance",
    "miss_probability",
    "residual_correlation",
    "sigma_point_poses",
]
