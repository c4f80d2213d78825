"""Cylinder fits of the selected femoral surfaces and the axes built from their facet centres.

Everything is in the FEMUR MESH FRAME (mm). Surfaces and axes (DESIGN.md, paper Fig. 2):

=================  ===========================================  ==============================
axis               surfaces (medial, lateral)                   selected where
=================  ===========================================  ==============================
``hinge``          ``hinge_medial``, ``hinge_lateral``          patella, union over all poses
``efc``            ``efc_medial``, ``efc_lateral``              patella at the extension pose
``ffc``            ``ffc_medial``, ``ffc_lateral``              patella at the flexion pose
``tf_extension``   ``tf_extension_medial``, ``..._lateral``     tibia at the extension pose
``tf_flexion``     ``tf_flexion_medial``, ``..._lateral``       tibia at the flexion pose
=================  ===========================================  ==============================

Each axis is the line from the medial to the lateral facet centre; a facet centre is the point of
the fitted cylinder's axis nearest the facet's centroid
(:func:`kneepipe.geometry.fits.facet_centre`, as msk-STAPLE's ``CS_femur_CylinderOnCondyles.m``).
The individual cylinder axes are NOT the joint axis: a trochlear facet slopes towards the groove,
so its best cylinder is tilted from the medial-lateral direction by roughly the facet's slope.
Nothing here opens a file.

Multi-start
    A facet is doubly curved (along the groove and across it), so the least-squares cylinder
    has several local minima. Each facet is fitted from the normals-based initial axis and from
    the medial-lateral direction rotated by ``seed_angles_deg`` about the facet's mean normal;
    the fit with the smallest residual scale (robust: ``1.4826 * median |d|``; otherwise the
    RMS) is kept.
Plausibility (:func:`plausibility`)
    A free five-parameter cylinder is well posed on a trochlear facet (a long, singly curved
    strip) but not on a small or doubly curved patch: the condyles are nearly spherical, so the
    axis can swing anywhere in the patch's tangent plane and the facet centre runs off with it.
    The free fit is accepted only when it is anatomically plausible: radius in
    :data:`RADIUS_RANGE_MM` (8-60 mm: sagittal radii of the femoral articular surface are about
    15-40 mm, trochlear facets 15-40 mm, posterior condyles about 20 mm, distal condyles about
    30-40 mm [1]_ [2]_, with a factor of about two either side for size and pathology); axis
    within :data:`MAX_AXIS_ANGLE_TO_ML_DEG` (45 deg) of the epicondylar axis (facet axes tilt
    from ML by the facet slope, 15-25 deg on trochlear facets); axis SD at most
    :data:`MAX_AXIS_SD_DEG` (10 deg); and convex (:func:`convex_fraction`): most outward
    normals point away from the cylinder axis, i.e. the axis lies inside the bone (the
    articular surface is convex sagittally; a shallow extension facet can instead fit the
    groove's concavity, with its "centre" tens of mm off). Per-axis limits:
    :data:`FALLBACK_LIMITS` (the free trochlear facets, hinge and efc, are checked only for
    convexity and an axis more than 60 deg from ML: their free axes legitimately tilt
    10-48 deg, but a shallow extension facet can fit a cylinder lying along the groove).
ML-constrained fit (:func:`kneepipe.geometry.fits.cylinder_with_axis`)
    Otherwise the facet is refitted with the axis direction fixed to the ML direction: a robust
    circle fit of the points projected onto the sagittal plane, well conditioned even on a
    short arc, whose radius may vary quadratically with the ML coordinate
    (:data:`CONSTRAINED_RADIUS_DEGREE` = 2: a surface of revolution about an ML-parallel axis).
    A pure circle is biased wherever the sagittal radius changes across the patch: a trochlear
    facet is a cone (why its free axis tilts 15-30 deg from ML) and a condyle a barrel, so the
    projected points form a thick band, not one circle. Its facet centre is the circle centre in
    the sagittal plane through the patch centroid. The axis through two such centres is NOT
    forced to ML: it tilts by the centres' AP/SI offsets, as the paper's axes do. The result
    records ``fit`` (``"free"`` or ``"ml_constrained"``) and ``fit_reason``; a fallback is
    reported as a :class:`FitWarning`, and so is a constrained radius outside the range (the
    selection is then the likely problem).
Condylar rims (:data:`CONDYLAR_MAX_NORMAL_TILT_DEG`, :func:`sagittal_points`)
    Where a condyle turns into the notch or down its side, the normals tilt towards ML and the
    radius falls faster than any quadratic follows, and the profile trades the rim's fall-off
    against the circle's centre. So the condylar (tf) facets' constrained fit uses only the
    points whose normal is within 30 deg of the sagittal plane (not applied when it would keep
    less than 30 % of the patch); the facet centre stays that of the whole patch. 30 deg: the
    crown of a barrel of coronal radius 25 mm tilts 24 deg at 10 mm from its top. The trochlear
    facets are not trimmed: they are cones whose normals legitimately tilt 15-30 deg.
Flexion facets (ffc) and condyles (:data:`ML_CONSTRAINED_AXES`)
    always use the constrained fit. The patella at flexion faces the distal end of the
    trochlea, where the groove flattens and the facets run into the condyles: the free
    cylinder's tilt, radius and centre trade against each other there, even on the exact
    surface. The condyles are nearly spherical patches on which a free axis is ill-posed by
    geometry even when the fit looks plausible.
Facet rules (``trochlea.facet_rule``, :data:`FACET_RULES`)
    The default ``free`` is the rule above: the hinge and EFC facets take the paper's free
    cylinder unless it is implausible. ``efc-constrained`` fits the EFC facets ML-constrained
    as the FFC facets are, and the ``-bounded`` rules bound the constrained EFC and FFC radii at
    60 mm. They are kept for ablation (docs/method.md, "Trochlear facet rule").
Why not a sphere for the distal condyles
    A sphere centre is also well posed on a small patch, but (1) the joint axes are lines
    through two centres of SAGITTAL curvature (the paper's cylinders; the TF moving-axis model
    rotates about them), and the distal condyle's coronal radius differs from its sagittal one,
    so a sphere centre lies between the two centres of curvature; (2) one constrained method for
    every surface keeps the five axes comparable. The sphere fit
    (:func:`kneepipe.geometry.fits.sphere_from_points`) is kept as a diagnostic only.

What each choice replaced and the figures measured then: CHANGELOG.md, "Trochlea selection and
fit rules: history".

References
----------
.. [1] Iwaki, H., Pinskerova, V. & Freeman, M. A. R. (2000). Tibiofemoral movement 1: the
   shapes and relative movements of the femur and tibia in the unloaded cadaver knee. J Bone
   Joint Surg Br 82(8), 1189-1195.
.. [2] Freeman, M. A. R. & Pinskerova, V. (2005). The movement of the normal tibio-femoral
   joint. J Biomech 38(2), 197-208.
"""

