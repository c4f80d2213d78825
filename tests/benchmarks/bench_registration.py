"""Registration benchmark: accuracy, capture range and speed on one core (printed, not a test).

Usage::

    python benchmarks/bench_registration.py                 # built-in synthetic bones
    python benchmarks/bench_registration.py --quick         # fewer trials
    python benchmarks/bench_registration.py --white-only    # also 0.4 mm white noise alone
    python benchmarks/bench_registration.py --error-correlation 5 0.5   # FIXED GLS error model
    python benchmarks/bench_registration.py --independent  # plain Huber fit, no estimated model
    python benchmarks/bench_registration.py --real 5        # the real knee in ../shared, 5 frames
    python benchmarks/bench_registration.py PATH [--study study.yaml]
        PATH = one subject folder of the input layout, or a folder of subject folders:
        <subject>/eos/<pose>/<view>_<bone>.json (outline JSON, kneepipe/CONTRACTS.md),
        <subject>/mri/<bone>.stl|.ply, truth in <subject>/truth/poses.json = {pose: {bone: 4x4}}.
        Imaging geometry from --study (study.yaml ``imaging``), else the EOS defaults.

Outline noise: the synthetic cohort's DEFAULT segmentation error model
(``kneepipe.synth.imaging.NoiseModel()`` applied by ``kneepipe.synth.imaging.noisy_outline``, the
generator's own functions, so benchmark and ``kneepipe synth`` agree).

Fit: as ``kneepipe register`` with the study.yaml defaults: the independent-error fit, then the
re-fit with the outline error correlation estimated from its residuals
(:func:`kneepipe.registration.refine_correlated`, ``registration.estimate_outline_error``), unless
``--independent`` or a fixed ``--error-correlation`` is given.

Figures: mTRE = mean vertex displacement (mm) between the true and the found pose over the
bone's vertices; rotation error = angle of the relative rotation (deg). Capture: success rate from
random offsets (exactly r mm in a random direction and r deg about a random axis through the bone
centre), a success being within 2x the issue-6 targets of the truth (femur/tibia 0.4 mm and
0.6 deg, patella 0.6 mm and 1.6 deg); ``same optimum`` counts the starts that end within 0.25 mm
of the optimum found from the true pose (wrong minima are tens of mm away; capture
independent of the noise). Seconds are CPU time of
this process (one thread: the BLAS/OpenMP thread counts are set to 1 before numpy is imported).
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMEXPR_NUM_THREADS"):
    os.environ[_var] = "1"

import argparse  # noqa: E402
import json  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402
import trimesh  # noqa: E402

REPO = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(REPO))
sys.path.insert(0, str(REPO / "tests" / "registration"))

from synthetic_bones import (  # noqa: E402
    long_bone_mesh,
    mtre_mm,
    open_outline,
    patella_mesh,
    perturb,
    raster_outline,
    resample_closed,
    rotation_error_deg,
    true_pose,
)

from kneepipe.geometry.projection import Projection  # noqa: E402
from kneepipe.geometry.silhouette import SilhouetteMesh  # noqa: E402
from kneepipe.registration import (  # noqa: E402
    RefineOptions,
    ViewData,
    auto_register,
    refine_correlated,
    refine_pose,
    register_from,
    view_from_polylines,
)
from kneepipe.registration.cost import outline_residuals  # noqa: E402
from kneepipe.registration.optimise import whitened  # noqa: E402
from kneepipe.synth.imaging import NoiseModel, noisy_outline  # noqa: E402

TARGETS = {"femur": (0.2, 0.3), "tibia": (0.2, 0.3), "patella": (0.3, 0.8)}
BONES = ("femur", "tibia", "patella")
SPACING_MM = [1.0]  # traced-point spacing (set by --spacing)
#: refine_pose / auto_register / register_from options (set by --error-correlation)
REFINE = [RefineOptions()]
WHITE_ONLY = [False]
#: re-fit with the estimated outline error model (off with --independent or a fixed model)
ESTIMATE = [True]


def _proj(study: Path | None) -> dict[str, Projection]:
    if study is None:
        return {
            "frontal": Projection("frontal", "eos", 987.0, 1300.0),
            "lateral": Projection("lateral", "eos", 918.0, 1300.0),
        }
    from kneepipe.config import load_config
    from kneepipe.geometry.projection import projection_from_geometry

    cfg = load_config(study, check_files=False)
    return {v: projection_from_geometry(v, getattr(cfg.imaging, v)) for v in ("frontal", "lateral")}


def _cpu() -> float:
    return time.process_time()


def _stats(a: list[float]) -> str:
    x = np.asarray(a, dtype=float)
    return f"median {np.median(x):7.3f}  p95 {np.percentile(x, 95):7.3f}" if len(x) else "n/a"


def _success(bone: str, e_mm: float, e_deg: float) -> bool:
    t_mm, t_deg = TARGETS[bone]
    return e_mm <= 2 * t_mm and e_deg <= 2 * t_deg


def synthetic_views(
    m: trimesh.Trimesh,
    T: np.ndarray,
    bone: str,
    proj: dict,
    rng: np.random.Generator,
    noise: NoiseModel,
) -> list[ViewData]:
    """Traced outlines of a posed test mesh with the synthetic cohort's segmentation error.

    True outline: a 0.1 mm rasterisation (an independent code path from the registration's
    silhouette) resampled at ``noise.spacing_mm``; femur and tibia stop 40 mm short of the cut.
    Error: :func:`kneepipe.synth.imaging.noisy_outline` with ``noise`` (no other bones, so no
    missing stretches), as ``kneepipe synth`` applies it.
    """
    views = []
    for v, p in proj.items():
        ro = resample_closed(raster_outline(m, T, p, px_mm=0.1), noise.spacing_mm)
        if bone == "femur":  # traced near the knee only: stops 40 mm short of the cut
            keep = ro[:, 1] < ro[:, 1].max() - 40.0
        elif bone == "tibia":
            keep = ro[:, 1] > ro[:, 1].min() + 40.0
        else:
            keep = np.ones(len(ro), bool)
        closed = bool(keep.all())
        lines, _ = noisy_outline(rng, open_outline(ro, keep), closed, [], noise)
        views.append(view_from_polylines(v, p, lines, closed, SPACING_MM[0]))
    return views


def _final(sm: SilhouetteMesh, views: list[ViewData], res):
    """The stage's final step: re-fit with the estimated outline error model (when on)."""
    if not ESTIMATE[0]:
        return res
    return refine_correlated(sm, views, res.T_world_bone, residuals=res.residuals)


