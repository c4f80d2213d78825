"""``make bench``: run every benchmark, print its figures and write them to the docs.

Writes ``docs/results/benchmarks.md`` (every benchmark's output, with the date, the commit, the
machine and the floating-point set-up) and the figures block of ``README.md`` (the lines the
benchmarks print as ``FIGURE: <what> | <figure>``), so that no figure is copied by hand.

Usage: ``python tests/benchmarks/run_all.py [--only NAME ...]`` (``--only`` runs a subset and
keeps the other benchmarks' sections of the results file as they were).

``--cohort STUDY`` (``make bench-cohort``: the 100-subject cohort of issue 19, ``kneepipe synth
--subjects 100 --seed 11``) runs the benchmarks that take a study on STUDY instead and writes
``docs/results/cohort.md``; the README's figures block stays the sample's.
"""

from __future__ import annotations

import argparse
import os
import platform
import re
import subprocess
import sys
import time
from datetime import UTC, datetime
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
RESULTS = REPO / "docs" / "results" / "benchmarks.md"
COHORT_RESULTS = REPO / "docs" / "results" / "cohort.md"
README = REPO / "README.md"
#: In order: the benchmarks on the committed sample run after bench_truth_errors, which brings
#: the sample study (out/sample) up to date.
BENCHES: list[tuple[str, list[str]]] = [
    ("bench_kinematics.py", []),
    ("bench_models.py", []),
    ("bench_stats.py", []),
    ("bench_registration.py", ["--quick"]),
    ("bench_trochlea.py", []),
    ("bench_truth_errors.py", []),
    ("bench_trochlea_stage.py", []),
    ("bench_facet_rules.py", []),
    ("bench_conclusions.py", []),
    ("bench_registration_qc.py", []),
    ("bench_numerical_stability.py", []),
    ("bench_calibration_sources.py", []),
    ("bench_run.py", []),
    ("bench_gait.py", []),
    ("bench_export.py", []),
]
#: The benchmarks that take a study (``--cohort``): the study path is appended to the arguments.
COHORT_BENCHES: list[tuple[str, list[str]]] = [
    ("bench_truth_errors.py", []),
    ("bench_registration_qc.py", []),
    ("bench_trochlea.py", ["--study-fits"]),
    ("bench_facet_rules.py", []),
    ("bench_conclusions.py", []),
]
START, END = "<!-- figures:start", "<!-- figures:end -->"


def _machine() -> str:
    cpu = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return f"{cpu}, {os.cpu_count()} cores, Python {platform.python_version()}"


def _commit() -> str:
    res = subprocess.run(
        ["git", "rev-parse", "--short", "HEAD"], cwd=REPO, capture_output=True, text=True
    )
    dirty = subprocess.run(
        ["git", "status", "--porcelain"], cwd=REPO, capture_output=True, text=True
    ).stdout.strip()
    return res.stdout.strip() + (" (with uncommitted changes)" if dirty else "")


def run(name: str, args: list[str]) -> tuple[str, float, int]:
    t0 = time.perf_counter()
    res = subprocess.run(
        [sys.executable, str(REPO / "tests" / "benchmarks" / name), *args],
        cwd=REPO,
        capture_output=True,
        text=True,
    )
    out = res.stdout + (f"\n[stderr]\n{res.stderr}" if res.returncode else "")
    return out, time.perf_counter() - t0, res.returncode


def _sections(text: str) -> dict[str, str]:
    """Benchmark name -> its output, from a results file this script wrote."""
    out = {}
    for m in re.finditer(r"^## (bench_\w+\.py)\n\n```\n(.*?)\n```", text, flags=re.S | re.M):
        out[m.group(1)] = m.group(2)
    return out


