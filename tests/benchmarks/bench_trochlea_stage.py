"""Benchmark of the trochlea stage's run time per subject (issue 27), against a reference commit.

Usage: ``python tests/benchmarks/bench_trochlea_stage.py [--against REV | --against none]
[--repeat N] [--subjects S01 ...]`` (run ``kneepipe run configs/sample-study.yaml`` first: the
stage reads its ``import`` and ``register`` outputs, which are copied to a temporary study, so
``out/sample`` is not touched).

For each sample subject and for both code trees (this one and ``REV``, default
:data:`BASELINE`, the last commit before the issue-27 speed work; ``git archive`` of its
``kneepipe`` package, run with the same venv) it prints:

* the cold stage, ``kneepipe trochlea STUDY --subject S --force --workers 1`` in a new
  process with ``OMP_NUM_THREADS=1``: the runner's unit CPU and wall time and the process CPU
  (imports and the runner included). CPU seconds are the per-core figure; wall seconds on a
  shared machine are only an upper bound. With ``--repeat N`` the smallest of N runs, the two
  trees alternating;
* whether the two trees' ``fits.json`` are byte-identical (else the largest numerical
  difference and where);
* the parts of ``stage.run`` (CPU s, in a fresh process per tree): the surface selection
  (of it the dense patches, ``selection.dense_patch``), the facet fits (``fit_facet``), the
  centre-sensitivity refits (``centre_margin_sensitivity``) and the QC figure (its first
  draw, matplotlib's import included).

Target of issue 27: <= 2 s per subject with identical fits.json.
"""

from __future__ import annotations

import argparse
import json
import re
import resource
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
CONFIG = REPO / "configs" / "sample-study.yaml"
#: The reference commit: main before the issue-27 trochlea speed work.
BASELINE = "7c5ea9f"
FLAGS = ("--force", "--workers", "1", "--quiet")
PARTS = ("select_surfaces", "dense_patch", "fit_facet", "centre_margin_sensitivity", "qc_figure")


def _tree(rev: str, dest: Path) -> Path:
    """The ``kneepipe`` package of ``rev`` extracted under ``dest`` (a PYTHONPATH entry)."""
    dest.mkdir(parents=True)
    archive = subprocess.run(
        ["git", "archive", rev, "kneepipe"], cwd=REPO, capture_output=True, check=True
    ).stdout
    subprocess.run(["tar", "-x", "-C", str(dest)], input=archive, check=True)
    return dest


def _study(root: Path, subjects: list[str]) -> Path:
    """A copy of the sample study's config writing to ``root/out``, with the sample's import
    and register outputs (the trochlea stage's inputs) copied in."""
    import yaml

    cfg = yaml.safe_load(CONFIG.read_text())
    sample_out = (CONFIG.parent / cfg["output"]).resolve()
    cfg["subjects"]["root"] = str((CONFIG.parent / cfg["subjects"]["root"]).resolve())
    cfg["output"] = str(root / "out")
    for stage in ("import", "register"):
        for s in subjects:
            src = sample_out / stage / s
            if not src.is_dir():
                sys.exit(f"{src} is missing: run `kneepipe run {CONFIG.relative_to(REPO)}` first")
            shutil.copytree(src, root / "out" / stage / s)
    study = root / "study.yaml"
    study.write_text(yaml.safe_dump(cfg, sort_keys=False))
    return study


def _env(tree: Path) -> dict[str, str]:
    import os

    return {**os.environ, "PYTHONPATH": str(tree), "OMP_NUM_THREADS": "1"}


