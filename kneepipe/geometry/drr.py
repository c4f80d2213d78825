"""Path-length images of closed triangle meshes: the X-ray path through a body, per pixel.

A digitally reconstructed radiograph of bodies of uniform density is a weighted sum of path
lengths: a ray of intensity ``I0`` leaves a body of attenuation ``mu`` (1/mm) with
``I0 exp(-mu L)``, ``L`` the length of the ray inside it. For a watertight, outward-oriented
mesh ``L`` is the sum over the ray's crossings of the surface of ``+t`` where the ray leaves
(outward normal along the ray) and ``-t`` where it enters, ``t`` the distance from the source
along the ray: nested and concave bodies, and several bodies in one mesh, come out right
without sorting the crossings.

Rays are those of a view's :class:`~kneepipe.geometry.projection.Projection` (EOS slot
scanner: perspective horizontally, parallel vertically) through the centres of a
:class:`DetectorGrid`'s pixels. Each triangle is tested (Moller-Trumbore, exact) only against
the pixels inside its projected bounding box, padded by half a pixel: in the EOS geometry a
straight edge projects to a slightly curved line, off its chord by ~1e-4 mm for a 1 mm edge
at 60 mm from the central ray, far below the pad.

Written here rather than taken from a library: trimesh's ray queries return hit points but
not at the speed a 10^6-pixel image needs (no embree on this platform), and the registration
of issue 24 needs the same kernel with its own density model.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .projection import Projection

FloatArray = NDArray[np.float64]

#: Candidate (triangle, pixel) pairs tested at once (memory ~ 40 doubles each).
PAIRS_PER_CHUNK = 1_000_000


@dataclass(frozen=True)
class DetectorGrid:
    """Pixel grid of one radiograph, in detector mm referred to the isocentre plane.

    ``u = (col - c0) * pixel_mm`` and ``v = (r0 - row) * pixel_mm`` at pixel centres (row 0 at
    the top, v up), the convention of :mod:`kneepipe.io.outlines`.

    Parameters
    ----------
    pixel_mm : float
        Pixel pitch at the isocentre plane (mm).
    n_rows, n_cols : int
        Image size.
    c0, r0 : float
        Column and row (pixel-centre convention, may be fractional) of ``u = v = 0``.
    """

    pixel_mm: float
    n_rows: int
    n_cols: int
    c0: float
    r0: float

    def __post_init__(self) -> None:
        if not self.pixel_mm > 0 or self.n_rows < 1 or self.n_cols < 1:
            raise ValueError("need pixel_mm > 0 and at least one row and one column")

    @classmethod
    def covering(
        cls, u_range_mm: tuple[float, float], v_range_mm: tuple[float, float], pixel_mm: float
    ) -> DetectorGrid:
        """The smallest grid of ``pixel_mm`` pixels whose centres span both ranges (mm)."""
        (u0, u1), (v0, v1) = u_range_mm, v_range_mm
        n_cols = int(np.ceil((u1 - u0) / pixel_mm)) + 1
        n_rows = int(np.ceil((v1 - v0) / pixel_mm)) + 1
        return cls(pixel_mm, n_rows, n_cols, c0=-u0 / pixel_mm, r0=v1 / pixel_mm)

    @property
    def u_mm(self) -> FloatArray:
        """(n_cols,) u of each column's centre (mm)."""
        return (np.arange(self.n_cols) - self.c0) * self.pixel_mm

    @property
    def v_mm(self) -> FloatArray:
        """(n_rows,) v of each row's centre (mm)."""
        return (self.r0 - np.arange(self.n_rows)) * self.pixel_mm

    def to_dict(self) -> dict[str, float | int]:
        """The grid as the JSON sidecar of an image (``pixel_mm``, ``c0``, ``r0``, size)."""
        return {"pixel_mm": self.pixel_mm, "n_rows": self.n_rows, "n_cols": self.n_cols,
                "c0": self.c0, "r0": self.r0}


def path_length_image(
    vertices_world_mm: ArrayLike,
    faces: ArrayLike,
    projection: Projection,
    grid: DetectorGrid,
) -> FloatArray:
    """Length (mm) of each pixel's ray inside a closed mesh.

    Parameters
    ----------
    vertices_world_mm : (n, 3) float
        Mesh vertices in the EOS world frame (mm), i.e. already posed.
    faces : (m, 3) int
        Triangles, counter-clockwise seen from outside (outward normals), the mesh watertight.
    projection : Projection
        The view's projection; rays start on its source and pass through the pixel centres.
    grid : DetectorGrid
        The pixels.

    Returns
    -------
    (n_rows, n_cols) float
        Path length per pixel (mm); 0 where the ray misses the body.
    """
    V = np.asarray(vertices_world_mm, dtype=float)
    F = np.asarray(faces, dtype=np.int64)
    tri = V[F]  # (m, 3, 3)
    uv = projection.project(V)[F]  # (m, 3, 2)
    col = uv[..., 0] / grid.pixel_mm + grid.c0
    row = grid.r0 - uv[..., 1] / grid.pixel_mm
    c_lo = np.clip(np.ceil(col.min(axis=1) - 0.5), 0, grid.n_cols).astype(np.int64)
    c_hi = np.clip(np.floor(col.max(axis=1) + 0.5), -1, grid.n_cols - 1).astype(np.int64)
    r_lo = np.clip(np.ceil(row.min(axis=1) - 0.5), 0, grid.n_rows).astype(np.int64)
    r_hi = np.clip(np.floor(row.max(axis=1) + 0.5), -1, grid.n_rows - 1).astype(np.int64)
    n_c = np.maximum(c_hi - c_lo + 1, 0)
    n_r = np.maximum(r_hi - r_lo + 1, 0)
    pairs = n_c * n_r
    image = np.zeros(grid.n_rows * grid.n_cols)
    chunks = _chunks(pairs, PAIRS_PER_CHUNK)
    if not chunks:
        return image.reshape(grid.n_rows, grid.n_cols)
    # the rays of the pixels any triangle can reach: a window of the grid
    some = pairs > 0
    row0, row1 = r_lo[some].min(), r_hi[some].max() + 1
    col0, col1 = c_lo[some].min(), c_hi[some].max() + 1
    rays = _ray_frames(projection, grid, slice(row0, row1), slice(col0, col1))
    width = col1 - col0
    for idx in chunks:
        k = pairs[idx]
        t_of = np.repeat(idx, k)
        local = np.arange(k.sum()) - np.repeat(np.cumsum(k) - k, k)
        rows = r_lo[t_of] + local // n_c[t_of]
        cols = c_lo[t_of] + local % n_c[t_of]
        ray = (rows - row0) * width + (cols - col0)
        signed_t = _signed_crossings(tri[t_of], *(r[ray] for r in rays))
        image += np.bincount(rows * grid.n_cols + cols, weights=signed_t, minlength=image.size)
    return image.reshape(grid.n_rows, grid.n_cols)


