"""Benchmark of the trochlea stage's cylinder fit against an independent implementation.

Run: ``.venv/bin/python benchmarks/bench_trochlea.py`` (``make bench``). The peer is
scikit-spatial's ``Cylinder.best_fit`` (Eberly's algorithm, geometrictools.com
"Least Squares Fitting of Data by Linear or Quadratic Structures", via the xingjiepan/
cylinder_fitting lineage). scikit-spatial is a BENCHMARK-ONLY dependency, not a kneepipe one:
``.venv/bin/pip install scikit-spatial``; without it the peer columns are skipped.

Both fits get exactly the same points. Residuals are computed the same way for both, the
geometric ``|(p - x0) x a| - r`` over all points (mm). Cases:

1. synthetic cylinder patches (radius 22 mm, 15 mm long, 500 points, 0.05 mm noise) of 30-120 deg
   of arc, with and without 10 % gross outliers (uniform +-8 mm), against the known axis;
2. the real knee (../shared/real-geometry/opensim-jam-lenhart2015, when present): the femoral
   surfaces kneepipe selects over the measured dynamic-MRI patellar and tibial poses.

kneepipe's default ``robust=True`` (Huber) is used for the facet fits; the plain least-squares
variant is printed as well. Times are the median of several runs (ms) on this machine.
"""

from __future__ import annotations

import sys
import time
import warnings
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

REPO = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(REPO))

from kneepipe.geometry.fits import cylinder_from_points  # noqa: E402

try:
    from skspatial.objects import Cylinder
except ImportError:  # pragma: no cover - optional peer
    Cylinder = None

AXIS_R = Rotation.from_rotvec([0.3, -0.5, 0.2]).as_matrix()
X0 = np.array([10.0, -5.0, 3.0])


def patch(arc_deg: float, *, outliers: bool, seed: int = 0, n: int = 500):
    rng = np.random.default_rng(seed)
    half = np.radians(arc_deg) / 2
    th = rng.uniform(-half, half, n)
    z = rng.uniform(-7.5, 7.5, n)
    local = np.column_stack([22.0 * np.cos(th), 22.0 * np.sin(th), z])
    normals = np.column_stack([np.cos(th), np.sin(th), np.zeros(n)]) @ AXIS_R.T
    pts = local @ AXIS_R.T + X0 + 0.05 * rng.standard_normal((n, 3))
    if outliers:
        bad = rng.choice(n, n // 10, replace=False)
        pts[bad] += rng.uniform(-8.0, 8.0, (len(bad), 3))
    return pts, normals


def residual_rms(points, x0, a, r) -> float:
    a = np.asarray(a, float) / np.linalg.norm(a)
    d = np.linalg.norm(np.cross(points - x0, a), axis=1) - r
    return float(np.sqrt(np.mean(d**2)))


def timed(fn, repeat: int = 5):
    times, out = [], None
    for _ in range(repeat):
        t0 = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t0)
    return out, 1e3 * float(np.median(times))


def ours(points, normals, robust):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        f = cylinder_from_points(points, normals, robust=robust)
    return f.point, f.direction, f.radius


def peer(points):
    c = Cylinder.best_fit(points)
    return np.asarray(c.point), np.asarray(c.vector), float(c.radius)


def row(label, points, normals, truth_axis=None, repeat=3):
    print(f"{label} (n={len(points)})")
    fits = {
        "kneepipe (Huber)": lambda: ours(points, normals, True),
        "kneepipe (LS)": lambda: ours(points, normals, False),
    }
    if Cylinder is not None:
        fits["skspatial best_fit"] = lambda: peer(points)
    for name, fn in fits.items():
        try:
            (x0, a, r), ms = timed(fn, repeat)
        except Exception as exc:  # peer failures are reported, not fatal
            print(f"    {name:<20} failed: {type(exc).__name__}: {exc}")
            continue
        rms = residual_rms(points, x0, a, r)
        extra = ""
        if truth_axis is not None:
            au = np.asarray(a) / np.linalg.norm(a)
            ang = np.degrees(
                np.arctan2(np.linalg.norm(np.cross(au, truth_axis)), abs(au @ truth_axis))
            )
            extra = f"  axis err {ang:7.3f} deg  radius err {r - 22.0:+8.3f} mm"
        print(f"    {name:<20} rms {rms:6.3f} mm  r {r:7.2f} mm{extra}  {ms:8.1f} ms")


def synthetic() -> None:
    print(
        "== synthetic patches (radius 22 mm, 15 mm long, noise 0.05 mm), errors against the truth"
    )
    for outliers in (False, True):
        for arc in (30, 60, 90, 120):
            pts, nrm = patch(arc, outliers=outliers)
            row(f"arc {arc:3d} deg{' +10% outliers' if outliers else ''}", pts, nrm, AXIS_R[:, 2])


def real_knee() -> None:
    folder = REPO.parent / "shared" / "real-geometry" / "opensim-jam-lenhart2015"
    if not (folder / "femur_bone.stl").is_file():
        print("== real knee: ../shared/real-geometry not available, skipped")
        return
    sys.path.insert(0, str(REPO / "tests" / "trochlea"))
    import test_trochlea_real_knee as real  # the test module's loaders (no pytest needed)
    import trimesh

    from kneepipe.geometry.mesh import Surface
    from kneepipe.trochlea import select_surfaces

    m = trimesh.load(folder / "femur_bone.stl")
    F = Surface(np.asarray(m.vertices) * 1000.0, np.asarray(m.faces))
    P = Surface(*real._mesh_mm(folder, "patella_bone.stl"))
    T = Surface(*real._mesh_mm(folder, "tibia_bone.stl"))
    T_fp, T_ft = real._passive_poses(folder)
    flex = {p: np.degrees(np.arctan2(-Tt[1, 0], Tt[0, 0])) for p, Tt in T_ft.items()}
    ext, fl = min(flex, key=flex.get), max(flex, key=flex.get)
    t0 = time.perf_counter()
    sel = select_surfaces(
        F,
        P,
        T,
        T_fp,
        T_ft,
        extension_pose=ext,
        flexion_pose=fl,
        ml_dir=[0, 0, 1.0],
        gap_margin_mm=2.5,
    )
    dt = time.perf_counter() - t0
    print(
        f"== real knee (Lenhart 2015): selection of 10 surfaces over {len(T_fp)} poses: {dt:.2f} s"
    )
    for name, s in sel.items():
        ids = s.vertex_ids
        row(name, F.vertices[ids], F.vertex_normals[ids], repeat=3)


def main() -> None:
    print(f"peer: scikit-spatial {'available' if Cylinder is not None else 'NOT installed'}")
    synthetic()
    real_knee()


if __name__ == "__main__":
    main()
