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
   surfaces kneepipe selects over the measured dynamic-MRI patellar and tibial poses;
3. the sample cohort (data-samples/, 3 subjects): per subject and axis, the direction error (deg)
   and the worst facet-centre error (mm) of the stage's selection and fit against the truth,
   once with the TRUE poses (truth/poses.json: selection and fit error only) and once with the
   pipeline's REGISTERED poses (``kneepipe run configs/sample-study.yaml``, run under ``nice``
   first, cached, so only what is stale is rebuilt: registration error included). The truth is
   recomputed on the fly from the subject's files (:func:`sample_truth`, the definition of
   kneepipe.synth.trochlea_truth), so a changed truth definition is measured before
   data-samples is regenerated.

``--cohort-only`` / ``--no-cohort`` select the sections; ``--timing [S01]`` only times the
stage's selection and fit of one sample subject (true and registered poses, seconds).
``--study-fits STUDY`` only compares the ``trochlea/<subject>/fits.json`` a finished run of a
synthetic study wrote (``kneepipe synth`` + ``kneepipe run``; nothing is rerun) with each
subject's stored ``truth/trochlea.json``, per axis: medians and 90th percentiles of the
direction error, the worst facet-centre error and the line error (:func:`line_error`), the share
of subjects within both targets, and how the centre-sensitivity warning relates to the misses.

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
from kneepipe.io.artefacts import read_registered_pose, read_registered_pose_file  # noqa: E402
from kneepipe.io.trochlea_fits import read_trochlea_fits  # noqa: E402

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


def truth_args(subject_dir: Path, poses: dict | None = None) -> tuple[tuple, np.ndarray]:
    """The positional arguments of :func:`kneepipe.synth.trochlea_truth.trochlea_truth` for a
    written synthetic subject, and its femur's ``T_mri_canonical`` (4, 4).

    Rebuilds the generator's inputs from the subject's files: shape parameters and canonical
    frames (truth/generation.json), the MRI meshes mapped back to the canonical frames, the
    true poses (truth/poses.json, or ``poses``: ``{pose: {bone: (4, 4) world <- mesh}}``) and
    the exact landmarks (truth/landmarks.json); the constructed medial/lateral splits are those
    of ``kneepipe.synth.cohort._trochlea_truth``.
    """
    import json

    import trimesh

    from kneepipe.geometry.transforms import invert_transform
    from kneepipe.synth import anatomy

    gen = json.loads((subject_dir / "truth" / "generation.json").read_text())
    sh = anatomy.BoneShape(**gen["shape"])
    T_mri = {b: np.asarray(v, float) for b, v in gen["T_mri_canonical"].items()}
    mesh = {}
    for b in ("femur", "patella", "tibia"):
        m = trimesh.load(subject_dir / "mri" / f"{b}.stl")
        v = trimesh.transform_points(m.vertices, invert_transform(T_mri[b]))
        mesh[b] = trimesh.Trimesh(v, m.faces, process=False)
    if poses is None:
        poses = json.loads((subject_dir / "truth" / "poses.json").read_text())
    Tc = {p: {b: np.asarray(d[b], float) @ T_mri[b] for b in d} for p, d in poses.items()}
    T_fp = {p: invert_transform(d["femur"]) @ d["patella"] for p, d in Tc.items()}
    T_ft = {p: invert_transform(Tc[p]["femur"]) @ Tc[p]["tibia"] for p in ("EOS_0", "EOS_90")}
    lm_mri = json.loads((subject_dir / "truth" / "landmarks.json").read_text())
    inv = invert_transform(T_mri["femur"])
    lm = {
        k: inv[:3, :3] @ np.asarray(v, float) + inv[:3, 3]
        for k, v in lm_mri["landmarks"]["femur"].items()
    }
    sc, tilt = sh.scale, np.radians(sh.troch_tilt_deg)
    tub = np.asarray(gen["tuberosity_unit"], float)
    args = (
        mesh["femur"],
        mesh["patella"],
        mesh["tibia"],
        lambda P: anatomy.femur_sdf(P / sc, sh) * sc,
        lambda P: anatomy.patella_sdf(P / sc, sh) * sc,
        lambda P: anatomy.tibia_sdf(P / sc, sh, tub) * sc,
        T_fp,
        T_ft,
        lm["lateral_epicondyle"] - lm["medial_epicondyle"],
        lambda P: (P[:, 2] * np.cos(tilt) + P[:, 1] * np.sin(tilt) * 0.3) / sc < sh.groove_z,
        lambda P: P[:, 2] / sc < 0.5 * sh.groove_z,
    )
    return args, T_mri["femur"]


