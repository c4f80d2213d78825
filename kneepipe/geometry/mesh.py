"""Small triangle-mesh helpers: normals, mesh-to-mesh gaps and per-vertex distances.

Meshes are ``(vertices (V, 3) float, faces (F, 3) int)`` pairs in their own bone mesh frame (mm);
a relative pose ``T_a_b`` (4x4, ``T_<to>_<from>``) places mesh B in frame A. Nothing here opens a
file. Faces are assumed to be wound counter-clockwise seen from outside (outward normals), as
kneepipe's canonical meshes are.

Distances are UNSIGNED Euclidean distances (mm) from a point to the closest point of a surface.
The broad phase of per-vertex queries is a k-d tree on the surface's vertices (scipy
``cKDTree``); the narrow phase is an exact, vectorised point-triangle test over the faces around
the nearest vertices (:func:`closest_points_on_triangles`), or trimesh's ``closest_point`` on
request (``exact=True``, several times slower on bone gaps of 5-9 mm). The smallest
gap between two meshes is python-fcl's BVH distance (exact triangle-triangle), which also detects
interpenetration (gap 0).
"""

from __future__ import annotations

import fcl
import numpy as np
import trimesh
from numpy.typing import ArrayLike, NDArray
from scipy.spatial import cKDTree

from .transforms import apply_transform, check_transform, invert_transform

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]


def _check_mesh(vertices: ArrayLike, faces: ArrayLike) -> tuple[FloatArray, IntArray]:
    v = np.asarray(vertices, dtype=float)
    f = np.asarray(faces)
    if v.ndim != 2 or v.shape[1] != 3:
        raise ValueError(f"vertices must have shape (V, 3), got {v.shape}")
    if f.ndim != 2 or f.shape[1] != 3 or not np.issubdtype(f.dtype, np.integer):
        raise ValueError(f"faces must be an integer array of shape (F, 3), got {f.shape} {f.dtype}")
    if len(f) and (f.min() < 0 or f.max() >= len(v)):
        raise ValueError("faces index vertices out of range")
    if not np.all(np.isfinite(v)):
        raise ValueError("vertices contain NaN or inf")
    return v, f.astype(np.int64)


def face_normals(vertices: ArrayLike, faces: ArrayLike) -> FloatArray:
    """Unit face normals from the winding (right-hand rule).

    Parameters
    ----------
    vertices : (V, 3) float
        Mesh vertices (bone mesh frame, mm).
    faces : (F, 3) int
        Vertex indices per face, counter-clockwise seen from outside.

    Returns
    -------
    (F, 3) float
        Unit outward normals (same frame); zero rows for degenerate (zero-area) faces.
    """
    v, f = _check_mesh(vertices, faces)
    cross = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
    norm = np.linalg.norm(cross, axis=1, keepdims=True)
    return np.divide(cross, norm, out=np.zeros_like(cross), where=norm > 0)


def vertex_normals(vertices: ArrayLike, faces: ArrayLike) -> FloatArray:
    """Area-weighted unit vertex normals (V, 3); zero for vertices without faces.

    Parameters
    ----------
    vertices : (V, 3) float
        Mesh vertices (bone mesh frame, mm).
    faces : (F, 3) int
        Triangles, outward winding.

    Returns
    -------
    (V, 3) float
        Unit outward normals (sum of the adjacent faces' cross products, normalised).
    """
    v, f = _check_mesh(vertices, faces)
    cross = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])  # |cross| = 2 area
    acc = np.zeros_like(v)
    for j in range(3):
        np.add.at(acc, f[:, j], cross)
    norm = np.linalg.norm(acc, axis=1, keepdims=True)
    return np.divide(acc, norm, out=np.zeros_like(acc), where=norm > 0)


