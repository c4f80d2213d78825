"""Benchmark of ``kneepipe export --format opensim`` (issue 21, export): OpenSim round trip and
speed on the committed sample.

Run: ``.venv/bin/python tests/benchmarks/bench_export.py [STUDY.yaml]`` (``make bench``; needs
OpenSim). Brings the study up to date (``kneepipe run``, cached), then:

1. Round trip: every subject and model of the study exported, each .osim loaded by OpenSim
   (``initSystem``), the knee coordinate set to every spline knot (the curve grid plus the
   refined breakpoints) and to every midpoint between knots; the tibia and patella in the femur
   frame against kneepipe's own model poses: the worst distance at the child bone's ACS origin
   (mm) and the worst rotation (deg), per model (worst over subjects). Targets: 0.01 mm /
   0.01 deg at the knots, 0.1 mm / 0.1 deg between them.
2. Speed: export of one subject and one model (``export_study``: read and check the inputs,
   build the tables, write the meshes, the .osim and export.json), best of 5 after a warm-up,
   beside OpenSim's own load time of that file (``Model(path)`` + ``initSystem``) and the import
   of the ``opensim`` module. Target: under 1 s plus OpenSim's load time.
3. ``--into`` gait2392 (when ../shared/opensim-models is there): the export time of one
   subject and model into the full-body model, its load time, and the rectus femoris MT length
   over 0-120 deg of flexion at 0.5 deg steps (continuous: no jump).
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(REPO / "tests" / "benchmarks"))

from bench_truth_errors import run_study  # noqa: E402


def main(argv: list[str]) -> int:
    t0 = time.perf_counter()
    try:
        import opensim  # noqa: F401
    except ImportError:
        print("OpenSim is not installed (pip install 'kneepipe[opensim]'): skipped")
        return 0
    t_import = time.perf_counter() - t0
    from kneepipe.export.study import export_study
    from kneepipe.export.tables import knee_tables
    from kneepipe.export.verify import load_osim, round_trip
    from kneepipe.io.artefacts import read_acs_frames
    from kneepipe.models.predict import flexion_grid_deg
    from kneepipe.stages.predict import load_models, undefined_models

    cfg, paths = run_study(argv)
    subjects = [s for s in cfg.subject_ids() if paths.subject_curves(s).is_file()]
    res = export_study(cfg, "opensim", (), subjects)
    print(f"== export of {len(subjects)} subjects, {len(res.models)} models: "
          f"{len(res.files)} files in {res.seconds:.2f} s")

    grid = flexion_grid_deg(cfg.models.curve_range_deg, cfg.models.curve_step_deg)
    worst: dict[str, np.ndarray] = {}
    n_knots = n_mid = 0
    for s in subjects:
        undefined = undefined_models(paths.models_file(s))
        ids = [m for m in cfg.models.ids if m not in undefined]
        models = load_models(paths.models_file(s), ids)
        T_facs, T_tacs, T_pacs = read_acs_frames(paths, s)
        for m, km in models.items():
            model, state = load_osim(paths.export_model("opensim", s, m, "osim"))
            knots = knee_tables(km, T_facs, T_tacs, T_pacs, grid).tf.knots_deg
            rt = round_trip(model, state, km, knots, T_tacs, T_pacs)
            row = np.array([rt.knots_mm, rt.knots_deg, rt.between_mm, rt.between_deg])
            worst[m] = np.maximum(worst.get(m, row), row)
            n_knots += rt.n_knots
            n_mid += rt.n_between
    print("\nround trip in OpenSim, worst over subjects (tibia and patella, at the ACS origin):")
    print(f"  {'model':<12} {'knots mm':>10} {'knots deg':>10} {'between mm':>11} "
          f"{'between deg':>12}")
    for m, row in worst.items():
        print(f"  {m:<12} {row[0]:10.2e} {row[1]:10.2e} {row[2]:11.4f} {row[3]:12.4f}")
    allw = np.max(np.stack(list(worst.values())), axis=0)
    ok = allw[0] < 0.01 and allw[1] < 0.01 and allw[2] < 0.1 and allw[3] < 0.1
    print(f"  all: {n_knots} knot and {n_mid} midpoint poses; targets 0.01 mm / 0.01 deg at "
          f"the knots, 0.1 mm / 0.1 deg between: {'met' if ok else 'NOT MET'}")
    print(f"FIGURE: OpenSim round trip of the exported knees, worst of {len(subjects)} subjects "
          f"x {len(worst)} models | {allw[0]:.0e} mm / {allw[1]:.0e} deg at the knots, "
          f"{allw[2]:.3f} mm / {allw[3]:.3f} deg between (targets 0.01, 0.1)")

    s, m = subjects[0], ("ma-ma" if "ma-ma" in worst else next(iter(worst)))
    times = []
    for _ in range(6):
        t = time.perf_counter()
        export_study(cfg, "opensim", [m], [s])
        times.append(time.perf_counter() - t)
    loads = []
    for _ in range(5):
        t = time.perf_counter()
        load_osim(paths.export_model("opensim", s, m, "osim"))
        loads.append(time.perf_counter() - t)
    t_export, t_load = min(times[1:]), min(loads)
    print(f"\nspeed ({s}, {m}): export {t_export * 1e3:.0f} ms (best of 5; first call "
          f"{times[0] * 1e3:.0f} ms), OpenSim load + initSystem {t_load * 1e3:.0f} ms, "
          f"import opensim {t_import * 1e3:.0f} ms; target export < 1 s: "
          f"{'met' if t_export < 1.0 else 'NOT MET'}")
    print(f"FIGURE: export of one subject and model to OpenSim | {t_export * 1e3:.0f} ms "
          f"+ OpenSim load {t_load * 1e3:.0f} ms (target < 1 s + load)")

    generic = REPO.parent / "shared" / "opensim-models" / "models"
    generic = generic / "gait2392_thelen2003muscle.osim"
    if generic.is_file():
        times = []
        for _ in range(3):
            t = time.perf_counter()
            export_study(cfg, "opensim", [m], [s], into=generic)
            times.append(time.perf_counter() - t)
        path = paths.export_into_model("opensim", s, m, generic)
        t = time.perf_counter()
        model, state = load_osim(path)
        t_load_full = time.perf_counter() - t
        knee = model.getCoordinateSet().get("knee_angle_r")
        rf = model.getMuscles().get("rect_fem_r")
        lengths = []
        for th in np.arange(0.0, 120.01, 0.5):
            knee.setValue(state, -np.radians(th), True)
            model.realizePosition(state)
            lengths.append(rf.getLength(state))
        steps = np.diff(lengths) * 1e3
        print(f"--into gait2392 ({s}, {m}): export {min(times) * 1e3:.0f} ms (best of 3, the "
              f"generic model's load included), OpenSim load {t_load_full * 1e3:.0f} ms; rectus "
              f"femoris MT length {lengths[0] * 1e3:.1f} -> {lengths[-1] * 1e3:.1f} mm over 0-120 "
              f"deg, steps {steps.min():.3f}..{steps.max():.3f} mm per 0.5 deg")
    return 0 if ok and t_export < 1.0 else 1


if __name__ == "__main__":
    sys.exit(main(sys.argv))
