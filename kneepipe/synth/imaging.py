"""Synthetic EOS imaging: lunge placement in the cabin, bone outlines, segmentation error, masks.

World frame and detector coordinates are those of :mod:`kneepipe.geometry.projection` (z up,
frontal beam along +x, lateral beam along +y, detector mm referred to the isocentre plane). Only
the projection FORMULA is shared with registration: outlines here come from a polygon union of
projected front-facing triangles (shapely), not from silhouette edges or rays.

Lunge placement
    The subject faces -x (the frontal view is antero-posterior); a right knee's lateral side is
    world +y. The femur's epicondylar midpoint is put near the isocentre (x, y ~ N(0, 15) mm,
    z ~ U(-60, 60) mm); the thigh leans back from vertical by (TF flexion - shank lean), with the
    shank leaning forward by 5 + 0.25 x flexion + N(0, 3) deg, a yaw of N(0, 5) deg about the
    vertical and a hip ab/adduction of N(0, 3) deg.

Outline (what a radiologist traces)
    The exterior ring of the union of the projected front-facing triangles of the bone. The
    patella's is closed. For the femur and tibia (cut meshes) every part of the ring that lies in
    the projection of triangles within ``CUT_MARGIN_MM`` (5 mm) of the cut plane is removed,
    leaving one open polyline that stops short of the cut (on the radiograph the bone goes on).
    The ring is resampled at ``NoiseModel.spacing_mm``.

Segmentation error (:class:`NoiseModel`), in this order
    1. a smooth correlated offset along the outline normal: white noise low-pass filtered with a
       Gaussian of SD ``correlation_mm`` along the arc (wrapped on closed outlines), scaled to SD
       ``correlated_sd_mm``;
    2. white normal offset, SD ``white_sd_mm``;
    3. pixel quantisation: coordinates rounded to the ``pixel_mm`` grid (error SD pixel/sqrt(12));
    4. missing stretches (open outlines only; the patella is always traced in full): where the
       outline runs inside another bone's projection, each such run loses, with probability
       ``p_missing_overlap``, one stretch of U(``missing_mm``) length;
    5. clean-up to a tracing a radiologist could have drawn (:func:`simple_polyline`):
       coordinates rounded to the file precision (0.001 mm), consecutive duplicates and
       back-and-forth spikes removed, and every small loop the normal offsets create where
       the outline turns sharply (two non-adjacent segments crossing or touching) cut out
       between the two segments, until the polyline is simple (shapely ``is_simple``, closing
       segment included when closed: what ``kneepipe import`` requires); pieces shorter than
       :data:`MIN_POLYLINE_POINTS` points (e.g. between a missing stretch and the cut end) are
       dropped and counted as missing. The removed loop points are a few per mille of the
       outline and the points kept are the noisy points themselves, so the realised error
       statistics are those of the model (``noise.json`` records ``loop_points_removed``).
    Expected total RMS distance to the true outline = sqrt(white^2 + correlated^2 + pixel^2/12),
    :attr:`NoiseModel.expected_rms_mm` (0.34 mm with the defaults).
"""

from __future__ import annotations

import io
from dataclasses import asdict, dataclass

import numpy as np
import shapely
from numpy.typing import ArrayLike, NDArray
from scipy.ndimage import gaussian_filter1d

from kneepipe.geometry.projection import Projection
from kneepipe.geometry.transforms import make_transform, rot_x, rot_z

FloatArray = NDArray[np.float64]

DETECTOR_WIDTH_MM = 450.0
#: Fewest points of a written polyline (kneepipe.io.outlines.MIN_POINTS).
MIN_POLYLINE_POINTS = 10
#: Coordinates are written with this many decimals (mm) and cleaned at that precision.
OUTLINE_DECIMALS = 3
SCAN_HEIGHT_MM = 540.0

# canonical bone axes (x anterior, y superior, z lateral) -> world for a subject facing -x
R_WORLD_CANONICAL = np.array([[-1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, 1.0, 0.0]])