def closest_points_on_triangles(points: ArrayLike, triangles: ArrayLike) -> FloatArray:
    """Closest point of each triangle to a point, vectorised (Ericson 2005, section 5.1.5).

    Parameters
    ----------
    points : (..., 3) float
        Query points (mm).
    triangles : (..., 3, 3) float
        Triangle corners ``a, b, c`` (mm), broadcast against ``points``.

    Returns
    -------
    (..., 3) float
        Closest points on the (closed, filled) triangles.
    """
    p = np.asarray(points, dtype=float)
    tri = np.asarray(triangles, dtype=float)
    shape = np.broadcast_shapes(p.shape[:-1], tri.shape[:-2])
    a, b, c = tri[..., 0, :], tri[..., 1, :], tri[..., 2, :]
    # Elementwise work runs per coordinate, on (...)-shaped views: a (..., 3) operand broadcast
    # against another (or a (...) factor against a (..., 3) one) makes numpy loop over 3
    # elements at a time, several times slower. The values are the same, element by element;
    # the dot products keep einsum over contiguous (..., 3) arrays (their rounding is einsum's).
    ab, ac = _difference(b, a, shape), _difference(c, a, shape)
    ap, bp, cp = _difference(p, a, shape), _difference(p, b, shape), _difference(p, c, shape)

    def dot(x: FloatArray, y: FloatArray) -> FloatArray:
        return np.einsum("...i,...i->...", x, y)

    d1, d2 = dot(ab, ap), dot(ac, ap)
    d3, d4 = dot(ab, bp), dot(ac, bp)
    d5, d6 = dot(ab, cp), dot(ac, cp)
    va, vb, vc = d3 * d6 - d5 * d4, d5 * d2 - d1 * d6, d1 * d4 - d3 * d2
    with np.errstate(divide="ignore", invalid="ignore"):
        denom = va + vb + vc
        v_in = np.where(denom != 0, vb / denom, 0.0)
        w_in = np.where(denom != 0, vc / denom, 0.0)
        w_bc = np.nan_to_num((d4 - d3) / ((d4 - d3) + (d5 - d6)))
        t_ac = np.nan_to_num(d2 / (d2 - d6))
        t_ab = np.nan_to_num(d1 / (d1 - d3))
    # Voronoi regions, lowest priority first so that the earlier tests of Ericson win.
    in_bc = (va <= 0) & (d4 - d3 >= 0) & (d5 - d6 >= 0)
    in_ac = (vb <= 0) & (d2 >= 0) & (d6 <= 0)
    at_c = (d6 >= 0) & (d5 <= d6)
    in_ab = (vc <= 0) & (d1 >= 0) & (d3 <= 0)
    at_b = (d3 >= 0) & (d4 <= d3)
    at_a = (d1 <= 0) & (d2 <= 0)
    out = np.empty((*shape, 3))
    with np.errstate(over="ignore", invalid="ignore"):
        for i in range(3):
            ai, bi, ci = a[..., i], b[..., i], c[..., i]
            o = ai + ab[..., i] * v_in + ac[..., i] * w_in  # interior
            o = np.where(in_bc, bi + (ci - bi) * w_bc, o)
            o = np.where(in_ac, ai + ac[..., i] * t_ac, o)
            o = np.where(at_c, ci, o)
            o = np.where(in_ab, ai + ab[..., i] * t_ab, o)
            o = np.where(at_b, bi, o)
            out[..., i] = np.where(at_a, ai, o)
    return out


def _difference(x: FloatArray, y: FloatArray, shape: tuple[int, ...]) -> FloatArray:
    """``x - y`` of two broadcastable (..., 3) arrays as a C-contiguous ``shape + (3,)`` array,
    computed per coordinate (the same values as ``x - y``)."""
    out = np.empty((*shape, 3))
    for i in range(3):
        np.subtract(x[..., i], y[..., i], out=out[..., i])
    return out


