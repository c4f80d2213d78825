"""Point-to-outline residuals of traced outline points against a posed mesh's projected outline.

Frames and units: traced points and projected outlines are detector mm referred to the isocentre
plane ``(u, v)``; poses ``T_world_bone`` map bone-mesh mm to world mm.

Residual (one per traced point, both views stacked into one least-squares problem)
-------------------------------------------------------------------------------
For traced point ``q`` of a view, the nearest OUTER outline sample (cKDTree) names the projected
silhouette edge ``[p_a, p_b]`` it lies on; the residual is the signed distance from ``q`` to the
line of that edge, ``r = n . (q - p_a)`` with ``n`` the unit normal of ``p_b - p_a`` (point-to-line,
the 2-D analogue of point-to-plane ICP: exact where the outline is a polyline, and Gauss-Newton
converges in a few steps). ``n`` points OUTWARD, away from the projected bone (``r > 0``: the
traced point lies outside the projected silhouette), with one convention along each traced
polyline (:func:`_outward_sign`). The sign does not matter to independent-error least squares,
but a sign that flips from edge to edge (mesh edges have an arbitrary vertex order) turns an
error that is smooth along the arc into one that jumps, and the correlated error model
(:meth:`ViewData.whitener`) then fits the jumps: measured, it made the fit worse than plain least
squares instead of halving the rotation error about a long bone's axis.

Matching goes one way only, traced -> projected: projected outline where nothing was traced (the
mesh's cut end, a stretch hidden by another bone) costs nothing.

Pose increment
--------------
``delta = (omega (3), nu (3))``: a rotation vector ``omega`` (rad) about the world point ``centre``
(the bone's current centroid, which decouples rotation from translation) followed by a translation
``nu`` (world, mm): ``X' = exp([omega]x) (X - centre) + centre + nu``; applied on the left,
``T_new = T_delta @ T`` (:func:`apply_increment`).

Jacobian: with ``X`` the world point on the silhouette edge at the foot of ``q`` and ``g = J_pi(X)^T
n`` (``J_pi`` the (2, 3) projection Jacobian), ``dr/domega = g x (X - centre)`` and ``dr/dnu = -g``.
The contour generator slides over the surface as the pose changes, but to first order only the
normal motion of the outline matters, which a fixed point on the generator gives.

Robust loss: Huber with scale ``k`` (mm), ``rho(r) = r^2/2`` for ``|r| <= k`` else ``k|r| - k^2/2``
(mm^2), minimised by iteratively reweighted least squares (weights ``min(1, k/|r|)``).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.linalg import solve_triangular
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

from ..geometry.projection import Projection
from ..geometry.silhouette import Outline, SilhouetteMesh, outline_from_mesh

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class ViewData:
    """Traced outline points of one view.

    Attributes
    ----------
    name : str
        View name (``frontal`` / ``lateral``).
    projection : Projection
    points_uv_mm : (n, 2) float
        Traced outline points, detector mm (isocentre plane), in tracing order along each
        polyline when ``polyline_id`` is given (otherwise the order does not matter).
    endpoints_uv_mm : (k, 2) float or None
        End points of the traced polylines when the outline is OPEN (None or empty = closed);
        the automatic initialisation uses them to tell the traced end of a long bone from its
        open (cut) end.
    polyline_id : (n,) int or None
        Traced polyline each point belongs to, points of one polyline consecutive and in order
        (:func:`kneepipe.registration.view_from_polylines` fills it). None: no arc order known,
        the outline error is then treated as independent between points (no whitening).
    closed : bool
        The (single) polyline is closed: the arc distance wraps around.
    """

    name: str
    projection: Projection
    points_uv_mm: FloatArray
    endpoints_uv_mm: FloatArray | None = None
    polyline_id: NDArray[np.int64] | None = None
    closed: bool = False
    _cache: dict = field(default_factory=dict, compare=False, repr=False)

    def whitener(self, correlation_mm: float, correlated_fraction: float) -> Whitener | None:
        """Whitening operator ``W`` of the outline error model, or None (independent errors).

        The outline error of the traced points is modelled per polyline as a stationary Gaussian
        process along the arc: covariance ``Sigma_ij = s^2 [f rho(d_ij) + (1 - f) delta_ij]``
        with ``d_ij`` the arc distance (mm; wrapping on a closed outline), ``rho(d) =
        exp(-d^2 / (2 l^2))``, ``l = correlation_mm``, ``f = correlated_fraction``; different
        polylines are independent. ``W = L^-1`` with ``L L^T = Sigma / s^2`` (Cholesky), so that
        ``W r`` has independent unit-variance entries (in units of ``s``, which does not change
        the estimate); :class:`Whitener` applies it without forming ``W``. None when
        ``correlation_mm <= 0``, ``correlated_fraction <= 0`` or
        ``polyline_id`` is None. Cached on the view (the traced points never change).
        """
        key = (float(correlation_mm), float(correlated_fraction))
        if key in self._cache:
            return self._cache[key]
        W = _whitener(self, *key)
        self._cache[key] = W
        return W

    def polyline_rows(self) -> list[NDArray[np.int64]]:
        """Point indices of each traced polyline in ``polyline_id`` order (none: no ids). Cached."""
        if "polyline_rows" not in self._cache:
            ids = np.asarray(self.polyline_id) if self.polyline_id is not None else np.zeros(0)
            self._cache["polyline_rows"] = [np.flatnonzero(ids == pid) for pid in np.unique(ids)]
        return self._cache["polyline_rows"]

    def arc_normals(self) -> FloatArray | None:
        """Unit normals (n, 2) of the traced polylines from their point order, or None.

        ``perp(q[i + h] - q[i - h])`` with ``h = ARC_NORMAL_HALF_WIDTH`` points (one-sided at the
        ends of an open polyline, wrapping on a closed one): one consistent side of each
        polyline, whichever way it was traced. Used to give the residuals one sign convention
        along the arc (:func:`outline_residuals`). None when ``polyline_id`` is None. Cached.
        """
        if "arc_normals" not in self._cache:
            self._cache["arc_normals"] = _arc_normals(self)
        return self._cache["arc_normals"]


#: Half-width (points) of the chord that gives the traced normal (:meth:`ViewData.arc_normals`).
ARC_NORMAL_HALF_WIDTH = 2


def _arc_normals(view: ViewData) -> FloatArray | None:
    if view.polyline_id is None:
        return None
    q = view.points_uv_mm
    out = np.zeros_like(q)
    h = ARC_NORMAL_HALF_WIDTH
    for rows in view.polyline_rows():
        n = len(rows)
        if n < 2:
            continue
        i = np.arange(n)
        if view.closed and n > 2:
            ahead, behind = (i + h) % n, (i - h) % n
        else:
            ahead, behind = np.minimum(i + h, n - 1), np.maximum(i - h, 0)
        t = q[rows[ahead]] - q[rows[behind]]
        out[rows] = np.stack([-t[:, 1], t[:, 0]], axis=1)
    norm = np.linalg.norm(out, axis=1, keepdims=True)
    return np.where(norm > 0, out / np.maximum(norm, 1e-300), 0.0)


@dataclass(frozen=True)
class Whitener:
    """Whitening operator ``W = L^-1`` of one view's outline error model (block diagonal).

    ``L L^T = Sigma / s^2`` per traced polyline (Cholesky), polylines independent. ``W`` is never
    formed: :meth:`apply` solves ``L y = x`` per block (``O(n^2)`` per right-hand side against
    ``O(n^3)`` for the explicit inverse, which cost 9 ms per 370-point view).

    Attributes
    ----------
    blocks : tuple of (rows, L)
        Point indices (into the view's traced points) of each polyline and its lower Cholesky
        factor (m, m) of the correlation matrix.
    n : int
        Number of traced points of the view.
    """

    blocks: tuple[tuple[NDArray[np.int64], FloatArray], ...]
    n: int

    def apply(self, x: ArrayLike) -> FloatArray:
        """``W x`` for ``x`` of shape (n,) or (n, k) (residuals or Jacobian columns, mm)."""
        x = np.asarray(x, dtype=float)
        out = np.empty_like(x)
        for rows, L in self.blocks:
            out[rows] = solve_triangular(L, x[rows], lower=True, check_finite=False)
        return out

    def quadratic(self, x: ArrayLike) -> float:
        """``x^T (Sigma / s^2) x = |L^T x|^2`` for ``x`` of shape (n,): the variance (in units
        of ``s^2``) of ``x . e`` for an outline error ``e`` of the model."""
        x = np.asarray(x, dtype=float)
        return float(sum(np.sum((L.T @ x[rows]) ** 2) for rows, L in self.blocks))

    @property
    def matrix(self) -> FloatArray:
        """The dense (n, n) matrix ``W`` (tests and diagnostics)."""
        return self.apply(np.eye(self.n))


def _whitener(view: ViewData, ell: float, frac: float) -> Whitener | None:
    if ell <= 0 or frac <= 0 or view.polyline_id is None:
        return None
    frac = min(frac, 0.999)
    blocks = []
    for rows in view.polyline_rows():
        P = view.points_uv_mm[rows]
        step = np.linalg.norm(np.diff(P, axis=0), axis=1)
        s = np.r_[0.0, np.cumsum(step)]
        d = np.abs(s[:, None] - s[None, :])
        if view.closed and len(P) > 2:
            perim = s[-1] + float(np.linalg.norm(P[0] - P[-1]))
            d = np.minimum(d, perim - d)
        C = frac * np.exp(-0.5 * (d / ell) ** 2)
        C[np.diag_indices_from(C)] += 1.0 - frac
        blocks.append((rows, np.linalg.cholesky(C)))
    return Whitener(tuple(blocks), len(view.points_uv_mm))


@dataclass(frozen=True)
class Residuals:
    """Residuals and Jacobian of all views at one pose.

    Attributes
    ----------
    r : (N,) float
        Signed point-to-outline distances (mm), views stacked in order.
    J : (N, 6) float or None
        d r / d delta (mm per rad for omega, dimensionless for nu).
    view_slices : list of slice
        Rows of each view in ``r``.
    outlines : list of Outline
        Projected outer outline of each view.
    """

    r: FloatArray
    J: FloatArray | None
    view_slices: list[slice]
    outlines: list[Outline]


def apply_increment(
    T_world_bone: ArrayLike, delta: ArrayLike, centre_world_mm: ArrayLike
) -> FloatArray:
    """Left-apply a pose increment (see module docstring).

    Parameters
    ----------
    T_world_bone : (4, 4) float
        Current pose, bone-mesh frame -> world (mm).
    delta : (6,) float
        ``(omega (3), rad; nu (3), mm)``: rotation vector about ``centre_world_mm`` and
        translation, both in world axes.
    centre_world_mm : (3,) float
        Rotation centre (world, mm), usually the bone centroid at the current pose.

    Returns
    -------
    (4, 4) float
        ``T_delta @ T_world_bone`` with ``T_delta = [[R, c + nu - R c], [0, 1]]``,
        ``R = exp([omega]x)``; the rotation block re-orthonormalised.
    """
    T = np.asarray(T_world_bone, dtype=float)
    d = np.asarray(delta, dtype=float)
    c = np.asarray(centre_world_mm, dtype=float)
    R = Rotation.from_rotvec(d[:3]).as_matrix()
    T_delta = np.eye(4)
    T_delta[:3, :3] = R
    T_delta[:3, 3] = c + d[3:] - R @ c
    out = T_delta @ T
    # re-orthonormalise the rotation (long chains of increments accumulate rounding)
    u, _, vt = np.linalg.svd(out[:3, :3])
    out[:3, :3] = u @ vt
    return out


def outline_residuals(
    smesh: SilhouetteMesh,
    T_world_bone: ArrayLike,
    views: Sequence[ViewData],
    centre_world_mm: ArrayLike,
    *,
    jacobian: bool = True,
    sample_mm: float = 0.25,
    cell_mm: float = 0.35,
) -> Residuals:
    """Residuals of every traced point of every view at one pose.

    Parameters
    ----------
    smesh : SilhouetteMesh
    T_world_bone : (4, 4) float
        Bone-mesh -> world, mm.
    views : sequence of ViewData
    centre_world_mm : (3,) float
        Rotation centre of the increment (world, mm).
    jacobian : bool
        Also return the (N, 6) Jacobian.
    sample_mm, cell_mm : float
        Outline sampling and inside/outside raster (:func:`outline_from_mesh`).

    Returns
    -------
    Residuals
    """
    T = np.asarray(T_world_bone, dtype=float)
    c = np.asarray(centre_world_mm, dtype=float)
    rs, Js, slices, outlines = [], [], [], []
    start = 0
    for view in views:
        q = view.points_uv_mm
        ol = outline_from_mesh(smesh, T, view.projection, sample_mm=sample_mm, cell_mm=cell_mm)
        outlines.append(ol)
        if len(ol.uv_mm) == 0:
            raise ValueError(f"the mesh has no outline in the {view.name} view")
        _, j = cKDTree(ol.uv_mm).query(q, k=1)
        e = ol.edge[j]
        pa = ol.edge_uv_mm[e, 0]
        seg = ol.edge_uv_mm[e, 1] - pa
        L2 = np.einsum("ij,ij->i", seg, seg)
        dq = q - pa
        s = np.clip(np.einsum("ij,ij->i", dq, seg) / np.maximum(L2, 1e-300), 0.0, 1.0)
        L = np.sqrt(L2)
        nrm = np.stack([-seg[:, 1], seg[:, 0]], axis=1) / np.maximum(L, 1e-300)[:, None]
        # an edge seen end-on projects to a point: fall back to point-to-point there
        short = L < 1e-9
        if np.any(short):
            diff = dq[short]
            dn = np.linalg.norm(diff, axis=1)
            nrm[short] = np.where(dn[:, None] > 0, diff / np.maximum(dn, 1e-300)[:, None], 0.0)
        # orient every normal OUTWARD (away from the projected silhouette): mesh edges have an
        # arbitrary vertex order, and a sign that flips from edge to edge along the arc breaks
        # the correlated outline error model (whitening mixes neighbouring residuals)
        nrm *= _outward_sign(smesh, T, view, ol, e, nrm)[:, None]
        r = np.einsum("ij,ij->i", nrm, dq)
        rs.append(r)
        if jacobian:
            A = ol.edge_world_mm[e, 0]
            X = A + s[:, None] * (ol.edge_world_mm[e, 1] - A)
            _, Jp = view.projection.project_with_jacobian(X)
            g = np.einsum("nij,ni->nj", Jp, nrm)
            Js.append(np.concatenate([np.cross(g, X - c), -g], axis=1))
        slices.append(slice(start, start + len(q)))
        start += len(q)
    r_all = np.concatenate(rs) if rs else np.zeros(0)
    J_all = np.concatenate(Js) if jacobian and Js else None
    return Residuals(r_all, J_all, slices, outlines)


#: Smallest ``|n_edge . n_traced|`` at which the traced normal decides a residual's sign.
ARC_SIGN_MIN_COS = 0.3


def _outward_sign(
    smesh: SilhouetteMesh,
    T_world_bone: FloatArray,
    view: ViewData,
    ol: Outline,
    e: NDArray[np.int64],
    nrm: FloatArray,
) -> FloatArray:
    """Sign (+1 / -1) per traced point that turns its edge normal ``nrm`` OUTWARD.

    Mesh test: a triangle next to an edge of the outer outline projects inside the silhouette,
    so its third vertex ``p3`` lies on the inner side of the edge: the outward normal has
    ``n . (p3 - p_a) < 0`` (the edge's first adjacent face decides, the second when the first
    is seen edge-on; +1 when both are). The test fails on the interior silhouette edges the
    outline keeps next to the boundary (a fold of the surface outward): measured 1-9 % of the
    traced points, and a sign flipped there breaks the correlated error model. So when the
    traced arc order is known (:meth:`ViewData.arc_normals`) the sign follows the traced normal
    wherever ``|n . n_traced| >= ARC_SIGN_MIN_COS`` (one convention along each polyline), turned
    per polyline to agree with the majority of the mesh test; the mesh test decides elsewhere.

    Parameters
    ----------
    e : (n,) int
        Matched row of ``ol.edge_uv_mm`` per traced point.
    nrm : (n, 2) float
        Unit normal of the matched edge per traced point (detector frame).

    Returns
    -------
    (n,) float
    """
    ue, inv = np.unique(e, return_inverse=True)
    eid = ol.edge_ids[ue]
    ends = smesh.edges[eid]  # (m, 2) vertex indices
    pa = ol.edge_uv_mm[e, 0]
    T = np.asarray(T_world_bone, dtype=float)
    side = np.zeros(len(e))
    for col in (0, 1):
        f = smesh.edge_faces[eid, col]
        ok = f >= 0
        F = smesh.faces[np.maximum(f, 0)]
        is_third = (F != ends[:, :1]) & (F != ends[:, 1:])
        third = F[np.arange(len(F)), np.argmax(is_third, axis=1)]
        p3 = view.projection.project(smesh.vertices[third] @ T[:3, :3].T + T[:3, 3])
        s_col = np.einsum("ij,ij->i", nrm, p3[inv] - pa)
        todo = (np.abs(side) <= 1e-6) & ok[inv]
        side[todo] = s_col[todo]
    sign = np.where(side > 0.0, -1.0, 1.0)
    tn = view.arc_normals()
    if tn is None:
        return sign
    cos = np.einsum("ij,ij->i", nrm, tn)
    firm = np.abs(cos) >= ARC_SIGN_MIN_COS
    arc = np.sign(cos)
    for rows in view.polyline_rows():
        use = rows[firm[rows]]
        if not len(use):
            continue
        turn = 1.0 if float(np.sum(sign[use] * arc[use])) >= 0.0 else -1.0
        sign[use] = turn * arc[use]
    return sign


def huber_psi(r: ArrayLike, scale_mm: float) -> tuple[FloatArray, FloatArray]:
    """Huber pseudo-residuals of residuals ``r`` (mm) and their derivative.

    ``psi(r) = r`` inside ``scale_mm``, else ``sign(r) sqrt(2 k |r| - k^2)``, so that
    ``psi^2 / 2`` is the Huber loss (mm^2).

    Parameters
    ----------
    r : (n,) float
        Residuals (mm).
    scale_mm : float
        Huber scale ``k`` (mm).

    Returns
    -------
    psi : (n,) float
        Pseudo-residuals (mm).
    dpsi : (n,) float
        ``d psi / d r`` (1 inside ``scale_mm``, ``k / |psi|`` outside).
    """
    r = np.asarray(r, dtype=float)
    k = float(scale_mm)
    a = np.abs(r)
    out = a > k
    psi = r.copy()
    psi[out] = np.sign(r[out]) * np.sqrt(2.0 * k * a[out] - k * k)
    dpsi = np.ones_like(r)
    dpsi[out] = k / np.maximum(np.abs(psi[out]), 1e-300)
    return psi, dpsi


def huber_weights(r: ArrayLike, scale_mm: float) -> FloatArray:
    """IRLS weights of the Huber loss: ``min(1, scale / |r|)``.

    Parameters
    ----------
    r : (n,) float
        Residuals (mm).
    scale_mm : float
        Huber scale ``k`` (mm).

    Returns
    -------
    (n,) float
        Weights in (0, 1] (dimensionless).
    """
    a = np.abs(np.asarray(r, dtype=float))
    return np.minimum(1.0, float(scale_mm) / np.maximum(a, 1e-300))