@dataclass(frozen=True)
class NoiseModel:
    """Segmentation error of the synthetic outlines (all mm).

    Parameters
    ----------
    white_sd_mm : float
        SD of independent normal offsets per outline point.
    correlated_sd_mm : float
        SD of the smooth offset along the outline.
    correlation_mm : float
        Gaussian correlation scale of the smooth offset along the arc.
    pixel_mm : float
        Quantisation grid (0 disables quantisation).
    spacing_mm : float
        Arc spacing of the traced outline points.
    p_missing_overlap : float
        Probability that an outline run inside another bone's projection loses a stretch.
    missing_mm : (float, float)
        Range of the missing stretch length.
    landmark_sd_mm : float
        SD per coordinate of the error added to the INPUT landmarks (truth keeps the exact ones);
        0 writes exact landmarks.
    """

    white_sd_mm: float = 0.15
    correlated_sd_mm: float = 0.3
    correlation_mm: float = 6.0
    pixel_mm: float = 0.179
    spacing_mm: float = 0.5
    p_missing_overlap: float = 0.3
    missing_mm: tuple[float, float] = (4.0, 15.0)
    landmark_sd_mm: float = 0.0

    def __post_init__(self) -> None:
        for name in ("white_sd_mm", "correlated_sd_mm", "pixel_mm", "landmark_sd_mm"):
            if getattr(self, name) < 0:
                raise ValueError(f"NoiseModel.{name} must be >= 0")
        if self.spacing_mm <= 0 or self.correlation_mm <= 0:
            raise ValueError("NoiseModel.spacing_mm and correlation_mm must be > 0")
        if not 0.0 <= self.p_missing_overlap <= 1.0:
            raise ValueError("NoiseModel.p_missing_overlap must be in [0, 1]")

    @property
    def expected_rms_mm(self) -> float:
        """Expected RMS distance of noisy points to the true outline (mm)."""
        return float(
            np.sqrt(self.white_sd_mm**2 + self.correlated_sd_mm**2 + self.pixel_mm**2 / 12)
        )

    def offset_covariance(self, arc_mm: ArrayLike, perimeter_mm: float | None = None) -> FloatArray:
        """Covariance (n, n) (mm^2) of the normal offsets of points at the given arc positions.

        What :func:`noisy_outline` draws, quantisation included as its variance: white noise
        filtered by a Gaussian of SD ``correlation_mm`` along the arc has correlation
        ``exp(-d^2 / (4 correlation_mm^2))``, so ``Sigma = correlated_sd^2 exp(-d^2 / (4 l^2)) +
        (white_sd^2 + pixel^2 / 12) I``. Missing stretches and the loop clean-up are not modelled.

        Parameters
        ----------
        arc_mm : (n,) float
            Arc position of each point along one outline (mm).
        perimeter_mm : float, optional
            Perimeter of a closed outline (distances wrap around); None for an open one.
        """
        a = np.asarray(arc_mm, dtype=float)
        d = np.abs(a[:, None] - a[None, :])
        if perimeter_mm is not None:
            d = np.minimum(d, perimeter_mm - d)
        rho = np.exp(-(d**2) / (4.0 * self.correlation_mm**2))
        white = self.white_sd_mm**2 + self.pixel_mm**2 / 12.0
        return self.correlated_sd_mm**2 * rho + white * np.eye(len(a))

    def to_dict(self) -> dict:
        d = asdict(self)
        d["missing_mm"] = list(self.missing_mm)
        d["expected_rms_mm"] = self.expected_rms_mm
        return d