def _independent_cost(sm: SilhouetteMesh, views: list[ViewData], T: np.ndarray) -> float:
    """Huber cost (mm^2) of a pose under the independent-error model, the same for any pose."""
    c = T[:3, :3] @ sm.centre + T[:3, 3]
    res = outline_residuals(sm, T, views, c)
    return whitened(res, views, REFINE[0].robust_scale_mm, 0.0, 0.0)[2]


def run_case(
    bone: str,
    sm: SilhouetteMesh,
    views: list[ViewData],
    T: np.ndarray,
    rng: np.random.Generator,
    n_capture: int,
    rec: dict,
) -> None:
    V = sm.vertices
    # automatic (no initial pose)
    c0 = _cpu()
    res = _final(sm, views, auto_register(sm, views, options=REFINE[0]))
    rec["sec_auto"].append(_cpu() - c0)
    e = (mtre_mm(V, T, res.T_world_bone), rotation_error_deg(T, res.T_world_bone))
    rec["auto_mtre"].append(e[0])
    rec["auto_rot"].append(e[1])
    rec["auto_ok"].append(_success(bone, *e))
    ref = _final(sm, views, refine_pose(sm, views, T, options=REFINE[0]))  # optimum near the truth
    # automatic search found a worse minimum than the one next to the truth (a search failure);
    # both poses scored by one cost (the final costs belong to two different estimated models)
    rec["auto_worse"].append(
        _independent_cost(sm, views, res.T_world_bone)
        > _independent_cost(sm, views, ref.T_world_bone) * 1.01
        and mtre_mm(V, ref.T_world_bone, res.T_world_bone) > 0.25
    )
    rec["auto_same"].append(mtre_mm(V, ref.T_world_bone, res.T_world_bone) <= 0.25)
    # refinement from 5 mm / 5 deg
    c0 = _cpu()
    r5_first = refine_pose(sm, views, perturb(T, rng, 5.0, 5.0, sm.centre), options=REFINE[0])
    r5 = _final(sm, views, r5_first)
    rec["sec_refine"].append(_cpu() - c0)
    # both fits' evaluations (the correlated re-fit counts only its own)
    rec["refine_evals"].append(r5.evaluations + (r5_first.evaluations if r5 is not r5_first else 0))
    rec["mtre"].append(mtre_mm(V, T, r5.T_world_bone))
    rec["rot"].append(rotation_error_deg(T, r5.T_world_bone))
    for r in (10.0, 20.0):
        for _ in range(n_capture):
            rr_start = perturb(T, rng, r, r, sm.centre)
            rr = _final(sm, views, refine_pose(sm, views, rr_start, options=REFINE[0]))
            e = (mtre_mm(V, T, rr.T_world_bone), rotation_error_deg(T, rr.T_world_bone))
            rec[f"cap{int(r)}"].append(_success(bone, *e))
            rec[f"same{int(r)}"].append(mtre_mm(V, ref.T_world_bone, rr.T_world_bone) < 0.25)
            c0 = _cpu()
            rp = _final(sm, views, register_from(sm, views, rr_start, options=REFINE[0]))
            rec["sec_from"].append(_cpu() - c0)
            e = (mtre_mm(V, T, rp.T_world_bone), rotation_error_deg(T, rp.T_world_bone))
            rec[f"pcap{int(r)}"].append(_success(bone, *e))
            rec[f"psame{int(r)}"].append(mtre_mm(V, ref.T_world_bone, rp.T_world_bone) < 0.25)


