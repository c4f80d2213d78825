"""Benchmark of ``kneepipe run`` (issue 10): cold vs warm, one changed subject, 2 workers vs 1.

Usage: ``python tests/benchmarks/bench_run.py [--subjects N] [--scaling-subjects M]
[--cohort OUT]`` (defaults 10 and 10). Generates a synthetic cohort in a temporary folder (or
copies the one ``kneepipe synth`` wrote to OUT), then prints:

* cold run with 2 workers and a no-change warm run (target: warm < 5 % of cold);
* a run after changing one subject's outline file (only that subject's units and the study
  units re-run);
* wall time of the per-subject stages with 1 and 2 workers on M subjects (target ratio <= 0.6
  on a 2-core machine).
"""

from __future__ import annotations

import argparse
import json
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import yaml


def kneepipe(*args: str) -> tuple[float, str]:
    t0 = time.perf_counter()
    res = subprocess.run([sys.executable, "-m", "kneepipe", *args], capture_output=True, text=True)
    if res.returncode != 0:
        raise SystemExit(f"kneepipe {' '.join(args)} exited {res.returncode}:\n{res.stderr}")
    return time.perf_counter() - t0, res.stderr


def ran_units(log: str) -> list[str]:
    return [
        " ".join(line.split()[1:3]) for line in log.splitlines() if line.strip().startswith("ran ")
    ]


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--subjects", type=int, default=10)
    ap.add_argument("--scaling-subjects", type=int, default=10)
    ap.add_argument(
        "--cohort",
        type=Path,
        default=None,
        help="reuse this `kneepipe synth` output (copied) instead of generating one",
    )
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        cohort = Path(tmp) / "cohort"
        if args.cohort is not None:
            shutil.copytree(args.cohort / "subjects", cohort / "subjects")
            doc = yaml.safe_load((args.cohort / "study.yaml").read_text())
            doc["output"] = "output"
            (cohort / "study.yaml").write_text(yaml.safe_dump(doc))
            args.subjects = len(list((cohort / "subjects").iterdir()))
        else:
            t, _ = kneepipe("synth", "--subjects", str(args.subjects), "--seed", "11", str(cohort))
            print(f"synth {args.subjects} subjects: {t:.1f} s")
        study = cohort / "study.yaml"
        cold, _ = kneepipe("run", str(study), "--workers", "2")
        warm, _ = kneepipe("run", str(study), "--workers", "2")
        print(
            f"cold run (2 workers): {cold:.1f} s; warm run: {warm:.2f} s "
            f"({100 * warm / cold:.1f} % of cold; target < 5 %)"
        )
        outline = next(
            (cohort / "subjects" / "S02" / "eos" / "EOS_45").glob("frontal_patella.json")
        )
        doc = json.loads(outline.read_text())
        doc["polylines"][0][3][0] += 0.05
        outline.write_text(json.dumps(doc))
        t, log = kneepipe("run", str(study), "--workers", "2")
        units = ran_units(log)
        print(f"after changing S02's EOS_45 frontal patella outline: {t:.1f} s; re-ran {units}")

        doc = yaml.safe_load(study.read_text())
        doc["subjects"]["root"] = str(cohort / "subjects")
        doc["subjects"]["ids"] = [f"S{i:02d}" for i in range(1, args.scaling_subjects + 1)]
        if args.scaling_subjects > args.subjects:
            raise SystemExit("--scaling-subjects must not exceed --subjects")
        walls = {}
        for workers in (1, 2):
            doc["output"] = str(Path(tmp) / f"out-w{workers}")
            cfg = Path(tmp) / f"study-w{workers}.yaml"
            cfg.write_text(yaml.safe_dump(doc))
            walls[workers], _ = kneepipe("run", str(cfg), "--workers", str(workers))
        print(
            f"{args.scaling_subjects} subjects, whole pipeline: 1 worker {walls[1]:.1f} s, "
            f"2 workers {walls[2]:.1f} s, ratio {walls[2] / walls[1]:.2f} (target <= 0.6)"
        )


if __name__ == "__main__":
    main()