# --------------------------------------------------------------------------------------------
# Placement
# --------------------------------------------------------------------------------------------
def lunge_femur_poses(
    rng: np.random.Generator, tf_flexion_deg: FloatArray, femur_origin_canonical: FloatArray
) -> FloatArray:
    """World poses (n, 4, 4) of the femur CANONICAL frame for a lunge at the given TF flexion.

    Parameters
    ----------
    rng : numpy.random.Generator
        The subject's random stream (lean, yaw, abduction and position jitter).
    tf_flexion_deg : (n,) float
        Actual TF flexion of each pose (deg).
    femur_origin_canonical : (3,) float
        Epicondylar midpoint in the femur canonical frame (mm); it is placed near the isocentre.

    Returns
    -------
    (n, 4, 4) float
        Femur canonical frame -> EOS world (mm), one per pose.
    """
    th = np.asarray(tf_flexion_deg, dtype=float)
    n = len(th)
    shank = 5.0 + 0.25 * th + rng.normal(0.0, 3.0, n)
    thigh = th - shank  # thigh lean back from vertical (deg)
    yaw = rng.normal(0.0, 5.0)
    abd = rng.normal(0.0, 3.0, n)
    pos = np.stack(
        [rng.normal(0.0, 15.0, n), rng.normal(0.0, 15.0, n), rng.uniform(-60.0, 60.0, n)], -1
    )
    out = np.empty((n, 4, 4))
    for i in range(n):
        R = rot_z(np.radians(yaw + rng.normal(0.0, 1.0))) @ R_WORLD_CANONICAL
        R = R @ rot_x(np.radians(abd[i])) @ rot_z(np.radians(thigh[i]))
        t = pos[i] - R @ femur_origin_canonical
        out[i] = make_transform(R, t)
    return out


# --------------------------------------------------------------------------------------------
# Silhouettes and outlines
# --------------------------------------------------------------------------------------------
def projected_union(
    verts_world_mm: FloatArray, faces: NDArray[np.int64], projection: Projection
) -> shapely.Polygon | shapely.MultiPolygon:
    """Union of the projections of the front-facing triangles (detector mm, isocentre plane).

    Parameters
    ----------
    verts_world_mm : (n, 3) float
        Mesh vertices, EOS world, mm.
    faces : (m, 3) int64
        Outward-oriented triangles.
    projection : Projection
        The view's projection model.

    Returns
    -------
    shapely.Polygon or shapely.MultiPolygon
        The silhouette, detector mm at the isocentre plane ``(u, v)``.
    """
    uv = projection.project(verts_world_mm)
    tri = verts_world_mm[faces]
    nrm = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    ray = projection.ray_directions(tri.mean(axis=1))
    front = np.einsum("ij,ij->i", nrm, ray) < 0.0
    t2 = uv[faces[front]]
    area = 0.5 * np.abs(
        (t2[:, 1, 0] - t2[:, 0, 0]) * (t2[:, 2, 1] - t2[:, 0, 1])
        - (t2[:, 2, 0] - t2[:, 0, 0]) * (t2[:, 1, 1] - t2[:, 0, 1])
    )
    t2 = t2[area > 1e-7]
    rings = np.concatenate([t2, t2[:, :1]], axis=1)
    polys = shapely.polygons(rings)
    try:
        return shapely.union_all(polys)
    except shapely.errors.GEOSException:  # pragma: no cover - robustness fallback
        return shapely.union_all(polys, grid_size=1e-4)


def _largest(geom: shapely.Geometry) -> shapely.Polygon:
    if isinstance(geom, shapely.Polygon):
        return geom
    return max(geom.geoms, key=lambda g: g.area)