from __future__ import annotations

import dataclasses
import itertools
import warnings
from collections.abc import Iterable, Iterator, Mapping
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ..geometry.fits import (
    CylinderFit,
    FitWarning,
    cylinder_from_points,
    cylinder_with_axis,
    facet_centre,
)
from ..geometry.transforms import axis_angle_matrix
from ._common import unit_vector

FloatArray = NDArray[np.float64]

AXIS_SURFACES: dict[str, tuple[str, str]] = {
    "hinge": ("hinge_medial", "hinge_lateral"),
    "efc": ("efc_medial", "efc_lateral"),
    "ffc": ("ffc_medial", "ffc_lateral"),
    "tf_extension": ("tf_extension_medial", "tf_extension_lateral"),
    "tf_flexion": ("tf_flexion_medial", "tf_flexion_lateral"),
}
SURFACE_NAMES: tuple[str, ...] = tuple(s for pair in AXIS_SURFACES.values() for s in pair)

#: Anatomically plausible facet radius (mm): trochlear facets and condyles (module docstring).
RADIUS_RANGE_MM: tuple[float, float] = (8.0, 60.0)
#: Largest plausible angle between a facet's free cylinder axis and the ML axis (deg).
MAX_AXIS_ANGLE_TO_ML_DEG = 45.0
#: Largest plausible axis SD of a free fit (deg); above it the axis is not pinned by the patch.
MAX_AXIS_SD_DEG = 10.0
#: Degree of the radius profile along ML of the ML-constrained refit (module docstring):
#: 2 = a surface of revolution whose radius is quadratic in the ML coordinate (cone + barrel).
CONSTRAINED_RADIUS_DEGREE = 2
#: Condylar facets: the ML-constrained fit uses the points whose outward normal lies within
#: this angle (deg) of the sagittal plane (module docstring, "Condylar rims").
CONDYLAR_MAX_NORMAL_TILT_DEG = 30.0
#: The rim trim is not applied when it would keep fewer than this fraction of the patch.
SAGITTAL_MIN_KEPT_FRACTION = 0.3
#: Selection margin removed to measure a facet centre's sensitivity to the patch extent (mm).
SENSITIVITY_STEP_MM = 0.5
#: Warn when a facet centre moves more than this per mm of selection margin (mm/mm).
CENTRE_SENSITIVITY_WARN_MM_PER_MM = 3.0
#: A free cylinder is concave (its axis outside the bone) below this :func:`convex_fraction`.
MIN_CONVEX_FRACTION = 0.5