def _new_rec() -> dict:
    keys = [
        "sec_auto",
        "auto_worse",
        "auto_same",
        "auto_mtre",
        "auto_rot",
        "auto_ok",
        "sec_refine",
        "refine_evals",
        "mtre",
        "rot",
        "cap10",
        "pcap10",
        "sec_from",
        "psame10",
        "pcap20",
        "psame20",
        "same10",
        "cap20",
        "same20",
    ]
    return {k: [] for k in keys}


def report(title: str, recs: dict[str, dict]) -> None:
    print(f"\n=== {title} ===")
    for bone, rec in recs.items():
        if not rec["mtre"]:
            continue
        t = TARGETS[bone]
        print(f"{bone:8s} n={len(rec['mtre'])}  (targets: median <= {t[0]} mm, <= {t[1]} deg)")
        print(f"  refine 5mm/5deg  mTRE mm  {_stats(rec['mtre'])} | rot deg {_stats(rec['rot'])}")
        print(
            f"  automatic init   mTRE mm  {_stats(rec['auto_mtre'])} | "
            f"rot deg {_stats(rec['auto_rot'])}"
        )
        print(
            f"  automatic init success (2x targets): {100 * np.mean(rec['auto_ok']):5.1f} %, "
            f"same optimum as from the truth {100 * np.mean(rec['auto_same']):5.1f} %, "
            f"worse minimum (search failure) {100 * np.mean(rec['auto_worse']):5.1f} %"
        )
        for r in (10, 20):
            if rec[f"cap{r}"]:
                print(
                    f"  capture {r} mm/{r} deg: "
                    f"success {100 * np.mean(rec[f'cap{r}']):5.1f} %, same optimum "
                    f"{100 * np.mean(rec[f'same{r}']):5.1f} % (n={len(rec[f'cap{r}'])}); "
                    f"with restarts (register_from): success {100 * np.mean(rec[f'pcap{r}']):5.1f} "
                    f"%, same optimum {100 * np.mean(rec[f'psame{r}']):5.1f} %"
                )
        print(
            "  seconds (CPU, 1 thread; targets refine <= 0.05, automatic <= 1): "
            f"refine 5/5 median {np.median(rec['sec_refine']):.4f} "
            f"(evaluations median {np.median(rec['refine_evals']):.0f}); automatic median "
            f"{np.median(rec['sec_auto']):.3f}, p95 {np.percentile(rec['sec_auto'], 95):.3f}"
            + (
                f"; register_from median {np.median(rec['sec_from']):.3f}"
                if rec["sec_from"]
                else ""
            )
        )
        print(
            f"FIGURE: registration, {bone}, automatic ({title.split(',')[0]}; n={len(rec['mtre'])})"
            f" | median mTRE {np.median(rec['auto_mtre']):.2f} mm, rotation "
            f"{np.median(rec['auto_rot']):.2f} deg, {np.median(rec['sec_auto']):.2f} s CPU"
        )


