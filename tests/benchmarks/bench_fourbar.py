"""Benchmark: the crossed four-bar TF model's prior weight, identifiability and TF accuracy.

Usage::

    kneepipe synth --subjects 20 --seed 11 /tmp/fb_synth11        # once (about 10 min)
    python tests/benchmarks/bench_fourbar.py /tmp/fb_synth11

Without an argument only the model-test subjects (:func:`kneepipe.models.synthetic.
synthetic_subject`, seeds 0-7) are used. For a synthetic cohort the TRUE poses
(``truth/poses.json``) and landmarks are read (no registration: this measures the model, not
the pipeline), the tibia pose of every pose perturbed by registration-like noise (0.3 mm and
0.3 deg per axis, fixed seed) before calibration, and the errors taken against the noise-free
truth. Printed:

1. the prior sweep of ``fourbar`` (placement x weight): leave-one-pose-out error of the tibia
   ACS origin
   (3-D, mm) at the evaluation poses, pooled RMS, and the number of subjects whose fitted
   linkage is undefined (does not close or cross over -10..120 deg);
2. identifiability: the singular values (mm per mm) of the data Jacobian at the chosen weight,
   for the all-poses fit (4 poses besides EOS_0: 8 residuals) and a leave-one-out fit (3 poses:
   6 residuals), median over subjects, and how many exceed 0.1;
3. every TF model against the truth at the evaluation poses (leave-one-pose-out where the model
   says so): RMSE of the Grood & Suntay TF measures and of the tibia-origin position.

Reported as measured, not tuned.
"""

from __future__ import annotations

import os

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import json
import sys
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from kneepipe.geometry.transforms import invert_transform, make_transform
from kneepipe.io.opensim_knee import read_knee_translation_splines
from kneepipe.kinematics.acs import acs_from_landmarks
from kneepipe.kinematics.jcs import TF_MEASURES, tf_flexion_deg, tf_measures_from_poses
from kneepipe.models import ModelError, build_tf_model
from kneepipe.models.base import CalibrationData
from kneepipe.models.fourbar import FOURBAR_PRIOR_WEIGHT
from kneepipe.models.synthetic import synthetic_subject

POSES = ("EOS_0", "EOS_20", "EOS_45", "EOS_60", "EOS_90")
WEIGHTS = (0.0, 0.003, 0.01, 0.03, 0.1, 0.3, 1.0, 1e3)
PLACEMENTS = ("centre", "epicondyles")
TF_IDS = ("hinge", "fha", "fhas", "mfha", "int", "delp", "fourbar")
GAIT2392 = (Path(__file__).resolve().parents[3] / "shared" / "opensim-models" / "models"
            / "gait2392_thelen2003muscle.osim")
NOISE_MM, NOISE_DEG = 0.3, 0.3