def first_occurrences(ids: IntArray) -> IntArray:
    """Each row of ``ids`` without its repeats: first occurrences, in their order (padded).

    The faces around a point's nearest vertices repeat (a face is incident to up to three of
    them; ``Surface.incident_faces`` pads each vertex's list with its first face), so the
    narrow phase tested most triangles two or three times. Removing the later repeats leaves
    ``argmin`` over the candidates unchanged: ``argmin`` picks the first of equal distances,
    and a repeat is never before its first occurrence; the closest point, its distance and its
    face are bit-identical.

    Parameters
    ----------
    ids : (m, c) int
        Candidate ids per row.

    Returns
    -------
    (m, w) int
        ``w`` = the most distinct ids of a row; a row with fewer is padded at the end with its
        first id (a repeat, again never the first of equal distances).
    """
    ids = np.asarray(ids, dtype=np.int64)
    if ids.size == 0:
        return ids
    order = np.argsort(ids, axis=1, kind="stable")  # equal ids: in their order in the row
    in_order = np.take_along_axis(ids, order, axis=1)
    first = np.ones(ids.shape, dtype=bool)
    first[:, 1:] = in_order[:, 1:] != in_order[:, :-1]
    keep = np.empty(ids.shape, dtype=bool)
    np.put_along_axis(keep, order, first, axis=1)
    n_kept = keep.sum(axis=1)
    width = int(n_kept.max())
    front = np.argsort(~keep, axis=1, kind="stable")[:, :width]  # kept ones first, in order
    out = np.take_along_axis(ids, front, axis=1)
    pad = np.arange(width)[None, :] >= n_kept[:, None]
    return np.where(pad, ids[:, :1], out)


