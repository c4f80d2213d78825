"""MocoInverse on a tiny pedaling problem (six muscles per leg, seven mesh intervals; skips
without OpenSim or ../shared): a real dynamic solution, checked by OpenSim's forward dynamics."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

SHARED = Path(__file__).resolve().parents[2].parent / "shared" / "opensim-models"
GAIT2392 = SHARED / "models" / "gait2392_thelen2003muscle.osim"
FEW = ("glut_max2", "iliacus", "vas_int", "bifemsh", "soleus", "tib_ant")


@pytest.fixture(scope="module")
def solved():
    pytest.importorskip("opensim")
    if not GAIT2392.is_file():
        pytest.skip("../shared/opensim-models is not available")
    from kneepipe.gait.osim_models import load_model
    from kneepipe.pedal.kinematics import assemble_cycle
    from kneepipe.pedal.model import CrankLoad, KneeSpec, SeatGeometry, build_pedal_model
    from kneepipe.pedal.solve import SolverSettings, solve_cycle

    seat, load = SeatGeometry(), CrankLoad()
    model = build_pedal_model(load_model(GAIT2392), KneeSpec("contact"), seat, load, FEW)
    settings = SolverSettings(mesh_interval_s=0.1, convergence_tolerance=1e-2, step_deg=4.0)
    crank = np.arange(-settings.margin_deg, 360.0 + settings.margin_deg + 1e-9, 4.0)
    cycle = assemble_cycle(model, seat, crank)
    return solve_cycle(model, cycle, load, settings), seat, load


@pytest.mark.slow
def test_moco_converges_and_the_equations_of_motion_hold(solved) -> None:
    sol, _, _ = solved
    assert sol.success, sol.status
    # generalized forces the solution fails to supply (forward dynamics vs prescribed motion)
    assert sol.max_residual() < 0.5, sol.max_residual()  # N m, against joint moments of ~100


@pytest.mark.slow
def test_the_pedals_deliver_the_crank_loads_work_rate(solved) -> None:
    sol, seat, load = solved
    t = sol.table
    power = (t["pedal_r_tangential"] + t["pedal_l_tangential"]) * seat.crank_length_m
    power = power * load.omega_rad_s
    # mean over the mesh points of the cycle (the last repeats the first)
    assert power.iloc[:-1].mean() == pytest.approx(load.power_w, rel=0.02)


@pytest.mark.slow
def test_the_muscles_do_the_work_not_the_reserves(solved) -> None:
    sol, _, _ = solved
    forces = sol.table[[c for c in sol.table.columns if c.endswith("/force")]]
    assert forces.shape[1] == 12 and forces.to_numpy().max() > 300.0  # N
    acts = sol.table[[c for c in sol.table.columns if c.endswith("/activation")]].to_numpy()
    assert acts.min() >= 0.0 and acts.max() <= 1.0 + 1e-6
    # six muscles per leg cannot produce every joint moment everywhere: some reserve torque
    # (the full 39 muscles per leg need about 0.1 N m; tests/benchmarks/bench_pedal.py)
    assert sol.max_reserve() < 40.0  # N m, against knee moments of about 100 N m
