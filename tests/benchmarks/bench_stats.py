"""Time ``kneepipe evaluate`` (all statistics + writing the CSVs) on a 1000-subject tidy table.

Run: ``.venv/bin/python benchmarks/bench_stats.py [n_subjects]``. Prints the time of each
statistic and of ``evaluate_file`` end to end (7 sources x 5 poses x 6 measures per subject).
"""

from __future__ import annotations

import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import pandas as pd

from kneepipe.stages import evaluate
from kneepipe.stats import agreement, anova, posthoc

MODELS = ["hinge-hinge", "hinge-ma", "ma-hinge", "ma-ma", "int-hinge", "int-ma"]
POSES = {"EOS_0": 0.0, "EOS_20": 20.0, "EOS_45": 45.0, "EOS_60": 60.0, "EOS_90": 90.0}
MEASURES = ["ml", "ap", "si", "flexion", "rotation", "tilt"]
EVAL = ["EOS_20", "EOS_45", "EOS_60"]


def synthetic_table(n: int, seed: int = 0) -> pd.DataFrame:
    """Vectorised tidy table: EOS = subject offset + trend in flexion + noise; models add bias."""
    rng = np.random.default_rng(seed)
    sources = ["EOS", *MODELS]
    s, j, k, m = np.meshgrid(
        np.arange(n),
        np.arange(len(sources)),
        np.arange(len(POSES)),
        np.arange(len(MEASURES)),
        indexing="ij",
    )
    flex = np.array(list(POSES.values()))[None, :] + rng.normal(0, 2, (n, len(POSES)))
    eos = rng.normal(0, 3, (n, 1, 1, len(MEASURES))) + 0.3 * flex[:, None, :, None]
    value = eos + (j - 2.5) * 0.8 + np.where(j > 0, rng.normal(0, 1.5, j.shape), 0.0)
    return pd.DataFrame(
        {
            "subject": np.char.add("S", s.ravel().astype(str)),
            "source": np.array(sources)[j.ravel()],
            "pose": np.array(list(POSES))[k.ravel()],
            "tf_flexion_deg": flex[s.ravel(), k.ravel()],
            "measure": np.array(MEASURES)[m.ravel()],
            "value": value.ravel(),
        }
    )


def main(n: int = 1000) -> None:
    data = synthetic_table(n)
    print(f"tidy table: {n} subjects, {len(data)} rows")
    for name, fn in (
        ("rmse", lambda: agreement.rmse(data, poses=EVAL)),
        ("mean_difference", lambda: agreement.mean_difference(data, poses=EVAL)),
        ("predictive", lambda: agreement.predictive(data, poses=EVAL)),
        ("descriptives", lambda: agreement.descriptives(data, EVAL)),
        ("normality", lambda: anova.normality(data, poses=EVAL)),
        ("rm_anova", lambda: anova.rm_anova(data, poses=EVAL)),
        ("pairwise_bonferroni", lambda: posthoc.pairwise_bonferroni(data, poses=EVAL)),
    ):
        t0 = time.perf_counter()
        fn()
        print(f"  {name:<20s} {time.perf_counter() - t0:7.2f} s")
    with tempfile.TemporaryDirectory() as tmp:
        kin = Path(tmp) / "kinematics.csv"
        data.to_csv(kin, index=False)
        t0 = time.perf_counter()
        evaluate.evaluate_file(kin, Path(tmp) / "evaluate")
        print(
            f"evaluate_file (read CSV + all statistics + write): {time.perf_counter() - t0:.2f} s"
        )


if __name__ == "__main__":
    main(int(sys.argv[1]) if len(sys.argv) > 1 else 1000)
