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

Multi-start: a facet is doubly curved (along the groove and across it), so the least-squares
cylinder has several local minima. Each facet is fitted from the normals-based initial axis and
from the medial-lateral direction rotated by ``seed_angles_deg`` about the facet's mean normal;
the fit with the smallest residual scale (robust: ``1.4826 * median |d|``; otherwise the RMS)
is kept. Nothing here opens a file.
"""

from __future__ import annotations

import dataclasses
import warnings
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ..geometry.fits import CylinderFit, FitWarning, cylinder_from_points, facet_centre
from ..geometry.transforms import axis_angle_matrix
from .selection import unit_vector

FloatArray = NDArray[np.float64]

AXIS_SURFACES: dict[str, tuple[str, str]] = {
    "hinge": ("hinge_medial", "hinge_lateral"),
    "efc": ("efc_medial", "efc_lateral"),
    "ffc": ("ffc_medial", "ffc_lateral"),
    "tf_extension": ("tf_extension_medial", "tf_extension_lateral"),
    "tf_flexion": ("tf_flexion_medial", "tf_flexion_lateral"),
}
SURFACE_NAMES: tuple[str, ...] = tuple(s for pair in AXIS_SURFACES.values() for s in pair)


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
    """

    cylinder: CylinderFit
    centre: FloatArray
    seed: str
    angle_to_ml_deg: float

    def to_dict(self) -> dict:
        """fits.json surface entry: the contract keys first, then diagnostics."""
        d = self.cylinder.to_dict()
        d["centre"] = [float(v) for v in self.centre]
        d["seed"] = self.seed
        d["angle_to_ml_deg"] = float(self.angle_to_ml_deg)
        return d


def _score(fit: CylinderFit, points: FloatArray, robust: bool) -> float:
    q = points - fit.point
    res = np.linalg.norm(np.cross(q, fit.direction), axis=1) - fit.radius
    return float(1.4826 * np.median(np.abs(res))) if robust else float(np.sqrt(np.mean(res**2)))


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

    Returns
    -------
    FacetFit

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
    u = nrm.mean(axis=0)
    u = u - (u @ m) * m
    u = (
        u / np.linalg.norm(u)
        if np.linalg.norm(u) > 1e-9
        else np.cross(m, np.eye(3)[np.argmin(np.abs(m))])
    )
    starts: list[tuple[str, FloatArray | None]] = [("normals", None)]
    starts += [(f"ml{a:+g}", axis_angle_matrix(u, np.radians(a)) @ m) for a in seed_angles_deg]
    best: tuple[float, str, CylinderFit] | None = None
    errors: list[str] = []
    for name, seed in starts:
        try:
            fit = cylinder_from_points(
                p,
                nrm,
                initial_direction=seed,
                robust=robust,
                min_points=min_points,
                axis_sd_warn_deg=axis_sd_warn_deg,
                warn=False,
            )
        except ValueError as exc:
            msg = str(exc)
            if any(
                k in msg
                for k in (
                    "too few points",
                    "points are planar",
                    "collinear",
                    "normals are all parallel",
                )
            ):
                raise  # properties of the patch, not of the start
            errors.append(f"{name}: {exc}")
            continue
        score = _score(fit, p, robust)
        ang = float(np.degrees(np.arccos(np.clip(abs(fit.direction @ m), 0.0, 1.0))))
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
    direction = fit.direction if fit.direction @ m >= 0 else -fit.direction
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
    for note in fit.warnings:
        warnings.warn(note, FitWarning, stacklevel=2)
    angle = float(np.degrees(np.arccos(np.clip(abs(direction @ m), 0.0, 1.0))))
    return FacetFit(
        cylinder=fit, centre=facet_centre(fit, p), seed=seed_name, angle_to_ml_deg=angle
    )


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
    """Unit direction (3,) from ``medial_centre`` to ``lateral_centre`` of an axis entry."""
    d = np.asarray(axis["lateral_centre"], dtype=float) - np.asarray(
        axis["medial_centre"], dtype=float
    )
    return unit_vector(d, "lateral_centre - medial_centre")