def _noisy(T: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    R = Rotation.from_rotvec(np.radians(rng.normal(0.0, NOISE_DEG, 3))).as_matrix()
    return T @ make_transform(R, rng.normal(0.0, NOISE_MM, 3))


def cohort_subjects(root: Path) -> list[tuple[CalibrationData, np.ndarray]]:
    """(calibration data with noisy tibia poses, true T_femur_tibia (5, 4, 4)) per subject."""
    rng = np.random.default_rng(2026)
    out = []
    for sdir in sorted((root / "subjects").iterdir()):
        poses = json.loads((sdir / "truth" / "poses.json").read_text())
        lm = json.loads((sdir / "truth" / "landmarks.json").read_text())["landmarks"]
        lm = {b: {k: np.asarray(v, dtype=float) for k, v in d.items()} for b, d in lm.items()}
        acs = {b: acs_from_landmarks(b, lm[b]) for b in ("femur", "tibia", "patella")}
        T_ft = np.stack([invert_transform(np.asarray(poses[p]["femur"]))
                         @ np.asarray(poses[p]["tibia"]) for p in POSES])
        T_fp = np.stack([invert_transform(np.asarray(poses[p]["femur"]))
                         @ np.asarray(poses[p]["patella"]) for p in POSES])
        T_meas = np.stack([_noisy(T, rng) for T in T_ft])
        data = CalibrationData(
            pose_names=POSES, tf_flexion_deg=tf_flexion_deg(T_meas, acs["femur"], acs["tibia"]),
            T_femur_tibia=T_meas, T_femur_patella=T_fp, extension_pose="EOS_0",
            flexion_pose="EOS_90", T_femur_acs=acs["femur"], T_tibia_acs=acs["tibia"],
            T_patella_acs=acs["patella"], landmarks=lm, axes={}, subject=sdir.name,
        )
        out.append((data, T_ft))
    return out


def model_test_subjects(seeds: range = range(8)) -> list[tuple[CalibrationData, np.ndarray]]:
    """The model tests' subjects (measured TF poses = truth)."""
    out = []
    for seed in seeds:
        data, _ = synthetic_subject(seed, subject=f"SYN{seed}")
        out.append((data, data.T_femur_tibia.copy()))
    return out


def loo_errors(model, data: CalibrationData, T_true: np.ndarray) -> tuple[np.ndarray, ...]:
    """At each evaluation pose: (TF measure errors (6,), tibia-origin error (3,) mm)."""
    meas, orig = [], []
    o_t = data.T_tibia_acs[:, 3]
    for p in data.evaluation_pose_names:
        i = data.index(p)
        th = data.tf_flexion_deg[i : i + 1]
        T = model.without_pose(p).pose(th)[0]
        eye = np.eye(4)[None]
        got = tf_measures_from_poses(eye, T[None], data.T_femur_acs, data.T_tibia_acs)[0]
        want = tf_measures_from_poses(eye, T_true[i][None], data.T_femur_acs,
                                      data.T_tibia_acs)[0]
        meas.append(got - want)
        orig.append((T @ o_t - T_true[i] @ o_t)[:3])
    return np.array(meas), np.array(orig)


def weight_sweep(subjects, label: str) -> dict[tuple[str, float], float]:
    print(f"\nfourbar prior-weight sweep ({label}, {len(subjects)} subjects): leave-one-pose-out "
          "tibia-origin error at the evaluation poses")
    print("  prior placed  weight    RMS 3-D (mm)   median (mm)   max (mm)   data RMS all-poses "
          "fit (mm)  undefined")
    out = {}
    for placement, w in ((p, w) for p in PLACEMENTS for w in WEIGHTS):
        errs, fit_rms, bad = [], [], 0
        for data, T_true in subjects:
            try:
                m = build_tf_model("fourbar", data, fourbar_prior_weight=w,
                                   fourbar_prior_placement=placement)
            except ModelError:
                bad += 1
                continue
            errs.append(np.linalg.norm(loo_errors(m, data, T_true)[1], axis=1))
            fit_rms.append(m.full.rms_mm)
        e = np.concatenate(errs) if errs else np.array([np.nan])
        out[placement, w] = rms = float(np.sqrt(np.mean(e**2)))
        print(f"  {placement:12s} {w:7g}  {rms:10.2f}    {np.median(e):10.2f}   {e.max():8.2f}   "
              f"{np.median(fit_rms) if fit_rms else np.nan:12.2f}                   {bad}",
              flush=True)
    return out


def identifiability(subjects, weight: float) -> None:
    sv_all, sv_loo = [], []
    for data, _ in subjects:
        try:
            m = build_tf_model("fourbar", data, fourbar_prior_weight=weight)
        except ModelError:
            continue
        sv_all.append(m.full.singular_values)
        sv_loo.append(next(iter(m.held_out.values())).singular_values)
    for name, sv in (("all poses (8 residuals)", sv_all), ("leave-one-out (6 residuals)", sv_loo)):
        s = np.median(np.array(sv), axis=0)
        n = np.sum(np.array(sv) > 0.1, axis=1)
        print(f"  {name:28s} median singular values (mm/mm): "
              + " ".join(f"{v:.3g}" for v in s)
              + f"; > 0.1: {int(np.min(n))}-{int(np.max(n))} of 8")


def tf_model_table(subjects, label: str, weight: float) -> None:
    options = {"fourbar_prior_weight": weight}
    if GAIT2392.is_file():
        options["knee_splines"] = read_knee_translation_splines(GAIT2392)
    print(f"\nTF models against the truth ({label}; evaluation poses, leave-one-pose-out where "
          "the model says so): RMSE")
    print("  model     " + " ".join(f"{m:>10s}" for m in TF_MEASURES) + "   origin mm   n")
    for tf in TF_IDS:
        meas, orig, n = [], [], 0
        for data, T_true in subjects:
            try:
                m = build_tf_model(tf, data, **options)
            except ModelError:
                continue
            a, b = loo_errors(m, data, T_true)
            meas.append(a)
            orig.append(np.linalg.norm(b, axis=1))
            n += 1
        if not meas:
            print(f"  {tf:9s} (undefined or missing inputs)")
            continue
        r = np.sqrt(np.mean(np.concatenate(meas) ** 2, axis=0))
        o = np.sqrt(np.mean(np.concatenate(orig) ** 2))
        print(f"  {tf:9s} " + " ".join(f"{v:10.2f}" for v in r) + f"   {o:9.2f}  {n}")


def main() -> None:
    sets = [("model-test subjects, seeds 0-7, no noise", model_test_subjects())]
    if len(sys.argv) > 1:
        root = Path(sys.argv[1])
        sets.append((f"synthetic cohort {root.name}, true poses + {NOISE_MM} mm / "
                     f"{NOISE_DEG} deg noise", cohort_subjects(root)))
    for label, subjects in sets:
        weight_sweep(subjects, label)
        print(f"identifiability at weight {FOURBAR_PRIOR_WEIGHT:g} ({label}):")
        identifiability(subjects, FOURBAR_PRIOR_WEIGHT)
        tf_model_table(subjects, label, FOURBAR_PRIOR_WEIGHT)


if __name__ == "__main__":
    main()
