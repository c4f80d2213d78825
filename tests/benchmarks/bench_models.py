"""Benchmark: the six knee models (speed) and the PF models on one real knee (accuracy).

Run ``.venv/bin/python benchmarks/bench_models.py`` (``make bench``). Prints

1. Speed: calibrating and evaluating all six paper models of one synthetic subject on the
   131-angle curve grid (-10..120 deg, 1 deg), best of several repeats, one core. Target: well
   under 50 ms for the evaluation.
2. Real knee (skipped when ../shared/real-geometry is absent): Lenhart 2015 / OpenSim-JAM dynamic
   MRI, passive trial. The PF hinge and PF moving axis are calibrated on the frames of lowest and
   highest TF flexion, with the TF interpolated model through the measured tibia poses (so the
   TF error is removed), and the patella is predicted at every other frame; the six PF measures'
   errors against the measured patella are printed. Reported as measured, not tuned.

Real-knee inputs (all derived here from the meshes, documented heuristics, femur body frame is
anatomical: x anterior, y proximal, z lateral; right knee):

- landmarks: epicondyles = the most medial / lateral femur vertices (z extremes); hip centre =
  a point 400 mm up the femoral y axis (the mesh is a distal femur); tibial condyles = the z
  extremes of the top 15 mm of the tibia; ankle centre = 400 mm down the tibial y axis
  (proximal tibia only; the contract allows a distal shaft point); tuberosity = the most
  anterior tibia vertex 15-45 mm below the tibial top; patella superior / inferior / medial /
  lateral = its y and z extreme vertices; tendon origin = the inferior pole (apex).
- trochlear and condylar axes with the trochlea stage's own functions
  (:func:`kneepipe.trochlea.select_surfaces`, :func:`~kneepipe.trochlea.fit_facet`,
  :func:`~kneepipe.trochlea.axes_from_facets`) on the bone meshes: EFC / tf_extension at the
  lowest-flexion frame, FFC / tf_flexion at the highest, the hinge surfaces the union of the two
  frames' patellar contact regions (only the calibration frames, so no predicted frame leaks into
  the model), gap margin 2.5 mm. Fallback when that fails: cylinder fits
  (:func:`kneepipe.geometry.fits.cylinder_from_points`) on gap-selected patches of the
  subchondral-bone patch; the message says which was used.
"""

from __future__ import annotations

import os

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import time
from pathlib import Path

import numpy as np

from kneepipe.geometry.transforms import (
    apply_transform,
    invert_transform,
    make_transform,
)
from kneepipe.io.opensim_knee import read_knee_translation_splines
from kneepipe.kinematics.jcs import (
    PF_MEASURES,
    pf_measures_from_poses,
    tf_measures_from_poses,
)
from kneepipe.models import (
    PFHinge,
    PFMovingAxis,
    TFHinge,
    TFInterpolated,
    TFMovingAxis,
    build_available_models,
    build_models,
)
from kneepipe.models.base import CalibrationData
from kneepipe.models.pf import tendon_length_from_poses
from kneepipe.models.predict import predict_subject
from kneepipe.models.synthetic import synthetic_subject

PAPER_IDS = ("hinge-hinge", "hinge-ma", "ma-hinge", "ma-ma", "int-hinge", "int-ma")
#: The issue-21 functional models (docs/method.md "More knee models"), each TF and PF part once.
NEW_IDS = ("fha-fha", "fhas-fhas", "mfha-ma5", "sara-ma5", "int-fha", "int-fhas", "int-ma5",
           "fourbar-ma", "fourbar-ma5")
GAIT2392 = (Path(__file__).resolve().parents[3] / "shared" / "opensim-models" / "models"
            / "gait2392_thelen2003muscle.osim")
if GAIT2392.is_file():  # the Delp knee reads the user's OpenSim file; skipped without it
    NEW_IDS += ("delp-ma", "delp-ma5")
    OPTIONS = {"knee_splines": read_knee_translation_splines(GAIT2392)}
else:
    OPTIONS = {}
ALL_IDS = PAPER_IDS + NEW_IDS
REAL_KNEE = (
    Path(__file__).resolve().parents[2].parent
    / "shared"
    / "real-geometry"
    / "opensim-jam-lenhart2015"
)
PATELLA_MESH_OFFSET_MM = np.array([53.0, 5.0, 4.0])


