"""Errors of the measured (EOS) and model kinematics against the synthetic ground truth.

Usage: ``python tests/benchmarks/bench_truth_errors.py [STUDY.yaml]`` (default: the committed
sample, configs/sample-study.yaml; ``make tables`` leaves a 10-subject study at
build/cohort10/study.yaml). Runs ``kneepipe run`` on the study (a no-op when it is up to date),
then prints the RMSE against each subject's ``truth/kinematics.csv`` at the evaluation poses,
pooled over subjects and poses. The numbers are reported, never tuned (issue 8).
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pandas as pd

REPO = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(REPO))

from kneepipe.config import StudyConfig, load_config  # noqa: E402
from kneepipe.io.tables import read_kinematics  # noqa: E402
from kneepipe.paths import StudyPaths  # noqa: E402

PF = ["ml", "ap", "si", "flexion", "rotation", "tilt"]
TF = ["tf_flexion", "tf_adduction", "tf_internal_rotation", "tf_medial", "tf_anterior",
      "tf_proximal"]


def run_study(argv: list[str]) -> tuple[StudyConfig, StudyPaths]:
    """Bring the study ``argv[1]`` (default: the committed sample) up to date with ``kneepipe
    run --keep-going`` (cached) and return its config and paths."""
    study = Path(argv[1]) if len(argv) > 1 else REPO / "configs" / "sample-study.yaml"
    subprocess.run(
        [sys.executable, "-m", "kneepipe", "run", str(study), "--keep-going", "--quiet"],
        check=False,  # exit 1 when a unit failed: the benchmark reports the subjects that ran
    )
    cfg = load_config(study)
    return cfg, StudyPaths.from_config(cfg)


def rmse_table(kin: pd.DataFrame, truth: pd.DataFrame, poses, measures) -> pd.DataFrame:
    """RMSE of every source against the truth per measure, pooled over subjects and ``poses``."""
    keys = ["subject", "pose", "measure"]
    both = kin[kin["pose"].isin(poses) & kin["measure"].isin(measures)].merge(
        truth[[*keys, "value"]], on=keys, suffixes=("", "_truth")
    )
    both["error"] = both["value"] - both["value_truth"]
    table = both.groupby(["source", "measure"])["error"].apply(lambda e: (e**2).mean() ** 0.5)
    table = table.unstack()[measures]
    table["n_subjects"] = both.groupby("source")["subject"].nunique()
    return table


def main() -> None:
    cfg, paths = run_study(sys.argv)
    kin = read_kinematics(paths.kinematics)
    truth = pd.concat(
        [pd.read_csv(paths.inputs(s).truth_dir / "kinematics.csv") for s in kin["subject"].unique()]
    )
    table = rmse_table(kin, truth, cfg.evaluation_poses, PF)
    print(
        f"RMSE against the synthetic truth at {', '.join(cfg.evaluation_poses)} "
        f"(mm, deg; pooled over subjects and poses; {cfg.study}):"
    )
    print(table.round(2).to_string())
    print("TF measures (the TF model's tibia; EOS = the registered tibia):")
    print(rmse_table(kin, truth, cfg.evaluation_poses, TF).round(2).to_string())
    if "EOS" in table.index:
        e = table.loc["EOS"]
        print(
            f"FIGURE: EOS-measured PF kinematics vs truth, RMSE ({cfg.study}) | ML {e.ml:.2f}, "
            f"AP {e.ap:.2f}, SI {e.si:.2f} mm; flexion {e.flexion:.2f}, rotation {e.rotation:.2f}, "
            f"tilt {e.tilt:.2f} deg"
        )


if __name__ == "__main__":
    main()