def sample_truth(subject_dir: Path, facet_rule: str = "free", poses: dict | None = None) -> dict:
    """Truth axes of a written synthetic subject, recomputed (femur mesh frame, mm), under the
    facet fit rule ``facet_rule`` (``trochlea.facet_rule``); ``poses`` (``{pose: {bone: (4, 4)
    world <- mesh}}``, e.g. registered ones) replace truth/poses.json (:func:`truth_args`;
    the definition: :mod:`kneepipe.synth.trochlea_truth`).
    """
    from kneepipe.synth import trochlea_truth as tt

    args, T = truth_args(subject_dir, poses)
    axes_c, surf, _ = tt.trochlea_truth(*args, facet_rule=facet_rule)
    return {
        "axes": {k: {s: T[:3, :3] @ v + T[:3, 3] for s, v in a.items()} for k, a in axes_c.items()},
        "radius": {k: v["radius"] for k, v in surf.items()},
    }


def _stage_on_poses(cfg, paths, subject: str, which: str):
    """The stage's selection and fits of one subject with its true or registered poses."""
    import json

    import trimesh

    from kneepipe.geometry.mesh import Surface
    from kneepipe.geometry.transforms import invert_transform
    from kneepipe.stages import trochlea as stage

    def surface(bone):
        m = trimesh.load(paths.canonical_mesh(subject, bone), process=False, force="mesh")
        return Surface(np.asarray(m.vertices, float), np.asarray(m.faces, np.int64))

    poses = list(cfg.active_poses)
    if which == "true":
        doc = json.loads((paths.inputs(subject).truth_dir / "poses.json").read_text())
        W = {p: {b: np.asarray(doc[p][b], float) for b in doc[p]} for p in poses}
    else:
        W = {}
        for p in poses:
            W[p] = read_registered_pose(paths.registered_pose(subject, p)).T_world_bone
    ext, flex = stage._calibration_pair(cfg)
    T_fp = {p: invert_transform(W[p]["femur"]) @ W[p]["patella"] for p in poses}
    T_ft = {p: invert_transform(W[p]["femur"]) @ W[p]["tibia"] for p in (ext, flex)}
    lm = stage._femur_landmarks(paths.canonical_landmarks(subject))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        _, facets, axes, _ = stage.select_and_fit(
            surface("femur"),
            surface("patella"),
            surface("tibia"),
            T_fp,
            T_ft,
            lm,
            extension_pose=ext,
            flexion_pose=flex,
            hinge_poses=poses,
            settings=cfg.trochlea,
        )
    return facets, axes


def axis_errors(axis: dict, truth_axis: dict) -> tuple[float, float]:
    """(direction error deg, worst facet-centre error mm) of one axis entry against the truth."""
    a = np.subtract(axis["lateral_centre"], axis["medial_centre"])
    t = np.subtract(truth_axis["lateral_centre"], truth_axis["medial_centre"])
    cos = a @ t / np.linalg.norm(a) / np.linalg.norm(t)
    ang = float(np.degrees(np.arccos(np.clip(cos, -1.0, 1.0))))
    centre = max(
        float(np.linalg.norm(np.subtract(axis[k], truth_axis[k])))
        for k in ("medial_centre", "lateral_centre")
    )
    return ang, centre