def convex_fraction(fit: CylinderFit, points: ArrayLike, normals: ArrayLike) -> float:
    """Share of a patch's points whose outward normal points away from the cylinder axis.

    Parameters
    ----------
    fit : CylinderFit
        A cylinder fitted to the patch (femur mesh frame, mm).
    points, normals : (n, 3) float
        The patch's points (mm) and their outward unit normals, same frame.

    Returns
    -------
    float
        In [0, 1]: 1 for a convex patch about the axis (the axis inside the bone), 0 for a
        concave one (the axis outside, on the side the normals face).
    """
    p = np.asarray(points, dtype=float)
    radial = p - fit.point
    radial = radial - np.outer(radial @ fit.direction, fit.direction)
    return float(np.mean(np.einsum("ij,ij->i", radial, np.asarray(normals, dtype=float)) > 0))


def plausibility(
    fit: CylinderFit,
    angle_to_ml_deg: float,
    *,
    radius_range_mm: tuple[float, float] = RADIUS_RANGE_MM,
    max_angle_to_ml_deg: float = MAX_AXIS_ANGLE_TO_ML_DEG,
    max_axis_sd_deg: float = MAX_AXIS_SD_DEG,
    convex_share: float | None = None,
) -> list[str]:
    """Reasons why a free facet cylinder is anatomically implausible (empty: plausible).

    Parameters
    ----------
    fit : CylinderFit
        Free cylinder fit of one facet (mm).
    angle_to_ml_deg : float
        Angle between its axis and the ML direction (deg, 0..90).
    radius_range_mm : (2,) float
        Plausible radius range (mm).
    max_angle_to_ml_deg : float
        Largest plausible axis angle to ML (deg).
    max_axis_sd_deg : float
        Largest plausible axis SD (deg).
    convex_share : float, optional
        The fit's :func:`convex_fraction` on its patch; below :data:`MIN_CONVEX_FRACTION` the
        cylinder is concave. None: not checked.

    Returns
    -------
    list of str
        Human-readable reasons, e.g. ``"radius 112.0 mm outside 8-60 mm"``.
    """
    lo, hi = radius_range_mm
    reasons = []
    if not lo <= fit.radius <= hi:
        reasons.append(f"radius {fit.radius:.1f} mm outside {lo:g}-{hi:g} mm")
    if angle_to_ml_deg > max_angle_to_ml_deg:
        reasons.append(f"axis {angle_to_ml_deg:.1f} deg from ML > {max_angle_to_ml_deg:g} deg")
    if not fit.axis_sd_deg <= max_axis_sd_deg:
        reasons.append(f"axis SD {fit.axis_sd_deg:.1f} deg > {max_axis_sd_deg:g} deg")
    if convex_share is not None and convex_share < MIN_CONVEX_FRACTION:
        reasons.append("concave: the cylinder axis lies outside the bone")
    return reasons


@dataclass(frozen=True)
class FacetFit:
    """One fitted surface (femur mesh frame, mm).

    Attributes
    ----------
    cylinder : CylinderFit
        The chosen cylinder.
    centre : (3,) float
        Facet centre: point on the cylinder axis nearest the patch centroid (mm).
    seed : str
        Start that produced it: ``"normals"`` or ``"ml<angle>"`` (ML rotated by angle deg).
    angle_to_ml_deg : float
        Angle between the cylinder axis and the medial-lateral direction (deg, 0..90).
    fit : str
        ``"free"`` (five-parameter cylinder) or ``"ml_constrained"`` (axis fixed to ML).
    fit_reason : str
        Why the free fit was rejected (empty for ``"free"``).
    free : CylinderFit or None
        The rejected free fit when ``fit == "ml_constrained"`` (diagnostics).
    centre_sensitivity_mm_per_mm : float or None
        How far the facet centre moves per mm of selection margin
        (:func:`centre_margin_sensitivity`); None when not measured (user selections).
    """

    cylinder: CylinderFit
    centre: FloatArray
    seed: str
    angle_to_ml_deg: float
    fit: str = "free"
    fit_reason: str = ""
    free: CylinderFit | None = None
    centre_sensitivity_mm_per_mm: float | None = None

    def to_dict(self) -> dict:
        """The fits.json entry of the surface: the contract keys first, then diagnostics.

        Returns
        -------
        dict
            JSON-able (femur mesh frame, mm): the cylinder's keys (``point``, ``direction``,
            ``radius``, ``rms_mm``, ``n_points``, ``axis_sd_deg``, ...), ``centre``, ``seed``,
            ``angle_to_ml_deg``, ``fit``, ``fit_reason``, and when set
            ``centre_sensitivity_mm_per_mm`` and ``free_fit`` (the rejected free cylinder).
        """
        d = self.cylinder.to_dict()
        d["centre"] = [float(v) for v in self.centre]
        d["seed"] = self.seed
        d["angle_to_ml_deg"] = float(self.angle_to_ml_deg)
        d["fit"] = self.fit
        d["fit_reason"] = self.fit_reason
        if self.centre_sensitivity_mm_per_mm is not None:
            d["centre_sensitivity_mm_per_mm"] = float(self.centre_sensitivity_mm_per_mm)
        if self.free is not None:
            d["free_fit"] = {
                k: v
                for k, v in self.free.to_dict().items()
                if k in ("point", "direction", "radius", "rms_mm", "axis_sd_deg")
            }
        return d