def _ray_frames(
    projection: Projection, grid: DetectorGrid, rows: slice, cols: slice
) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
    """Per pixel of the window ``rows`` x ``cols`` (flattened, row-major): the ray's origin on
    the source, its unit direction ``d`` and two unit vectors ``e1``, ``e2`` across it,
    ``(e1, e2, d)`` right-handed."""
    uu, vv = np.meshgrid(grid.u_mm[cols], grid.v_mm[rows])
    origin, d = projection.back_project(np.column_stack([uu.ravel(), vv.ravel()]))
    across = np.cross(d, np.array([0.0, 0.0, 1.0]))
    flat = np.linalg.norm(across, axis=1) < 1e-9  # a vertical ray (no view has one)
    across[flat] = np.cross(d[flat], np.array([1.0, 0.0, 0.0]))
    e1 = across / np.linalg.norm(across, axis=1, keepdims=True)
    return origin, d, e1, np.cross(d, e1)


def _chunks(pairs: NDArray[np.int64], budget: int) -> list[NDArray[np.int64]]:
    """Triangle indices with candidates, in consecutive groups of about ``budget`` pairs."""
    nonzero = np.flatnonzero(pairs)
    if nonzero.size == 0:
        return []
    group = np.cumsum(pairs[nonzero]) // budget
    return np.split(nonzero, np.flatnonzero(np.diff(group)) + 1)


def _signed_crossings(
    tri: FloatArray, origin: FloatArray, d: FloatArray, e1: FloatArray, e2: FloatArray
) -> FloatArray:
    """``+t`` (leaving), ``-t`` (entering) or 0 (missing) for each (triangle, ray) pair.

    ``tri`` (k, 3, 3) world mm; each ray (``origin``, unit ``d``, across it ``e1``, ``e2``:
    (k, 3)); ``t`` in mm from the source. The test is done in the plane across the ray, with
    the 2-D edge functions of the triangle's vertices (exactly antisymmetric in floating
    point, so two triangles sharing an edge see it with opposite signs) and, where a ray
    passes exactly through an edge or a vertex (marching-cubes vertices lie on grid planes,
    pixel rows too), a simulation-of-simplicity tie-break: the ray is taken shifted by
    ``(eps, eps^2)``, so that exactly one of the triangles around the edge or vertex counts it.
    """
    rel = tri - origin[:, None, :]
    x = np.einsum("kvi,ki->kv", rel, e1)
    y = np.einsum("kvi,ki->kv", rel, e2)
    z = np.einsum("kvi,ki->kv", rel, d)
    ends = ((1, 2), (2, 0), (0, 1))
    edges = [_edge_sign(x[:, i], y[:, i], x[:, j], y[:, j]) for i, j in ends]
    w = [x[:, i] * y[:, j] - y[:, i] * x[:, j] for i, j in ends]
    area = w[0] + w[1] + w[2]  # (e1, e2, d) right-handed: area = outward normal . d
    hit = (area != 0) & (
        ((edges[0] > 0) & (edges[1] > 0) & (edges[2] > 0))
        | ((edges[0] < 0) & (edges[1] < 0) & (edges[2] < 0))
    )
    t = (w[0] * z[:, 0] + w[1] * z[:, 1] + w[2] * z[:, 2]) / np.where(hit, area, 1.0)
    return np.where(hit & (t > 0.0), np.sign(area) * t, 0.0)


def _edge_sign(bx: FloatArray, by: FloatArray, cx: FloatArray, cy: FloatArray) -> FloatArray:
    """Sign of the 2-D edge function of edge B->C at the origin shifted by ``(eps, eps^2)``.

    ``bx * cy - by * cx``; where that is exactly 0, the sign of ``by - cy``, then of
    ``cx - bx`` (the first terms of its expansion in eps). Reversing the edge negates every
    term, so neighbouring triangles always disagree.
    """
    e = np.sign(bx * cy - by * cx)
    e = np.where(e == 0, np.sign(by - cy), e)
    return np.where(e == 0, np.sign(cx - bx), e)