def line_error(axis: dict, truth_axis: dict) -> float:
    """Largest distance (mm) of the truth's facet centres from the pipeline's axis LINE.

    The facet-centre error mixes a shift along the axis (where the patch centroid lies, i.e.
    the patch extent) with the offset of the line itself, which is what a hinge or moving-axis
    model rotates about.
    """
    a = np.asarray(axis["medial_centre"], float)
    d = np.subtract(axis["lateral_centre"], a)
    d /= np.linalg.norm(d)
    out = 0.0
    for k in ("medial_centre", "lateral_centre"):
        q = np.asarray(truth_axis[k], float) - a
        out = max(out, float(np.linalg.norm(q - (q @ d) * d)))
    return out


def relative_pose_errors(paths, subject: str, poses: list[str]) -> dict[str, tuple]:
    """Registered vs true relative pose of patella and tibia in the femur, per pose.

    Returns ``{pose: (rot_p, trans_p, rot_t, trans_t)}``: rotation error (deg) and the
    displacement (mm) of the bone's mesh-vertex centroid, patella then tibia.
    """
    import json

    import trimesh

    from kneepipe.geometry.transforms import invert_transform

    doc = json.loads((paths.inputs(subject).truth_dir / "poses.json").read_text())
    out = {}
    for p in poses:
        reg = read_registered_pose(paths.registered_pose(subject, p)).T_world_bone
        row = []
        for bone in ("patella", "tibia"):
            Tt = invert_transform(np.asarray(doc[p]["femur"])) @ np.asarray(doc[p][bone])
            Tr = invert_transform(reg["femur"]) @ reg[bone]
            E = invert_transform(Tt) @ Tr
            ang = np.degrees(np.arccos(np.clip((np.trace(E[:3, :3]) - 1) / 2, -1.0, 1.0)))
            c = np.asarray(trimesh.load(paths.canonical_mesh(subject, bone)).vertices).mean(0)
            shift = np.linalg.norm((Tr[:3, :3] @ c + Tr[:3, 3]) - (Tt[:3, :3] @ c + Tt[:3, 3]))
            row += [float(ang), float(shift)]
        out[p] = tuple(row)
    return out


def sample_cohort(study: Path | None = None) -> None:
    import subprocess

    from kneepipe.config import load_config
    from kneepipe.paths import StudyPaths
    from kneepipe.trochlea.axes import AXIS_SURFACES

    study = study or REPO / "configs" / "sample-study.yaml"
    cfg = load_config(study)
    paths = StudyPaths.from_config(cfg)
    subjects = sorted(p.name for p in Path(cfg.subjects.root).iterdir() if p.is_dir())
    # Always go through the runner: its cache skips what is up to date and rebuilds what a
    # regenerated data-samples/ or a code change made stale (a plain "is the file there" check
    # measured stale registered poses and meshes against new truth).
    print("== sample cohort: bringing the sample study up to date (kneepipe run, nice)")
    subprocess.run(
        ["nice", "-n", "19", sys.executable, "-m", "kneepipe", "run", str(study), "--quiet"],
        check=True,
    )
    names = list(AXIS_SURFACES)
    print(
        "== sample cohort vs truth (recomputed): direction error deg / worst facet-centre "
        "error mm; target <= 2 deg / <= 1 mm"
    )
    print(f"{'subject':8s} {'poses':10s} " + " ".join(f"{n:>14s}" for n in names))
    worst: dict[str, list[float]] = {}
    for s in subjects:
        tr = sample_truth(paths.inputs(s).folder)
        for which in ("true", "registered"):
            facets, axes = _stage_on_poses(cfg, paths, s, which)
            cells, lines = [], []
            for n in names:
                ang, c = axis_errors(axes[n], tr["axes"][n])
                w = worst.setdefault(f"{which}:{n}", [0.0, 0.0, 0.0])
                ln = line_error(axes[n], tr["axes"][n])
                w[0], w[1], w[2] = max(w[0], ang), max(w[1], c), max(w[2], ln)
                cells.append(f"{ang:6.1f} /{c:6.1f}")
                lines.append(f"{ln:6.1f}")
            print(f"{s:8s} {which:10s} " + " ".join(f"{c:>14s}" for c in cells))
            print(f"{'':8s} {'  line mm':10s} " + " ".join(f"{c:>14s}" for c in lines))
        radii = ", ".join(
            f"{k} {facets[k].cylinder.radius:.0f} ({tr['radius'][k]:.0f})"
            for k in ("tf_flexion_medial", "tf_flexion_lateral")
        )
        print(f"{'':8s} radii mm, registered (truth): {radii}")
        err = relative_pose_errors(paths, s, list(cfg.active_poses))
        print(
            f"{'':8s} registration error (deg / mm) patella, tibia in femur: "
            + ", ".join(f"{p} {e[0]:.1f}/{e[1]:.1f}, {e[2]:.1f}/{e[3]:.1f}" for p, e in err.items())
        )
    for which in ("true", "registered"):
        cells = [f"{worst[f'{which}:{n}'][0]:6.1f} /{worst[f'{which}:{n}'][1]:6.1f}" for n in names]
        print(f"{'worst':8s} {which:10s} " + " ".join(f"{c:>14s}" for c in cells))
        cells = [f"{worst[f'{which}:{n}'][2]:6.1f}" for n in names]
        print(f"{'':8s} {'  line mm':10s} " + " ".join(f"{c:>14s}" for c in cells))