def _score(fit: CylinderFit, points: FloatArray, robust: bool) -> float:
    q = points - fit.point
    res = np.linalg.norm(np.cross(q, fit.direction), axis=1) - fit.radius
    return float(1.4826 * np.median(np.abs(res))) if robust else float(np.sqrt(np.mean(res**2)))


def sagittal_points(
    points: FloatArray,
    normals: FloatArray,
    ml_dir: FloatArray,
    max_tilt_deg: float | None,
    min_points: int,
) -> FloatArray:
    """Patch points whose outward normal is within ``max_tilt_deg`` of the sagittal plane.

    Parameters
    ----------
    points, normals : (n, 3) float
        Patch points (femur mesh frame, mm) and their outward unit normals.
    ml_dir : (3,) float
        Unit medial-to-lateral direction (the sagittal plane's normal).
    max_tilt_deg : float or None
        Largest angle between a kept point's normal and the sagittal plane (deg); None keeps
        every point.
    min_points : int
        The trim is not applied (all points returned) when it would keep fewer than this or
        than :data:`SAGITTAL_MIN_KEPT_FRACTION` of the patch.

    Returns
    -------
    (k, 3) float
    """
    if max_tilt_deg is None:
        return points
    keep = np.abs(normals @ ml_dir) <= np.sin(np.radians(max_tilt_deg))
    if keep.sum() < max(min_points, SAGITTAL_MIN_KEPT_FRACTION * len(points)):
        return points
    return points[keep]


def _constrained(
    p: FloatArray, m: FloatArray, robust: bool, min_points: int, max_radius_mm: float | None = None
) -> CylinderFit:
    """ML-constrained refit: the radius profile of :data:`CONSTRAINED_RADIUS_DEGREE`, else a
    lower degree when that one's radius is outside :data:`RADIUS_RANGE_MM` (a short patch can
    let the profile trade curvature against the centre); the plausible fit with the smallest
    RMS residual wins (the highest degree when none is plausible)."""
    lo, hi = RADIUS_RANGE_MM
    fits: list[tuple[int, float, CylinderFit]] = []
    last: ValueError | None = None
    for deg in sorted({CONSTRAINED_RADIUS_DEGREE, 0}, reverse=True):
        try:
            f = cylinder_with_axis(
                p, m, robust=robust, min_points=min_points, radius_degree=deg,
                max_radius_mm=max_radius_mm,
            )  # fmt: skip
        except ValueError as exc:
            last = exc
            continue
        if deg != CONSTRAINED_RADIUS_DEGREE:
            f = dataclasses.replace(
                f, warnings=(*f.warnings, f"radius profile of degree {deg} used")
            )
        fits.append((0 if lo <= f.radius <= hi else 1, len(fits), f))
        if not fits[-1][0]:
            break
    if not fits:
        assert last is not None
        raise last
    return min(fits, key=lambda t: (t[0], t[1]))[2]


#: Axes whose facets always use the ML-constrained fit, under every rule. tf_extension and
#: tf_flexion: the distal condyles facing the plateau at extension and the posterior condyles
#: facing it at flexion are nearly spherical patches (sagittal and coronal radii alike), on which
#: a free cylinder axis is ill-posed by geometry even when the fit looks plausible (on the sample
#: cohort the free tf_flexion axes swung 40-45 deg from ML between true and registered poses).
#: ffc: the distal trochlea the patella faces at 90 deg flexion is where the facets widen into
#: the condyles, and its free cylinder trades axis tilt against radius (module docstring,
#: "Flexion facets").
ML_CONSTRAINED_AXES: tuple[str, ...] = ("ffc", "tf_extension", "tf_flexion")


@dataclass(frozen=True)
class FacetRule:
    """How the trochlear facets of the PF axes are fitted (``trochlea.facet_rule``).

    Attributes
    ----------
    ml_constrained : tuple of str
        Axes fitted with the ML-constrained fit whatever their free fit gives, in addition to
        :data:`ML_CONSTRAINED_AXES`.
    bounded_radius : tuple of str
        Axes whose ML-constrained fits bound the radius at ``RADIUS_RANGE_MM[1]``.
    """

    ml_constrained: tuple[str, ...] = ()
    bounded_radius: tuple[str, ...] = ()