def cold_stage(tree: Path, study: Path, subject: str) -> dict[str, float]:
    """Unit CPU and wall time (the runner's figures) and process CPU of one cold stage run."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    res = subprocess.run(
        [sys.executable, "-m", "kneepipe", "trochlea", str(study), "--subject", subject, *FLAGS],
        capture_output=True,
        text=True,
        env=_env(tree),
        cwd=study.parent,  # not the repository: ``-m`` puts the working directory first
    )
    wall = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    if res.returncode:
        sys.exit(f"kneepipe trochlea {subject} failed ({tree}):\n{res.stderr}")
    unit = re.search(r"\): trochlea ([\d.]+) s; CPU: trochlea ([\d.]+) s", res.stderr)
    if unit is None:
        sys.exit(f"no unit time in the output of kneepipe trochlea:\n{res.stderr}")
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    return {
        "unit_wall": float(unit.group(1)),
        "unit_cpu": float(unit.group(2)),
        "process_cpu": cpu,
        "process_wall": wall,
    }


def parts(tree: Path, study: Path, subject: str) -> dict[str, float]:
    """CPU seconds of the parts of ``stage.run`` (:func:`parts_child` in a fresh process)."""
    res = subprocess.run(
        [sys.executable, __file__, "--parts-child", str(study), subject],
        capture_output=True,
        text=True,
        env=_env(tree),
        cwd=study.parent,
    )
    if res.returncode:
        sys.exit(f"parts of {subject} failed ({tree}):\n{res.stderr}")
    return json.loads(res.stdout.strip().splitlines()[-1])


def parts_child(study: str, subject: str) -> None:
    """Run the stage of one subject with CPU timers around its parts; print them as JSON."""
    import warnings
    from collections import Counter

    from kneepipe.config import load_config
    from kneepipe.paths import StudyPaths
    from kneepipe.stages import trochlea as stage
    from kneepipe.trochlea import selection

    spent: Counter[str] = Counter()

    def timed(name, fn):
        def wrapper(*a, **k):
            t0 = time.process_time()
            try:
                return fn(*a, **k)
            finally:
                spent[name] += time.process_time() - t0

        return wrapper

    for name in PARTS:
        owner = selection if name == "dense_patch" else stage
        setattr(owner, name, timed(name, getattr(owner, name)))
    cfg = load_config(study)
    t0 = time.process_time()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        stage.run(cfg, StudyPaths.from_config(cfg), subject)
    print(json.dumps({**spent, "stage_run": time.process_time() - t0}))


def _leaves(doc, path: str = ""):
    if isinstance(doc, dict):
        for k, v in doc.items():
            yield from _leaves(v, f"{path}.{k}" if path else k)
    elif isinstance(doc, list):
        for i, v in enumerate(doc):
            yield from _leaves(v, f"{path}[{i}]")
    else:
        yield path, doc


def compare_fits(a: Path, b: Path) -> str:
    """ "identical" (byte for byte), else the largest numerical difference and its key."""
    if a.read_bytes() == b.read_bytes():
        return "identical"
    la, lb = dict(_leaves(json.loads(a.read_text()))), dict(_leaves(json.loads(b.read_text())))
    if la.keys() != lb.keys():
        return f"DIFFERENT keys: {sorted(set(la) ^ set(lb))[:5]}"
    worst, where, other = 0.0, "", []
    for k, va in la.items():
        vb = lb[k]
        if isinstance(va, bool) or not isinstance(va, int | float):
            if va != vb:
                other.append(k)
        elif abs(va - vb) > worst:
            worst, where = abs(va - vb), k
    return f"DIFFERENT: max |diff| {worst:.3g} at {where}" + (
        f"; non-numeric {other[:3]}" if other else ""
    )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--against", default=BASELINE, help="reference commit, or 'none'")
    ap.add_argument("--repeat", type=int, default=1)
    ap.add_argument("--subjects", nargs="*", default=["S01", "S02", "S03"])
    ap.add_argument("--parts-child", nargs=2, metavar=("STUDY", "SUBJECT"), help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.parts_child:
        parts_child(*args.parts_child)
        return
    with tempfile.TemporaryDirectory(prefix="bench-trochlea-") as tmp:
        root = Path(tmp)
        trees = {"this": REPO}
        if args.against != "none":
            trees[args.against] = _tree(args.against, root / "ref")
        studies = {name: _study(root / f"study-{i}", args.subjects) for i, name in enumerate(trees)}
        print(
            "trochlea stage, cold process per subject, --workers 1, OMP_NUM_THREADS=1 "
            f"(best of {args.repeat}; CPU s = per core)"
        )
        print(
            f"{'subject':8s} {'tree':9s} {'unit CPU':>9s} {'unit wall':>10s} {'process CPU':>12s}"
        )
        best: dict[tuple[str, str], dict[str, float]] = {}
        for s in args.subjects:
            for _ in range(args.repeat):
                for name, tree in trees.items():
                    t = cold_stage(tree, studies[name], s)
                    old = best.get((s, name))
                    best[(s, name)] = t if old is None or t["unit_cpu"] < old["unit_cpu"] else old
            for name in trees:
                t = best[(s, name)]
                print(
                    f"{s:8s} {name:9s} {t['unit_cpu']:8.2f}s {t['unit_wall']:9.2f}s "
                    f"{t['process_cpu']:11.2f}s"
                )
            if len(trees) == 2:
                fits = [studies[n].parent / "out" / "trochlea" / s / "fits.json" for n in trees]
                print(f"{s:8s} fits.json this vs {args.against}: {compare_fits(*fits)}")
        print("\nparts of stage.run (CPU s; select_surfaces includes dense_patch)")
        print(
            f"{'subject':8s} {'tree':9s} " + " ".join(f"{p:>12.12s}" for p in PARTS) + "  stage.run"
        )
        for s in args.subjects:
            for name, tree in trees.items():
                got = parts(tree, studies[name], s)
                print(
                    f"{s:8s} {name:9s} "
                    + " ".join(f"{got.get(p, 0.0):12.2f}" for p in PARTS)
                    + f"  {got['stage_run']:9.2f}"
                )
        mean = {
            name: sum(best[(s, name)]["unit_cpu"] for s in args.subjects) / len(args.subjects)
            for name in trees
        }
        ref = ""
        if len(trees) == 2:
            ratio = mean["this"] / mean[args.against]
            ref = f" ({args.against}: {mean[args.against]:.1f} s, x{ratio:.2f})"
        print(
            f"FIGURE: trochlea stage per subject, cold, 1 worker, CPU (target <= 2 s) | "
            f"{mean['this']:.1f} s{ref}"
        )


if __name__ == "__main__":
    main()
