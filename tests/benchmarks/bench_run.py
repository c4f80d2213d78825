"""Benchmark of ``kneepipe run`` (issue 10): cold vs warm, one changed subject, 2 workers vs 1.

Usage: ``python tests/benchmarks/bench_run.py [--subjects N] [--scaling-subjects M]
[--cohort OUT [--replicate K]] [--scaling-only]`` (defaults 10 and 10). Generates a synthetic
cohort in a temporary folder (or copies the one ``kneepipe synth`` wrote to OUT, each subject K
times: ``--cohort build/cohort10 --replicate 10 --scaling-subjects 100`` is a 100-subject study
without the ~50 min of generating 100 new subjects), then prints:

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
    kept_going = "--keep-going" in args and res.returncode == 1 and "unit(s) failed" in res.stderr
    if res.returncode != 0 and not kept_going:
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
    ap.add_argument(
        "--replicate",
        type=int,
        default=1,
        help="with --cohort: copy every subject K times (ids <id>_<k>) to make a larger study",
    )
    ap.add_argument(
        "--scaling-only",
        action="store_true",
        help="skip the cold/warm/changed-outline runs; only time 1 vs 2 workers",
    )
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        cohort = Path(tmp) / "cohort"
        if args.cohort is not None:
            for src in sorted(p for p in (args.cohort / "subjects").iterdir() if p.is_dir()):
                for k in range(1, args.replicate + 1):
                    name = src.name if args.replicate == 1 else f"{src.name}_{k}"
                    shutil.copytree(src, cohort / "subjects" / name)
            doc = yaml.safe_load((args.cohort / "study.yaml").read_text())
            doc["output"] = "output"
            doc["subjects"]["root"] = "subjects"
            doc["subjects"]["ids"] = sorted(p.name for p in (cohort / "subjects").iterdir())
            (cohort / "study.yaml").write_text(yaml.safe_dump(doc))
            args.subjects = len(list((cohort / "subjects").iterdir()))
        else:
            t, _ = kneepipe("synth", "--subjects", str(args.subjects), "--seed", "11", str(cohort))
            print(f"synth {args.subjects} subjects: {t:.1f} s", flush=True)
        study = cohort / "study.yaml"
        if not args.scaling_only:
            cold_warm_and_changed(cohort, study)
        scaling(args, cohort, study, Path(tmp))


def cold_warm_and_changed(cohort: Path, study: Path) -> None:
    """Print the cold, no-change warm and one-changed-outline runs of ``study``."""
    cold, _ = kneepipe("run", str(study), "--workers", "2", "--keep-going")
    warm, _ = kneepipe("run", str(study), "--workers", "2", "--keep-going")
    print(
        f"cold run (2 workers): {cold:.1f} s; warm run: {warm:.2f} s "
        f"({100 * warm / cold:.1f} % of cold; target < 5 %)"
    )
    changed = sorted((cohort / "subjects").iterdir())[1]
    outline = changed / "eos" / "EOS_45" / "frontal_patella.json"
    doc = json.loads(outline.read_text())
    doc["polylines"][0][3][0] += 0.05
    outline.write_text(json.dumps(doc))
    t, log = kneepipe("run", str(study), "--workers", "2", "--keep-going")
    units = ran_units(log)
    print(
        f"after changing {changed.name}'s EOS_45 frontal patella outline: {t:.1f} s; re-ran {units}"
    )


def scaling(args: argparse.Namespace, cohort: Path, study: Path, tmp: Path) -> None:
    """Print the wall time of the whole pipeline with 1 and 2 workers."""
    doc = yaml.safe_load(study.read_text())
    doc["subjects"]["root"] = str(cohort / "subjects")
    ids = sorted(p.name for p in (cohort / "subjects").iterdir() if p.is_dir())
    doc["subjects"]["ids"] = ids[: args.scaling_subjects]
    if args.scaling_subjects > args.subjects:
        raise SystemExit("--scaling-subjects must not exceed --subjects")
    walls = {}
    for workers in (1, 2):
        doc["output"] = str(tmp / f"out-w{workers}")
        cfg = tmp / f"study-w{workers}.yaml"
        cfg.write_text(yaml.safe_dump(doc))
        walls[workers], _ = kneepipe("run", str(cfg), "--workers", str(workers), "--keep-going")
        print(f"  {workers} worker(s): {walls[workers]:.1f} s", flush=True)
    print(
        f"{args.scaling_subjects} subjects, whole pipeline: 1 worker {walls[1]:.1f} s, "
        f"2 workers {walls[2]:.1f} s, ratio {walls[2] / walls[1]:.2f} (target <= 0.6)"
    )


if __name__ == "__main__":
    main()
