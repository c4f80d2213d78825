"""Least-squares sphere and cylinder fits to surface points (femoral trochlea and condyles).

All coordinates are in one Cartesian frame chosen by the caller (kneepipe uses the femur mesh
frame, mm); lengths come back in the units of the input, angles in degrees where a name says
``_deg``. Nothing here opens a file.

Cylinder model
--------------
A cylinder is a point ``x0`` on its axis, a unit direction ``a`` and a radius ``r``. The
geometric residual of a point ``p`` is its distance to the axis minus the radius,
``d = |(p - x0) x a| - r`` (mm); the fit minimises ``sum rho(d_i)`` with ``rho`` the square (plain
least squares) or Huber's function (``robust=True``). The solver is Gauss-Newton with
Levenberg-Marquardt damping in the local parametrisation of I. M. Smith's NPL LSGE
``lscylinder.m`` (vendored in msk-STAPLE, ``GIBOC-core/SubFunctions/FittingFun/LSGE``): at every
iteration the current axis is rotated onto z and translated to the origin, and the update is the
5-vector ``(dx, dy, da, db, dr)``: a shift of the axis point in the plane normal to the axis, a
small tilt of the axis (rad) and a radius change. After each step ``x0`` is moved along the axis
to the plane through the data centroid normal to the axis, which removes the free parameter and
makes ``(da, db)`` the tilt of the axis about the patch centre. The covariance of the five
parameters is ``s^2 (J^T W J)^-1`` at the solution with ``s^2 = sum(w d^2) / (n - 5)``;
``axis_sd_deg`` is the square root of the trace of its 2x2 tilt block (the RMS angle between the
fitted and the true direction under that linearisation) and ``radius_sd_mm`` the radius SD. A
shallow patch (small arc, or a short strip) pins the axis poorly: the SD grows, a
:class:`FitWarning` is issued and the text goes into ``CylinderFit.warnings``.

Initial axis: the direction most orthogonal to the surface normals (the eigenvector of the
smallest eigenvalue of ``sum n n^T``; Lukacs, Martin & Marshall 1998), or a direction given by the
caller (for knee facets the epicondylar axis, as ../shared/research/joint-models.md section 5.6
recommends); then the axis point and radius from an algebraic (Kasa) circle fit to the points
projected onto the plane normal to that direction.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.spatial import cKDTree

FloatArray = NDArray[np.float64]
_Vec3 = tuple[float, float, float]

#: Huber tuning constant (95 % efficiency at the normal distribution), in units of the scale.
HUBER_K = 1.345
#: Floor of the robust residual scale (mm) so that noise-free data keep finite Huber weights.
_SCALE_FLOOR = 1e-9
#: A patch is declared planar when the fitted radius exceeds this multiple of its extent.
MAX_RADIUS_TO_EXTENT = 50.0


class FitWarning(UserWarning):
    """A fit that ran but whose result is poorly determined (shallow patch, no convergence)."""


@dataclass(frozen=True)
class CylinderFit:
    """Result of :func:`cylinder_from_points` (frame and units of the input points).

    Attributes
    ----------
    point : (3,) float
        Point on the axis, in the plane through the data centroid normal to the axis (mm).
    direction : (3,) float
        Unit axis direction. Sign: along ``initial_direction`` when one was given, otherwise
        the largest-magnitude component is positive.
    radius : float
        Radius (mm).
    rms_mm : float
        Root-mean-square geometric residual over ALL points (mm), unweighted.
    n_points : int
        Number of points fitted.
    axis_sd_deg : float
        Standard deviation of the axis direction (deg), from the Gauss-Newton covariance.
    radius_sd_mm : float
        Standard deviation of the radius (mm), from the same covariance.
    converged : bool
        True when the step fell below the tolerances before ``max_iterations``.
    iterations : int
        Gauss-Newton iterations used (all robust passes together).
    warnings : tuple of str
        Human-readable problems (poorly pinned axis, no convergence).
    point_sd_mm : float
        Standard deviation of the axis point in the plane normal to the axis (mm, square root of
        the trace of its 2x2 covariance); set by :func:`cylinder_with_axis` only (NaN otherwise).
    """

    point: FloatArray
    direction: FloatArray
    radius: float
    rms_mm: float
    n_points: int
    axis_sd_deg: float
    radius_sd_mm: float
    converged: bool
    iterations: int
    warnings: tuple[str, ...] = field(default_factory=tuple)
    point_sd_mm: float = float("nan")

    def to_dict(self) -> dict:
        """JSON-able dict with the trochlea ``fits.json`` surface keys (mm, deg)."""
        return {
            "point": [float(v) for v in self.point],
            "direction": [float(v) for v in self.direction],
            "radius": float(self.radius),
            "rms_mm": float(self.rms_mm),
            "n_points": int(self.n_points),
            "axis_sd_deg": float(self.axis_sd_deg),
            "radius_sd_mm": float(self.radius_sd_mm),
            "converged": bool(self.converged),
            "iterations": int(self.iterations),
            "warnings": list(self.warnings),
            **({} if np.isnan(self.point_sd_mm) else {"point_sd_mm": float(self.point_sd_mm)}),
        }


@dataclass(frozen=True)
class SphereFit:
    """Result of :func:`sphere_from_points` (frame and units of the input points).

    Attributes
    ----------
    centre : (3,) float
        Sphere centre (mm).
    radius : float
        Radius (mm).
    rms_mm : float
        RMS geometric residual ``|p - c| - r`` (mm).
    n_points : int
        Number of points fitted.
    centre_sd_mm : float
        Square root of the trace of the centre covariance (mm).
    radius_sd_mm : float
        Radius standard deviation (mm).
    converged : bool
        True when the geometric refinement converged (or was not requested).
    iterations : int
        Geometric refinement iterations.
    """

    centre: FloatArray
    radius: float
    rms_mm: float
    n_points: int
    centre_sd_mm: float
    radius_sd_mm: float
    converged: bool
    iterations: int


# ------------------------------------------------------------------------------------------
# input checks
# ------------------------------------------------------------------------------------------
def _check_points(points: ArrayLike, name: str, min_points: int) -> FloatArray:
    p = np.asarray(points, dtype=float)
    if p.ndim != 2 or p.shape[1] != 3:
        raise ValueError(f"{name} must have shape (n, 3), got {p.shape}")
    if not np.all(np.isfinite(p)):
        raise ValueError(f"{name} contains NaN or inf")
    if len(p) < min_points:
        raise ValueError(
            f"{name}: too few points for the fit: got {len(p)}, need at least {min_points}"
        )
    return p


def _unit(v: ArrayLike, name: str) -> FloatArray:
    v = np.asarray(v, dtype=float)
    if v.shape != (3,) or not np.all(np.isfinite(v)):
        raise ValueError(f"{name} must be a finite (3,) vector, got shape {v.shape}")
    n = np.linalg.norm(v)
    if n == 0.0:
        raise ValueError(f"{name} must be non-zero")
    return v / n


def _basis_floats(a: FloatArray) -> tuple[_Vec3, _Vec3]:
    """:func:`_basis` as Python floats (the LM's per-step arithmetic: no numpy overhead).

    The same IEEE operations in the same order as the numpy version had (its 3-vector dot
    product, a BLAS ddot, sums left to right without FMA: checked bit for bit), so the fits
    are bit-identical.
    """
    ax, ay, az = float(a[0]), float(a[1]), float(a[2])
    if not (math.isfinite(ax) and math.isfinite(ay) and math.isfinite(az)):
        i = int(np.argmin(np.abs(a)))  # NaN: np.argmin's choice (the first NaN)
    else:
        bx, by, bz = abs(ax), abs(ay), abs(az)
        i = 0 if bx <= by and bx <= bz else (1 if by <= bz else 2)  # first of the smallest
    if i == 0:
        ux, uy, uz = 0.0, az, -ay
    elif i == 1:
        ux, uy, uz = -az, 0.0, ax
    else:
        ux, uy, uz = ay, -ax, 0.0
    s = math.sqrt((ux * ux + uy * uy) + uz * uz)
    ux, uy, uz = ux / s, uy / s, uz / s
    return (ux, uy, uz), (ay * uz - az * uy, az * ux - ax * uz, ax * uy - ay * ux)


def _basis(a: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Two unit vectors completing unit ``a`` to a right-handed orthonormal basis (e1, e2, a)."""
    e1, e2 = _basis_floats(a)
    return np.array(e1), np.array(e2)


def _extent(points: FloatArray) -> float:
    return float(np.linalg.norm(points.max(axis=0) - points.min(axis=0)))


def _check_not_planar(p: FloatArray, name: str) -> None:
    centred = p - p.mean(axis=0)
    sv = np.linalg.svd(centred, compute_uv=False)
    if sv[0] == 0.0 or sv[1] <= 1e-9 * sv[0]:
        raise ValueError(f"{name}: points are coincident or collinear; no surface to fit")
    if sv[2] <= 1e-9 * sv[0]:
        raise ValueError(
            f"{name}: points are planar (radius -> infinity); a cylinder is not defined"
        )


# ------------------------------------------------------------------------------------------
# sphere
# ------------------------------------------------------------------------------------------
def sphere_from_points(
    points: ArrayLike,
    *,
    refine: bool = True,
    max_iterations: int = 100,
    tol: float = 1e-12,
) -> SphereFit:
    """Least-squares sphere: algebraic (Kasa/Jennings) estimate, then geometric refinement.

    Parameters
    ----------
    points : (n, 3) float
        Surface points (any frame; kneepipe: femur mesh frame, mm). ``n >= 4``, not coplanar.
    refine : bool
        Refine the algebraic fit by Gauss-Newton/LM on ``|p - c| - r`` (geometric residual).
    max_iterations : int
        Iteration cap of the refinement.
    tol : float
        Stop when the step (mm) is below ``tol * (1 + radius)``.

    Returns
    -------
    SphereFit

    Raises
    ------
    ValueError
        Fewer than 4 points, non-finite values, or coplanar points (radius -> infinity).

    Notes
    -----
    Algebraic step: solve ``[2 p^T, 1] [c; k] = |p|^2`` in least squares, ``r = sqrt(k + |c|^2)``
    (research/joint-models.md section 5.5). The algebraic fit is biased on small caps; the
    geometric refinement removes that bias.
    """
    p = _check_points(points, "points", 4)
    centroid = p.mean(axis=0)
    q = p - centroid  # conditioning
    _check_not_planar(p, "points")
    A = np.column_stack([2.0 * q, np.ones(len(q))])
    b = np.einsum("ij,ij->i", q, q)
    sol, _, rank, sv = np.linalg.lstsq(A, b, rcond=None)
    if rank < 4 or sv[-1] <= 1e-12 * sv[0]:
        raise ValueError("points: algebraic sphere fit is singular (points coplanar?)")
    c = sol[:3]
    r2 = sol[3] + c @ c
    if r2 <= 0.0:
        raise ValueError("points: algebraic sphere fit failed (negative squared radius)")
    r = float(np.sqrt(r2))
    if r > MAX_RADIUS_TO_EXTENT * _extent(p):
        raise ValueError("points: nearly planar patch (radius -> infinity); sphere not defined")
    iterations, converged = 0, True
    if refine:
        converged = False
        lam = 1e-3
        for iterations in range(1, max_iterations + 1):  # noqa: B007
            diff = q - c
            dist = np.linalg.norm(diff, axis=1)
            res = dist - r
            J = np.column_stack([-diff / dist[:, None], -np.ones(len(q))])
            JtJ = J.T @ J
            g = J.T @ res
            cost = res @ res
            for _ in range(30):
                step = np.linalg.solve(JtJ + lam * np.diag(np.diag(JtJ)), -g)
                c_new, r_new = c + step[:3], r + step[3]
                res_new = np.linalg.norm(q - c_new, axis=1) - r_new
                if res_new @ res_new <= cost:
                    lam = max(lam / 10.0, 1e-12)
                    break
                lam *= 10.0
            else:
                converged = True  # no further decrease possible: at the minimum to rounding
                break
            c, r = c_new, float(r_new)
            if np.max(np.abs(step)) < tol * (1.0 + abs(r)):
                converged = True
                break
    diff = q - c
    dist = np.linalg.norm(diff, axis=1)
    res = dist - r
    J = np.column_stack([-diff / dist[:, None], -np.ones(len(q))])
    dof = max(len(q) - 4, 1)
    s2 = float(res @ res) / dof
    cov = s2 * np.linalg.pinv(J.T @ J)
    return SphereFit(
        centre=c + centroid,
        radius=abs(float(r)),
        rms_mm=float(np.sqrt(np.mean(res**2))),
        n_points=len(p),
        centre_sd_mm=float(np.sqrt(max(np.trace(cov[:3, :3]), 0.0))),
        radius_sd_mm=float(np.sqrt(max(cov[3, 3], 0.0))),
        converged=converged,
        iterations=iterations,
    )


# ------------------------------------------------------------------------------------------
# cylinder
# ------------------------------------------------------------------------------------------
def estimate_normals(points: ArrayLike, k: int = 12) -> FloatArray:
    """Unoriented unit normals by local PCA of the ``k`` nearest neighbours.

    Parameters
    ----------
    points : (n, 3) float
        Surface points (any frame, mm).
    k : int
        Neighbourhood size (clipped to ``n``).

    Returns
    -------
    (n, 3) float
        Unit normals, sign arbitrary.
    """
    p = _check_points(points, "points", 3)
    k = int(min(max(k, 3), len(p)))
    _, idx = cKDTree(p).query(p, k=k)
    nb = p[idx] - p[idx].mean(axis=1, keepdims=True)  # (n, k, 3)
    cov = np.einsum("nki,nkj->nij", nb, nb)
    _, vecs = np.linalg.eigh(cov)
    return vecs[:, :, 0]


def axis_from_normals(normals: ArrayLike) -> tuple[FloatArray, float]:
    """Direction most orthogonal to a set of surface normals.

    Parameters
    ----------
    normals : (n, 3) float
        Surface normals (sign irrelevant; need not be unit).

    Returns
    -------
    direction : (3,) float
        Unit eigenvector of the smallest eigenvalue of ``sum n n^T / n`` (unit normals).
    spread : float
        Middle eigenvalue over the largest, 0 for parallel normals (a plane), up to 1.

    Raises
    ------
    ValueError
        If the normals are all parallel (planar patch: the axis is undefined).
    """
    n = np.asarray(normals, dtype=float)
    if n.ndim != 2 or n.shape[1] != 3:
        raise ValueError(f"normals must have shape (n, 3), got {n.shape}")
    norms = np.linalg.norm(n, axis=1)
    ok = norms > 0
    n = n[ok] / norms[ok, None]
    if len(n) < 2:
        raise ValueError("normals: need at least two non-zero normals")
    vals, vecs = np.linalg.eigh(n.T @ n / len(n))
    spread = float(vals[1] / vals[2])
    if spread < 1e-10:
        raise ValueError(
            "normals are all parallel: the patch is planar (radius -> infinity); "
            "a cylinder axis is not defined"
        )
    return vecs[:, 0], spread


def _circle_2d(uv: FloatArray) -> tuple[FloatArray, float]:
    """Algebraic (Kasa) circle through 2-D points (n, 2): centre (2,), radius."""
    A = np.column_stack([2.0 * uv, np.ones(len(uv))])
    b = np.einsum("ij,ij->i", uv, uv)
    sol, _, rank, sv = np.linalg.lstsq(A, b, rcond=None)
    if rank < 3 or sv[-1] <= 1e-12 * sv[0]:
        raise ValueError("points project onto a line: the patch is planar (radius -> infinity)")
    c = sol[:2]
    r2 = sol[2] + c @ c
    if r2 <= 0.0:
        raise ValueError("points: circle fit failed (negative squared radius)")
    return c, float(np.sqrt(r2))


_Frame = tuple[FloatArray, FloatArray, FloatArray, FloatArray]
#: Smallest positive normal double: the distance floor of a point on the axis (mm).
_TINY = float(np.finfo(float).tiny)


def _frame(p: FloatArray, x0: FloatArray, a: FloatArray) -> _Frame:
    """Coordinates ``(x, y, z)`` of the points in the LSGE local frame of axis (x0, a) and
    their distance ``rho`` (n,) from the axis (mm)."""
    trial = _Trial(np.ascontiguousarray(p.T), x0, a)
    return trial.x, trial.y, trial.z, trial.rho


def _jacobian(frame: _Frame) -> FloatArray:
    """Jacobian (n, 5) of the distances of :func:`_frame` (LSGE parametrisation)."""
    x, y, z, rho = frame
    return np.column_stack([-x / rho, -y / rho, -x * z / rho, -y * z / rho, -np.ones(len(x))])


def _local(p: FloatArray, x0: FloatArray, a: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Residuals (n,) and Jacobian (n, 5) in the LSGE local frame of axis (x0, a)."""
    frame = _frame(p, x0, a)
    return frame[3], _jacobian(frame)


class _Trial:
    """One axis ``(x0, a)`` (mm, unit) tried by the LM: the points' distances from it, and on
    demand their coordinates along it and the Jacobian.

    The values of the frame and of :func:`_jacobian`, in the same floating-point operations (so
    the fits stay bit-identical), computed lazily: a rejected LM trial needs only the distances
    ``rho`` (n,) for its cost, not ``z`` (n,) nor the (n, 5) Jacobian.

    Parameters
    ----------
    pT : (3, n) float
        The points, transposed and C-contiguous (mm).
    x0 : (3,) float
        Axis point (mm).
    a : (3,) float
        Unit axis direction.
    """

    __slots__ = ("_z", "a", "basis", "q", "rho", "x", "x0", "y")

    def __init__(self, pT: FloatArray, x0: FloatArray, a: FloatArray) -> None:
        self.x0, self.a = x0, a
        self.basis = _basis_floats(a)  # e1, e2 of the local frame, for _apply_step
        e1, e2 = (np.array(e) for e in self.basis)
        # q = p - x0, (n, 3) C order (the 2-D @ 1-D products below are BLAS gemv, whose
        # rounding depends on the layout), filled by columns: a broadcast (n, 3) - (3,) runs an
        # inner loop of 3 per row, several times slower
        self.q = np.empty(pT.shape[::-1])
        for i in range(3):
            np.subtract(pT[i], x0[i], out=self.q[:, i])
        self.x, self.y = self.q @ e1, self.q @ e2
        rho = np.hypot(self.x, self.y)
        self.rho = np.where(rho > 0.0, rho, _TINY)
        self._z: FloatArray | None = None

    @property
    def z(self) -> FloatArray:
        """Coordinate (n,) of the points along the axis from ``x0`` (mm)."""
        if self._z is None:
            self._z = self.q @ self.a
        return self._z

    def jacobian(self) -> FloatArray:
        """Jacobian (n, 5) of ``rho``: :func:`_jacobian`'s columns, filled in place."""
        x, y, z, rho = self.x, self.y, self.z, self.rho
        J = np.empty((len(x), 5))
        np.divide(-x, rho, out=J[:, 0])
        np.divide(-y, rho, out=J[:, 1])
        np.divide(-x * z, rho, out=J[:, 2])
        np.divide(-y * z, rho, out=J[:, 3])
        J[:, 4] = -1.0
        return J


def _huber_weights(res: FloatArray, k: float) -> FloatArray:
    a = np.abs(res)
    return np.where(a <= k, 1.0, k / np.maximum(a, _TINY))


def _huber_cost(res: FloatArray, k: float | None) -> float:
    if k is None:
        return float(res @ res)
    a = np.abs(res)
    # np.add.reduce and a * a: np.sum and a**2 without their Python-level overhead (the same
    # pairwise sum and products: bit-identical)
    return float(np.add.reduce(np.where(a <= k, a * a, (2.0 * k) * a - k**2)))


def _apply_step(
    x0: FloatArray,
    a: FloatArray,
    r: float,
    step: FloatArray,
    centroid: _Vec3,
    basis: tuple[_Vec3, _Vec3],
) -> tuple[FloatArray, FloatArray, float]:
    """The LSGE update: axis point shifted by ``step[:2]`` (mm) along ``basis``, axis tilted by
    ``step[2:4]`` (rad) and renormalised, radius + ``step[4]`` (mm); then the axis point moved
    along the axis into the plane through ``centroid`` normal to it.

    Python floats, the operations of the numpy version in its order (3-vector dot products
    and norms left to right, as BLAS ddot does them for three elements; checked bit for bit).
    """
    (e1x, e1y, e1z), (e2x, e2y, e2z) = basis
    s0, s1, s2, s3, s4 = step.tolist()
    x, y, z = x0.tolist()
    x, y, z = (x + s0 * e1x) + s1 * e2x, (y + s0 * e1y) + s1 * e2y, (z + s0 * e1z) + s1 * e2z
    u, v, w = a.tolist()
    u, v, w = (u + s2 * e1x) + s3 * e2x, (v + s2 * e1y) + s3 * e2y, (w + s2 * e1z) + s3 * e2z
    norm = math.sqrt((u * u + v * v) + w * w)
    u, v, w = u / norm, v / norm, w / norm
    cx, cy, cz = centroid
    t = ((cx - x) * u + (cy - y) * v) + (cz - z) * w
    x0_new = np.array([x + t * u, y + t * v, z + t * w])
    return x0_new, np.array([u, v, w]), r + s4


def _normal_equations(
    trial: _Trial, res: FloatArray, k: float | None
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """``J^T W J`` (5, 5), ``J^T W d`` (5,) and the LM scaling ``D`` (5, 5, diagonal) at a trial
    with residuals ``res`` (n,) (mm): ``W`` the Huber weights (identity when ``k`` is None)."""
    J = trial.jacobian()
    # J * 1 when unweighted: a copy, not J itself (J.T @ J would be a BLAS syrk, whose
    # rounding differs from the gemm of the weighted case)
    Jw = J.copy() if k is None else J * _huber_weights(res, k)[:, None]
    JtJ = Jw.T @ J
    D = np.diag(np.maximum(np.diag(JtJ), 1e-12 * np.trace(JtJ)))
    return JtJ, Jw.T @ res, D


def _lm(
    p: FloatArray,
    centroid: FloatArray,
    x0: FloatArray,
    a: FloatArray,
    r: float,
    k: float | None,
    max_iterations: int,
    xtol: float,
    length: float,
) -> tuple[FloatArray, FloatArray, float, int, bool]:
    """Levenberg-Marquardt (IRLS for Huber with threshold ``k``; plain LS when k is None).

    The accepted trial (its distances, residuals and cost) is the next iteration's state:
    each is computed once.
    """
    lam = 1e-4
    pT = np.ascontiguousarray(p.T)
    c = tuple(centroid.tolist())
    scale = np.array([1.0, 1.0, length, length, 1.0])  # step (mm, rad) to mm
    trial = _Trial(pT, x0, a)
    res = trial.rho - r
    cost = _huber_cost(res, k)
    for it in range(1, max_iterations + 1):
        JtJ, g, D = _normal_equations(trial, res, k)
        accepted = False
        for _ in range(40):
            try:
                step = np.linalg.solve(JtJ + lam * D, -g)
            except np.linalg.LinAlgError:
                lam *= 10.0
                continue
            x0_n, a_n, r_n = _apply_step(x0, a, r, step, c, trial.basis)
            trial_n = _Trial(pT, x0_n, a_n)
            res_n = trial_n.rho - r_n
            cost_n = _huber_cost(res_n, k)
            if cost_n <= cost:
                accepted = True
                lam = max(lam / 10.0, 1e-15)
                break
            lam *= 10.0
        if not accepted:
            return x0, a, r, it, True  # no decrease possible: a minimum to rounding
        x0, a, r, trial, res, cost = x0_n, a_n, r_n, trial_n, res_n, cost_n
        if np.max(np.abs(step) * scale) <= xtol * (1.0 + abs(r)):
            return x0, a, r, it, True
    return x0, a, r, max_iterations, False


def cylinder_from_points(
    points: ArrayLike,
    normals: ArrayLike | None = None,
    *,
    initial_direction: ArrayLike | None = None,
    robust: bool = False,
    scale_mm: float | None = None,
    min_points: int = 6,
    max_iterations: int = 200,
    xtol: float = 1e-12,
    axis_sd_warn_deg: float = 5.0,
    warn: bool = True,
) -> CylinderFit:
    """Least-squares (optionally Huber-robust) cylinder through surface points.

    Parameters
    ----------
    points : (n, 3) float
        Surface points of one patch (any frame; kneepipe: femur mesh frame, mm).
    normals : (n, 3) float, optional
        Surface normals at the points (sign irrelevant), for the initial axis. Estimated by local
        PCA (:func:`estimate_normals`) when omitted and ``initial_direction`` is None.
    initial_direction : (3,) float, optional
        Initial axis direction; overrides the normals-based estimate. The result keeps its sign.
    robust : bool
        Huber M-estimate (IRLS) after the least-squares fit: threshold ``1.345 * scale``, the scale
        re-estimated as ``1.4826 * median |d|`` (``scale_mm`` fixes it instead) until it settles.
    scale_mm : float, optional
        Fixed robust residual scale (mm); default: estimated from the residuals (MAD).
    min_points : int
        Fewest points accepted (at least 6: five parameters plus one redundancy).
    max_iterations : int
        Gauss-Newton iteration cap per pass.
    xtol : float
        Step tolerance relative to ``1 + radius`` (mm; tilts scaled by the patch extent).
    axis_sd_warn_deg : float
        Warn (and record it in ``warnings``) when ``axis_sd_deg`` exceeds this.
    warn : bool
        Emit :class:`FitWarning` through :mod:`warnings` (the text is recorded either way).

    Returns
    -------
    CylinderFit

    Raises
    ------
    ValueError
        Bad shape or non-finite values; fewer than ``max(min_points, 6)`` points; a planar patch
        (exactly coplanar points, parallel normals, or a fitted radius above
        ``MAX_RADIUS_TO_EXTENT`` (50) times the patch extent: radius -> infinity).

    Examples
    --------
    >>> t = np.linspace(0, 1, 200)
    >>> pts = np.column_stack([20 * np.cos(t), 20 * np.sin(t), np.tile([0., 5., 10.], 67)[:200]])
    >>> fit = cylinder_from_points(pts, initial_direction=[0, 0, 1])
    >>> round(fit.radius, 6)
    20.0
    """
    p = _check_points(points, "points", max(int(min_points), 6))
    n = len(p)
    _check_not_planar(p, "points")
    centroid = p.mean(axis=0)
    length = _extent(p)

    if initial_direction is not None:
        ref = _unit(initial_direction, "initial_direction")
        a = ref.copy()
    else:
        nrm = estimate_normals(p) if normals is None else np.asarray(normals, dtype=float)
        if nrm.shape != p.shape:
            raise ValueError(f"normals must have the shape of points {p.shape}, got {nrm.shape}")
        a, _ = axis_from_normals(nrm)
        ref = None
    e1, e2 = _basis(a)
    q = p - centroid
    c2, r = _circle_2d(np.column_stack([q @ e1, q @ e2]))
    x0 = centroid + c2[0] * e1 + c2[1] * e2
    if r > MAX_RADIUS_TO_EXTENT * length:
        raise ValueError(
            f"points: nearly planar patch (initial radius {r:.3g} > {MAX_RADIUS_TO_EXTENT:g} x "
            f"extent {length:.3g}): radius -> infinity, a cylinder is not defined"
        )

    x0, a, r, iters, converged = _lm(p, centroid, x0, a, r, None, max_iterations, xtol, length)
    k: float | None = None
    if robust:
        scale_prev = np.inf
        for _ in range(20):
            rho, _ = _local(p, x0, a)
            res = rho - r
            scale = (
                float(scale_mm) if scale_mm is not None else 1.4826 * float(np.median(np.abs(res)))
            )
            scale = max(scale, _SCALE_FLOOR)
            k = HUBER_K * scale
            x0, a, r, it2, converged = _lm(p, centroid, x0, a, r, k, max_iterations, xtol, length)
            iters += it2
            if scale_mm is not None or abs(scale - scale_prev) <= 1e-3 * scale:
                break
            scale_prev = scale

    if r < 0:
        r = -r
    if r > MAX_RADIUS_TO_EXTENT * length:
        raise ValueError(
            f"points: nearly planar patch (fitted radius {r:.3g} > {MAX_RADIUS_TO_EXTENT:g} x "
            f"extent {length:.3g}): radius -> infinity, a cylinder is not defined"
        )

    rho, J = _local(p, x0, a)
    res = rho - r
    w = np.ones(n) if k is None else _huber_weights(res, k)
    JtWJ = (J * w[:, None]).T @ J
    s2 = float(np.sum(w * res**2)) / max(n - 5, 1)
    cov = s2 * np.linalg.pinv(JtWJ)
    axis_sd_deg = float(np.degrees(np.sqrt(max(cov[2, 2] + cov[3, 3], 0.0))))
    radius_sd_mm = float(np.sqrt(max(cov[4, 4], 0.0)))

    if ref is not None:
        if a @ ref < 0:
            a = -a
    elif a[np.argmax(np.abs(a))] < 0:
        a = -a

    notes: list[str] = []
    if not converged:
        notes.append(f"cylinder fit did not converge in {max_iterations} iterations")
    if axis_sd_deg > axis_sd_warn_deg:
        notes.append(
            f"axis poorly determined: SD {axis_sd_deg:.2f} deg > {axis_sd_warn_deg:g} deg "
            f"(shallow or small patch, n={n}, radius {r:.1f}, extent {length:.1f})"
        )
    if warn:
        for note in notes:
            warnings.warn(note, FitWarning, stacklevel=2)
    return CylinderFit(
        point=x0,
        direction=a,
        radius=float(r),
        rms_mm=float(np.sqrt(np.mean(res**2))),
        n_points=n,
        axis_sd_deg=axis_sd_deg,
        radius_sd_mm=radius_sd_mm,
        converged=bool(converged),
        iterations=int(iters),
        warnings=tuple(notes),
    )


def circle_from_points_2d(
    uv: ArrayLike,
    *,
    robust: bool = False,
    scale_mm: float | None = None,
    max_iterations: int = 100,
    tol: float = 1e-12,
    radius_basis: ArrayLike | None = None,
    fixed_radius: float | None = None,
) -> tuple[FloatArray, float, FloatArray, int, bool]:
    """Geometric least-squares (optionally Huber-robust) circle through 2-D points.

    Parameters
    ----------
    uv : (n, 2) float
        Points in a plane (mm), ``n >= 3``, not collinear.
    robust : bool
        Huber M-estimate by IRLS after the least-squares fit (threshold ``HUBER_K * scale``,
        scale ``1.4826 * median |d|`` re-estimated until it settles, or ``scale_mm``).
    scale_mm : float, optional
        Fixed robust residual scale (mm).
    max_iterations : int
        Levenberg-Marquardt iteration cap per pass.
    tol : float
        Stop when the step (mm) is below ``tol * (1 + radius)``.
    radius_basis : (n, k) float, optional
        Radius varying per point as ``radius_basis @ beta`` (first column all ones, so that
        ``beta[0]`` is the radius where the other columns vanish); default: one constant radius.
    fixed_radius : float, optional
        Hold ``beta[0]`` at this value (mm) and fit the centre and the other coefficients
        (a bounded fit whose bound is active); its covariance row and column are zero.

    Returns
    -------
    centre : (2,) float
        Circle centre (mm).
    radius : float
        Radius (mm): ``beta[0]``.
    cov : (2 + k, 2 + k) float
        Covariance of ``(cx, cy, beta)``: ``s^2 (J^T W J)^-1``, ``s^2 = sum(w d^2) / (n - 2 - k)``.
    iterations : int
        Iterations used (all passes).
    converged : bool
        True when the last pass converged.

    Raises
    ------
    ValueError
        Fewer than 3 points, or collinear points (radius -> infinity).

    Notes
    -----
    Residual ``d_i = |p_i - c| - r_i``; start from the algebraic (Kasa) circle, which is well
    conditioned even on a short arc (its bias there is removed by the geometric refinement).
    This is the 2-D core of a cylinder fit whose axis direction is known: the points projected
    onto the plane normal to the axis lie on the cross-section circle.
    """
    q = np.asarray(uv, dtype=float)
    if q.ndim != 2 or q.shape[1] != 2 or len(q) < 3 or not np.all(np.isfinite(q)):
        raise ValueError(f"uv must be a finite (n >= 3, 2) array, got shape {q.shape}")
    mean = q.mean(axis=0)
    q = q - mean
    B = np.ones((len(q), 1)) if radius_basis is None else np.asarray(radius_basis, dtype=float)
    if B.ndim != 2 or len(B) != len(q) or len(q) < 2 + B.shape[1]:
        raise ValueError(f"radius_basis must be (n, k) with n >= k + 2, got {B.shape}")
    c, r0 = _circle_2d(q)
    r = np.zeros(B.shape[1])
    r[0] = r0 if fixed_radius is None else float(fixed_radius)
    # the parameters fitted: the centre (2) and the radius coefficients, less beta[0] if fixed
    free = np.ones(2 + B.shape[1], dtype=bool)
    free[2] = fixed_radius is None

    def solve(c: FloatArray, r: FloatArray, k: float | None) -> tuple[FloatArray, Any, int, bool]:
        lam = 1e-4
        for it in range(1, max_iterations + 1):
            diff = q - c
            dist = np.maximum(np.linalg.norm(diff, axis=1), np.finfo(float).tiny)
            res = dist - B @ r
            w = np.ones(len(q)) if k is None else _huber_weights(res, k)
            J = np.column_stack([-diff / dist[:, None], -B])[:, free]
            Jw = J * w[:, None]
            JtJ, g, cost = Jw.T @ J, Jw.T @ res, _huber_cost(res, k)
            D = np.diag(np.maximum(np.diag(JtJ), 1e-12 * np.trace(JtJ)))
            for _ in range(40):
                step = np.zeros(len(free))
                step[free] = np.linalg.solve(JtJ + lam * D, -g)
                c_n, r_n = c + step[:2], r + step[2:]
                if _huber_cost(np.linalg.norm(q - c_n, axis=1) - B @ r_n, k) <= cost:
                    lam = max(lam / 10.0, 1e-15)
                    break
                lam *= 10.0
            else:
                return c, r, it, True  # no decrease possible: a minimum to rounding
            c, r = c_n, r_n
            if np.max(np.abs(step)) <= tol * (1.0 + abs(r[0])):
                return c, r, it, True
        return c, r, max_iterations, False

    c, r, iters, converged = solve(c, r, None)
    k: float | None = None
    if robust:
        scale_prev = np.inf
        for _ in range(20):
            res = np.linalg.norm(q - c, axis=1) - B @ r
            scale = (
                float(scale_mm) if scale_mm is not None else 1.4826 * float(np.median(np.abs(res)))
            )
            scale = max(scale, _SCALE_FLOOR)
            k = HUBER_K * scale
            c, r, it2, converged = solve(c, r, k)
            iters += it2
            if scale_mm is not None or abs(scale - scale_prev) <= 1e-3 * scale:
                break
            scale_prev = scale
    diff = q - c
    dist = np.maximum(np.linalg.norm(diff, axis=1), np.finfo(float).tiny)
    res = dist - B @ r
    w = np.ones(len(q)) if k is None else _huber_weights(res, k)
    J = np.column_stack([-diff / dist[:, None], -B])[:, free]
    s2 = float(np.sum(w * res**2)) / max(len(q) - int(free.sum()), 1)
    cov = np.zeros((len(free), len(free)))
    cov[np.ix_(free, free)] = s2 * np.linalg.pinv((J * w[:, None]).T @ J)
    return c + mean, abs(float(r[0])), cov, int(iters), bool(converged)


def cylinder_with_axis(
    points: ArrayLike,
    direction: ArrayLike,
    *,
    robust: bool = False,
    scale_mm: float | None = None,
    min_points: int = 6,
    radius_degree: int = 0,
    max_radius_mm: float | None = None,
) -> CylinderFit:
    """Cylinder with a GIVEN axis direction: a circle fit of the points projected along it.

    Parameters
    ----------
    points : (n, 3) float
        Surface points of one patch (any frame; kneepipe: femur mesh frame, mm).
    direction : (3,) float
        Axis direction (kept, with its sign; for knee facets the epicondylar ML axis).
    robust : bool
        Huber-robust circle fit (:func:`circle_from_points_2d`).
    scale_mm : float, optional
        Fixed robust residual scale (mm).
    min_points : int
        Fewest points accepted (at least 6, as :func:`cylinder_from_points`).
    radius_degree : int
        0: a cylinder. 1 or 2: a surface of revolution about the axis whose radius is a
        polynomial of that degree in the coordinate along the axis (from the patch centroid):
        a cone or a barrel, the local shape of a condyle (rounded across, circular along the
        sagittal plane). Its points then do not all project onto ONE circle, which would bias
        a plain circle fit; the centre stays shared.
    max_radius_mm : float, optional
        Upper bound of the radius at the centroid (mm): when the unbounded fit exceeds it, the
        fit is repeated with the radius held at the bound (the bounded least-squares optimum;
        ``warnings`` says so). The result is continuous in the points, unlike a switch to
        another model.

    Returns
    -------
    CylinderFit
        ``radius`` is the radius at the centroid's coordinate along the axis; ``point`` =
        circle centre in the plane through the patch centroid normal to
        ``direction`` (so it is also the facet centre of :func:`facet_centre`);
        ``axis_sd_deg`` = 0 (the axis is not estimated); ``radius_sd_mm`` and ``point_sd_mm``
        from the circle fit's covariance.

    Raises
    ------
    ValueError
        Bad input, fewer than ``max(min_points, 6)`` points, or a profile that is (nearly)
        straight along ``direction`` (radius above ``MAX_RADIUS_TO_EXTENT`` x the extent).

    Notes
    -----
    Three parameters (centre in the plane, radius) instead of five: a short arc pins a circle
    centre far better than a free cylinder axis, whose tilt trades off against the radius and
    the centre on a small doubly curved patch.
    """
    p = _check_points(points, "points", max(int(min_points), 6))
    a = _unit(direction, "direction")
    e1, e2 = _basis(a)
    centroid = p.mean(axis=0)
    q = p - centroid
    t = q @ a
    t_scale = max(float(np.abs(t).max()), 1e-9)
    basis = np.column_stack([(t / t_scale) ** j for j in range(int(radius_degree) + 1)])
    uv = np.column_stack([q @ e1, q @ e2])
    c2, r, cov, iters, converged = circle_from_points_2d(
        uv, robust=robust, scale_mm=scale_mm, radius_basis=basis
    )
    bound_note: tuple[str, ...] = ()
    if max_radius_mm is not None and r > max_radius_mm:
        bound_note = (f"radius {r:.1f} mm held at its bound {max_radius_mm:g} mm",)
        c2, r, cov, iters2, converged = circle_from_points_2d(
            uv, robust=robust, scale_mm=scale_mm, radius_basis=basis, fixed_radius=max_radius_mm
        )
        iters += iters2
    length = _extent(p)
    if r > MAX_RADIUS_TO_EXTENT * length:
        raise ValueError(
            f"points: nearly straight profile along the axis (radius {r:.3g} > "
            f"{MAX_RADIUS_TO_EXTENT:g} x extent {length:.3g}): a cylinder is not defined"
        )
    x0 = centroid + c2[0] * e1 + c2[1] * e2
    beta = np.zeros(basis.shape[1])
    beta[0] = r
    if basis.shape[1] > 1:  # refit the profile at the final centre (linear least squares)
        dist = np.linalg.norm(np.cross(p - x0, a), axis=1)
        if bound_note:  # beta[0] stays at its bound
            beta[1:] = np.linalg.lstsq(basis[:, 1:], dist - r, rcond=None)[0]
        else:
            beta = np.linalg.lstsq(basis, dist, rcond=None)[0]
    res = np.linalg.norm(np.cross(p - x0, a), axis=1) - basis @ beta
    notes = bound_note + (() if converged else ("circle fit did not converge",))
    return CylinderFit(
        point=x0,
        direction=a,
        radius=float(beta[0]),
        rms_mm=float(np.sqrt(np.mean(res**2))),
        n_points=len(p),
        axis_sd_deg=0.0,
        radius_sd_mm=float(np.sqrt(max(cov[2, 2], 0.0))),
        converged=converged,
        iterations=iters,
        warnings=notes,
        point_sd_mm=float(np.sqrt(max(cov[0, 0] + cov[1, 1], 0.0))),
    )


def facet_centre(fit: CylinderFit, points: ArrayLike) -> FloatArray:
    """Point on the cylinder axis nearest the centroid of a patch (the paper's facet centre).

    Parameters
    ----------
    fit : CylinderFit
        A fitted cylinder (frame of ``points``).
    points : (n, 3) float
        The patch (same frame, mm); its centroid is projected onto the axis.

    Returns
    -------
    (3,) float
        ``point + ((centroid - point) . direction) direction`` (mm).
    """
    p = _check_points(points, "points", 1)
    c = p.mean(axis=0)
    a = np.asarray(fit.direction, dtype=float)
    x0 = np.asarray(fit.point, dtype=float)
    return x0 + ((c - x0) @ a) * a


def cylinder_residuals(fit: CylinderFit, points: ArrayLike) -> FloatArray:
    """Signed residuals ``|(p - x0) x a| - r`` of points with respect to a fitted cylinder.

    Parameters
    ----------
    fit : CylinderFit
        The cylinder (``point`` ``x0``, unit ``direction`` ``a``, ``radius`` ``r``; mm, the fit's
        frame).
    points : (n, 3) float
        Points in the same frame (mm).

    Returns
    -------
    (n,) float
        Distance from the axis minus the radius (mm): positive outside the cylinder.
    """
    p = _check_points(points, "points", 1)
    q = p - fit.point
    return np.linalg.norm(np.cross(q, fit.direction), axis=1) - fit.radius
