"""Bone-like test meshes and independently rasterised outlines for the registration tests.

Independent of ``kneepipe.synth`` and of ``kneepipe.geometry.silhouette``: outlines are made by
filling every projected triangle on a fine pixel grid (``skimage.draw.polygon``) and tracing the
mask's outer contour (``skimage.measure.find_contours``), converted back to detector mm. Only
``kneepipe.geometry.projection`` is shared. Also used by tests/benchmarks/bench_registration.py.
"""

from __future__ import annotations

import numpy as np
import trimesh
from scipy import ndimage
from scipy.spatial.transform import Rotation
from skimage.draw import polygon as draw_polygon
from skimage.measure import find_contours

from kneepipe.geometry.projection import Projection


def _uv_sphere(n_rings: int, n_seg: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Unit UV sphere: vertices (V, 3), faces (F, 3) (outward), polar angle per vertex."""
    theta = np.linspace(0, np.pi, n_rings + 1)[1:-1]
    phi = np.linspace(0, 2 * np.pi, n_seg, endpoint=False)
    th, ph = np.meshgrid(theta, phi, indexing="ij")
    ring = np.stack([np.sin(th) * np.cos(ph), np.sin(th) * np.sin(ph), np.cos(th)], -1).reshape(
        -1, 3
    )
    V = np.vstack([[0, 0, 1], ring, [0, 0, -1]])
    th_v = np.r_[0.0, th.ravel(), np.pi]
    faces = []
    idx = lambda i, j: 1 + i * n_seg + (j % n_seg)  # noqa: E731
    for j in range(n_seg):
        faces.append([0, idx(0, j), idx(0, j + 1)])
    for i in range(n_rings - 2):
        for j in range(n_seg):
            a, b, c, d = idx(i, j), idx(i, j + 1), idx(i + 1, j), idx(i + 1, j + 1)
            faces += [[a, c, b], [b, c, d]]
    last = len(V) - 1
    for j in range(n_seg):
        faces.append([idx(n_rings - 2, j), last, idx(n_rings - 2, j + 1)])
    F = np.asarray(faces)
    # make faces outward
    tri = V[F]
    nrm = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    if np.einsum("ij,ij->i", nrm, tri.mean(1)).mean() < 0:
        F = F[:, ::-1]
    return V, F, th_v


def _cut(V: np.ndarray, normal: np.ndarray, offset: float) -> np.ndarray:
    """Project vertices beyond the plane ``n.x = offset`` onto it (a flat cap)."""
    n = normal / np.linalg.norm(normal)
    h = V @ n - offset
    out = V.copy()
    out[h > 0] -= h[h > 0, None] * n
    return out


def long_bone_mesh(kind: str = "femur", n_rings: int = 51, n_seg: int = 100) -> trimesh.Trimesh:
    """A femur- or tibia-like closed mesh (about 10k faces), mm, with a flat oblique cut cap.

    Femur: long axis +z, knee end (two asymmetric condyles) at z = -75, cut near z = +65.
    Tibia: plateau at z = +70 (knee end), cut near z = -55. Not symmetric in any plane.
    """
    S, F, th = _uv_sphere(n_rings, n_seg)
    z = 80.0 * np.cos(th)
    sin_t = np.sin(th)
    prof = sin_t**0.3
    x = np.where(sin_t > 1e-12, S[:, 0] / np.maximum(sin_t, 1e-12), 0.0)  # cos(phi)
    y = np.where(sin_t > 1e-12, S[:, 1] / np.maximum(sin_t, 1e-12), 0.0)  # sin(phi)
    if kind == "femur":
        knee = 1.0 / (1.0 + np.exp((z + 40.0) / 7.0))  # 1 near the distal end
        rx = 12.0 + 24.0 * knee
        ry = 11.0 + 14.0 * knee
        X = rx * x * prof
        Y = ry * y * prof
        # intercondylar notch: pull the posterior middle inward at the distal end; lateral bulge
        X = X + 3.0 * knee * np.exp(-((x - 0.7) ** 2) / 0.1)
        Y = Y - 6.0 * knee * np.exp(-(x**2) / 0.05) * (y < 0) * np.abs(y)
        Z = z - 4.0 * knee * np.exp(-((x + 0.6) ** 2) / 0.15)
        V = np.stack([X, Y, Z], 1)
        V[:, 1] += 0.004 * (V[:, 2] - 80) ** 2 * 0.1  # slight bow
        V = _cut(V, np.array([0.15, -0.1, 1.0]), 65.0)
    elif kind == "tibia":
        knee = 1.0 / (1.0 + np.exp((45.0 - z) / 7.0))
        rx = 13.0 + 22.0 * knee
        ry = 12.0 + 13.0 * knee
        X = rx * x * prof
        Y = ry * y * prof + 5.0 * knee * np.exp(-((x - 0.2) ** 2) / 0.05) * (y > 0)
        Z = z + 3.0 * knee * np.exp(-((x - 0.5) ** 2) / 0.1)
        V = np.stack([X, Y, Z], 1)
        V = _cut(V, -np.array([0.1, 0.2, 1.0]), 55.0)
    else:
        raise ValueError(kind)
    return trimesh.Trimesh(V, F, process=False)


def patella_mesh(subdivisions: int = 4) -> trimesh.Trimesh:
    """A patella-like closed mesh (5120 faces), 44 x 46 x 22 mm, posterior ridge, asymmetric."""
    ico = trimesh.creation.icosphere(subdivisions=subdivisions)
    P = np.asarray(ico.vertices)
    x, y, z = P.T  # x: ML, y: AP (posterior < 0), z: SI
    X = 22.0 * x * (1.0 + 0.12 * (x > 0))
    Y = 11.0 * y - 4.0 * (y < 0) * np.exp(-(x**2) / 0.08) * (-y)
    Z = 23.0 * z * (1.0 - 0.25 * (z < 0) * np.abs(z)) + 2.0 * x
    return trimesh.Trimesh(np.stack([X, Y, Z], 1), ico.faces, process=False)


def world_vertices(mesh: trimesh.Trimesh, T: np.ndarray) -> np.ndarray:
    """Vertices (V, 3) of the mesh moved by T (mm)."""
    V = np.asarray(mesh.vertices)
    return V @ T[:3, :3].T + T[:3, 3]


def raster_outline(
    mesh: trimesh.Trimesh, T_world_bone: np.ndarray, projection: Projection, px_mm: float = 0.04
) -> np.ndarray:
    """Outer outline (k, 2) of the projected mesh by triangle rasterisation, detector mm, closed.

    Every projected triangle is filled on a pixel grid of ``px_mm`` (pixel centres at
    ``u0 + col * px``, ``v0 + row * px``), the mask's holes are filled and its longest iso-0.5
    contour is returned. Accuracy about ``px_mm / 2``.
    """
    Vw = world_vertices(mesh, T_world_bone)
    uv = projection.project(Vw)
    # a closed surface's shadow is the union of its triangles facing the source (halves the work)
    tri = Vw[np.asarray(mesh.faces)]
    nrm = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    facing = np.einsum("ij,ij->i", nrm, projection.ray_directions(tri.mean(1))) <= 0
    lo = uv.min(0) - 1.0
    hi = uv.max(0) + 1.0
    shape = tuple(np.ceil((hi - lo) / px_mm).astype(int)[::-1] + 1)  # (rows=v, cols=u)
    mask = np.zeros(shape, dtype=bool)
    rc = (uv - lo) / px_mm  # (col, row)
    for f in np.asarray(mesh.faces)[facing]:
        rr, cc = draw_polygon(rc[f, 1], rc[f, 0], shape=shape)
        mask[rr, cc] = True
    mask = ndimage.binary_fill_holes(mask)
    contours = find_contours(mask.astype(float), 0.5)
    c = max(contours, key=len)
    return np.stack([lo[0] + c[:, 1] * px_mm, lo[1] + c[:, 0] * px_mm], 1)


def resample_closed(poly: np.ndarray, spacing_mm: float) -> np.ndarray:
    """Resample a closed polyline (k, 2) at uniform arc spacing."""
    P = np.vstack([poly, poly[:1]])
    s = np.r_[0, np.cumsum(np.linalg.norm(np.diff(P, axis=0), axis=1))]
    n = max(int(s[-1] / spacing_mm), 8)
    t = np.linspace(0, s[-1], n, endpoint=False)
    return np.stack([np.interp(t, s, P[:, 0]), np.interp(t, s, P[:, 1])], 1)


def add_outline_noise(
    poly: np.ndarray,
    rng: np.random.Generator,
    white_mm: float = 0.2,
    smooth_mm: float = 0.3,
    corr_mm: float = 8.0,
) -> np.ndarray:
    """Displace a closed, evenly spaced outline along its normals: white + correlated noise."""
    n = len(poly)
    seg = np.linalg.norm(np.diff(np.vstack([poly, poly[:1]]), axis=0), axis=1).mean()
    tang = np.roll(poly, -1, 0) - np.roll(poly, 1, 0)
    tang /= np.linalg.norm(tang, axis=1, keepdims=True)
    nrm = np.stack([-tang[:, 1], tang[:, 0]], 1)
    corr = ndimage.gaussian_filter1d(rng.standard_normal(n), corr_mm / seg, mode="wrap")
    corr *= smooth_mm / max(corr.std(), 1e-12)
    d = white_mm * rng.standard_normal(n) + corr
    return poly + d[:, None] * nrm


def open_outline(poly: np.ndarray, keep: np.ndarray) -> list[np.ndarray]:
    """Split a closed outline into open polylines where ``keep`` (k,) is False."""
    k = np.asarray(keep, bool)
    if k.all():
        return [poly]
    shift = int(np.flatnonzero(~k)[0])
    P, K = np.roll(poly, -shift, 0), np.roll(k, -shift)
    lines, cur = [], []
    for p, kk in zip(P, K, strict=True):
        if kk:
            cur.append(p)
        elif cur:
            lines.append(np.array(cur))
            cur = []
    if cur:
        lines.append(np.array(cur))
    return [ln for ln in lines if len(ln) >= 2]


def random_rotation(rng: np.random.Generator, max_deg: float) -> np.ndarray:
    """A rotation (3, 3) by exactly ``max_deg`` about a random axis."""
    ax = rng.standard_normal(3)
    ax /= np.linalg.norm(ax)
    return Rotation.from_rotvec(np.deg2rad(max_deg) * ax).as_matrix()


def perturb(
    T: np.ndarray, rng: np.random.Generator, trans_mm: float, rot_deg: float, centre: np.ndarray
) -> np.ndarray:
    """Move a pose by ``trans_mm`` (random direction) and ``rot_deg`` about the bone centre."""
    R = random_rotation(rng, rot_deg)
    d = rng.standard_normal(3)
    d *= trans_mm / np.linalg.norm(d)
    c = T[:3, :3] @ centre + T[:3, 3]
    D = np.eye(4)
    D[:3, :3] = R
    D[:3, 3] = c + d - R @ c
    return D @ T


def true_pose(kind: str, seed: int = 0) -> np.ndarray:
    """A plausible EOS world pose for a test bone (standing knee near the isocentre)."""
    rng = np.random.default_rng(seed)
    rv = np.deg2rad(rng.uniform(-25, 25, 3))
    if kind == "patella":
        rv[2] += np.deg2rad(90.0)
    T = np.eye(4)
    T[:3, :3] = Rotation.from_rotvec(rv).as_matrix()
    base = {
        "femur": [5.0, -60.0, 480.0],
        "tibia": [0.0, -55.0, 380.0],
        "patella": [45.0, -60.0, 440.0],
    }
    T[:3, 3] = np.asarray(base[kind]) + rng.uniform(-10, 10, 3)
    return T


def mtre_mm(vertices: np.ndarray, T_a: np.ndarray, T_b: np.ndarray) -> float:
    """Mean vertex displacement (mm) between two poses of the same mesh."""
    return float(
        np.linalg.norm(
            world_vertices_arr(vertices, T_a) - world_vertices_arr(vertices, T_b), axis=1
        ).mean()
    )


def world_vertices_arr(V: np.ndarray, T: np.ndarray) -> np.ndarray:
    return np.asarray(V) @ T[:3, :3].T + T[:3, 3]


def rotation_error_deg(T_a: np.ndarray, T_b: np.ndarray) -> float:
    """Angle (deg) of the relative rotation between two poses."""
    R = T_a[:3, :3].T @ T_b[:3, :3]
    return float(np.rad2deg(Rotation.from_matrix(R).magnitude()))