#: The facet rules a study can choose (docs/method.md, "Trochlear facet rule"). ``free``: the
#: hinge and EFC facets take the free cylinder unless it is implausible (the rule of releases up
#: to 0.1); ``efc-constrained``: the EFC facets are ML-constrained as the FFC facets are;
#: ``..-bounded``: the ML-constrained EFC and FFC radii are bounded at 60 mm.
FACET_RULES: dict[str, FacetRule] = {
    "free": FacetRule(),
    "free-bounded": FacetRule(bounded_radius=("efc", "ffc")),
    "efc-constrained": FacetRule(ml_constrained=("efc",)),
    "efc-constrained-bounded": FacetRule(
        ml_constrained=("efc",), bounded_radius=("efc", "ffc")
    ),
}
#: The default ``trochlea.facet_rule``.
DEFAULT_FACET_RULE = "free"


#: Axes whose implausible free fits fall back to the ML-constrained fit: all of them, with
#: per-axis limits (:data:`FALLBACK_LIMITS`).
FALLBACK_AXES: tuple[str, ...] = ("hinge", "efc", "ffc", "tf_extension", "tf_flexion")
#: Free trochlear axes (hinge, efc; ffc is always constrained) fall back on the axis angle
#: only, and at 60 deg: trochlear facets are inclined surfaces whose free cylinder axis
#: legitimately tilts from ML (10-35 deg on the synthetic cohort, 45-48 deg on the real Lenhart
#: knee's lateral EFC facet), but a shallow extension facet also fits a cylinder lying ALONG
#: the groove (70-90 deg from ML on about one subject in ten: its "centre" is then tens of mm
#: off and flips the PF moving axis); the condylar (TF) axes use every check of
#: :func:`plausibility` at its defaults.
FALLBACK_LIMITS: dict[str, dict[str, object]] = {
    "trochlear": {
        "max_angle_to_ml_deg": 60.0,
        "radius_range_mm": (0.0, float("inf")),
        "max_axis_sd_deg": float("inf"),
    },
    "condylar": {},
}


def fit_policy(surface: str, rule: str = DEFAULT_FACET_RULE) -> dict[str, object]:
    """``fit_facet`` options for a surface name such as ``'tf_flexion_medial'``.

    The stage's policy. The synthetic truth (:mod:`kneepipe.synth.trochlea_truth`) applies
    the same facet rules with its own, separately written fits.

    Parameters
    ----------
    surface : str
        Surface (``"<axis>_medial"`` / ``"<axis>_lateral"``) or axis name.
    rule : str
        A key of :data:`FACET_RULES` (``trochlea.facet_rule``).

    Returns
    -------
    dict
        Keyword arguments of :func:`fit_facet`: ``ml_constrained``, ``fallback``,
        ``fallback_limits``, ``constrained_max_normal_tilt_deg`` (deg or None) and
        ``constrained_max_radius_mm`` (mm or None).

    Raises
    ------
    ValueError
        ``rule`` is not a key of :data:`FACET_RULES`.
    """
    if rule not in FACET_RULES:
        raise ValueError(f"unknown facet rule {rule!r}; choose one of {sorted(FACET_RULES)}")
    chosen = FACET_RULES[rule]
    axis = surface.rpartition("_")[0] if surface.endswith(("_medial", "_lateral")) else surface
    kind = "condylar" if axis.startswith("tf_") else "trochlear"
    return {
        "ml_constrained": axis in ML_CONSTRAINED_AXES or axis in chosen.ml_constrained,
        "fallback": axis in FALLBACK_AXES,
        "fallback_limits": FALLBACK_LIMITS[kind],
        "constrained_max_normal_tilt_deg": (
            CONDYLAR_MAX_NORMAL_TILT_DEG if kind == "condylar" else None
        ),
        "constrained_max_radius_mm": (
            RADIUS_RANGE_MM[1] if axis in chosen.bounded_radius else None
        ),
    }


#: Messages of :func:`kneepipe.geometry.fits.cylinder_from_points` errors that are properties of
#: the patch, not of the start: the multi-start re-raises them instead of trying the next start.
_PATCH_ERRORS: tuple[str, ...] = (
    "too few points",
    "points are planar",
    "collinear",
    "normals are all parallel",
)


def _seed_directions(
    normals: FloatArray, ml_dir: FloatArray, seed_angles_deg: tuple[float, ...]
) -> list[tuple[str, FloatArray | None]]:
    """The multi-start's initial axes: ``("normals", None)`` (the normals-based estimate of
    :func:`cylinder_from_points`), then ``("ml<angle>", (3,) unit)`` for the ML direction rotated
    by each angle (deg) about the facet's mean normal (made normal to ML; femur mesh frame)."""
    m = ml_dir
    u = normals.mean(axis=0)
    u = u - (u @ m) * m
    u = (
        u / np.linalg.norm(u)
        if np.linalg.norm(u) > 1e-9
        else np.cross(m, np.eye(3)[np.argmin(np.abs(m))])
    )
    starts: list[tuple[str, FloatArray | None]] = [("normals", None)]
    starts += [(f"ml{a:+g}", axis_angle_matrix(u, np.radians(a)) @ m) for a in seed_angles_deg]
    return starts