# --------------------------------------------------------------------------------------------
# 1. speed
# --------------------------------------------------------------------------------------------
def _best_ms(fn, repeat: int = 20) -> float:
    best = np.inf
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return 1e3 * best


def speed_report() -> dict[str, float]:
    data, _ = synthetic_subject(0)
    grid = np.arange(-10.0, 121.0, 1.0)
    models = build_models(PAPER_IDS, data)

    def evaluate_all() -> None:
        tf_cache = {}
        for km in models.values():
            if id(km.tf) not in tf_cache:
                tf_cache[id(km.tf)] = km.tf.pose(grid)
            km.pf.pose(grid, tf_cache[id(km.tf)])

    def evaluate_each() -> None:
        for km in models.values():
            km.pose(grid)

    out = {
        "calibrate_six_ms": _best_ms(lambda: build_models(PAPER_IDS, data)),
        "evaluate_six_shared_tf_ms": _best_ms(evaluate_all),
        "evaluate_six_independent_ms": _best_ms(evaluate_each),
    }
    print(f"speed (one synthetic subject, {grid.size}-angle grid, one core, best of 20):")
    print(f"  calibrate all six models              {out['calibrate_six_ms']:7.2f} ms")
    print(f"  evaluate six models (3 TF + 6 PF)     {out['evaluate_six_shared_tf_ms']:7.2f} ms")
    print(f"  evaluate six models, each TF again    {out['evaluate_six_independent_ms']:7.2f} ms")
    out.update(speed_report_all_models(data, grid))
    return out


def speed_report_all_models(data: CalibrationData, grid: np.ndarray) -> dict[str, float]:
    """The paper's six plus the issue-21 models (each TF and PF part at least once)."""
    models = build_models(ALL_IDS, data, **OPTIONS)

    def evaluate_all() -> None:
        tf_cache = {}
        for km in models.values():
            if id(km.tf) not in tf_cache:
                tf_cache[id(km.tf)] = km.tf.pose(grid)
            km.pf.pose(grid, tf_cache[id(km.tf)], on_no_root="nan")

    def predict_all() -> None:  # the predict stage's work: 5 poses (leave-one-out) + grid + JCS
        predict_subject(
            "SYN0", models, data.pose_names, data.tf_flexion_deg, data.T_femur_tibia,
            data.T_femur_patella, data.T_femur_acs, data.T_tibia_acs, data.T_patella_acs, grid,
        )

    out = {
        "calibrate_all_ms": _best_ms(lambda: build_models(ALL_IDS, data, **OPTIONS)),
        "evaluate_all_shared_tf_ms": _best_ms(evaluate_all),
        "predict_subject_all_ms": _best_ms(predict_all),
    }
    n = len(ALL_IDS)
    print(f"  with the issue-21 models ({n} models: {', '.join(NEW_IDS)} added):")
    print(f"  calibrate all {n} models (LOO fits too)  {out['calibrate_all_ms']:7.2f} ms")
    print(f"  evaluate all {n} models on the grid      {out['evaluate_all_shared_tf_ms']:7.2f} ms")
    print(f"  predict_subject, all {n} (poses + grid)  {out['predict_subject_all_ms']:7.2f} ms")
    return out


