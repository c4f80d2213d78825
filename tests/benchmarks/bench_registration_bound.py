"""Information bound of outline registration under the synthetic noise model (printed, not a test).

How accurately can ANY unbiased estimator recover a bone pose from two traced outlines whose
error follows the synthetic cohort's segmentation model? At each true pose of a cohort this
prints, per bone, the error distribution of

* ``bound``: the Cramer-Rao bound, ``P = (sum_views J^T Sigma^-1 J)^-1``, what generalised least
  squares with the generator's own error model reaches in the linear regime, for the points the
  stage fits (resampled every ``registration.point_spacing_mm``) and for every traced point
  (the generator's ``spacing_mm``, 0.5 mm: the information in the data);
* ``LS``: the sandwich covariance ``(J^T J)^-1 J^T Sigma J (J^T J)^-1`` of least squares that
  treats the errors as independent (the first fit of ``kneepipe register``): a check of the
  error model, to compare with the measured errors of that fit;
* the measured errors of the stage's own fit started from the true pose
  (:func:`kneepipe.registration.refine_pose` then
  :func:`kneepipe.registration.refine_correlated`, study.yaml defaults), and of the
  independent-error fit alone.

Usage::

    python tests/benchmarks/bench_registration_bound.py [COHORT] [--subjects N]

COHORT is a study folder holding ``study.yaml`` and ``subjects/<id>/{eos,mri,truth}``
(default: data-samples). Outlines are read as ``kneepipe register`` reads them (resampled every
``registration.point_spacing_mm``); the second bound resamples them at the traced spacing.

Model. ``J`` (mm / rad, mm / mm) is the Jacobian of the point-to-outline residuals at the true pose
(:func:`kneepipe.registration.cost.outline_residuals`, increment ``(omega, nu)`` about the bone
centroid). ``Sigma`` is the covariance of the traced points' normal offsets under the
generator's :class:`kneepipe.synth.imaging.NoiseModel` (:meth:`~NoiseModel.offset_covariance`,
checked against the generator's draws in tests/synth/test_imaging.py), with arc distances along
the traced polylines (a missing stretch bridged by its chord; the patella's outline wraps).
Errors are drawn from ``N(0, P)`` (400 per bone-pose) and summarised as the registration
benchmark's figures: mTRE = mean vertex displacement (mm, first order), rotation = ``|omega|``
(deg); median and 95th percentile over all draws of all bone-poses. Pixel quantisation enters
as its variance only (it is not Gaussian). It is a bound for unbiased estimators; a prior (e.g.
a kinematic one, which registration does not use) could beat it.
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMEXPR_NUM_THREADS"):
    os.environ[_var] = "1"

import argparse  # noqa: E402
import json  # noqa: E402
import sys  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402
import trimesh  # noqa: E402

REPO = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(REPO))
sys.path.insert(0, str(REPO / "tests" / "registration"))
sys.path.insert(0, str(REPO / "tests" / "benchmarks"))

from bench_registration import BONES, TARGETS  # noqa: E402  (issue 6 targets, one place)
from synthetic_bones import mtre_mm, rotation_error_deg  # noqa: E402

from kneepipe.config import load_config  # noqa: E402
from kneepipe.geometry.projection import projection_from_geometry  # noqa: E402
from kneepipe.geometry.silhouette import SilhouetteMesh  # noqa: E402
from kneepipe.registration import (  # noqa: E402
    RefineOptions,
    ViewData,
    refine_correlated,
    refine_pose,
    view_from_polylines,
)
from kneepipe.registration.cost import outline_residuals  # noqa: E402
from kneepipe.synth.imaging import NoiseModel  # noqa: E402

DRAWS = 400


def outline_error_covariance(view: ViewData, noise: NoiseModel) -> np.ndarray:
    """Covariance (n, n) (mm^2) of a view's traced points' normal offsets under ``noise``.

    Arc positions along the traced polylines in order, a missing stretch bridged by its chord.
    """
    P = view.points_uv_mm
    arc = np.r_[0.0, np.cumsum(np.linalg.norm(np.diff(P, axis=0), axis=1))]
    perimeter = arc[-1] + float(np.linalg.norm(P[0] - P[-1])) if view.closed else None
    return noise.offset_covariance(arc, perimeter)


def pose_covariances(
    sm: SilhouetteMesh, views: list[ViewData], T: np.ndarray, noise: NoiseModel
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Cramer-Rao bound and independent-LS sandwich covariance (6, 6) at pose ``T``, and the centre.

    Parameters are ``(omega (rad), nu (mm))`` about the bone centroid (world frame).
    """
    c = T[:3, :3] @ sm.centre + T[:3, 3]
    res = outline_residuals(sm, T, views, c)
    F, A, B = np.zeros((6, 6)), np.zeros((6, 6)), np.zeros((6, 6))
    for view, sl in zip(views, res.view_slices, strict=True):
        J, S = res.J[sl], outline_error_covariance(view, noise)
        F += J.T @ np.linalg.solve(S, J)
        A += J.T @ J
        B += J.T @ S @ J
    Ai = np.linalg.inv(A)
    return np.linalg.inv(F), Ai @ B @ Ai, c