def _start_fits(
    points: FloatArray,
    normals: FloatArray,
    starts: list[tuple[str, FloatArray | None]],
    errors: list[str],
    *,
    robust: bool,
    min_points: int,
    axis_sd_warn_deg: float,
) -> Iterator[tuple[str, CylinderFit]]:
    """Free cylinder of each start in turn, lazily: ``(start name, fit)`` of those that converge.

    A start that fails appends ``"<name>: <message>"`` to ``errors``; a failure that is a
    property of the patch (:data:`_PATCH_ERRORS`) is raised (it would fail every start).
    """
    for name, seed in starts:
        try:
            fit = cylinder_from_points(
                points,
                normals,
                initial_direction=seed,
                robust=robust,
                min_points=min_points,
                axis_sd_warn_deg=axis_sd_warn_deg,
                warn=False,
            )
        except ValueError as exc:
            if any(k in str(exc) for k in _PATCH_ERRORS):
                raise
            errors.append(f"{name}: {exc}")
            continue
        yield name, fit


def _best_start(
    runs: Iterable[tuple[str, CylinderFit]],
    points: FloatArray,
    ml_dir: FloatArray,
    robust: bool,
    max_angle_to_ml_deg: float | None,
    errors: list[str],
) -> tuple[str, CylinderFit]:
    """The start with the smallest residual scale (:func:`_score`), preferring axes within
    ``max_angle_to_ml_deg`` of ML (a warning is recorded when none is); the first of equals.
    The direction is returned pointing laterally (``direction . ml_dir >= 0``)."""
    best: tuple[tuple[int, float], str, CylinderFit] | None = None
    for name, fit in runs:
        score = _score(fit, points, robust)
        ang = float(np.degrees(np.arccos(np.clip(abs(fit.direction @ ml_dir), 0.0, 1.0))))
        plausible = max_angle_to_ml_deg is None or ang <= max_angle_to_ml_deg
        key = (0 if plausible else 1, score)
        if best is None or key < best[0]:
            best = (key, name, fit)
    if best is None:
        raise ValueError("no start converged to a cylinder: " + "; ".join(errors))
    (rank, _), seed_name, fit = best
    if rank:
        fit = dataclasses.replace(
            fit,
            warnings=(
                *fit.warnings,
                f"no start gave an axis within {max_angle_to_ml_deg:g} deg of the ML direction",
            ),
        )
    direction = fit.direction if fit.direction @ ml_dir >= 0 else -fit.direction
    fit = CylinderFit(
        point=fit.point,
        direction=direction,
        radius=fit.radius,
        rms_mm=fit.rms_mm,
        n_points=fit.n_points,
        axis_sd_deg=fit.axis_sd_deg,
        radius_sd_mm=fit.radius_sd_mm,
        converged=fit.converged,
        iterations=fit.iterations,
        warnings=fit.warnings,
    )
    return seed_name, fit


def _constrained_facet(
    points: FloatArray,
    con: CylinderFit,
    reason: str,
    ml_constrained: bool,
    free: CylinderFit | None,
) -> FacetFit:
    """The :class:`FacetFit` of an ML-constrained refit ``con`` of a patch (mm): its notes
    (the fallback warning unless the policy requested it, a radius outside the range), issued
    as :class:`FitWarning`; ``reason`` is the free fit's implausibility."""
    notes = [
        f"free cylinder implausible ({reason}): refitted with the axis fixed to ML "
        f"(radius {con.radius:.1f} mm, rms {con.rms_mm:.2f} mm)",
        *con.warnings,
    ]
    lo, hi = RADIUS_RANGE_MM
    if not lo <= con.radius <= hi:
        notes.append(
            f"ML-constrained radius {con.radius:.1f} mm is also outside {lo:g}-{hi:g} mm: "
            "check the selection"
        )
    if ml_constrained:
        notes = notes[1:]  # requested, not a fallback: nothing to warn about
    con = dataclasses.replace(con, warnings=tuple(notes))
    for note in con.warnings:
        warnings.warn(note, FitWarning, stacklevel=3)
    return FacetFit(
        cylinder=con,
        centre=facet_centre(con, points),
        seed="ml",
        angle_to_ml_deg=0.0,
        fit="ml_constrained",
        fit_reason=reason,
        free=free,
    )