def synthetic_truth_report(seeds: range = range(8)) -> dict[str, dict[str, float]]:
    """RMSE of every model's PF measures against the generating truth of the model-test
    subjects (:func:`kneepipe.models.synthetic.synthetic_subject`: measured poses = truth, the
    patella with 0.2 mm / 0.23 deg registration noise; no image, registration or trochlea stage)
    at EOS_20/45/60, pooled over subjects and poses; leave-one-pose-out where the model says so.
    Subjects where a model is undefined are left out of that model's cell (counted)."""
    errors: dict[str, list[np.ndarray]] = {}
    undefined: dict[str, int] = {}
    poses = ["EOS_20", "EOS_45", "EOS_60"]
    grid = np.array([0.0, 90.0])
    for seed in seeds:
        data, truth = synthetic_subject(seed)
        models, missing = build_available_models(ALL_IDS, data, **OPTIONS)
        for m in missing:
            undefined[m] = undefined.get(m, 0) + 1
        kin, _, _ = predict_subject(
            "SYN", models, data.pose_names, data.tf_flexion_deg, data.T_femur_tibia,
            data.T_femur_patella, data.T_femur_acs, data.T_tibia_acs, data.T_patella_acs, grid,
        )
        idx = [data.index(p) for p in poses]
        want = truth["pf_measures"](data.tf_flexion_deg[idx])
        for m in models:
            rows = kin[(kin.source == m) & kin.pose.isin(poses) & kin.measure.isin(PF_MEASURES)]
            got = rows.pivot(index="pose", columns="measure", values="value")
            got = got.loc[[p for p in poses if p in got.index], list(PF_MEASURES)].to_numpy()
            errors.setdefault(m, []).append(got - want[: len(got)])
    out = {}
    print(f"\nPF RMSE against the generating truth, model-test subjects (seeds {seeds.start}-"
          f"{seeds.stop - 1}), EOS_20/45/60 pooled (mm, deg):")
    print("  model        " + " ".join(f"{m:>8s}" for m in PF_MEASURES) + "   n")
    for m in ALL_IDS:
        if m not in errors:
            continue
        e = np.concatenate(errors[m])
        out[m] = dict(zip(PF_MEASURES, np.sqrt(np.mean(e**2, axis=0)).tolist(), strict=True))
        n = len(errors[m])
        print(f"  {m:12s} " + " ".join(f"{out[m][k]:8.2f}" for k in PF_MEASURES) + f"  {n}"
              + (f" ({undefined[m]} undefined)" if m in undefined else ""))
    return out


# --------------------------------------------------------------------------------------------
# 2. real knee
# --------------------------------------------------------------------------------------------
def read_sto_poses(path: Path) -> dict[str, np.ndarray]:
    """OpenSim storage of 4x4 body transforms -> {body: (n, 4, 4)} with translations in mm."""
    lines = path.read_text().splitlines()
    start = next(i for i, line in enumerate(lines) if line.strip() == "endheader") + 1
    header = lines[start].split("\t")
    values = np.array([[float(v) for v in line.split("\t")] for line in lines[start + 1 :] if line])
    out = {}
    for body in ("femur_distal_r", "tibia_proximal_r", "patella_r"):
        cols = [header.index(f"{body}_T{i}{j}") for i in range(1, 5) for j in range(1, 5)]
        T = values[:, cols].reshape(-1, 4, 4).copy()
        T[:, :3, 3] *= 1000.0  # metres -> mm
        out[body] = T
    return out


def _simple_acs(origin, y_dir, ml_dir) -> np.ndarray:
    """Fallback ACS (DESIGN.md construction: y given, z = ML orthogonalised, x = y cross z)."""
    y = y_dir / np.linalg.norm(y_dir)
    z = ml_dir - (ml_dir @ y) * y
    z /= np.linalg.norm(z)
    x = np.cross(y, z)
    return make_transform(np.stack([x, y, z], axis=1), origin)


def _axes_simple(sub, patella, T_fp, i0, i1) -> dict:
    """Fallback trochlear axes: cylinder fits on gap-selected subchondral patches."""
    from scipy.spatial import cKDTree

    from kneepipe.geometry.fits import cylinder_from_points, facet_centre

    def axis_from_patch(points: np.ndarray, split_z: float) -> tuple[np.ndarray, np.ndarray]:
        centres = []
        for side in (points[points[:, 2] < split_z], points[points[:, 2] >= split_z]):
            fit = cylinder_from_points(
                side, initial_direction=[0.0, 0.0, 1.0], robust=True, warn=False
            )
            centres.append(facet_centre(fit, side))
        return centres[0], centres[1]

    axes = {"hinge": axis_from_patch(sub[sub[:, 0] > 15.0], 2.5)}
    for name, i in (("efc", i0), ("ffc", i1)):
        pat_f = apply_transform(T_fp[i], patella)
        gap = cKDTree(pat_f).query(sub)[0]
        axes[name] = axis_from_patch(sub[gap <= gap.min() + 2.5], pat_f.mean(axis=0)[2])
    return axes


