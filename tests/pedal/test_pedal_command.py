"""``kneepipe pedal`` end to end on a tiny problem (six muscles per leg, 0.1 s mesh; skips
without OpenSim or ../shared): every output written, the RMS table beside the paper's."""

from __future__ import annotations

import json
from pathlib import Path

import pandas as pd
import pytest
from click.testing import CliRunner

from kneepipe.cli import main as cli

SHARED = Path(__file__).resolve().parents[2].parent / "shared" / "opensim-models"
GAIT2392 = SHARED / "models" / "gait2392_thelen2003muscle.osim"


@pytest.mark.slow
def test_the_pedal_command_writes_the_study(tmp_path: Path) -> None:
    pytest.importorskip("opensim")
    if not GAIT2392.is_file():
        pytest.skip("../shared/opensim-models is not available")
    cfg = tmp_path / "pedal.yaml"
    cfg.write_text(
        f"pedal:\n  model: {GAIT2392}\n  output: out\n  knees: [contact, pin]\n"
        "  mesh_interval_s: 0.1\n"
        "  muscles: [glut_max2, iliacus, vas_lat, bifemsh, soleus, tib_ant]\n"
    )
    res = CliRunner().invoke(cli, ["pedal", str(cfg), "--quiet"])
    assert res.exit_code == 0, res.output
    out = tmp_path / "out"
    for name in (
        "solution_contact.csv",
        "solution_pin.csv",
        "curves_pin.csv",
        "rms.csv",
        "rms.md",
        "pedal.png",
        "summary.json",
    ):
        assert (out / name).is_file(), name
    summary = json.loads((out / "summary.json").read_text())
    for knee in ("contact", "pin"):
        k = summary["knees"][knee]
        assert k["success"] and k["assembly_error_m"] < 1e-6
        assert k["mean_pedal_power_W"] == pytest.approx(250.0, rel=0.02)
    rms = pd.read_csv(out / "rms.csv")
    row = rms[(rms.kind == "force") & (rms.name == "VASL")].iloc[0]
    assert row.model == "pin" and row.paper_percent == 29.7 and row.rms_percent >= 0.0
    assert {"jrf", "moment_arm", "mt_length"} <= set(rms.kind)
    assert "| jrf knee_y |" in (out / "rms.md").read_text()


def test_a_bad_config_exits_with_every_problem(tmp_path: Path) -> None:
    cfg = tmp_path / "pedal.yaml"
    cfg.write_text("pedal:\n  modle: x.osim\n")
    res = CliRunner().invoke(cli, ["pedal", str(cfg)])
    assert res.exit_code != 0
    assert "did you mean 'model'" in res.output and "pedal.output: required" in res.output