def fit_facet(
    points: ArrayLike,
    normals: ArrayLike,
    ml_dir: ArrayLike,
    *,
    robust: bool = True,
    min_points: int = 30,
    axis_sd_warn_deg: float = 5.0,
    seed_angles_deg: tuple[float, ...] = (-30.0, 0.0, 30.0),
    max_angle_to_ml_deg: float | None = None,
    fallback: bool = True,
    ml_constrained: bool = False,
    fallback_limits: Mapping[str, object] | None = None,
    constrained_max_normal_tilt_deg: float | None = None,
    constrained_max_radius_mm: float | None = None,
    free_diagnostics: bool = True,
) -> FacetFit:
    """Multi-start cylinder fit of one facet patch and its facet centre.

    Parameters
    ----------
    points : (n, 3) float
        Patch vertices (femur mesh frame, mm).
    normals : (n, 3) float
        Their outward unit normals.
    ml_dir : (3,) float
        Medial-to-lateral direction; the cylinder direction is returned pointing laterally.
    robust : bool
        Huber fit (``trochlea.robust``).
    min_points : int
        Fewest points accepted (``trochlea.min_points``).
    axis_sd_warn_deg : float
        Warn when the axis SD of the chosen fit exceeds this (``trochlea.axis_sd_warn_deg``).
    seed_angles_deg : tuple of float
        Rotations of ``ml_dir`` about the mean normal used as extra starts (deg).
    max_angle_to_ml_deg : float, optional
        Anatomical prior: prefer the best start whose axis is within this angle of ``ml_dir``;
        if none is, the best overall is kept and a warning recorded. None: no preference.
    fallback : bool
        When the chosen free fit is implausible (:func:`plausibility`, concavity included),
        refit with the axis fixed to ``ml_dir`` (module docstring) and warn. False: always
        keep the free fit.
    ml_constrained : bool
        Use the ML-constrained fit whatever the free fit gives (``fit_reason`` says so; no
        warning). The free fit is still computed and reported as ``free_fit``.
    fallback_limits : mapping, optional
        Keyword limits for :func:`plausibility` (e.g. ``max_angle_to_ml_deg``); None: its
        defaults.
    constrained_max_normal_tilt_deg : float, optional
        The ML-constrained fit uses only the points whose normal is within this angle of the
        sagittal plane (:func:`sagittal_points`; condylar rims, module docstring); the facet
        centre stays that of the whole patch. None: every point.
    constrained_max_radius_mm : float, optional
        Upper bound of the ML-constrained fit's radius (mm;
        :func:`kneepipe.geometry.fits.cylinder_with_axis`): a nearly flat patch then gets the
        centre of the flattest plausible profile instead of one tens of mm away. None: no bound.
    free_diagnostics : bool
        With ``ml_constrained``: compute the free multi-start in full for ``free`` and
        ``fit_reason`` (default). False (speed, when only the constrained cylinder and the
        centre are wanted, as in :func:`centre_margin_sensitivity`): the starts run only until
        the first converges, which raises exactly when the full multi-start would; ``free`` is
        then None and ``fit_reason`` has no free-fit reasons. The cylinder and the centre are
        the same either way (the free fit is used only if the constrained refit fails, and
        then computed in full).

    Returns
    -------
    FacetFit
        ``fit`` says which fit was used and ``fit_reason`` why.

    Raises
    ------
    ValueError
        Too few points, or a planar patch (from :func:`cylinder_from_points`), or no start
        converged to a cylinder.
    """
    p = np.asarray(points, dtype=float)
    nrm = np.asarray(normals, dtype=float)
    if p.ndim != 2 or p.shape[1] != 3 or nrm.shape != p.shape:
        raise ValueError(f"points and normals must both be (n, 3), got {p.shape}, {nrm.shape}")
    m = unit_vector(ml_dir, "ml_dir")
    if len(p) < min_points:
        raise ValueError(f"too few points for a facet fit: got {len(p)}, need {min_points}")
    errors: list[str] = []
    runs: Iterable[tuple[str, CylinderFit]] = _start_fits(
        p,
        nrm,
        _seed_directions(nrm, m, seed_angles_deg),
        errors,
        robust=robust,
        min_points=min_points,
        axis_sd_warn_deg=axis_sd_warn_deg,
    )

    def constrained() -> CylinderFit:
        return _constrained(
            sagittal_points(p, nrm, m, constrained_max_normal_tilt_deg, min_points),
            m,
            robust,
            min_points,
            constrained_max_radius_mm,
        )

    con: CylinderFit | ValueError | None = None  # the constrained refit, once tried
    if ml_constrained and not free_diagnostics:
        first = next(iter(runs), None)  # raises as the full multi-start would
        if first is None:
            raise ValueError("no start converged to a cylinder: " + "; ".join(errors))
        try:
            con = constrained()
        except ValueError as exc:
            con = exc  # the free fit is the result: run the other starts as well
            runs = itertools.chain([first], runs)
        else:
            return _constrained_facet(p, con, "ML-constrained fit requested", True, None)
    seed_name, fit = _best_start(runs, p, m, robust, max_angle_to_ml_deg, errors)
    angle = float(np.degrees(np.arccos(np.clip(abs(fit.direction @ m), 0.0, 1.0))))
    reasons = (
        plausibility(
            fit, angle, convex_share=convex_fraction(fit, p, nrm), **dict(fallback_limits or {})
        )
        if fallback
        else []
    )
    if reasons or ml_constrained:
        reason = "; ".join(reasons)
        if ml_constrained:  # the policy, not a fallback: the free fit is a diagnostic only
            reason = "ML-constrained fit requested" + (f" (free fit: {reason})" if reason else "")
        try:
            if con is None:
                con = constrained()
            if isinstance(con, ValueError):
                raise con
        except ValueError as exc:
            note = (
                f"free cylinder implausible ({reason}) and the ML-constrained refit failed: {exc}"
            )
            warnings.warn(note, FitWarning, stacklevel=2)
            fit = dataclasses.replace(fit, warnings=(*fit.warnings, note))
            return FacetFit(
                cylinder=fit,
                centre=facet_centre(fit, p),
                seed=seed_name,
                angle_to_ml_deg=angle,
                fit="free",
                fit_reason=f"implausible ({reason}); constrained refit failed",
            )
        return _constrained_facet(p, con, reason, ml_constrained, fit)
    for note in fit.warnings:
        warnings.warn(note, FitWarning, stacklevel=2)
    return FacetFit(
        cylinder=fit, centre=facet_centre(fit, p), seed=seed_name, angle_to_ml_deg=angle
    )