def bench_synthetic(n_poses: int, n_capture: int, seed: int) -> None:
    proj = _proj(None)
    meshes = {
        "femur": long_bone_mesh("femur"),
        "tibia": long_bone_mesh("tibia"),
        "patella": patella_mesh(),
    }
    print("meshes (faces): " + ", ".join(f"{b} {len(m.faces)}" for b, m in meshes.items()))
    d = NoiseModel()
    noises = {
        f"synth default NoiseModel (white {d.white_sd_mm} mm, correlated {d.correlated_sd_mm} mm "
        f"over {d.correlation_mm} mm, pixel {d.pixel_mm} mm; {d.expected_rms_mm:.2f} mm RMS)": d,
    }
    if WHITE_ONLY[0]:
        noises["white 0.4 mm only"] = NoiseModel(
            white_sd_mm=0.4, correlated_sd_mm=0.0, pixel_mm=0.0, p_missing_overlap=0.0
        )
    for name, noise in noises.items():
        rng = np.random.default_rng(seed)
        recs = {}
        for bone, m in meshes.items():
            sm = SilhouetteMesh.from_trimesh(m)
            rec = _new_rec()
            for k in range(n_poses):
                T = true_pose(bone, 1000 + k)
                # a random MRI frame each time: the method must not depend on it
                M = perturb(np.eye(4), rng, 100.0, 180.0 * rng.random(), np.zeros(3))
                smk = SilhouetteMesh(sm.vertices @ M[:3, :3].T + M[:3, 3], sm.faces)
                views = synthetic_views(m, T, bone, proj, rng, noise)
                run_case(bone, smk, views, T @ np.linalg.inv(M), rng, n_capture, rec)
            recs[bone] = rec
        report(f"synthetic bones, outline noise: {name}", recs)


REAL = REPO.parent / "shared" / "real-geometry" / "opensim-jam-lenhart2015"
PATELLA_OFFSET_M = np.array([0.053, 0.005, 0.004])  # README: mesh = patella_r frame + offset


def _read_sto(path: Path) -> tuple[list[str], np.ndarray]:
    lines = path.read_text().splitlines()
    start = next(i for i, ln in enumerate(lines) if ln.strip() == "endheader") + 1
    cols = lines[start].split("\t")
    data = np.array([[float(x) for x in ln.split("\t")] for ln in lines[start + 1 :] if ln.strip()])
    return cols, data


def real_poses(n_frames: int) -> list[dict[str, np.ndarray]]:
    """World poses (mm) of the real knee's bones at measured dynamic-MRI frames (passive trial).

    The scanner frame is turned so that the femur's +y (superior) at the first frame points up
    (+z, the EOS scan direction) and the femur origin sits 450 mm above the isocentre.
    """
    cols, data = _read_sto(REAL / "dynamic_mri" / "passive_body_transformations.sto")
    body = {"femur": "femur_distal_r", "tibia": "tibia_proximal_r", "patella": "patella_r"}

    def T_of(row: np.ndarray, b: str) -> np.ndarray:
        idx = [cols.index(f"{body[b]}_T{i}{j}") for i in range(1, 5) for j in range(1, 5)]
        T = row[idx].reshape(4, 4).copy()
        T[:3, 3] *= 1000.0
        if b == "patella":
            off = np.eye(4)
            off[:3, 3] = -1000.0 * PATELLA_OFFSET_M
            T = T @ off
        return T

    T0 = T_of(data[0], "femur")
    up = T0[:3, 1] / np.linalg.norm(T0[:3, 1])
    ant = T0[:3, 0] - up * (T0[:3, 0] @ up)
    ant /= np.linalg.norm(ant)
    R_scan_world = np.stack([-ant, np.cross(up, -ant), up], axis=1)  # world axes in the scanner
    fix = np.eye(4)
    fix[:3, :3] = R_scan_world.T
    fix[:3, 3] = np.array([0.0, 0.0, 450.0]) - R_scan_world.T @ T0[:3, 3]
    rows = np.linspace(0, len(data) - 1, n_frames).round().astype(int)
    return [{b: fix @ T_of(data[r], b) for b in BONES} for r in rows]


def bench_real(n_frames: int, n_capture: int, seed: int, noise: NoiseModel) -> None:
    if not (REAL / "femur_bone.stl").is_file():
        print(f"real knee not found at {REAL}")
        return
    proj = _proj(None)
    rng = np.random.default_rng(seed)
    meshes = {}
    for b in BONES:
        m = trimesh.load(REAL / f"{b}_bone.stl", process=False, force="mesh")
        m = trimesh.Trimesh(np.asarray(m.vertices) * 1000.0, m.faces, process=True)
        meshes[b] = m
    print(
        "real knee meshes (faces): " + ", ".join(f"{b} {len(m.faces)}" for b, m in meshes.items())
    )
    recs = {b: _new_rec() for b in BONES}
    for poses in real_poses(n_frames):
        for b, m in meshes.items():
            sm = SilhouetteMesh.from_trimesh(m)
            views = synthetic_views(m, poses[b], b, proj, rng, noise)
            run_case(b, sm, views, poses[b], rng, n_capture, recs[b])
    report(
        f"real knee (Lenhart 2015), {n_frames} dynamic-MRI frames, synth default noise "
        f"({noise.expected_rms_mm:.2f} mm RMS)",
        recs,
    )


