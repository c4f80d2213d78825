"""Time per MocoInverse solve of one steady recumbent-pedaling cycle, per knee model.

Usage: ``python tests/benchmarks/bench_pedal.py [GAIT2392.osim] [--mesh S] [--knee K ...]
[--muscles all|few] [--csv OUT]`` (default: ../shared/opensim-models' generic gait2392, the
full 39 muscles per leg, the default mesh interval of :class:`SolverSettings` (0.02 s), every
knee model of :data:`KNEE_MODELS`). Prints, per knee model: the wall time of the Moco solve
(s), IPOPT's iterations and status, the largest equation-of-motion residual from OpenSim's
forward dynamics (N m), the largest reserve torque (N m) and the mean pedal power over the cycle
(W, against the crank load's 250 W). Needs OpenSim; set OMP_NUM_THREADS=1 on a shared machine.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(REPO))

from kneepipe.gait.osim_models import load_model  # noqa: E402
from kneepipe.pedal.kinematics import assemble_cycle  # noqa: E402
from kneepipe.pedal.model import (  # noqa: E402
    KNEE_MODELS,
    LEG_MUSCLES,
    CrankLoad,
    KneeSpec,
    SeatGeometry,
    build_pedal_model,
)
from kneepipe.pedal.solve import SolverSettings, solve_cycle  # noqa: E402

GAIT2392 = REPO.parent / "shared" / "opensim-models" / "models" / "gait2392_thelen2003muscle.osim"
FEW = ("glut_max2", "iliacus", "vas_int", "bifemsh", "soleus", "tib_ant")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("model", nargs="?", type=Path, default=GAIT2392)
    ap.add_argument("--mesh", type=float, default=SolverSettings().mesh_interval_s)
    ap.add_argument("--knee", action="append", choices=KNEE_MODELS)
    ap.add_argument("--muscles", choices=("all", "few"), default="all")
    ap.add_argument("--csv", type=Path, default=None, help="write each solution's table here")
    args = ap.parse_args(argv)
    base = load_model(args.model)
    seat, load = SeatGeometry(), CrankLoad()
    settings = SolverSettings(mesh_interval_s=args.mesh)
    muscles = LEG_MUSCLES if args.muscles == "all" else FEW
    crank = np.arange(-settings.margin_deg, 360.0 + settings.margin_deg + 1e-9, settings.step_deg)
    print(
        f"{len(muscles)} muscles per leg, mesh interval {args.mesh:g} s "
        f"({round(load.period_s / args.mesh)} intervals), {load.power_w:g} W at "
        f"{load.cadence_rpm:g} rpm"
    )
    print(
        f"{'knee':<8} {'solve s':>8} {'iter':>5} {'status':<22} {'resid Nm':>9} "
        f"{'reserve Nm':>10} {'power W':>8}"
    )
    for knee in args.knee or KNEE_MODELS:
        t0 = time.perf_counter()
        model = build_pedal_model(base, KneeSpec(knee), seat, load, muscles)
        cycle = assemble_cycle(model, seat, crank)
        prep = time.perf_counter() - t0
        sol = solve_cycle(model, cycle, load, settings)
        t = sol.table
        power = (t["pedal_r_tangential"] + t["pedal_l_tangential"]).iloc[:-1].mean()
        power *= seat.crank_length_m * load.omega_rad_s
        print(
            f"{knee:<8} {sol.seconds:8.1f} {sol.iterations:5d} {sol.status:<22} "
            f"{sol.max_residual():9.3g} {sol.max_reserve():10.3g} {power:8.1f}"
            f"   (model + kinematics {prep:.1f} s)",
            flush=True,
        )
        if args.csv is not None:
            args.csv.mkdir(parents=True, exist_ok=True)
            t.to_csv(args.csv / f"pedal_{knee}.csv", index=False)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