def _axes_trochlea(femur, patella, tibia, T_fp, T_ft, i0, i1, ml_dir) -> dict:
    """Trochlear and condylar axes with the trochlea stage's own selection and fits."""
    from kneepipe.geometry.mesh import Surface
    from kneepipe.trochlea import axes_from_facets, fit_facet, select_surfaces

    F, P, T = (Surface(v, f) for v, f in (femur, patella, tibia))
    poses = {"ext": i0, "flex": i1}
    sel = select_surfaces(
        F,
        P,
        T,
        {k: T_fp[i] for k, i in poses.items()},
        {k: T_ft[i] for k, i in poses.items()},
        extension_pose="ext",
        flexion_pose="flex",
        ml_dir=ml_dir,
        gap_margin_mm=2.5,
        hinge_poses=["ext", "flex"],
    )
    facets = {}
    for name, s in sel.items():
        ids = s.vertex_ids
        facets[name] = fit_facet(F.vertices[ids], F.vertex_normals[ids], ml_dir)
    return {
        k: (np.asarray(v["medial_centre"]), np.asarray(v["lateral_centre"]))
        for k, v in axes_from_facets(facets).items()
    }


def real_knee_inputs(root: Path) -> dict:
    """Poses, landmarks, ACS frames and trochlear axes of the real knee (module docstring)."""
    import warnings

    import trimesh

    def mesh(name: str) -> tuple[np.ndarray, np.ndarray]:
        m = trimesh.load(root / name, force="mesh")
        return np.asarray(m.vertices) * 1000.0, np.asarray(m.faces, dtype=np.int64)

    femur_m, tibia_m, patella_m = (mesh(f"{b}_bone.stl") for b in ("femur", "tibia", "patella"))
    femur, tibia, patella = femur_m[0], tibia_m[0], patella_m[0]  # patella: patella_r + offset
    poses = read_sto_poses(root / "dynamic_mri" / "passive_body_transformations.sto")
    T_pr_mesh = make_transform(np.eye(3), -PATELLA_MESH_OFFSET_MM)
    T_s_f = poses["femur_distal_r"]
    T_s_t = poses["tibia_proximal_r"]
    T_s_p = poses["patella_r"] @ T_pr_mesh
    T_ft = invert_transform(T_s_f) @ T_s_t
    T_fp = invert_transform(T_s_f) @ T_s_p

    lm_f = {
        "medial_epicondyle": femur[np.argmin(femur[:, 2])],
        "lateral_epicondyle": femur[np.argmax(femur[:, 2])],
    }
    mid_f = 0.5 * (lm_f["medial_epicondyle"] + lm_f["lateral_epicondyle"])
    lm_f["hip_centre"] = mid_f + np.array([0.0, 400.0, 0.0])
    top = tibia[:, 1].max()
    prox = tibia[tibia[:, 1] > top - 15.0]
    band = tibia[(tibia[:, 1] < top - 15.0) & (tibia[:, 1] > top - 45.0)]
    lm_t = {
        "medial_condyle": prox[np.argmin(prox[:, 2])],
        "lateral_condyle": prox[np.argmax(prox[:, 2])],
        "tuberosity": band[np.argmax(band[:, 0])],
    }
    mid_t = 0.5 * (lm_t["medial_condyle"] + lm_t["lateral_condyle"])
    lm_t["ankle_centre"] = mid_t - np.array([0.0, 400.0, 0.0])
    lm_p = {
        "superior": patella[np.argmax(patella[:, 1])],
        "inferior": patella[np.argmin(patella[:, 1])],
        "medial": patella[np.argmin(patella[:, 2])],
        "lateral": patella[np.argmax(patella[:, 2])],
    }
    lm_p["tendon_origin"] = lm_p["inferior"]
    landmarks = {"femur": lm_f, "tibia": lm_t, "patella": lm_p}
    try:
        from kneepipe.kinematics.acs import acs_from_landmarks

        acs = {b: acs_from_landmarks(b, landmarks[b]) for b in ("femur", "tibia", "patella")}
        acs_source = "kneepipe.kinematics.acs"
    except ImportError:
        acs = {
            "femur": _simple_acs(
                mid_f,
                lm_f["hip_centre"] - mid_f,
                lm_f["lateral_epicondyle"] - lm_f["medial_epicondyle"],
            ),
            "tibia": _simple_acs(
                mid_t,
                mid_t - lm_t["ankle_centre"],
                lm_t["lateral_condyle"] - lm_t["medial_condyle"],
            ),
            "patella": _simple_acs(
                np.mean([lm_p[k] for k in ("superior", "inferior", "medial", "lateral")], axis=0),
                lm_p["superior"] - lm_p["inferior"],
                lm_p["lateral"] - lm_p["medial"],
            ),
        }
        acs_source = "fallback (DESIGN.md construction; kneepipe.kinematics.acs not available)"

    eye = np.broadcast_to(np.eye(4), T_ft.shape)
    flex = tf_measures_from_poses(eye, T_ft, acs["femur"], acs["tibia"])[:, 0]
    i0, i1 = int(np.argmin(flex)), int(np.argmax(flex))
    ml_dir = lm_f["lateral_epicondyle"] - lm_f["medial_epicondyle"]
    ml_dir = ml_dir / np.linalg.norm(ml_dir)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        try:
            axes = _axes_trochlea(femur_m, patella_m, tibia_m, T_fp, T_ft, i0, i1, ml_dir)
            axes_source = (
                "kneepipe.trochlea (contact regions at the two calibration frames, "
                "gap margin 2.5 mm; hinge = their union)"
            )
        except (ImportError, ValueError) as exc:
            sub = mesh("femur_subchondral_bone.stl")[0]
            axes = _axes_simple(sub, patella, T_fp, i0, i1)
            axes_source = f"fallback gap-selected cylinder fits ({type(exc).__name__}: {exc})"
    return {
        "T_femur_tibia": T_ft,
        "T_femur_patella": T_fp,
        "tf_flexion_deg": flex,
        "i_ext": i0,
        "i_flex": i1,
        "landmarks": landmarks,
        "acs": acs,
        "axes": axes,
        "acs_source": acs_source,
        "axes_source": axes_source,
    }


