"""Outer outline of a posed triangle mesh in one X-ray view, from silhouette edges (no rendering).

Frames and units: mesh vertices are in the bone-mesh frame (mm); ``T_world_bone`` maps them into
the EOS world (mm); outlines are in detector mm referred to the isocentre plane, ``(u, v)``
(:mod:`kneepipe.geometry.projection`).

Algorithm
---------
1. Once per mesh (:class:`SilhouetteMesh`): unit face normals ``n``, face centroids ``c``,
   ``n . c`` and the edge -> face adjacency (two faces per manifold edge; boundary edges of an open
   mesh keep one face and are always candidates).
2. Per pose and view (:func:`silhouette_edge_mask`): the sign of ``n . d(c)`` per face, with
   ``d`` the X-ray direction through the face centroid. The EOS source is a vertical line, so ``d``
   depends on the point; the test is done in the BONE frame by moving the source (line, point or
   beam direction) into the bone frame instead of transforming the mesh: three (F, 3) @ (3,)
   products per view. A silhouette edge joins a front-facing and a back-facing face.
3. :func:`outline_from_mesh`: the silhouette edges are projected (only their end vertices are
   transformed) and sampled every ``sample_mm`` along their projected length. The silhouette
   edges of a closed mesh form closed loops whose projection contains the boundary of the
   projected region, so the samples, drawn into a raster of ``cell_mm`` cells (spacing
   ``sample_mm < cell_mm`` makes the drawn loops 8-connected), wall the projected region off from
   the outside. The outside is the 4-connected component of empty cells touching the raster border
   (``scipy.ndimage.label``; no polygon union, no triangle rasterisation). A sample is OUTER when
   its cell has an outside cell as 4-neighbour. Interior silhouette curves (e.g. a condyle
   seen through the femur) are discarded except within about one cell of the outer boundary.

Measured (10k-face femur-like test mesh, EOS geometry; tests/geometry/test_silhouette.py): about
1 ms per view on one core; against an independent 0.04 mm triangle rasterisation the outer samples
lie within 0.015 mm on average (99th percentile 0.03-0.1 mm, worst 0.2-0.3 mm: interior samples
kept next to the boundary), and the rasterised outline is covered to 0.2 mm (99th percentile;
short gaps where two outline edges meet at a sharp angle). The registration residual is
point-to-line on the matched edge, so neither gaps nor the sample spacing bias it: fits to such
rasterised outlines recover the pose to about 0.002 mm.

A flat cut cap (where the MRI segment ends) is part of the projected outline like any other
surface; the registration cost matches traced points to this outline in one direction only, so a
traced outline that stops short of the cut never pulls on it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy import ndimage

from .projection import Projection

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]


class SilhouetteMesh:
    """A triangle mesh with the per-mesh data the silhouette needs, computed once.

    Parameters
    ----------
    vertices_bone_mm : (V, 3) float
        Vertex positions, bone-mesh frame, mm. Duplicate positions (STL soup) are merged.
    faces : (F, 3) int
        Triangles, consistently wound (either way round).

    Attributes
    ----------
    vertices : (V', 3) float
        Merged vertices, bone frame, mm.
    faces : (F', 3) int
        Faces without degenerate (zero-area) triangles.
    normals : (F', 3) float
        Unit face normals, bone frame.
    centroids : (F', 3) float
        Face centroids, bone frame, mm.
    edges : (E, 2) int
        Vertex indices of each unique edge.
    edge_faces : (E, 2) int
        The two faces of each edge; ``-1`` in the second column for a boundary edge.
    centre : (3,) float
        Area-weighted centroid of the surface, bone frame, mm.
    radius : float
        Largest vertex distance from ``centre`` (mm): bounds how far a rotation moves the bone.
    axes : (3, 3) float
        Principal axes of the surface (columns, decreasing extent), bone frame.
    axis_sd_mm : (3,) float
        Standard deviations of the surface along ``axes`` (mm).
    """

    def __init__(self, vertices_bone_mm: ArrayLike, faces: ArrayLike) -> None:
        V = np.asarray(vertices_bone_mm, dtype=float)
        Fc = np.asarray(faces, dtype=np.int64)
        if V.ndim != 2 or V.shape[1] != 3 or len(V) < 4:
            raise ValueError(f"vertices_bone_mm must be (V, 3) with V >= 4, got {V.shape}")
        if Fc.ndim != 2 or Fc.shape[1] != 3 or len(Fc) < 4:
            raise ValueError(f"faces must be (F, 3) with F >= 4, got {Fc.shape}")
        if Fc.min() < 0 or Fc.max() >= len(V):
            raise ValueError("faces index outside vertices")
        # merge coincident vertices (STL files store a triangle soup)
        scale = max(float(np.ptp(V, axis=0).max()), 1.0)
        key = np.round(V / (scale * 1e-9)).astype(np.int64)
        _, first, inverse = np.unique(key, axis=0, return_index=True, return_inverse=True)
        V = V[first]
        Fc = inverse.reshape(-1)[Fc]
        tri = V[Fc]
        cross = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
        area2 = np.linalg.norm(cross, axis=1)
        keep = (area2 > 1e-12 * scale**2) & (Fc[:, 0] != Fc[:, 1]) & (Fc[:, 1] != Fc[:, 2])
        keep &= Fc[:, 0] != Fc[:, 2]
        Fc, cross, area2, tri = Fc[keep], cross[keep], area2[keep], tri[keep]
        self.vertices: FloatArray = V
        self.faces: IntArray = Fc
        self.normals: FloatArray = cross / area2[:, None]
        self.centroids: FloatArray = tri.mean(axis=1)
        self._nc = np.einsum("ij,ij->i", self.normals, self.centroids)
        self.edges, self.edge_faces = _edge_adjacency(Fc)
        w = area2 / area2.sum()
        self.centre: FloatArray = w @ self.centroids
        d = self.centroids - self.centre
        cov = (d * w[:, None]).T @ d
        evals, evecs = np.linalg.eigh(cov)
        order = np.argsort(evals)[::-1]
        self.axes: FloatArray = evecs[:, order]
        if np.linalg.det(self.axes) < 0:
            self.axes[:, 2] *= -1.0
        self.axis_sd_mm: FloatArray = np.sqrt(np.maximum(evals[order], 0.0))
        self.radius: float = float(np.linalg.norm(V - self.centre, axis=1).max())

    @classmethod
    def from_trimesh(cls, mesh: object) -> SilhouetteMesh:
        """Build from a ``trimesh.Trimesh`` (its arrays are copied; the mesh is never moved)."""
        return cls(np.asarray(mesh.vertices), np.asarray(mesh.faces))

    @property
    def n_faces(self) -> int:
        return len(self.faces)


def _edge_adjacency(faces: IntArray) -> tuple[IntArray, IntArray]:
    """Unique edges (E, 2) and their faces (E, 2), ``-1`` where an edge has one face.

    Non-manifold edges (three or more faces) keep their first two faces.
    """
    F = len(faces)
    e = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    fid = np.tile(np.arange(F), 3)
    e_sorted = np.sort(e, axis=1)
    key = e_sorted[:, 0] * (faces.max() + 1) + e_sorted[:, 1]
    order = np.argsort(key, kind="stable")
    key_s = key[order]
    start = np.flatnonzero(np.r_[True, key_s[1:] != key_s[:-1]])
    count = np.diff(np.r_[start, len(key_s)])
    edges = e_sorted[order[start]]
    f0 = fid[order[start]]
    f1 = np.where(count >= 2, fid[order[np.minimum(start + 1, len(key_s) - 1)]], -1)
    return edges.astype(np.int64), np.stack([f0, f1], axis=1).astype(np.int64)


def face_facing(
    smesh: SilhouetteMesh, T_world_bone: ArrayLike, projection: Projection
) -> FloatArray:
    """Signed facing ``n . d`` of each face towards the ray through its centroid.

    Parameters
    ----------
    smesh : SilhouetteMesh
    T_world_bone : (4, 4) float
        Pose of the bone (bone-mesh frame -> world, mm).
    projection : Projection

    Returns
    -------
    (F,) float
        ``n_f . d_f`` with ``d_f`` the (unnormalised) source -> centroid ray of
        :meth:`Projection.ray_directions`, evaluated in the bone frame (same value as in the
        world frame). Positive = the face turns away from the source.
    """
    T = np.asarray(T_world_bone, dtype=float)
    R, t = T[:3, :3], T[:3, 3]
    n, c = smesh.normals, smesh.centroids
    da = projection.depth_axis
    f = projection.source_isocentre_mm
    if projection.kind == "parallel":
        return n @ R[da]  # R^T e_beam
    # source point in world: (-f along the depth axis), at height 0 (pinhole) or at the point's
    # height (eos: the source is the vertical line through s0)
    s0 = np.zeros(3)
    s0[da] = -f
    sigma = R.T @ (s0 - t)  # a point of the source (line) in the bone frame
    base = smesh._nc - n @ sigma  # n . (c - sigma)
    if projection.kind == "pinhole":
        return base
    a = R[2]  # world vertical e_z in the bone frame (R^T e_z)
    return base - (c @ a - sigma @ a) * (n @ a)


def silhouette_edge_mask(
    smesh: SilhouetteMesh, T_world_bone: ArrayLike, projection: Projection
) -> NDArray[np.bool_]:
    """Silhouette edges: True where the two faces of an edge turn opposite ways to the ray.

    A face is "front" when ``n . d > 0`` strictly; an edge-on face (``n . d == 0``, e.g. a flat cut
    cap parallel to the rays) counts as back, so the silhouette edges always form closed loops
    (the boundary of the front region). Boundary edges (one face) are always True.

    Parameters
    ----------
    smesh : SilhouetteMesh
        The bone (bone-mesh frame, mm) with its edge-face adjacency.
    T_world_bone : (4, 4) float
        Pose: bone-mesh frame -> world (mm).
    projection : Projection
        The view whose rays decide front and back.

    Returns
    -------
    (E,) bool
        Per edge of ``smesh.edges``.
    """
    front = face_facing(smesh, T_world_bone, projection) > 0.0
    f0, f1 = smesh.edge_faces[:, 0], smesh.edge_faces[:, 1]
    return np.where(f1 >= 0, front[f0] != front[np.maximum(f1, 0)], True)


@dataclass(frozen=True)
class Outline:
    """Projected outline of a posed mesh in one view.

    Attributes
    ----------
    uv_mm : (n, 2) float
        Outline sample points, detector mm (isocentre plane). Only OUTER samples unless built
        with ``outer_only=False``.
    edge : (n,) int
        Row of ``edge_uv_mm`` / ``edge_world_mm`` each sample lies on.
    edge_uv_mm : (m, 2, 2) float
        Projected end points of the silhouette edges, detector mm.
    edge_world_mm : (m, 2, 3) float
        End points of the silhouette edges, world frame, mm.
    edge_ids : (m,) int
        Index of each silhouette edge in ``SilhouetteMesh.edges``.
    n_candidates : int
        Samples before the outer test (all silhouette edges).
    """

    uv_mm: FloatArray
    edge: IntArray
    edge_uv_mm: FloatArray
    edge_world_mm: FloatArray
    edge_ids: IntArray
    n_candidates: int


def outline_from_mesh(
    smesh: SilhouetteMesh,
    T_world_bone: ArrayLike,
    projection: Projection,
    *,
    sample_mm: float = 0.25,
    cell_mm: float = 0.35,
    outer_only: bool = True,
) -> Outline:
    """Outer outline of the posed mesh in one view (see the module docstring for the method).

    Parameters
    ----------
    smesh : SilhouetteMesh
    T_world_bone : (4, 4) float
        Bone-mesh -> world, mm.
    projection : Projection
    sample_mm : float
        Largest spacing of samples along a projected silhouette edge (mm, detector).
    cell_mm : float
        Raster cell of the inside/outside test (mm); must exceed ``sample_mm``.
    outer_only : bool
        Keep only samples on the outer boundary (default); False keeps every silhouette sample.

    Returns
    -------
    Outline
    """
    if not 0 < sample_mm < cell_mm:
        raise ValueError("need 0 < sample_mm < cell_mm")
    T = np.asarray(T_world_bone, dtype=float)
    mask = silhouette_edge_mask(smesh, T, projection)
    ids = np.flatnonzero(mask)
    edge_w = smesh.vertices[smesh.edges[ids]] @ T[:3, :3].T + T[:3, 3]  # (m, 2, 3) world
    edge_uv = projection.project(edge_w)  # (m, 2, 2) detector
    seg = edge_uv[:, 1] - edge_uv[:, 0]
    length = np.sqrt(np.einsum("ij,ij->i", seg, seg))
    k = np.maximum(np.ceil(length / sample_mm).astype(np.int64), 1)
    # samples j/k, j = 0..k on every edge (both end points: edges are not chained head to tail)
    edge_of = np.repeat(np.arange(len(ids)), k + 1)
    offs = np.arange(len(edge_of)) - np.repeat(np.cumsum(k + 1) - (k + 1), k + 1)
    s = offs / k[edge_of]
    pts = edge_uv[edge_of, 0] + s[:, None] * seg[edge_of]
    n_cand = len(pts)
    if outer_only and n_cand:
        keep = _outer_samples(pts, cell_mm)
        pts, edge_of = pts[keep], edge_of[keep]
    return Outline(pts, edge_of, edge_uv, edge_w, ids, n_cand)


def _outer_samples(pts: FloatArray, cell_mm: float) -> NDArray[np.bool_]:
    """True for samples whose raster cell touches the outside region (see module docstring)."""
    lo = pts.min(axis=0) - 2.5 * cell_mm
    ij = np.floor((pts - lo) / cell_mm).astype(np.int64)
    shape = tuple(ij.max(axis=0) + 3)
    wall = np.zeros(shape, dtype=bool)
    wall[ij[:, 0], ij[:, 1]] = True
    lab, _ = ndimage.label(~wall)
    outside = lab == lab[0, 0]
    i, j = ij[:, 0], ij[:, 1]
    return outside[i - 1, j] | outside[i + 1, j] | outside[i, j - 1] | outside[i, j + 1]
