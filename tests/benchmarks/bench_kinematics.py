"""Benchmark: six PF measures for 1,000,000 pose pairs on one core.

Run ``.venv/bin/python benchmarks/bench_kinematics.py`` (``make bench``). Prints the wall time of
:func:`kneepipe.kinematics.pf_measures_from_poses` (first call, then best of 3 with and without
input validation), of the femur-axes reading of the PF translations (``translations="femur"``),
of the TF forward and of the PF inverse. Not a timed test; the target is well
under 1 s for the forward call.
"""

from __future__ import annotations

import os

# One core: set before numpy is imported so BLAS/OpenMP pools start single-threaded.
os.environ["OMP_NUM_THREADS"] = "1"
os.environ["OPENBLAS_NUM_THREADS"] = "1"
os.environ["MKL_NUM_THREADS"] = "1"

import time

import numpy as np

from kneepipe.geometry.transforms import make_transform
from kneepipe.kinematics.jcs import (
    matrix_from_cardan_zxy,
    pf_measures_from_poses,
    pose_from_pf_measures,
    tf_measures_from_poses,
)

N = 1_000_000


def _random_poses(rng: np.random.Generator, n: int) -> np.ndarray:
    ang = rng.uniform(-np.pi / 2.2, np.pi / 2.2, size=(n, 3))
    R = matrix_from_cardan_zxy(ang[:, 0], ang[:, 1], ang[:, 2])
    return make_transform(R, rng.uniform(-100.0, 100.0, size=(n, 3)))


def _best_of(fn, repeat: int = 3) -> float:
    best = np.inf
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best


def main() -> None:
    rng = np.random.default_rng(0)
    T_world_femur = _random_poses(rng, N)
    T_world_patella = _random_poses(rng, N)
    T_femur_acs = _random_poses(rng, 1)[0]
    T_patella_acs = _random_poses(rng, 1)[0]

    t0 = time.perf_counter()
    pf_measures_from_poses(T_world_femur, T_world_patella, T_femur_acs, T_patella_acs)
    t_cold = time.perf_counter() - t0
    t_fast = _best_of(
        lambda: pf_measures_from_poses(
            T_world_femur, T_world_patella, T_femur_acs, T_patella_acs, check=False
        )
    )
    t_checked = _best_of(
        lambda: pf_measures_from_poses(T_world_femur, T_world_patella, T_femur_acs, T_patella_acs)
    )
    t_femur = _best_of(
        lambda: pf_measures_from_poses(
            T_world_femur, T_world_patella, T_femur_acs, T_patella_acs, translations="femur"
        )
    )
    q = pf_measures_from_poses(T_world_femur, T_world_patella, T_femur_acs, T_patella_acs)
    ok = np.isfinite(q).all(axis=1)
    t_tf = _best_of(
        lambda: tf_measures_from_poses(T_world_femur, T_world_patella, T_femur_acs, T_patella_acs)
    )
    t_inv = _best_of(
        lambda: pose_from_pf_measures(
            q[ok], T_world_femur[ok], T_femur_acs, T_patella_acs, check=False
        ),
        repeat=2,
    )
    print(f"pf_measures_from_poses, {N:,} pose pairs, 1 thread:")
    print(f"  first call  : {t_cold:6.3f} s  (check=True, cold memory)")
    print(f"  check=False : {t_fast:6.3f} s  ({t_fast / N * 1e9:5.0f} ns/pair)")
    print(f"  check=True  : {t_checked:6.3f} s  ({t_checked / N * 1e9:5.0f} ns/pair)")
    print(
        f"  femur axes  : {t_femur:6.3f} s  ({t_femur / N * 1e9:5.0f} ns/pair, check=True,"
        " translations='femur')"
    )
    print(f"tf_measures_from_poses, check=True: {t_tf:6.3f} s")
    print(f"pose_from_pf_measures, {int(ok.sum()):,} poses, check=False: {t_inv:6.3f} s")


if __name__ == "__main__":
    main()