def real_knee_report(root: Path = REAL_KNEE, inputs: dict | None = None) -> dict:
    """Calibrate on the extreme-flexion frames; errors of the patella at the other frames.

    The requested comparison is ``int-hinge`` and ``int-ma`` (TF error removed). When the
    condylar axes could be fitted the four models with a hinge or moving-axis TF are printed too
    (their TF error then adds to the PF error). ``ma(fixedC)`` is the PF moving axis with the
    offset fixed at the extension frame (``moving_axis_offset='fixed'``, research §1.3 Option A):
    only the extension frame is reproduced, so it shows what the moving AXIS itself predicts,
    without the two-pose anchoring.
    """
    inp = real_knee_inputs(root) if inputs is None else inputs
    flex = inp["tf_flexion_deg"]
    n = flex.size
    names = tuple(f"f{k:02d}" for k in range(n))
    data = CalibrationData(
        pose_names=names,
        tf_flexion_deg=flex,
        T_femur_tibia=inp["T_femur_tibia"],
        T_femur_patella=inp["T_femur_patella"],
        extension_pose=names[inp["i_ext"]],
        flexion_pose=names[inp["i_flex"]],
        T_femur_acs=inp["acs"]["femur"],
        T_tibia_acs=inp["acs"]["tibia"],
        T_patella_acs=inp["acs"]["patella"],
        landmarks=inp["landmarks"],
        axes=inp["axes"],
        subject="lenhart2015",
    )
    # TF interpolated through every measured tibia pose (distinct flexions; repeated cycles give
    # near-equal ones, of which the first is kept).
    order = np.argsort(flex, kind="stable")
    keep = order[np.concatenate([[True], np.diff(flex[order]) > 1e-3])]
    tf_int = TFInterpolated(flex[keep], inp["T_femur_tibia"][keep], [names[k] for k in keep])
    tfs = {"int": tf_int}
    if "tf_extension" in inp["axes"] and "tf_flexion" in inp["axes"]:
        tfs["hinge"] = TFHinge.calibrate(data)
        tfs["ma"] = TFMovingAxis.calibrate(data)
    pfs = {
        "hinge": PFHinge.calibrate(data),
        "ma": PFMovingAxis.calibrate(data),
        # Option A: offset fixed at the extension frame, so the flexion frame is predicted too.
        "ma(fixedC)": PFMovingAxis.calibrate(data, moving_axis_offset="fixed"),
    }
    others = np.array([k for k in range(n) if k not in (inp["i_ext"], inp["i_flex"])])
    th = flex[others]
    eye = np.broadcast_to(np.eye(4), (others.size, 4, 4))
    measured = pf_measures_from_poses(
        eye, inp["T_femur_patella"][others], data.T_femur_acs, data.T_patella_acs
    )
    L = tendon_length_from_poses(
        inp["T_femur_patella"],
        inp["T_femur_tibia"],
        inp["landmarks"]["patella"]["tendon_origin"],
        inp["landmarks"]["tibia"]["tuberosity"],
    )
    print(
        f"\nreal knee (Lenhart 2015 dynamic MRI, passive trial): {n} frames (the header says "
        f"nRows=48), TF flexion {flex.min():.1f}..{flex.max():.1f} deg; calibration frames "
        f"{names[inp['i_ext']]} ({flex[inp['i_ext']]:.1f} deg) and {names[inp['i_flex']]} "
        f"({flex[inp['i_flex']]:.1f} deg); {others.size} predicted frames"
    )
    print(f"  ACS: {inp['acs_source']}")
    print(f"  axes: {inp['axes_source']}")
    z_f = data.T_femur_acs[:3, 2]
    for name, (m, lat) in inp["axes"].items():
        d = (lat - m) / np.linalg.norm(lat - m)
        ang = np.degrees(np.arccos(np.clip(d @ z_f, -1, 1)))
        centre = np.round(0.5 * (m + lat), 1)
        print(f"    {name:13s} centre {centre} mm, {ang:5.1f} deg from femur z")
    print(
        f"  measured tendon length (apex -> tuberosity): {L.min():.2f}..{L.max():.2f} mm "
        f"(SD {L.std():.2f} mm); TF INT knots: {keep.size}"
    )
    result = {"n_frames": n, "flexion_range_deg": [float(flex.min()), float(flex.max())]}
    print(
        "  errors model - measured at the predicted frames (ml ap si mm; flexion rotation "
        "tilt deg):"
    )
    print("  model           stat " + " ".join(f"{m:>9s}" for m in PF_MEASURES))
    for tf_name in ("int", "ma", "hinge"):
        if tf_name not in tfs:
            continue
        T_ft = tfs[tf_name].pose(th)
        for pf_name, pf in pfs.items():
            label = f"{tf_name}-{pf_name}"
            T_fp = pf.pose(th, T_ft, on_no_root="nan")
            ok = np.all(np.isfinite(T_fp), axis=(1, 2))
            pred = pf_measures_from_poses(
                eye[ok], T_fp[ok], data.T_femur_acs, data.T_patella_acs, check=False
            )
            err = pred - measured[ok]
            rmse = np.sqrt(np.mean(err**2, axis=0))
            mean = err.mean(axis=0)
            result[label] = {
                "rmse": dict(zip(PF_MEASURES, rmse.tolist(), strict=True)),
                "mean": dict(zip(PF_MEASURES, mean.tolist(), strict=True)),
                "n_no_root": int((~ok).sum()),
            }
            note = "" if ok.all() else f"   ({(~ok).sum()} frames without a tendon root)"
            print(f"  {label:15s} RMSE " + " ".join(f"{v:9.2f}" for v in rmse) + note)
            print(f"  {'':15s} mean " + " ".join(f"{v:9.2f}" for v in mean))
            print(f"  {'':15s} max  " + " ".join(f"{v:9.2f}" for v in np.abs(err).max(axis=0)))
    span = measured.max(axis=0) - measured.min(axis=0)
    print("  measured range       " + " ".join(f"{v:9.2f}" for v in span))
    result["measured_range"] = dict(zip(PF_MEASURES, span.tolist(), strict=True))
    return result


def main() -> None:
    speed_report()
    synthetic_truth_report()
    if (REAL_KNEE / "dynamic_mri" / "passive_body_transformations.sto").is_file():
        real_knee_report(REAL_KNEE)
    else:
        print("\nreal knee: ../shared/real-geometry/opensim-jam-lenhart2015 not available, skipped")


if __name__ == "__main__":
    main()