def _resample_ring(ring: FloatArray, spacing: float) -> FloatArray:
    """Resample a closed ring (k+1, 2; first == last) at equal arc spacing -> (m, 2) open."""
    seg = np.linalg.norm(np.diff(ring, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    m = max(round(s[-1] / spacing), 8)
    si = np.arange(m) * (s[-1] / m)
    return np.stack([np.interp(si, s, ring[:, 0]), np.interp(si, s, ring[:, 1])], axis=-1)


def true_outline(
    verts_world_mm: FloatArray,
    faces: NDArray[np.int64],
    projection: Projection,
    spacing_mm: float,
    cut_vertex_mask: NDArray[np.bool_] | None,
) -> tuple[list[FloatArray], bool, shapely.Polygon]:
    """Noise-free traced outline of one bone in one view.

    Parameters
    ----------
    verts_world_mm : (n, 3) float
        Mesh vertices in the world (mm).
    faces : (m, 3) int
    projection : Projection
    spacing_mm : float
        Arc spacing of the output points.
    cut_vertex_mask : (n,) bool or None
        Vertices within the cut margin (femur, tibia); None for a closed outline (patella).

    Returns
    -------
    polylines : list of (k, 2) float
        Detector mm (isocentre plane). One closed ring (without repeated end point) for the
        patella; the open remainder(s) for a cut bone, ordered along the ring.
    closed : bool
    silhouette : shapely.Polygon
        The bone's projected silhouette (largest part), for overlap tests and masks.
    """
    sil = _largest(projected_union(verts_world_mm, faces, projection))
    ring = np.asarray(sil.exterior.coords)
    pts = _resample_ring(ring, spacing_mm)
    if cut_vertex_mask is None:
        return [pts], True, sil
    cut_faces = faces[np.any(cut_vertex_mask[faces], axis=1)]
    cut_zone = projected_union(verts_world_mm, cut_faces, projection).buffer(0.25)
    keep = ~shapely.contains_xy(cut_zone, pts[:, 0], pts[:, 1])
    return _runs(pts, keep, closed=True), False, sil


def _runs(
    pts: FloatArray, keep: NDArray[np.bool_], closed: bool, min_points: int = MIN_POLYLINE_POINTS
) -> list[FloatArray]:
    """Split points into the contiguous runs where ``keep`` is True (wrapping if closed)."""
    n = len(pts)
    if keep.all():
        return [pts]
    if not keep.any():
        return []
    start = int(np.flatnonzero(~keep)[0]) if closed else 0
    order = np.roll(np.arange(n), -start) if closed else np.arange(n)
    k = keep[order]
    runs, cur = [], []
    for idx, flag in zip(order, k, strict=True):
        if flag:
            cur.append(idx)
        elif cur:
            runs.append(cur)
            cur = []
    if cur:
        runs.append(cur)
    return [pts[r] for r in runs if len(r) >= min_points]


def _normals(pts: FloatArray, closed: bool) -> FloatArray:
    if closed:
        tang = np.roll(pts, -1, axis=0) - np.roll(pts, 1, axis=0)
    else:
        tang = np.gradient(pts, axis=0)
    tang /= np.maximum(np.linalg.norm(tang, axis=1, keepdims=True), 1e-12)
    return np.stack([tang[:, 1], -tang[:, 0]], axis=-1)


def noisy_outline(
    rng: np.random.Generator,
    polylines: list[FloatArray],
    closed: bool,
    others: list[shapely.Polygon],
    noise: NoiseModel,
) -> tuple[list[FloatArray], dict]:
    """Apply the segmentation error model to one bone's true outline.

    Parameters
    ----------
    rng : numpy.random.Generator
        The subject's random stream.
    polylines : list of (k, 2) float
        True outline (detector mm).
    closed : bool
    others : list of shapely.Polygon
        Silhouettes of the other bones in the same view (overlap regions).
    noise : NoiseModel
        The segmentation error model.

    Returns
    -------
    polylines : list of (k, 2) float
        Noisy outline, possibly split by missing stretches.
    stats : dict
        ``n_points``, ``rms_mm`` (distance to the true outline), ``missing_mm``.
    """
    out: list[FloatArray] = []
    missing = 0.0
    n_removed = 0
    true_lines = [shapely.LinearRing(p) if closed else shapely.LineString(p) for p in polylines]
    dists: list[FloatArray] = []
    sigma = noise.correlation_mm / noise.spacing_mm
    for pts in polylines:
        k = len(pts)
        nrm = _normals(pts, closed)
        offset = np.zeros(k)
        if noise.correlated_sd_mm > 0:
            w = rng.standard_normal(k)
            sm = gaussian_filter1d(w, sigma, mode="wrap" if closed else "reflect")
            # a unit-variance white sequence filtered by a normalised Gaussian of SD sigma
            # samples has variance 1 / (2 sqrt(pi) sigma): rescale to unit variance
            sm *= np.sqrt(2.0 * np.sqrt(np.pi) * sigma)
            offset += noise.correlated_sd_mm * sm
        if noise.white_sd_mm > 0:
            offset += noise.white_sd_mm * rng.standard_normal(k)
        q = pts + offset[:, None] * nrm
        if noise.pixel_mm > 0:
            q = np.round(q / noise.pixel_mm) * noise.pixel_mm
        q = np.round(q, OUTLINE_DECIMALS)
        keep = np.ones(k, dtype=bool)
        if others and noise.p_missing_overlap > 0 and not closed:
            inside = np.zeros(k, dtype=bool)
            for o in others:
                inside |= shapely.contains_xy(o, pts[:, 0], pts[:, 1])
            for run in _index_runs(inside):
                if rng.random() < noise.p_missing_overlap:
                    length = round(rng.uniform(*noise.missing_mm) / noise.spacing_mm)
                    length = min(length, len(run))
                    s0 = int(rng.integers(0, len(run) - length + 1))
                    keep[run[s0 : s0 + length]] = False
        missing += float((~keep).sum()) * noise.spacing_mm
        pieces = [q] if closed else _runs(q, keep, closed=False, min_points=1)
        if not closed:  # points of too-short runs count as missing
            missing += float(keep.sum() - sum(len(r) for r in pieces)) * noise.spacing_mm
        for piece in pieces:
            clean = simple_polyline(piece, closed)
            n_removed += len(piece) - len(clean)
            if len(clean) >= MIN_POLYLINE_POINTS:
                out.append(clean)
            else:
                missing += float(len(piece)) * noise.spacing_mm
    if out:
        allp = np.concatenate(out)
        union = shapely.union_all(true_lines)
        dists.append(shapely.distance(shapely.points(allp), union))
    d = np.concatenate(dists) if dists else np.zeros(0)
    stats = {
        "n_points": len(d),
        "rms_mm": float(np.sqrt(np.mean(d**2))) if len(d) else 0.0,
        "sum_sq_mm2": float(np.sum(d**2)),
        "missing_mm": missing,
        "loop_points_removed": int(n_removed),
    }
    return out, stats


def _drop_duplicates_and_spikes(p: FloatArray, closed: bool) -> FloatArray:
    """Remove consecutive duplicate points and spike tips (a segment doubling back on itself)."""
    while len(p) >= 3:
        nxt = np.roll(p, -1, axis=0)
        dup = np.all(p == nxt, axis=1)
        if not closed:
            dup[-1] = False
        if dup.any():
            p = p[~dup]
            continue
        a = p - np.roll(p, 1, axis=0)  # incoming segment
        b = np.roll(p, -1, axis=0) - p  # outgoing segment
        cross = a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0]
        spike = (np.abs(cross) <= 1e-12 * (np.abs(a).sum(1) * np.abs(b).sum(1))) & (
            np.einsum("ij,ij->i", a, b) < 0
        )
        if not closed:
            spike[[0, -1]] = False
        if not spike.any():
            break
        p = p[~spike]
    return p


def _crossings(p: FloatArray, closed: bool) -> list[tuple[int, int]]:
    """Pairs ``(i, j)``, ``i < j``, of non-adjacent segments that cross or touch.

    Segment ``i`` joins ``p[i]`` and ``p[i + 1]`` (``p[0]`` for the closing segment of a closed
    polyline, index ``len(p) - 1``).
    """
    ends = np.roll(p, -1, axis=0) if closed else p[1:]
    starts = p if closed else p[:-1]
    m = len(starts)
    segs = shapely.linestrings(np.stack([starts, ends], axis=1))
    tree = shapely.STRtree(segs)
    a, b = tree.query(segs, predicate="intersects")
    keep = a < b
    a, b = a[keep], b[keep]
    adjacent = b == a + 1
    if closed:
        adjacent |= (a == 0) & (b == m - 1)
    a, b = a[~adjacent], b[~adjacent]
    return list(zip(a.tolist(), b.tolist(), strict=True))


def simple_polyline(points: FloatArray, closed: bool, max_iterations: int = 10_000) -> FloatArray:
    """Remove the small self-intersection loops of a noisy traced polyline.

    Parameters
    ----------
    points : (k, 2) float
        Polyline (detector mm); a closed one does not repeat its first point.
    closed : bool
        Whether the closing segment ``points[-1] -> points[0]`` belongs to the polyline.
    max_iterations : int
        Safety cap on the number of loops cut.

    Returns
    -------
    (m, 2) float
        The kept points, in order (a subset of ``points``): consecutive duplicates and spike
        tips are dropped, and for every pair of non-adjacent segments ``i < j`` that cross or
        touch, the points ``i + 1 .. j`` between them (the loop) are removed (for a closed
        polyline the shorter of the two parts is removed), smallest loop first, until the
        polyline is simple (shapely ``is_simple``) or has fewer than 4 points.
    """
    p = np.asarray(points, dtype=float)
    p = _drop_duplicates_and_spikes(p, closed)
    for _ in range(max_iterations):
        if len(p) < 4:
            break
        geom = shapely.LinearRing(p) if closed else shapely.LineString(p)
        if geom.is_simple:
            break
        pairs = _crossings(p, closed)
        if not pairs:  # pragma: no cover - is_simple and the segment test disagree
            break
        n = len(p)
        inner = np.array([j - i for i, j in pairs])
        size = np.minimum(inner, n - inner) if closed else inner
        i, j = pairs[int(np.argmin(size))]
        if closed and n - (j - i) < j - i:
            p = p[i + 1 : j + 1]  # the wrapped part j+1 .. i is the loop
        else:
            p = np.concatenate([p[: i + 1], p[j + 1 :]])
        p = _drop_duplicates_and_spikes(p, closed)
    return p


def _index_runs(mask: NDArray[np.bool_]) -> list[NDArray[np.int64]]:
    idx = np.flatnonzero(mask)
    if len(idx) == 0:
        return []
    splits = np.flatnonzero(np.diff(idx) > 1) + 1
    return np.split(idx, splits)


# --------------------------------------------------------------------------------------------
# Masks
# --------------------------------------------------------------------------------------------
def mask_png(silhouette: shapely.Polygon, pixel_mm: float) -> bytes:
    """Binary PNG mask of a silhouette over the full detector.

    The image covers u in [-225, 225] mm and v in [-270, 270] mm at the isocentre plane with
    square pixels of ``pixel_mm``; pixel (row, col) has its CENTRE at
    ``u = (col - c0) * pixel_mm``, ``v = (r0 - row) * pixel_mm`` with ``c0 = (n_cols - 1) / 2``,
    ``r0 = (n_rows - 1) / 2`` (kneepipe.geometry.projection: ``col = u / pixel_mm + c0``,
    ``row = r0 - v / pixel_mm``). Bone = 255, background = 0, 8-bit greyscale.

    Parameters
    ----------
    silhouette : shapely.Polygon
        The silhouette, detector mm at the isocentre plane (exterior filled, holes cleared).
    pixel_mm : float
        Pixel pitch at the isocentre plane (mm).

    Returns
    -------
    bytes
        The PNG file's content.
    """
    from PIL import Image, ImageDraw

    n_cols = round(DETECTOR_WIDTH_MM / pixel_mm)
    n_rows = round(SCAN_HEIGHT_MM / pixel_mm)
    c0, r0 = (n_cols - 1) / 2.0, (n_rows - 1) / 2.0
    img = Image.new("L", (n_cols, n_rows), 0)
    draw = ImageDraw.Draw(img)
    uv = np.asarray(silhouette.exterior.coords)
    cols = uv[:, 0] / pixel_mm + c0
    rows = r0 - uv[:, 1] / pixel_mm
    draw.polygon([(float(c), float(r)) for c, r in zip(cols, rows, strict=True)], fill=255)
    for hole in silhouette.interiors:
        h = np.asarray(hole.coords)
        draw.polygon([(float(u / pixel_mm + c0), float(r0 - v / pixel_mm)) for u, v in h], fill=0)
    buf = io.BytesIO()
    img.save(buf, format="PNG", optimize=False)
    return buf.getvalue()