def figures_table(outputs: dict[str, str]) -> str:
    rows = []
    for name, out in outputs.items():
        for line in out.splitlines():
            if line.startswith("FIGURE:"):
                what, _, fig = line[len("FIGURE:") :].partition("|")
                rows.append(f"| {what.strip()} | {fig.strip()} | `{name}` |")
    if not rows:
        return "No benchmark printed a FIGURE line."
    return "\n".join(["| what | figure | benchmark |", "|---|---|---|", *rows])


def run_cohort(study: Path) -> None:
    """Every study benchmark on ``study``; writes :data:`COHORT_RESULTS`."""
    doc = [
        "# Benchmark results on a synthetic cohort",
        "",
        f"Written by `make bench-cohort` (tests/benchmarks/run_all.py --cohort) on "
        f"{datetime.now(UTC).strftime('%Y-%m-%d %H:%M UTC')}, commit {_commit()}, {_machine()}, "
        f"study `{study.parent.name}/{study.name}`. Do not edit: run `make bench-cohort` again.",
        "",
    ]
    failed = []
    for name, args in COHORT_BENCHES:
        print(f"== {name} {' '.join(args)} {study}", flush=True)
        out, seconds, code = run(name, [*args, str(study)])
        print(out, flush=True)
        failed += [name] if code else []
        out += f"\n({seconds:.0f} s wall{'; FAILED' if code else ''})"
        doc += [f"## {name}", "", "```", out.strip("\n"), "```", ""]
    COHORT_RESULTS.parent.mkdir(parents=True, exist_ok=True)
    COHORT_RESULTS.write_text("\n".join(doc))
    print(f"wrote {COHORT_RESULTS.relative_to(REPO)}")
    if failed:
        sys.exit(f"benchmarks failed: {', '.join(failed)}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--only", nargs="*", default=None)
    ap.add_argument("--cohort", type=Path, default=None, metavar="STUDY")
    opts = ap.parse_args()
    if opts.cohort is not None:
        run_cohort(opts.cohort.resolve())
        return
    chosen = [(n, a) for n, a in BENCHES if not opts.only or n in opts.only or n[:-3] in opts.only]
    outputs: dict[str, str] = {}
    failed = []
    for name, args in chosen:
        print(f"== {name} {' '.join(args)}", flush=True)
        out, seconds, code = run(name, args)
        print(out, flush=True)
        outputs[name] = out
        if code:
            failed.append(name)
        outputs[name] += f"\n({seconds:.0f} s wall{'; FAILED' if code else ''})"
    if opts.only and RESULTS.is_file():  # keep the sections of the benchmarks not rerun
        for name, block in _sections(RESULTS.read_text()).items():
            if name not in outputs and name in dict(BENCHES):
                outputs[name] = block
        outputs = {n: outputs[n] for n, _ in BENCHES if n in outputs}
    stamp = datetime.now(UTC).strftime("%Y-%m-%d %H:%M UTC")
    table = figures_table(outputs)
    doc = [
        "# Benchmark results",
        "",
        f"Written by `make bench` (tests/benchmarks/run_all.py) on {stamp}, commit {_commit()},",
        f"{_machine()}. Do not edit: run `make bench` again.",
        "",
        "## Figures",
        "",
        table,
        "",
    ]
    for name, out in outputs.items():
        doc += [f"## {name}", "", "```", out.strip("\n"), "```", ""]
    RESULTS.parent.mkdir(parents=True, exist_ok=True)
    RESULTS.write_text("\n".join(doc))
    text = README.read_text()
    block = (
        f"{START} (written by `make bench` from docs/results/benchmarks.md; do not edit) -->\n"
        f"Measured {stamp} on {_machine()}:\n\n{table}\n{END}"
    )
    text = re.sub(re.escape(START) + r".*?" + re.escape(END), lambda _: block, text, flags=re.S)
    README.write_text(text)
    print(f"wrote {RESULTS.relative_to(REPO)} and the README figures block")
    if failed:
        sys.exit(f"benchmarks failed: {', '.join(failed)}")


if __name__ == "__main__":
    main()
