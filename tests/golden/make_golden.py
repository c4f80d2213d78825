"""Regenerate the regression golden files from the committed sample study (``make golden``).

Runs ``kneepipe run`` on configs/sample-study.yaml into a temporary folder and copies
predict/kinematics.csv and evaluate/{rmse,mean_diff,predictive}.csv here. Review the diff before
committing: a change in these files is a change in kneepipe's results.
"""

from __future__ import annotations

import shutil
import sys
import tempfile
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent / "pipeline"))

from pipeline_helpers import kneepipe, sample_study  # noqa: E402


def main() -> None:
    with tempfile.TemporaryDirectory() as tmp:
        study = sample_study(Path(tmp))
        kneepipe("run", str(study))
        out = Path(tmp) / "output"
        shutil.copy(out / "predict" / "kinematics.csv", HERE / "kinematics.csv")
        for name in ("rmse", "mean_diff", "predictive"):
            shutil.copy(out / "evaluate" / f"{name}.csv", HERE / f"{name}.csv")
    print(f"golden files written to {HERE}; review `git diff tests/golden` before committing")


if __name__ == "__main__":
    main()