def error_draws(
    P: np.ndarray, vertices_world: np.ndarray, centre: np.ndarray, rng: np.random.Generator
) -> tuple[np.ndarray, np.ndarray]:
    """mTRE (mm) and rotation error (deg) of ``DRAWS`` pose errors drawn from ``N(0, P)``."""
    d = rng.multivariate_normal(np.zeros(6), P, size=DRAWS)
    X = vertices_world - centre
    disp = np.cross(d[:, None, :3], X[None]) + d[:, None, 3:]
    return np.linalg.norm(disp, axis=2).mean(axis=1), np.degrees(np.linalg.norm(d[:, :3], axis=1))


def _line(name: str, mt: np.ndarray, rot: np.ndarray) -> str:
    return (
        f"  {name:22s} mTRE median {np.median(mt):6.3f} p95 {np.percentile(mt, 95):6.3f} mm | "
        f"rotation median {np.median(rot):6.3f} p95 {np.percentile(rot, 95):6.3f} deg"
    )


def main() -> None:
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("cohort", nargs="?", type=Path, default=REPO / "data-samples")
    ap.add_argument("--subjects", type=int, default=0, help="first N subjects only (0 = all)")
    ap.add_argument("--seed", type=int, default=0)
    a = ap.parse_args()
    cfg = load_config(a.cohort / "study.yaml", check_files=False)
    reg = cfg.registration
    proj = {v: projection_from_geometry(v, getattr(cfg.imaging, v)) for v in ("frontal", "lateral")}
    noise = NoiseModel()
    rng = np.random.default_rng(a.seed)
    keys = ("bound_all", "bound", "ls", "fit_ind", "fit_stage")
    out = {b: {k: ([], []) for k in keys} for b in BONES}
    subjects = sorted(p for p in (a.cohort / "subjects").iterdir() if (p / "eos").is_dir())
    subjects = subjects[: a.subjects] if a.subjects else subjects
    options = RefineOptions(robust_scale_mm=reg.robust_scale_mm, tolerance_mm=reg.tolerance_mm)
    for subj in subjects:
        truth = json.loads((subj / "truth" / "poses.json").read_text())
        meshes = {
            b: SilhouetteMesh.from_trimesh(
                trimesh.load(subj / "mri" / f"{b}.stl", process=False, force="mesh")
            )
            for b in BONES
        }
        for pose, bones in truth.items():
            for b, T in bones.items():
                T, sm = np.asarray(T, dtype=float), meshes[b]
                views, traced = [], []
                for v, p in proj.items():
                    doc = json.loads((subj / "eos" / pose / f"{v}_{b}.json").read_text())
                    closed = bool(doc.get("closed", False))
                    lines = doc["polylines"]
                    views.append(view_from_polylines(v, p, lines, closed, reg.point_spacing_mm))
                    traced.append(view_from_polylines(v, p, lines, closed, noise.spacing_mm))
                P_bound, P_ls, c = pose_covariances(sm, views, T, noise)
                P_all = pose_covariances(sm, traced, T, noise)[0]
                Vw = sm.vertices @ T[:3, :3].T + T[:3, 3]
                for key, P in (("bound", P_bound), ("bound_all", P_all), ("ls", P_ls)):
                    mt, rot = error_draws(P, Vw, c, rng)
                    out[b][key][0].append(mt)
                    out[b][key][1].append(rot)
                ind = refine_pose(sm, views, T, options=options)
                fin = refine_correlated(
                    sm, views, ind.T_world_bone, options=options, residuals=ind.residuals
                )
                for key, r in (("fit_ind", ind), ("fit_stage", fin)):
                    out[b][key][0].append([mtre_mm(sm.vertices, T, r.T_world_bone)])
                    out[b][key][1].append([rotation_error_deg(T, r.T_world_bone)])
    print(f"cohort {a.cohort} ({len(subjects)} subjects), noise model {noise.to_dict()}")
    names = {
        "bound_all": "bound, all traced pts",
        "bound": "bound, stage's points",
        "ls": "independent LS (model)",
        "fit_ind": "independent fit",
        "fit_stage": "stage fit",
    }
    for b in BONES:
        n = len(out[b]["bound"][0])
        t = TARGETS[b]
        print(f"{b} ({n} bone-poses; target median {t[0]} mm / {t[1]} deg)")
        for key in keys:
            mt, rot = out[b][key]
            print(_line(names[key], np.concatenate(mt), np.concatenate(rot)))


if __name__ == "__main__":
    main()