def study_fits(study: Path) -> None:
    """Per-axis errors of a finished run's fits.json against the stored truth (module doc)."""
    import json

    import pandas as pd

    from kneepipe.config import load_config
    from kneepipe.paths import StudyPaths
    from kneepipe.trochlea.axes import CENTRE_SENSITIVITY_WARN_MM_PER_MM

    cfg = load_config(study)
    paths = StudyPaths.from_config(cfg)
    rows = []
    for s in cfg.subject_ids():
        fits_path = paths.trochlea_fits(s)
        if not fits_path.is_file():
            print(f"{s}: no {fits_path.name} (the stage failed or did not run): skipped")
            continue
        fits = read_trochlea_fits(fits_path, s).document()
        truth = json.loads((paths.inputs(s).truth_dir / "trochlea.json").read_text())
        flagged_inputs = registration_flags(cfg, paths, s)
        for name, axis in fits["axes"].items():
            ang, centre = axis_errors(axis, truth["axes"][name])
            sens = [
                fits["surfaces"][f"{name}_{side}"].get("centre_sensitivity_mm_per_mm") or 0.0
                for side in ("medial", "lateral")
            ]
            rows.append(
                dict(
                    axis=name,
                    dir_deg=ang,
                    centre_mm=centre,
                    line_mm=line_error(axis, truth["axes"][name]),
                    flagged=max(sens) > CENTRE_SENSITIVITY_WARN_MM_PER_MM,
                    warned=any(
                        w.startswith(f"{name}_") for w in fits.get("warnings", [])
                    ) or bool(fits["surfaces"][f"{name}_medial"].get("warnings"))
                    or bool(fits["surfaces"][f"{name}_lateral"].get("warnings")),
                    input_flagged=bool(flagged_inputs),
                )
            )
    df = pd.DataFrame(rows)
    df["ok"] = (df.dir_deg <= 2.0) & (df.centre_mm <= 1.0)
    df["ok_line"] = (df.dir_deg <= 2.0) & (df.line_mm <= 1.0)
    df["gross"] = (df.dir_deg > 5.0) | (df.centre_mm > 5.0)
    # the subject's calibration-pose registrations unflagged (QC keeps it in the statistics)
    df["gross_clean"] = df.gross & ~df.input_flagged
    # a miss of 2 deg / 1 mm that nothing flags or warns about (the axis, its facets, the poses)
    df["miss_silent"] = ~df.ok & ~df.warned & ~df.input_flagged

    def p90(x: pd.Series) -> float:
        return float(x.quantile(0.9))

    table = df.groupby("axis", sort=False).agg(
        n=("ok", "size"),
        dir_med=("dir_deg", "median"),
        dir_p90=("dir_deg", p90),
        centre_med=("centre_mm", "median"),
        centre_p90=("centre_mm", p90),
        line_med=("line_mm", "median"),
        line_p90=("line_mm", p90),
        within=("ok", "mean"),
        within_line=("ok_line", "mean"),
        gross=("gross", "sum"),
        gross_clean=("gross_clean", "sum"),
        flagged=("flagged", "sum"),
        miss_silent=("miss_silent", "sum"),
    )
    print(
        f"== {study}: fits.json vs truth/trochlea.json, {df.groupby('axis').size().max()} "
        "subjects; deg / mm; within = share within 2 deg and 1 mm (centre), within_line = "
        "with the line error instead; gross = > 5 deg or > 5 mm; gross_clean = gross with the "
        "calibration poses' registrations unflagged; flagged = centre-sensitivity warning; "
        "miss_silent = missing 2 deg / 1 mm with no warning on the axis and no flag on its poses"
    )
    print(table.round(2).to_string())
    miss = ~df.ok
    print(
        f"centre-sensitivity warning: {int(df.flagged.sum())} of {len(df)} axes flagged; "
        f"{miss[df.flagged].mean():.0%} of them miss a target, {miss[~df.flagged].mean():.0%} "
        "of the others"
    )