class Surface:
    """A triangle mesh with cached query structures (k-d tree, trimesh, fcl BVH).

    Keep one ``Surface`` per bone and move the query points into its frame rather than moving
    the mesh, so the caches stay valid.

    Parameters
    ----------
    vertices : (V, 3) float
        Vertices in the bone mesh frame (mm).
    faces : (F, 3) int
        Triangles, outward winding.
    """

    def __init__(self, vertices: ArrayLike, faces: ArrayLike) -> None:
        self.vertices, self.faces = _check_mesh(vertices, faces)
        self._kdtree: cKDTree | None = None
        self._trimesh: trimesh.Trimesh | None = None
        self._bvh: fcl.BVHModel | None = None
        self._face_normals: FloatArray | None = None
        self._vertex_normals: FloatArray | None = None
        self._incident: IntArray | None = None
        self._corners: FloatArray | None = None
        edges = self.vertices[self.faces] - self.vertices[np.roll(self.faces, 1, axis=1)]
        #: Longest edge (mm): bounds the vertex-to-surface error of the k-d tree broad phase.
        self.max_edge_mm = float(np.linalg.norm(edges, axis=2).max()) if len(self.faces) else 0.0

    @property
    def kdtree(self) -> cKDTree:
        if self._kdtree is None:
            self._kdtree = cKDTree(self.vertices)
        return self._kdtree

    @property
    def mesh(self) -> trimesh.Trimesh:
        if self._trimesh is None:
            self._trimesh = trimesh.Trimesh(self.vertices, self.faces, process=False)
        return self._trimesh

    @property
    def bvh(self) -> fcl.BVHModel:
        if self._bvh is None:
            model = fcl.BVHModel()
            model.beginModel(len(self.vertices), len(self.faces))
            model.addSubModel(self.vertices, self.faces.astype(np.int32))
            model.endModel()
            self._bvh = model
        return self._bvh

    @property
    def incident_faces(self) -> IntArray:
        """(V, max_valence) faces incident to each vertex, padded with the vertex's first face."""
        if self._incident is None:
            nv = len(self.vertices)
            flat = self.faces.ravel()
            order = np.argsort(flat, kind="stable")
            face_of = order // 3
            counts = np.bincount(flat, minlength=nv)
            start = np.concatenate([[0], np.cumsum(counts)[:-1]])
            width = max(int(counts.max()), 1) if len(flat) else 1
            slot = np.arange(len(flat)) - np.repeat(start, counts)
            inc = np.full((nv, width), -1, dtype=np.int64)
            inc[flat[order], slot] = face_of
            first = np.where(inc[:, 0] >= 0, inc[:, 0], 0)
            self._incident = np.where(inc >= 0, inc, first[:, None])
        return self._incident

    @property
    def corners(self) -> FloatArray:
        """(F, 3, 3) corners of each face (mm): ``vertices[faces]``, gathered once."""
        if self._corners is None:
            self._corners = self.vertices[self.faces]
        return self._corners

    @property
    def face_normals(self) -> FloatArray:
        if self._face_normals is None:
            self._face_normals = face_normals(self.vertices, self.faces)
        return self._face_normals

    @property
    def vertex_normals(self) -> FloatArray:
        if self._vertex_normals is None:
            self._vertex_normals = vertex_normals(self.vertices, self.faces)
        return self._vertex_normals

    def _closest_local(
        self, p: FloatArray, k_vertices: int, chunk: int = 4096
    ) -> tuple[FloatArray, FloatArray, IntArray]:
        """Closest points among the faces incident to the k nearest vertices (vectorised)."""
        k = int(min(max(k_vertices, 1), len(self.vertices)))
        cps, ds, tids = [], [], []
        for lo in range(0, len(p), chunk):
            q = p[lo : lo + chunk]
            _, nv = self.kdtree.query(q, k=k)
            nv = nv.reshape(len(q), k)
            faces = first_occurrences(self.incident_faces[nv].reshape(len(q), -1))  # (m, c)
            tri = self.corners[faces]  # (m, c, 3, 3)
            cp = closest_points_on_triangles(q[:, None, :], tri)
            diff = _difference(cp, q[:, None, :], cp.shape[:-1])  # cp - q, per coordinate
            d2 = np.einsum("mci,mci->mc", diff, diff)
            j = np.argmin(d2, axis=1)
            rows = np.arange(len(q))
            cps.append(cp[rows, j])
            ds.append(np.sqrt(d2[rows, j]))
            tids.append(faces[rows, j])
        return np.concatenate(cps), np.concatenate(ds), np.concatenate(tids)

    def closest_points(
        self,
        points: ArrayLike,
        *,
        max_distance_mm: float | None = None,
        exact: bool = False,
        k_vertices: int = 8,
    ) -> tuple[FloatArray, FloatArray, IntArray]:
        """Exact closest points on this surface for query points in its frame.

        Parameters
        ----------
        points : (n, 3) float
            Query points in THIS surface's mesh frame (mm).
        max_distance_mm : float, optional
            Only points that may lie within this distance are resolved exactly (broad phase:
            vertex distance <= max_distance + longest edge / sqrt(3)); the others get ``inf``.
        exact : bool
            Narrow phase by trimesh's ``closest_point`` (exact over all faces near the point;
            slow for points several mm from the surface). Default: the faces incident to the
            ``k_vertices`` nearest vertices, checked exactly (vectorised). On meshes whose edges
            are short against the query distance (bone meshes: edges < 1.5 mm, gaps 3-9 mm) both
            agree to rounding (tests check it).
        k_vertices : int
            Nearest vertices whose incident faces are checked (default narrow phase).

        Returns
        -------
        distance_mm : (n,) float
            Unsigned distance to the surface (mm), ``inf`` beyond ``max_distance_mm``.
        closest : (n, 3) float
            Closest surface points (mm), NaN where the distance is ``inf``.
        face_id : (n,) int
            Triangle of the closest point, -1 where the distance is ``inf``.
        """
        p = np.asarray(points, dtype=float)
        if p.ndim != 2 or p.shape[1] != 3:
            raise ValueError(f"points must have shape (n, 3), got {p.shape}")
        n = len(p)
        dist = np.full(n, np.inf)
        closest = np.full((n, 3), np.nan)
        face_id = np.full(n, -1, dtype=np.int64)
        if max_distance_mm is None:
            cand = np.arange(n)
            d_vertex = np.zeros(n)
        else:
            # Any point of a triangle is within (longest edge) / sqrt(3) of one of its corners.
            bound = max_distance_mm + self.max_edge_mm / np.sqrt(3.0) + 1e-9
            d_vertex, _ = self.kdtree.query(p, k=1, distance_upper_bound=bound)
            cand = np.flatnonzero(np.isfinite(d_vertex))
        if not len(cand):
            return dist, closest, face_id
        if exact:
            cp, d, tid = trimesh.proximity.closest_point(self.mesh, p[cand])
        else:
            cp, d, tid = self._closest_local(p[cand], k_vertices)
        limit = np.inf if max_distance_mm is None else max_distance_mm
        keep = d <= limit
        cand, cp, d, tid = cand[keep], cp[keep], d[keep], tid[keep]
        dist[cand], closest[cand], face_id[cand] = d, cp, np.asarray(tid, dtype=np.int64)
        return dist, closest, face_id


