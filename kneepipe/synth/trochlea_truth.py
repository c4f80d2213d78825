"""Truth trochlear and condylar axes of a synthetic subject, independent of the trochlea stage.

Definition (Dzialo et al. 2019, Fig. 2)
---------------------------------------
The paper fits a least-squares cylinder to the medial and to the lateral femoral surface in
contact with the patella at EOS_0 (extension facet centres, EFC) and at EOS_90 (flexion facet
centres, FFC), and to the trochlear surface the patella visits (hinge); the tibiofemoral axes
come the same way from where the tibia articulates at EOS_0 (``tf_extension``) and EOS_90
(``tf_flexion``). Each axis joins the medial to the lateral facet centre. This module applies
that definition to what only the generator knows: the exact implicit surfaces
(:mod:`kneepipe.synth.anatomy`), the exact relative poses and the constructed medial/lateral
splits. It imports nothing from ``kneepipe.trochlea``, ``kneepipe.geometry.fits`` or
``kneepipe.stages`` (a test walks its imports): the contact criterion and the fits below are
written here, separately and simply, so the truth is not the algorithm it is used to test.

Steps (:func:`trochlea_truth`; femur canonical frame, mm)

1. Exact surface samples (:func:`dense_surface`). The femur-mesh faces near the facing bones
   are covered with barycentric grids, thinned to one point per ``DENSE_SPACING_MM`` cube and
   moved onto the zero level set of the implicit femur by Newton steps along its gradient (the
   normal). The facing bone (patella, tibia) is sampled the same way, finer
   (``OTHER_SPACING_MM``), so the distance to the nearest sample is the surface distance to
   about 0.01 mm at gap range.
2. Contact (:func:`facing_distances`, :func:`contact_patch`). A femoral point can be in
   contact with the facing bone at a pose when the segment to its nearest point on that bone
   lies within ``FACING_ANGLE_DEG`` (60 deg) of both outward normals: the two surfaces face
   each other across the gap. For the tibia only the plateaus count (tibial normals within
   ``PLATEAU_NORMAL_DEG``, 30 deg, of the tibia's superior axis), and the femoral normal must
   lie within the same angle of the tibia's inferior axis. Of these points, each side's
   contact patch is the ``CONTACT_AREA_MM2`` (250 mm^2) of surface nearest the facing bone.
   The hinge patch of a side is the union of its five per-pose patches.
3. Fit (:func:`fit_facet`): a free five-parameter cylinder (:func:`cylinder_fit`), or an
   ML-constrained fit (:func:`circle_fit`): the axis parallel to the ML direction, the patch
   cut into 1 mm sagittal slices along ML, each slice an arc about that axis with its own
   radius. Both are geometric least squares (``scipy.optimize.least_squares``; plain, not
   robust: the samples are exact). Which facets get which fit is the facet rule
   (:data:`FACET_RULES`, ``trochlea.facet_rule``).
4. Facet centre: the point of the fitted axis nearest the patch centroid; the axis runs from
   the medial to the lateral facet centre. ML direction: the exact epicondyles.

Choices the paper does not make, and why
----------------------------------------
- Contact by area, not by a gap margin. The synthetic bones never touch (a 3-7 mm bone gap
  stands for the cartilage), so "in contact" needs a rule for how far from the closest point a
  patch extends. A fixed area per facet is one number, gives every facet the same support for
  its fit, and changes continuously with the poses. 250 mm^2 is about the median facet area
  the stage's default 2.5 mm gap margin gives on the 100-subject cohort (240-400 mm^2). The
  stage's margin ladder, its per-side widening to 150 mm^2 and its cut-back are not copied.
- Each side on its own nearest points, not within a common margin of the joint's smallest
  gap: a tilted patella or a lifted condyle would otherwise leave one facet with nothing to
  fit, and the paper fits both.
- The facing limit only removes surfaces that face away; the distance decides the patch.
  60 deg changes no EFC patch of the sample against 45 or 89 deg; 30 deg cut into the
  nearest surface of the FFC (sample S01: the axis 11-13 deg away).
- The condyles against the plateaus only, facing along the tibial axis. Against the whole
  tibia, the lateral condyle at 90 deg (lifted 2-3 mm above the medial one) took the rounded
  notch-side rim, which faces the eminence at the same distance as the condyle faces the
  plateau (sample S01: normals up to 85 deg from the sagittal plane, the facet centre 6.7 mm
  away, radius 32.8 instead of 26.7 mm). The condyles articulate with the plateaus (through
  the menisci), not with the eminence; the limit replaces the stage's condylar window and
  notch band, which are not copied.
- Medial/lateral split by construction (the sulcus of the trochlear profile, the notch centre
  plane), passed in by the generator: the truth does not estimate what it knows.
- The ML-constrained fit lets the radius vary from slice to slice. A trochlear facet slopes
  towards the groove (a cone) and a condyle is rounded across (a barrel); with one radius for
  the whole patch the sagittal projection is a band, not an arc, and the "centre" follows the
  band's shape (sample S01: FFC radii 12.5 and 14.6 mm instead of 24.3 and 32.9, centres 12
  and 19 mm away). One radius per 1 mm slice is exact on any surface of revolution about an
  ML-parallel axis and assumes no radius profile (the stage assumes a quadratic one); 2 and
  0.5 mm slices move S01's facet centres by at most 1.0 mm.
- Free cylinders start from the ML-constrained fit: the axis sought is the facet's flexion
  axis, and the least-squares minimum nearest the ML direction is that facet's cylinder (a
  doubly curved facet also fits a cylinder lying along the groove). The facet rules' own
  definition (docs/method.md, "Trochlear facet rule") then applies: a free cylinder more than
  ``MAX_FREE_ANGLE_TO_ML_DEG`` (60 deg) from ML, or concave (its axis outside the bone), is
  replaced by the ML-constrained one; the ``-bounded`` rules bound the ML-constrained EFC and
  FFC radii at ``MAX_BOUNDED_RADIUS_MM`` (60 mm).

What the truth proves and what it does not: it fixes one reading of the paper's definition on
exact geometry and exact poses, computed by code the stage does not share. The stage's error
against it is the combined effect of the registration, the meshes, the estimated splits and
the stage's estimator choices (margins, windows, robust fits, radius profiles) against this
reading. It cannot say that either reading is the paper's intent: where the definitions
differ the error is definitional, and which definition serves the models better is measured
on the models (``tests/benchmarks/bench_facet_rules.py``).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Mapping
from dataclasses import dataclass

import numpy as np
import trimesh
from numpy.typing import NDArray
from scipy.optimize import least_squares
from scipy.spatial import cKDTree

FloatArray = NDArray[np.float64]
Field = Callable[[FloatArray], FloatArray]

#: Spacing of the exact femoral samples (mm).
DENSE_SPACING_MM = 0.5
#: Spacing of the exact samples of the facing bone (patella, tibia), used for distances (mm).
OTHER_SPACING_MM = 0.35
#: Femur mesh vertices within (smallest distance + this) of a facing bone are sampled (mm).
REGION_PAD_MM = 14.0
#: Femoral points farther than this from the facing bone are never in contact (mm).
SEARCH_RADIUS_MM = 25.0
#: The gap segment must lie within this angle of both outward normals (deg; module docstring).
FACING_ANGLE_DEG = 60.0
#: The condyles articulate with the tibial samples whose normal is within this angle of the
#: tibia's superior axis (deg): the plateaus, not the intercondylar eminence.
PLATEAU_NORMAL_DEG = 30.0
#: Area of each side's contact patch at one pose (mm^2; module docstring).
CONTACT_AREA_MM2 = 250.0
#: Fewest points a facet fit accepts.
MIN_FIT_POINTS = 20
#: A free trochlear cylinder farther than this from ML is replaced by the ML-constrained one (deg).
MAX_FREE_ANGLE_TO_ML_DEG = 60.0
#: Width of the sagittal slices of the ML-constrained fit, each with its own radius (mm).
SLICE_MM = 1.0
#: Radius bound of the ``-bounded`` facet rules' ML-constrained EFC / FFC fits (mm).
MAX_BOUNDED_RADIUS_MM = 60.0
#: A free cylinder with fewer than this share of outward normals pointing away from its axis is
#: concave (axis outside the bone).
MIN_CONVEX_FRACTION = 0.5

AXES: tuple[str, ...] = ("hinge", "efc", "ffc", "tf_extension", "tf_flexion")
#: Axes whose facets are always ML-constrained: the condyles are nearly spherical and the
#: distal trochlea at 90 deg is where the facets widen into them (docs/method.md).
ALWAYS_ML_CONSTRAINED: tuple[str, ...] = ("ffc", "tf_extension", "tf_flexion")


@dataclass(frozen=True)
class TruthRule:
    """How one facet rule fits the facets (docs/method.md, "Trochlear facet rule").

    Attributes
    ----------
    ml_constrained : tuple of str
        Axes ML-constrained in addition to :data:`ALWAYS_ML_CONSTRAINED`.
    bounded_radius : tuple of str
        Axes whose ML-constrained radius is bounded at :data:`MAX_BOUNDED_RADIUS_MM`.
    """

    ml_constrained: tuple[str, ...] = ()
    bounded_radius: tuple[str, ...] = ()


#: The facet rules, as docs/method.md defines them (the same names as ``trochlea.facet_rule``).
FACET_RULES: dict[str, TruthRule] = {
    "free": TruthRule(),
    "free-bounded": TruthRule(bounded_radius=("efc", "ffc")),
    "efc-constrained": TruthRule(ml_constrained=("efc",)),
    "efc-constrained-bounded": TruthRule(ml_constrained=("efc",), bounded_radius=("efc", "ffc")),
}


# --------------------------------------------------------------------------------------------
# Exact surface samples
# --------------------------------------------------------------------------------------------
def project_to_surface(
    field: Field, points: FloatArray, iterations: int = 3
) -> tuple[FloatArray, FloatArray]:
    """Move points onto the zero level set of ``field`` by Newton steps along its gradient.

    Parameters
    ----------
    field : callable
        ``field(points (n, 3)) -> (n,)``, negative inside, in the frame and units of ``points``.
    points : (n, 3) float
        Points near the surface (mm).
    iterations : int
        Newton steps ``p <- p - f grad / |grad|^2`` (central differences, step 0.02 mm).

    Returns
    -------
    points : (n, 3) float
        Projected points.
    normals : (n, 3) float
        Unit outward normals (normalised field gradient) at the projected points.
    """
    p = np.asarray(points, dtype=float).copy()
    h = 0.02
    eye = np.eye(3) * h

    def grad(q: FloatArray) -> FloatArray:
        return np.stack(
            [(field(q + eye[k]) - field(q - eye[k])) / (2 * h) for k in range(3)], axis=-1
        )

    for _ in range(iterations):
        f = field(p)
        g = grad(p)
        g2 = np.maximum(np.einsum("ij,ij->i", g, g), 1e-12)
        step = (f / g2)[:, None] * g
        # never move more than 1 mm per step (the points start within a fraction of a mm)
        ln = np.linalg.norm(step, axis=1, keepdims=True)
        p -= step * np.minimum(1.0, 1.0 / np.maximum(ln, 1e-12))
    g = grad(p)
    return p, g / np.maximum(np.linalg.norm(g, axis=1, keepdims=True), 1e-12)


def dense_surface(
    mesh: trimesh.Trimesh,
    vertex_mask: NDArray[np.bool_],
    field: Field,
    spacing_mm: float = DENSE_SPACING_MM,
) -> tuple[FloatArray, FloatArray, float]:
    """Dense, even samples of the exact surface over the faces touching ``vertex_mask``.

    Parameters
    ----------
    mesh : trimesh.Trimesh
        The bone mesh (marching cubes of ``field``), same frame as ``field``.
    vertex_mask : (n_vertices,) bool
        Region of interest (faces with at least one such vertex are sampled).
    field : callable
        Implicit surface, negative inside (mm).
    spacing_mm : float
        Sample spacing: each face gets a barycentric grid of points at most 0.7 spacing apart;
        they are thinned to one point per cube of this size, then projected onto the zero level
        set.

    Returns
    -------
    points : (k, 3) float
    normals : (k, 3) float
        Outward unit normals (field gradient).
    area_per_point_mm2 : float
        Area of the sampled faces over the number of points.
    """
    faces = mesh.faces[np.any(vertex_mask[mesh.faces], axis=1)]
    if len(faces) == 0:
        return np.zeros((0, 3)), np.zeros((0, 3)), 0.0
    tri = mesh.vertices[faces]  # (f, 3, 3)
    area = float(trimesh.triangles.area(tri).sum())
    longest = np.linalg.norm(tri - np.roll(tri, 1, axis=1), axis=2).max(axis=1)
    n_sub = np.maximum(np.ceil(longest / (0.7 * spacing_mm)).astype(int), 1)
    chunks = []
    for n in np.unique(n_sub):  # barycentric grid with n intervals per edge
        i, j = np.meshgrid(np.arange(n + 1), np.arange(n + 1), indexing="ij")
        ok = i + j <= n
        w = np.stack([i[ok], j[ok], n - i[ok] - j[ok]], axis=-1) / n  # (m, 3)
        chunks.append(np.einsum("mk,fkd->fmd", w, tri[n_sub == n]).reshape(-1, 3))
    v = np.concatenate(chunks)
    # thin first (the projection moves points by well under a tenth of the spacing)
    key = np.floor(v / spacing_mm).astype(np.int64)
    _, first = np.unique(key, axis=0, return_index=True)
    p, n = project_to_surface(field, v[np.sort(first)])
    return p, n, area / max(len(p), 1)


# --------------------------------------------------------------------------------------------
# Contact
# --------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class FacingBone:
    """Exact samples of a facing bone in its own frame (mm) and their k-d tree."""

    points: FloatArray
    normals: FloatArray
    tree: cKDTree

    @classmethod
    def from_samples(cls, points: FloatArray, normals: FloatArray) -> FacingBone:
        """From ``(m, 3)`` samples and outward unit normals (the bone's frame, mm)."""
        return cls(np.asarray(points, float), np.asarray(normals, float), cKDTree(points))


def facing_distances(
    points: FloatArray,
    normals: FloatArray,
    other: FacingBone,
    T_femur_other: FloatArray,
    *,
    facing_axis: FloatArray | None = None,
) -> FloatArray:
    """Distance of each femoral point to the facing bone, inf where the two do not face.

    Parameters
    ----------
    points, normals : (k, 3) float
        Femoral samples and outward unit normals (femur frame, mm).
    other : FacingBone
        The facing bone's samples in its own frame.
    T_femur_other : (4, 4) float
        Pose of the facing bone in the femur frame.
    facing_axis : (3,) float, optional
        Unit axis of the facing bone (its frame) that its articular surface faces along (the
        tibia's superior axis): femoral points whose normal is more than ``PLATEAU_NORMAL_DEG``
        from its reverse are left out as well.

    Returns
    -------
    (k,) float
        Distance to the nearest sample of the facing bone (mm) where the segment to it lies
        within ``FACING_ANGLE_DEG`` of the femoral normal and of the facing bone's normal
        there (reversed); inf elsewhere and beyond ``SEARCH_RADIUS_MM``.
    """
    R, t = T_femur_other[:3, :3], T_femur_other[:3, 3]
    q = (points - t) @ R  # femoral points in the facing bone's frame
    qn = normals @ R
    d, j = other.tree.query(q, distance_upper_bound=SEARCH_RADIUS_MM)
    near = np.isfinite(d)
    j = np.where(near, j, 0)
    seg = (other.points[j] - q) / np.maximum(d, 1e-12)[:, None]  # femur -> other, unit
    c = np.cos(np.radians(FACING_ANGLE_DEG))
    facing = (np.einsum("ij,ij->i", qn, seg) >= c) & (
        np.einsum("ij,ij->i", other.normals[j], -seg) >= c
    )
    if facing_axis is not None:
        facing &= qn @ -np.asarray(facing_axis, float) >= np.cos(np.radians(PLATEAU_NORMAL_DEG))
    return np.where(near & facing, d, np.inf)


def contact_patch(
    distances_mm: FloatArray, side: NDArray[np.bool_], area_per_point_mm2: float
) -> NDArray[np.bool_]:
    """The ``CONTACT_AREA_MM2`` of one side's facing surface nearest the facing bone.

    Parameters
    ----------
    distances_mm : (k,) float
        :func:`facing_distances` of the dense femoral points at one pose.
    side : (k,) bool
        The side (constructed medial or lateral).
    area_per_point_mm2 : float
        Surface area one dense point stands for.

    Returns
    -------
    (k,) bool
        The patch: the side's ``ceil(CONTACT_AREA_MM2 / area_per_point_mm2)`` facing points of
        smallest distance (fewer when the side has fewer facing points).
    """
    n = int(np.ceil(CONTACT_AREA_MM2 / area_per_point_mm2))
    idx = np.flatnonzero(side & np.isfinite(distances_mm))
    keep = idx[np.argsort(distances_mm[idx], kind="stable")[:n]]
    mask = np.zeros(len(distances_mm), dtype=bool)
    mask[keep] = True
    return mask


# --------------------------------------------------------------------------------------------
# Fits
# --------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class TruthFit:
    """One facet's cylinder (femur frame, mm).

    Attributes
    ----------
    point : (3,) float
        A point of the axis.
    direction : (3,) float
        Unit axis direction, pointing laterally (``direction . ml >= 0``).
    radius : float
        mm.
    rms_mm : float
        RMS of the geometric residuals ``|(p - point) x direction| - radius``.
    n_points : int
    axis_sd_deg : float
        Axis SD from the Gauss-Newton covariance (0 for an ML-constrained fit).
    centre : (3,) float
        Facet centre: the axis point nearest the patch centroid.
    angle_to_ml_deg : float
    fit : str
        ``"free"`` or ``"ml_constrained"``.
    reason : str
        Why a free fit was replaced ("" otherwise).
    """

    point: FloatArray
    direction: FloatArray
    radius: float
    rms_mm: float
    n_points: int
    axis_sd_deg: float
    centre: FloatArray
    angle_to_ml_deg: float
    fit: str
    reason: str = ""


def _plane_basis(ml: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Two unit vectors completing ``ml`` (unit) to a right-handed orthonormal basis."""
    helper = np.eye(3)[np.argmin(np.abs(ml))]
    u = np.cross(ml, helper)
    u /= np.linalg.norm(u)
    return u, np.cross(ml, u)


def _tight() -> dict[str, float]:
    return {"xtol": 1e-14, "ftol": 1e-14, "gtol": 1e-14, "max_nfev": 2000}


def _finish(
    points: FloatArray,
    point: FloatArray,
    direction: FloatArray,
    radius: float,
    ml: FloatArray,
    axis_sd_deg: float,
    fit: str,
    reason: str = "",
) -> TruthFit:
    d = direction if direction @ ml >= 0 else -direction
    q = points - point
    res = np.linalg.norm(np.cross(q, d), axis=1) - radius
    centroid = points.mean(axis=0)
    centre = point + ((centroid - point) @ d) * d
    ang = float(np.degrees(np.arccos(np.clip(abs(d @ ml), 0.0, 1.0))))
    return TruthFit(
        point=point,
        direction=d,
        radius=float(radius),
        rms_mm=float(np.sqrt(np.mean(res**2))),
        n_points=len(points),
        axis_sd_deg=float(axis_sd_deg),
        centre=centre,
        angle_to_ml_deg=ang,
        fit=fit,
        reason=reason,
    )


def circle_fit(
    points: FloatArray,
    ml_dir: FloatArray,
    *,
    max_radius_mm: float | None = None,
    slice_mm: float | None = SLICE_MM,
) -> TruthFit:
    """Least-squares surface of revolution about an ML-parallel axis (module docstring).

    The patch is cut into sagittal slices ``slice_mm`` wide along ML; every slice is an arc
    with its own radius, all about one ML-parallel axis. With ``slice_mm=None`` the radius is
    common to all points: a circle in the sagittal plane (a cylinder along ML).

    Parameters
    ----------
    points : (n, 3) float
        Patch points (mm).
    ml_dir : (3,) float
        Medial-to-lateral direction (normalised here).
    max_radius_mm : float, optional
        Upper bound of every slice's radius (bounded facet rules).
    slice_mm : float or None
        Slice width along ML (mm).

    Returns
    -------
    TruthFit
        ``fit == "ml_constrained"``; ``radius`` is the point-weighted mean slice radius.
        Minimises ``sum (|(p - c) x ml| - r_slice(p))^2`` over the axis position ``c`` (in
        the plane normal to ML through the centroid) and the slice radii, started from the
        algebraic fit ``x^2 + y^2 = 2 a x + 2 b y + k_slice`` (exact on a surface of
        revolution).
    """
    p = _checked(points)
    ml = np.asarray(ml_dir, float) / np.linalg.norm(ml_dir)
    u, v = _plane_basis(ml)
    c0 = p.mean(axis=0)
    xy = (p - c0) @ np.stack([u, v], axis=1)  # (n, 2) sagittal coordinates
    if slice_mm is None:
        slab = np.zeros(len(p), dtype=int)
    else:
        slab = np.floor(((p - c0) @ ml) / slice_mm).astype(int)
    _, slab = np.unique(slab, return_inverse=True)
    m = int(slab.max()) + 1
    onehot = np.zeros((len(p), m))
    onehot[np.arange(len(p)), slab] = 1.0
    sol, *_ = np.linalg.lstsq(np.column_stack([2 * xy, onehot]), (xy**2).sum(axis=1), rcond=None)
    a, b = sol[:2]
    r_start = np.sqrt(np.maximum(sol[2:] + a * a + b * b, 1e-12))
    upper = np.inf if max_radius_mm is None else float(max_radius_mm)
    if np.any(r_start >= upper):  # start inside the bound, on the same side of the patch
        n_out = -(xy.mean(axis=0) - [a, b])
        n_out /= max(np.linalg.norm(n_out), 1e-12)
        a, b = xy.mean(axis=0) + n_out * 0.999 * upper
        r_start = np.full(m, 0.999 * upper)

    def res(x: FloatArray) -> FloatArray:
        return np.hypot(xy[:, 0] - x[0], xy[:, 1] - x[1]) - x[2:][slab]

    fit = least_squares(
        res,
        np.r_[a, b, r_start],
        bounds=(np.r_[-np.inf, -np.inf, np.zeros(m)], np.r_[np.inf, np.inf, np.full(m, upper)]),
        method="trf",
        **_tight(),
    )
    a, b = fit.x[:2]
    radius = float(np.mean(fit.x[2:][slab]))
    out = _finish(p, c0 + a * u + b * v, ml, radius, ml, 0.0, "ml_constrained")
    return dataclasses.replace(out, rms_mm=float(np.sqrt(np.mean(fit.fun**2))))


def cylinder_fit(points: FloatArray, ml_dir: FloatArray) -> TruthFit:
    """Least-squares free cylinder, started from :func:`circle_fit` (axis along ML).

    Parameters
    ----------
    points : (n, 3) float
        Patch points (mm).
    ml_dir : (3,) float
        Medial-to-lateral direction: the start, and the parametrisation's reference (the axis
        is ``normalise(ml + alpha u + beta v)`` through ``centroid + a u + b v``, ``u, v``
        normal to ML; any axis not perpendicular to ML is reachable).

    Returns
    -------
    TruthFit
        ``fit == "free"``; minimises ``sum (|(p - x0) x d| - r)^2`` over the five parameters.
    """
    p = _checked(points)
    ml = np.asarray(ml_dir, float) / np.linalg.norm(ml_dir)
    u, v = _plane_basis(ml)
    c0 = p.mean(axis=0)
    start = circle_fit(p, ml)  # the radius profile's axis and its radius at the centroid
    a0, b0 = (start.point - c0) @ u, (start.point - c0) @ v

    def axis(x: FloatArray) -> tuple[FloatArray, FloatArray]:
        d = ml + x[0] * u + x[1] * v
        return c0 + x[2] * u + x[3] * v, d / np.linalg.norm(d)

    def res(x: FloatArray) -> FloatArray:
        x0, d = axis(x)
        return np.linalg.norm(np.cross(p - x0, d), axis=1) - x[4]

    sol = least_squares(res, [0.0, 0.0, a0, b0, start.radius], method="lm", **_tight())
    x0, d = axis(sol.x)
    # axis SD: Gauss-Newton covariance of the two tilt parameters (radians of tilt at ML;
    # scaled by cos^2 of the tilt elsewhere), residual variance from the fit
    dof = max(len(p) - 5, 1)
    s2 = float(sol.fun @ sol.fun) / dof
    try:
        cov = np.linalg.inv(sol.jac.T @ sol.jac) * s2
        tilt = np.arctan(np.hypot(sol.x[0], sol.x[1]))
        sd = float(np.degrees(np.sqrt(max(np.linalg.eigvalsh(cov[:2, :2]).max(), 0.0))))
        sd *= np.cos(tilt) ** 2
    except np.linalg.LinAlgError:
        sd = float("inf")
    return _finish(p, x0, d, sol.x[4], ml, sd, "free")


def convex_fraction(fit: TruthFit, points: FloatArray, normals: FloatArray) -> float:
    """Share of a patch's outward normals pointing away from the cylinder axis (1: convex).

    Parameters
    ----------
    fit : TruthFit
        The facet's cylinder (femur frame, mm).
    points, normals : (n, 3) float
        The patch's points (femur frame, mm) and outward unit normals.

    Returns
    -------
    float
        Fraction (0-1) of normals with a positive component along the radial direction.
    """
    q = points - fit.point
    radial = q - np.outer(q @ fit.direction, fit.direction)
    return float(np.mean(np.einsum("ij,ij->i", radial, normals) > 0))


def sphere_fit(points: FloatArray) -> dict[str, object]:
    """Least-squares sphere (algebraic, exact for points on a sphere): a diagnostic only.

    Returns ``{"centre": (3,), "radius": float, "rms_mm": float}`` (mm).

    Parameters
    ----------
    points : (n, 3) float
        Patch points (mm); at least ``MIN_FIT_POINTS``.

    Returns
    -------
    dict
        ``centre`` (3,) float, ``radius`` and ``rms_mm`` (RMS of the radial residuals), mm.

    Raises
    ------
    ValueError
        ``points`` is not (n, 3) or has too few points.
    """
    p = _checked(points)
    A = np.column_stack([2 * p, np.ones(len(p))])
    (a, b, c, k), *_ = np.linalg.lstsq(A, (p**2).sum(axis=1), rcond=None)
    centre = np.array([a, b, c])
    r = float(np.sqrt(max(k + centre @ centre, 0.0)))
    rms = float(np.sqrt(np.mean((np.linalg.norm(p - centre, axis=1) - r) ** 2)))
    return {"centre": centre, "radius": r, "rms_mm": rms}


def _checked(points: FloatArray) -> FloatArray:
    p = np.asarray(points, dtype=float)
    if p.ndim != 2 or p.shape[1] != 3:
        raise ValueError(f"points must be (n, 3), got {p.shape}")
    if len(p) < MIN_FIT_POINTS:
        raise ValueError(f"too few points for a facet fit: {len(p)} < {MIN_FIT_POINTS}")
    return p


def rule_for(facet_rule: str) -> TruthRule:
    """The :class:`TruthRule` of a facet rule name (ValueError for an unknown one).

    Parameters
    ----------
    facet_rule : str
        A key of :data:`FACET_RULES`.

    Returns
    -------
    TruthRule
        Its ML-constrained and radius-bounded axes.

    Raises
    ------
    ValueError
        ``facet_rule`` is not a key of :data:`FACET_RULES`.
    """
    if facet_rule not in FACET_RULES:
        raise ValueError(f"unknown facet_rule {facet_rule!r}; choose one of {sorted(FACET_RULES)}")
    return FACET_RULES[facet_rule]


def fit_facet(
    points: FloatArray,
    normals: FloatArray,
    ml_dir: FloatArray,
    axis: str,
    facet_rule: str = "free",
) -> TruthFit:
    """The truth's fit of one facet patch of ``axis`` under ``facet_rule`` (module docstring).

    Parameters
    ----------
    points, normals : (n, 3) float
        Patch points (mm) and outward unit normals, one frame.
    ml_dir : (3,) float
        Medial-to-lateral direction (exact epicondyles).
    axis : str
        One of :data:`AXES`.
    facet_rule : str
        A key of :data:`FACET_RULES`.

    Returns
    -------
    TruthFit
    """
    if axis not in AXES:
        raise ValueError(f"unknown axis {axis!r}; choose one of {AXES}")
    rule = rule_for(facet_rule)
    bound = MAX_BOUNDED_RADIUS_MM if axis in rule.bounded_radius else None
    if axis in ALWAYS_ML_CONSTRAINED or axis in rule.ml_constrained:
        return circle_fit(points, ml_dir, max_radius_mm=bound)
    free = cylinder_fit(points, ml_dir)
    reasons = []
    if free.angle_to_ml_deg > MAX_FREE_ANGLE_TO_ML_DEG:
        reasons.append(f"axis {free.angle_to_ml_deg:.1f} deg from ML")
    if convex_fraction(free, np.asarray(points, float), np.asarray(normals, float)) < (
        MIN_CONVEX_FRACTION
    ):
        reasons.append("concave")
    if not reasons:
        return free
    con = circle_fit(points, ml_dir, max_radius_mm=bound)
    return dataclasses.replace(con, reason="; ".join(reasons))


# --------------------------------------------------------------------------------------------
# The truth
# --------------------------------------------------------------------------------------------
def _plateaus(points: FloatArray, normals: FloatArray) -> FacingBone:
    """The tibial samples that face proximally: outward normal within ``PLATEAU_NORMAL_DEG`` of
    the tibia's canonical +y (superior) axis (the plateaus, not the eminence or the rim)."""
    keep = normals[:, 1] >= np.cos(np.radians(PLATEAU_NORMAL_DEG))
    return FacingBone.from_samples(points[keep], normals[keep])


def truth_patches(
    femur: trimesh.Trimesh,
    patella: trimesh.Trimesh,
    tibia: trimesh.Trimesh,
    femur_field: Field,
    patella_field: Field,
    tibia_field: Field,
    T_femur_patella: Mapping[str, FloatArray],
    T_femur_tibia: Mapping[str, FloatArray],
    medial_trochlea: Callable[[FloatArray], NDArray[np.bool_]],
    medial_condyle: Callable[[FloatArray], NDArray[np.bool_]],
    *,
    extension_pose: str = "EOS_0",
    flexion_pose: str = "EOS_90",
    spacing_mm: float = DENSE_SPACING_MM,
) -> tuple[dict[str, tuple[FloatArray, FloatArray]], dict]:
    """The contact patches of every facet (module docstring, steps 1-2), femur frame.

    Parameters are those of :func:`trochlea_truth` (without ``ml_dir`` and ``facet_rule``).

    Parameters
    ----------
    femur, patella, tibia : trimesh.Trimesh
        Noise-free meshes in their own (canonical) frames, mm.
    femur_field, patella_field, tibia_field : callable
        The exact implicit bones, each in its mesh frame (mm, negative inside).
    T_femur_patella : mapping of str to (4, 4) float
        True patella pose in the femur frame at every EOS pose.
    T_femur_tibia : mapping of str to (4, 4) float
        True tibia pose in the femur frame, at least at the extension and flexion poses.
    medial_trochlea, medial_condyle : callable
        ``f(points (k, 3)) -> (k,) bool``: the constructed medial/lateral splits.
    extension_pose, flexion_pose : str
        The poses of the extension facets (``efc``, ``tf_extension``) and the flexion facets
        (``ffc``, ``tf_flexion``).
    spacing_mm : float
        Dense sample spacing (mm).

    Returns
    -------
    patches : dict
        ``"<axis>_<side>" -> (points (n, 3), normals (n, 3))``, mm.
    selection : dict
        Per axis: ``area_mm2`` and ``n_points`` per side, the smallest facing distance per
        side and pose (``side_gap_mm``) and the distance at the patch's edge (``edge_mm``).
    """
    roi = np.zeros(len(femur.vertices), dtype=bool)
    roi_o = {"patella": np.zeros(len(patella.vertices), bool),
             "tibia": np.zeros(len(tibia.vertices), bool)}  # fmt: skip
    pairs = [("patella", patella, T) for T in T_femur_patella.values()] + [
        ("tibia", tibia, T_femur_tibia[p]) for p in (extension_pose, flexion_pose)
    ]
    f_tree = cKDTree(femur.vertices)
    for key, other, T in pairs:
        other_v = trimesh.transform_points(other.vertices, T)
        d, _ = cKDTree(other_v).query(femur.vertices)
        roi |= d < d.min() + REGION_PAD_MM
        d_o, _ = f_tree.query(other_v)
        roi_o[key] |= d_o < d_o.min() + REGION_PAD_MM
    pts, nrm, area_pp = dense_surface(femur, roi, femur_field, spacing_mm)
    bones = {
        "patella": FacingBone.from_samples(
            *dense_surface(patella, roi_o["patella"], patella_field, OTHER_SPACING_MM)[:2]
        ),
        "tibia": _plateaus(
            *dense_surface(tibia, roi_o["tibia"], tibia_field, OTHER_SPACING_MM)[:2]
        ),
    }
    med_t, med_c = medial_trochlea(pts), medial_condyle(pts)
    specs = {
        "hinge": ("patella", list(T_femur_patella.values()), med_t),
        "efc": ("patella", [T_femur_patella[extension_pose]], med_t),
        "ffc": ("patella", [T_femur_patella[flexion_pose]], med_t),
        "tf_extension": ("tibia", [T_femur_tibia[extension_pose]], med_c),
        "tf_flexion": ("tibia", [T_femur_tibia[flexion_pose]], med_c),
    }
    patches, selection = {}, {}
    for name, (bone, T_list, medial) in specs.items():
        axis = None if bone == "patella" else np.array([0.0, 1.0, 0.0])  # tibia: superior
        dist = [facing_distances(pts, nrm, bones[bone], T, facing_axis=axis) for T in T_list]
        info: dict = {"area_mm2": {}, "n_points": {}, "side_gap_mm": {}, "edge_mm": {}}
        for side, sm in (("medial", medial), ("lateral", ~medial)):
            sel = np.zeros(len(pts), dtype=bool)
            edges = []
            for d in dist:
                one = contact_patch(d, sm, area_pp)
                sel |= one
                edges.append(float(d[one].max()) if one.any() else float("inf"))
            patches[f"{name}_{side}"] = (pts[sel], nrm[sel])
            info["area_mm2"][side] = float(sel.sum() * area_pp)
            info["n_points"][side] = int(sel.sum())
            info["side_gap_mm"][side] = [float(np.min(d[sm], initial=np.inf)) for d in dist]
            info["edge_mm"][side] = edges
        selection[name] = info
    return patches, selection


def trochlea_truth(
    femur: trimesh.Trimesh,
    patella: trimesh.Trimesh,
    tibia: trimesh.Trimesh,
    femur_field: Field,
    patella_field: Field,
    tibia_field: Field,
    T_femur_patella: Mapping[str, FloatArray],
    T_femur_tibia: Mapping[str, FloatArray],
    ml_dir: FloatArray,
    medial_trochlea: Callable[[FloatArray], NDArray[np.bool_]],
    medial_condyle: Callable[[FloatArray], NDArray[np.bool_]],
    *,
    extension_pose: str = "EOS_0",
    flexion_pose: str = "EOS_90",
    spacing_mm: float = DENSE_SPACING_MM,
    facet_rule: str = "free",
) -> tuple[dict, dict, dict]:
    """Truth hinge, EFC, FFC and condylar axes (module docstring), femur frame.

    Parameters
    ----------
    femur, patella, tibia : trimesh.Trimesh
        Noise-free meshes in their own (canonical) frames, mm.
    femur_field, patella_field, tibia_field : callable
        The exact implicit bones, each in its mesh frame (mm, negative inside).
    T_femur_patella : mapping of str to (4, 4) float
        True patella pose in the femur frame at every EOS pose (the hinge uses all of them).
    T_femur_tibia : mapping of str to (4, 4) float
        True tibia pose in the femur frame, at least at the extension and flexion poses.
    ml_dir : (3,) float
        Medial-to-lateral direction (exact epicondyles).
    medial_trochlea, medial_condyle : callable
        ``f(points (k, 3)) -> (k,) bool``: the constructed medial/lateral splits.
    extension_pose, flexion_pose : str
    spacing_mm : float
        Dense sample spacing (mm).
    facet_rule : str
        A key of :data:`FACET_RULES` (the stage's ``trochlea.facet_rule``): a truth is
        comparable only with a stage run under the same rule.

    Returns
    -------
    axes : dict
        ``{name: {"medial_centre": (3,), "lateral_centre": (3,)}}``.
    surfaces : dict
        ``"<name>_<side>" -> {point, direction, radius, rms_mm, n_points, axis_sd_deg, centre,
        angle_to_ml_deg, fit, fit_reason, area_mm2, warnings, sphere}``.
    selection : dict
        Per axis: :func:`truth_patches`'s record.
    """
    rule_for(facet_rule)
    ml = np.asarray(ml_dir, dtype=float)
    ml = ml / np.linalg.norm(ml)
    patches, selection = truth_patches(
        femur, patella, tibia, femur_field, patella_field, tibia_field,
        T_femur_patella, T_femur_tibia, medial_trochlea, medial_condyle,
        extension_pose=extension_pose, flexion_pose=flexion_pose, spacing_mm=spacing_mm,
    )  # fmt: skip
    axes: dict = {}
    surfaces: dict = {}
    for name in AXES:
        centres = {}
        for side in ("medial", "lateral"):
            p, n = patches[f"{name}_{side}"]
            fit = fit_facet(p, n, ml, name, facet_rule)
            surfaces[f"{name}_{side}"] = {
                "point": fit.point,
                "direction": fit.direction,
                "radius": fit.radius,
                "rms_mm": fit.rms_mm,
                "n_points": fit.n_points,
                "axis_sd_deg": fit.axis_sd_deg,
                "centre": fit.centre,
                "angle_to_ml_deg": fit.angle_to_ml_deg,
                "fit": fit.fit,
                "fit_reason": fit.reason,
                "area_mm2": selection[name]["area_mm2"][side],
                "warnings": [],
                "sphere": sphere_fit(p),
            }
            centres[f"{side}_centre"] = fit.centre
        axes[name] = centres
    return axes, surfaces, selection
