"""How far a last-bit change of the inputs moves the registration (printed, not a test).

Usage::

    python tests/benchmarks/bench_numerical_stability.py [STUDY.yaml] [--subjects S01,S02]
        [--seeds 2] [--eps-mm 1e-9]

Default study: the committed sample (configs/sample-study.yaml); its ``import`` stage must have
run (``make demo``). Every bone of every active pose is registered as ``kneepipe register`` does
(study settings; no neighbouring-pose candidate), then again with every traced point moved by
``eps-mm`` times a standard normal draw (``--seeds`` draws). A perturbation of 1e-9 mm is far
below anything the inputs determine, so a well-determined fit returns the same pose to within
its convergence tolerance (0.01 mm); any larger movement is numerical path dependence
(docs/numerics.md).

Printed per bone: the median, 90th percentile and maximum over bone-poses of the largest
movement over the draws (mTRE between the unperturbed and the perturbed pose, mm, over the
canonical mesh's vertices; rotation angle, deg), for the stage's fit and for the independent-error
fit alone (before the correlated re-fit), and the number of bone-poses that moved more than
0.01 mm.
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[_var] = "1"

import argparse  # noqa: E402
import dataclasses  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

REPO = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(REPO))

import kneepipe  # noqa: E402, F401  (before numpy: pins the floating-point kernels)

# isort: split
import numpy as np  # noqa: E402

from kneepipe.config import BONES, VIEWS, load_config  # noqa: E402
from kneepipe.geometry.projection import projection_from_geometry  # noqa: E402
from kneepipe.geometry.transforms import rotation_angle_rad  # noqa: E402
from kneepipe.paths import StudyPaths  # noqa: E402
from kneepipe.registration import ViewData, refine_correlated  # noqa: E402
from kneepipe.stages import register as stage  # noqa: E402

MOVED_MM = 0.01


def _mtre(V: np.ndarray, Ta: np.ndarray, Tb: np.ndarray) -> float:
    a = V @ Ta[:3, :3].T + Ta[:3, 3]
    b = V @ Tb[:3, :3].T + Tb[:3, 3]
    return float(np.mean(np.linalg.norm(a - b, axis=1)))


def _angle_deg(Ta: np.ndarray, Tb: np.ndarray) -> float:
    return float(np.rad2deg(rotation_angle_rad(Ta[:3, :3].T @ Tb[:3, :3])))


def _perturbed(views: list[ViewData], eps_mm: float, seed: int) -> list[ViewData]:
    rng = np.random.default_rng(seed)
    out = []
    for v in views:
        q = v.points_uv_mm + eps_mm * rng.standard_normal(v.points_uv_mm.shape)
        out.append(dataclasses.replace(v, points_uv_mm=q, _cache={}))
    return out


def _both_fits(smesh, views, reg) -> tuple[np.ndarray, np.ndarray]:
    """(independent-error fit, the stage's fit) poses."""

    ind = stage._register_independent(smesh, views, reg)
    if not reg.estimate_outline_error or reg.outline_error_correlation_mm > 0:
        return ind.T_world_bone, ind.T_world_bone
    fine = refine_correlated(
        smesh, views, ind.T_world_bone, options=stage._refine_options(reg), residuals=ind.residuals
    )
    return ind.T_world_bone, fine.T_world_bone


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("study", nargs="?", default=str(REPO / "configs" / "sample-study.yaml"))
    ap.add_argument("--subjects", default=None, help="comma-separated ids (default: all)")
    ap.add_argument("--seeds", type=int, default=2)
    ap.add_argument("--eps-mm", type=float, default=1e-9)
    args = ap.parse_args()
    cfg = load_config(args.study)
    paths = StudyPaths.from_config(cfg)
    subjects = args.subjects.split(",") if args.subjects else cfg.subject_ids()
    proj = {v: projection_from_geometry(v, getattr(cfg.imaging, v)) for v in VIEWS}
    moved: dict[str, dict[str, list[tuple[float, float]]]] = {
        b: {"stage": [], "independent": []} for b in BONES
    }
    t0 = time.process_time()
    for s in subjects:
        if not paths.canonical_outlines(s).is_file():
            sys.exit(f"{paths.canonical_outlines(s)} missing: run `kneepipe import` first")
        outlines = stage._load_outlines(paths.canonical_outlines(s))
        for bone in BONES:
            smesh = stage._load_mesh(paths.canonical_mesh(s, bone))
            for pose in cfg.active_poses:
                views, _ = stage._views_for(
                    outlines, pose, bone, proj, cfg.registration.point_spacing_mm
                )
                if not views:
                    continue
                base = _both_fits(smesh, views, cfg.registration)
                worst = {"independent": (0.0, 0.0), "stage": (0.0, 0.0)}
                for seed in range(1, args.seeds + 1):
                    pert = _both_fits(smesh, _perturbed(views, args.eps_mm, seed), cfg.registration)
                    for key, Ta, Tb in (
                        ("independent", base[0], pert[0]),
                        ("stage", base[1], pert[1]),
                    ):
                        m, a = _mtre(smesh.vertices, Ta, Tb), _angle_deg(Ta, Tb)
                        worst[key] = (max(worst[key][0], m), max(worst[key][1], a))
                for key, w in worst.items():
                    moved[bone][key].append(w)
    cpu = time.process_time() - t0
    print(
        f"Registration moved by a {args.eps_mm:g} mm perturbation of the traced points "
        f"({cfg.study}: {len(subjects)} subjects, {args.seeds} draws; largest movement per "
        f"bone-pose; mTRE mm / rotation deg):"
    )
    print(f"{'bone':8s} {'fit':12s} {'n':>3s} {'median':>15s} {'p90':>15s} {'max':>15s}  moved")
    for bone in BONES:
        for key in ("independent", "stage"):
            x = np.asarray(moved[bone][key])
            if not len(x):
                continue
            med, p90, mx = (np.median(x, axis=0), np.percentile(x, 90, axis=0), x.max(axis=0))
            n_moved = int(np.sum(x[:, 0] > MOVED_MM))
            print(
                f"{bone:8s} {key:12s} {len(x):3d} {med[0]:7.3f} / {med[1]:5.2f} "
                f"{p90[0]:7.3f} / {p90[1]:5.2f} {mx[0]:7.3f} / {mx[1]:5.2f}  "
                f"{n_moved} > {MOVED_MM} mm"
            )
    x = np.asarray(moved["patella"]["stage"])
    if len(x):
        print(
            f"FIGURE: registration path dependence, patella, largest movement by a "
            f"{args.eps_mm:g} mm input change ({cfg.study}) | {x[:, 0].max():.2f} mm mTRE / "
            f"{x[:, 1].max():.2f} deg"
        )
    print(f"CPU {cpu:.0f} s (one core)")


if __name__ == "__main__":
    main()