def min_gap(a: Surface, b: Surface, T_a_b: ArrayLike) -> tuple[float, FloatArray, FloatArray]:
    """Smallest distance between two surfaces, mesh B placed in frame A by ``T_a_b``.

    Parameters
    ----------
    a, b : Surface
        The two meshes, each in its own mesh frame (mm).
    T_a_b : (4, 4) float
        Pose of B in A (``inv(T_world_a) @ T_world_b``).

    Returns
    -------
    gap_mm : float
        Smallest triangle-triangle distance (mm); 0 when the meshes touch or interpenetrate.
    point_a, point_b : (3,) float
        The closest points, both in frame A (mm).
    """
    T = check_transform(T_a_b, "T_a_b")
    obj_a = fcl.CollisionObject(a.bvh, fcl.Transform())
    obj_b = fcl.CollisionObject(b.bvh, fcl.Transform(T[:3, :3], T[:3, 3]))
    request = fcl.DistanceRequest(enable_nearest_points=True)
    result = fcl.DistanceResult()
    gap = fcl.distance(obj_a, obj_b, request, result)
    if gap < 0:  # some fcl builds report -1 on collision
        gap = 0.0
    pa, pb = (np.asarray(x, dtype=float) for x in result.nearest_points)
    return float(gap), pa, pb


def distances_to_posed_surface(
    points_a: ArrayLike, b: Surface, T_a_b: ArrayLike, *, max_distance_mm: float | None = None
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Per-point distance from points in frame A to surface B posed by ``T_a_b``.

    Parameters
    ----------
    points_a : (n, 3) float
        Query points in frame A (mm), e.g. femur vertices.
    b : Surface
        The other surface in its own mesh frame.
    T_a_b : (4, 4) float
        Pose of B in A.
    max_distance_mm : float, optional
        Broad-phase cut-off (see :meth:`Surface.closest_points`).

    Returns
    -------
    distance_mm : (n,) float
        Unsigned distances (mm), ``inf`` beyond the cut-off.
    closest_a : (n, 3) float
        Closest points on B, expressed in frame A (mm; NaN beyond the cut-off).
    normal_a : (n, 3) float
        Outward face normal of B at the closest point, in frame A (NaN beyond the cut-off).
    """
    T = check_transform(T_a_b, "T_a_b")
    T_b_a = invert_transform(T)
    d, cp_b, fid = b.closest_points(
        apply_transform(T_b_a, points_a), max_distance_mm=max_distance_mm
    )
    ok = fid >= 0
    closest_a = np.full_like(cp_b, np.nan)
    normal_a = np.full_like(cp_b, np.nan)
    closest_a[ok] = apply_transform(T, cp_b[ok])
    normal_a[ok] = b.face_normals[fid[ok]] @ T[:3, :3].T
    return d, closest_a, normal_a