def centre_margin_sensitivity(
    points: ArrayLike,
    normals: ArrayLike,
    excess_mm: ArrayLike,
    ml_dir: ArrayLike,
    facet: FacetFit,
    *,
    step_mm: float = SENSITIVITY_STEP_MM,
    **fit_options: object,
) -> float | None:
    """Facet-centre movement (mm per mm of selection margin) when the patch is shrunk.

    The patch is refitted (:func:`fit_facet`, same options, ``free_diagnostics=False``: an
    ML-constrained facet's free multi-start is not needed for its centre) without its points
    within ``step_mm`` of the margin, i.e. of the patch's largest excess gap. The target of a facet
    centre is a property of the patch's extent as much as of the surface: on a facet whose
    sagittal curvature varies along the groove, a small change of the gap field (0.1-0.2 mm of
    mesh error or pose error) moves the boundary and with it the centre. The axis SD of the
    fit measures only the scatter about the cylinder, not this.

    Parameters
    ----------
    points, normals : (n, 3) float
        Patch points (femur mesh frame, mm) and outward unit normals, as fitted.
    excess_mm : (n,) float
        Each point's distance above its side's smallest gap (mm).
    ml_dir : (3,) float
        Medial-to-lateral direction.
    facet : FacetFit
        The fit of the whole patch.
    step_mm : float
        Margin removed (mm).
    **fit_options
        Keyword options of :func:`fit_facet` (those the patch was fitted with).

    Returns
    -------
    float or None
        ``|centre(margin - step) - centre(margin)| / step`` (mm/mm); None when the shrunk
        patch cannot be fitted (too few points).
    """
    p = np.asarray(points, dtype=float)
    e = np.asarray(excess_mm, dtype=float)
    if len(e) != len(p) or len(e) == 0:
        return None
    keep = e <= e.max() - step_mm
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", FitWarning)
        try:
            sub = fit_facet(
                p[keep],
                np.asarray(normals, float)[keep],
                ml_dir,
                **{**fit_options, "free_diagnostics": False},  # only the centre is used
            )
        except ValueError:
            return None
    return float(np.linalg.norm(sub.centre - facet.centre) / step_mm)


def axes_from_facets(facets: dict[str, FacetFit]) -> dict[str, dict[str, list[float]]]:
    """Axes from fitted facets: ``{axis: {"medial_centre": [x, y, z], "lateral_centre": ...}}``.

    Parameters
    ----------
    facets : dict of str to FacetFit
        Keyed by surface name (:data:`SURFACE_NAMES`); axes whose two surfaces are not both
        present are left out.

    Returns
    -------
    dict
        Femur mesh frame, mm; the axis direction is ``lateral_centre - medial_centre``.
    """
    out: dict[str, dict[str, list[float]]] = {}
    for axis, (med, lat) in AXIS_SURFACES.items():
        if med in facets and lat in facets:
            out[axis] = {
                "medial_centre": [float(v) for v in facets[med].centre],
                "lateral_centre": [float(v) for v in facets[lat].centre],
            }
    return out


def axis_direction(axis: dict[str, ArrayLike]) -> FloatArray:
    """Unit direction of an axis entry, from its medial to its lateral facet centre.

    Parameters
    ----------
    axis : dict
        An entry of :func:`axes_from_facets`: ``medial_centre`` and ``lateral_centre``, (3,)
        float each (femur mesh frame, mm).

    Returns
    -------
    (3,) float
        ``(lateral_centre - medial_centre) / |...|`` (femur mesh frame).

    Raises
    ------
    ValueError
        The two centres coincide or are not finite.
    """
    d = np.asarray(axis["lateral_centre"], dtype=float) - np.asarray(
        axis["medial_centre"], dtype=float
    )
    return unit_vector(d, "lateral_centre - medial_centre")
