"""PF hinge and moving axis on one real knee (Lenhart 2015 dynamic MRI; see bench_models.py).

Reports the errors (printed, ``pytest -s``); asserts only what must hold whatever the data show:
the calibration frames are reproduced and the predictions are finite. Skips cleanly without
../shared/real-geometry.
"""

from __future__ import annotations

import importlib.util
from pathlib import Path

import numpy as np
import pytest

REAL_KNEE = (
    Path(__file__).resolve().parents[2].parent / "shared" / "real-geometry"
    / "opensim-jam-lenhart2015"
)
BENCH = Path(__file__).resolve().parents[1] / "benchmarks" / "bench_models.py"


def _bench():
    spec = importlib.util.spec_from_file_location("bench_models", BENCH)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


@pytest.fixture(scope="module")
def bench():
    if not (REAL_KNEE / "dynamic_mri" / "passive_body_transformations.sto").is_file():
        pytest.skip("../shared/real-geometry/opensim-jam-lenhart2015 is not available")
    pytest.importorskip("trimesh")
    mod = _bench()
    return mod, mod.real_knee_inputs(REAL_KNEE)


@pytest.mark.real
@pytest.mark.slow
def test_real_knee_pf_models_report(bench):
    mod, inp = bench
    result = mod.real_knee_report(REAL_KNEE, inp)
    for label in ("int-hinge", "int-ma"):
        assert all(np.isfinite(v) for v in result[label]["rmse"].values())
        assert result[label]["n_no_root"] == 0


@pytest.mark.real
@pytest.mark.slow
def test_real_knee_calibration_frames_reproduced(bench):
    from kneepipe.models import PFHinge, PFMovingAxis
    from kneepipe.models.base import CalibrationData

    _, inp = bench
    n = inp["tf_flexion_deg"].size
    names = tuple(f"f{k:02d}" for k in range(n))
    data = CalibrationData(
        names, inp["tf_flexion_deg"], inp["T_femur_tibia"], inp["T_femur_patella"],
        names[inp["i_ext"]], names[inp["i_flex"]], inp["acs"]["femur"], inp["acs"]["tibia"],
        inp["acs"]["patella"], inp["landmarks"], inp["axes"], "lenhart2015",
    )
    idx = [inp["i_ext"], inp["i_flex"]]
    th, T_ft = data.tf_flexion_deg[idx], data.T_femur_tibia[idx]
    hinge = PFHinge.calibrate(data).pose(th[:1], T_ft[:1])
    np.testing.assert_allclose(hinge[0], data.T_femur_patella[idx[0]], atol=1e-6)
    ma = PFMovingAxis.calibrate(data).pose(th, T_ft)
    np.testing.assert_allclose(ma, data.T_femur_patella[idx], atol=1e-6)