def registration_flags(cfg, paths, subject: str) -> list[str]:
    """``"<pose> <bone>"`` of every flagged registration at the subject's calibration poses."""

    from kneepipe.stages import trochlea as stage

    out = []
    for pose in stage._calibration_pair(cfg):
        f = paths.registered_pose(subject, pose)
        if f.is_file():
            for bone, b in read_registered_pose_file(f).bones.items():
                if b.flagged:
                    out.append(f"{pose} {bone}")
    return out


def stage_timing(subject: str = "S01", study: Path | None = None) -> None:
    """Seconds of the stage's selection (``select_surfaces``) and of the rest (the fits) for
    one sample subject, with its true and its registered poses (run the sample study first)."""
    from kneepipe.config import load_config
    from kneepipe.paths import StudyPaths
    from kneepipe.stages import trochlea as stage

    cfg = load_config(study or REPO / "configs" / "sample-study.yaml")
    paths = StudyPaths.from_config(cfg)
    select = stage.select_surfaces
    spent: list[float] = []

    def timed_select(*a, **k):
        t0 = time.perf_counter()
        out = select(*a, **k)
        spent.append(time.perf_counter() - t0)
        return out

    stage.select_surfaces = timed_select
    try:
        for which in ("true", "registered"):
            spent.clear()
            t0 = time.perf_counter()
            _stage_on_poses(cfg, paths, subject, which)
            total = time.perf_counter() - t0
            print(
                f"== timing {subject} {which} poses: select {spent[0]:.2f} s, "
                f"fit {total - spent[0]:.2f} s, total {total:.2f} s"
            )
    finally:
        stage.select_surfaces = select


def main() -> None:
    args = sys.argv[1:]
    if "--study-fits" in args:
        study_fits(Path(args[args.index("--study-fits") + 1]))
        return
    if "--timing" in args:
        i = args.index("--timing")
        stage_timing(args[i + 1] if i + 1 < len(args) else "S01")
        return
    if "--cohort-only" not in args:
        print(f"peer: scikit-spatial {'available' if Cylinder is not None else 'NOT installed'}")
        synthetic()
        real_knee()
    if "--no-cohort" not in args:
        sample_cohort()


if __name__ == "__main__":
    main()