def _subject_dirs(path: Path) -> list[Path]:
    if (path / "eos").is_dir():
        return [path]
    return sorted(p for p in path.iterdir() if (p / "eos").is_dir())


def bench_folder(path: Path, study: Path | None, n_capture: int, seed: int) -> None:
    proj = _proj(study)
    rng = np.random.default_rng(seed)
    recs = {b: _new_rec() for b in BONES}
    wall0 = time.perf_counter()
    for subj in _subject_dirs(path):
        truth = json.loads((subj / "truth" / "poses.json").read_text())
        meshes = {}
        for b in BONES:
            f = next(
                (
                    subj / "mri" / f"{b}{s}"
                    for s in (".stl", ".ply", ".obj", ".off")
                    if (subj / "mri" / f"{b}{s}").is_file()
                ),
                None,
            )
            if f is not None:
                meshes[b] = SilhouetteMesh.from_trimesh(
                    trimesh.load(f, process=False, force="mesh")
                )
        for pose, bones in truth.items():
            for b, T in bones.items():
                if b not in meshes:
                    continue
                views = []
                for v, p in proj.items():
                    f = subj / "eos" / pose / f"{v}_{b}.json"
                    if not f.is_file():
                        continue
                    d = json.loads(f.read_text())
                    vd = view_from_polylines(
                        v, p, d["polylines"], bool(d.get("closed", False)), SPACING_MM[0]
                    )
                    if len(vd.points_uv_mm) >= 10:
                        views.append(vd)
                if views:
                    run_case(
                        b, meshes[b], views, np.asarray(T, dtype=float), rng, n_capture, recs[b]
                    )
                    rec = recs[b]
                    print(
                        f"{subj.name} {pose} {b}: auto mTRE {rec['auto_mtre'][-1]:.3f} mm, "
                        f"rot {rec['auto_rot'][-1]:.3f} deg, {rec['sec_auto'][-1]:.2f} s"
                    )
    report(f"cohort {path}", recs)
    print(f"wall time of the whole benchmark on this machine: {time.perf_counter() - wall0:.1f} s")


def main() -> None:
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument(
        "path", nargs="?", type=Path, help="subject folder or cohort folder (input layout)"
    )
    ap.add_argument("--study", type=Path, default=None, help="study.yaml for the imaging geometry")
    ap.add_argument("--poses", type=int, default=10, help="synthetic poses per bone")
    ap.add_argument("--capture", type=int, default=10, help="capture trials per offset and case")
    ap.add_argument("--seed", type=int, default=2019)
    ap.add_argument("--quick", action="store_true", help="3 poses, 4 capture trials")
    ap.add_argument("--spacing", type=float, default=1.0, help="traced-point spacing (mm)")
    ap.add_argument(
        "--real", type=int, default=0, help="also N frames of the real knee (../shared)"
    )
    ap.add_argument(
        "--error-correlation",
        type=float,
        nargs=2,
        metavar=("MM", "FRACTION"),
        default=None,
        help="outline error model of the fit (registration.outline_error_correlation_mm and "
        "_correlated_fraction); default: the study.yaml defaults",
    )
    ap.add_argument("--white-only", action="store_true", help="also 0.4 mm white noise alone")
    ap.add_argument(
        "--independent",
        action="store_true",
        help="plain Huber fit: no re-fit with the estimated outline error model",
    )
    a = ap.parse_args()
    SPACING_MM[0] = a.spacing
    WHITE_ONLY[0] = a.white_only
    ESTIMATE[0] = not a.independent and a.error_correlation is None
    if a.error_correlation is not None:
        REFINE[0] = RefineOptions(
            error_correlation_mm=a.error_correlation[0],
            error_correlated_fraction=a.error_correlation[1],
        )
    if a.quick:
        a.poses, a.capture = 3, 4
    t0 = time.perf_counter()
    if a.real:
        bench_real(a.real, a.capture, a.seed, NoiseModel(p_missing_overlap=0.0))
    elif a.path is None:
        bench_synthetic(a.poses, a.capture, a.seed)
    else:
        bench_folder(a.path, a.study, a.capture, a.seed)
    print(f"\ntotal wall time {time.perf_counter() - t0:.1f} s")


if __name__ == "__main__":
    main()
