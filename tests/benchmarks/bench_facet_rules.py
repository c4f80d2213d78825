"""Which trochlear facet rule (``trochlea.facet_rule``)? An ablation on a synthetic study.

Usage: ``python tests/benchmarks/bench_facet_rules.py [STUDY.yaml] [--no-pose-only]``
(default: the committed sample, ``out/sample``; the issue 19 cohort is ``kneepipe synth
--subjects 100 --seed 11`` after ``kneepipe run``). The study must have its registrations.

What is compared (every rule of :data:`kneepipe.trochlea.axes.FACET_RULES`):

1. **Axes against the truth under the same rule.** The selection does not depend on the rule,
   only the fit does, so each subject's facet patches are selected once: the trochlea stage's
   (registered poses, the study's meshes; :func:`bench_trochlea._stage_on_poses`) and the
   synthetic truth's (exact surfaces and true poses; :func:`kneepipe.synth.trochlea_truth.
   truth_patches`). The patches are kept (cached under ``<output>/.bench-facet-rules/``) and
   every rule refits them, the stage's with the stage's fit, the truth's with the truth's.
   Gross failures (> 5 deg or > 5 mm), the line error (the truth's facet centres to the stage's
   axis line) and the share within 2 deg / 1 mm, for EFC and FFC (the axes the rules change).
2. **What matters: the PF moving-axis models.** The truth's axes are DEFINED by the rule, so (1)
   cannot say which definition is better. The PF moving-axis models (hinge-ma, ma-ma, int-ma) are
   calibrated with each rule's axes and compared with the TRUE patellar kinematics at the
   evaluation poses (truth/poses.json), which no rule touches: per-subject RMSE per measure,
   once from the pipeline's inputs (registered poses, the stage's axes) and once from the truth's
   (true poses, the truth's axes under the rule). Models a subject's inputs leave undefined are
   counted.
3. **How much of the axis error the poses alone cause** (``--no-pose-only`` skips it): the
   truth's own procedure (exact surfaces, constructed medial/lateral splits) fed the REGISTERED
   poses instead of the true ones, against the stored truth (default rule). What remains in the
   stage's error beyond this is the stage's own (mesh sampling, estimated splits).

Nothing is tuned here: the truths are what the generator's procedure gives, the pipeline's
numbers come from the study's registrations. Figures: docs/method.md, "Trochlear facet rule".
"""

from __future__ import annotations

import dataclasses
import json
import pickle
import sys
import warnings
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(REPO))

import kneepipe  # noqa: E402, F401  (before numpy: pins the floating-point kernels)

# isort: split
import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402

from kneepipe.config import load_config  # noqa: E402
from kneepipe.io.artefacts import read_registered_pose  # noqa: E402
from kneepipe.models import build_available_models  # noqa: E402
from kneepipe.models.predict import flexion_grid_deg, predict_subject  # noqa: E402
from kneepipe.paths import StudyPaths  # noqa: E402
from kneepipe.stages import calibrate  # noqa: E402
from kneepipe.stages import trochlea as stage  # noqa: E402
from kneepipe.synth import trochlea_truth as tt  # noqa: E402
from kneepipe.trochlea import axes as ax  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))
# isort: split
import bench_trochlea as bt  # noqa: E402
from bench_calibration_sources import truth_inputs  # noqa: E402

SAMPLE = REPO / "configs" / "sample-study.yaml"
RULE_AXES = ("efc", "ffc")
MA_MODELS = ["hinge-ma", "ma-ma", "int-ma"]
PF = ["ml", "ap", "si", "flexion", "rotation", "tilt"]
LIMIT = 10.0  # mm / deg: a per-subject model RMSE counted as large


# --------------------------------------------------------------------------------------------
# Patches: selected once, refitted per rule
# --------------------------------------------------------------------------------------------
_ORIGINAL_FIT = ax.fit_facet


def _recording_fit(store: list):
    """``fit_facet`` that also keeps its inputs."""

    def fit(points, normals, ml_dir, **options):
        store.append(
            (np.asarray(points, float), np.asarray(normals, float), np.asarray(ml_dir, float),
             dict(options))
        )
        return _ORIGINAL_FIT(points, normals, ml_dir, **options)

    return fit


def capture(cfg, paths, subject: str, cache: Path) -> dict:
    """The stage's and the truth's EFC/FFC patches of one subject, cached.

    Returns ``{"stage" | "truth": {surface: (points, normals, ml_dir, fit options)}}``: the
    stage's in the femur mesh frame, the truth's in the generator's canonical frame (mm; its
    fit options are empty: the truth's own fit, :func:`kneepipe.synth.trochlea_truth.fit_facet`,
    refits them).
    """
    f = cache / f"{subject}.pkl"
    if f.is_file():
        return pickle.loads(f.read_bytes())
    out: dict = {}
    store: list = []
    sensitivity = stage.centre_margin_sensitivity
    args, _ = bt.truth_args(paths.inputs(subject).folder)
    patches, _ = tt.truth_patches(*args[:8], *args[9:])
    ml = np.asarray(args[8], float) / np.linalg.norm(args[8])
    out["truth"] = {name: (p, n, ml, {}) for name, (p, n) in patches.items()}
    try:
        stage.centre_margin_sensitivity = lambda *a, **k: None  # warnings only: not needed
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            stage.fit_facet = _recording_fit(store)
            bt._stage_on_poses(cfg, paths, subject, "registered")
            out["stage"] = dict(zip(ax.SURFACE_NAMES, list(store), strict=True))
    finally:
        stage.fit_facet = _ORIGINAL_FIT
        stage.centre_margin_sensitivity = sensitivity
    out = {
        k: {n: v for n, v in d.items() if n.rpartition("_")[0] in RULE_AXES}
        for k, d in out.items()
    }
    cache.mkdir(parents=True, exist_ok=True)
    f.write_bytes(pickle.dumps(out))
    return out


def refit_axes(patches: dict, rule: str, T: np.ndarray | None = None) -> dict:
    """EFC and FFC ``{axis: (medial_centre, lateral_centre)}`` of the captured stage patches
    under ``rule`` (the stage's fit)."""
    centres = {}
    for name, (points, normals, ml_dir, options) in patches.items():
        opts = {**options, **ax.fit_policy(name, rule)}
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            c = np.asarray(ax.fit_facet(points, normals, ml_dir, **opts).centre, float)
        centres[name] = c if T is None else T[:3, :3] @ c + T[:3, 3]
    return {a: (centres[f"{a}_medial"], centres[f"{a}_lateral"]) for a in RULE_AXES}


def refit_truth_axes(patches: dict, rule: str, T: np.ndarray) -> dict:
    """As :func:`refit_axes` for the captured truth patches, with the truth's own fit
    (:func:`kneepipe.synth.trochlea_truth.fit_facet`); ``T`` maps the centres from the
    generator's canonical frame to the femur mesh frame."""
    centres = {}
    for name, (points, normals, ml_dir, _) in patches.items():
        c = tt.fit_facet(points, normals, ml_dir, name.rpartition("_")[0], rule).centre
        centres[name] = T[:3, :3] @ c + T[:3, 3]
    return {a: (centres[f"{a}_medial"], centres[f"{a}_lateral"]) for a in RULE_AXES}


# --------------------------------------------------------------------------------------------
# Models against the true kinematics
# --------------------------------------------------------------------------------------------
def kinematics(cfg, data, T_ft, T_fp, axes, flexion) -> pd.DataFrame:
    """Tidy kinematics (EOS rows from the poses, the PF moving-axis models) at the evaluation
    poses from these inputs; a model the inputs leave undefined has no rows."""
    data = dataclasses.replace(
        data, axes=axes, T_femur_tibia=T_ft, T_femur_patella=T_fp, tf_flexion_deg=flexion
    )
    # hinge-hinge always calibrates, so that a failing PF moving axis is reported, not raised
    models, _ = build_available_models(
        [*MA_MODELS, "hinge-hinge"], data, moving_axis_offset=cfg.models.moving_axis_offset
    )
    grid = flexion_grid_deg(cfg.models.curve_range_deg, cfg.models.curve_step_deg)
    kin, _, _ = predict_subject(
        "s", models, data.pose_names, flexion, T_ft, T_fp, data.T_femur_acs, data.T_tibia_acs,
        data.T_patella_acs, grid, pf_translations=cfg.kinematics.pf_translations,
    )
    return kin[kin.pose.isin(list(cfg.evaluation_poses))]


def model_rmse(kin: pd.DataFrame, reference: pd.Series) -> dict[str, float]:
    """``{"<model>.<measure>": RMSE over the evaluation poses}`` against ``reference``
    (indexed by pose and measure); NaN for an undefined model."""
    out = {}
    for m in MA_MODELS:
        pred = kin[kin.source == m].set_index(["pose", "measure"])["value"]
        rmse = ((pred - reference.reindex(pred.index)) ** 2).groupby(level="measure").mean() ** 0.5
        for meas in PF:
            out[f"{m}.{meas}"] = float(rmse.get(meas, np.nan))
    return out


def subject_rows(cfg, paths, subject: str, cache: Path) -> list[dict]:
    """One row per rule: EFC/FFC errors against the rule's truth and the models' RMSE."""
    patches = capture(cfg, paths, subject, cache)
    gen = json.loads((paths.inputs(subject).truth_dir / "generation.json").read_text())
    T_mri = np.asarray(gen["T_mri_canonical"]["femur"], float)
    data, _ = calibrate.calibration_data(cfg, paths, subject)
    T_ft, T_fp, truth_axes = truth_inputs(paths.inputs(subject).truth_dir, data.pose_names)
    th = calibrate.tf_flexion_deg(T_ft, data.T_femur_acs, data.T_tibia_acs)
    rows = []
    for rule in ax.FACET_RULES:
        truth = refit_truth_axes(patches["truth"], rule, T_mri)
        ours = refit_axes(patches["stage"], rule)
        row = {"subject": subject, "rule": rule}
        for a in RULE_AXES:
            x = dict(zip(("medial_centre", "lateral_centre"), ours[a], strict=True))
            t = dict(zip(("medial_centre", "lateral_centre"), truth[a], strict=True))
            row[f"{a}.dir"], row[f"{a}.centre"] = bt.axis_errors(x, t)
            row[f"{a}.line"] = bt.line_error(x, t)
        true_kin = kinematics(cfg, data, T_ft, T_fp, {**truth_axes, **truth}, th)
        reference = true_kin[true_kin.source == "EOS"].set_index(["pose", "measure"])["value"]
        pipe_kin = kinematics(
            cfg, data, data.T_femur_tibia, data.T_femur_patella, {**data.axes, **ours},
            data.tf_flexion_deg,
        )
        row |= {f"pipe.{k}": v for k, v in model_rmse(pipe_kin, reference).items()}
        row |= {f"truth.{k}": v for k, v in model_rmse(true_kin, reference).items()}
        rows.append(row)
    return rows


# --------------------------------------------------------------------------------------------
# The truth's procedure with the registered poses
# --------------------------------------------------------------------------------------------
def pose_only_rows(cfg, paths, subject: str, cache: Path) -> list[dict]:
    """EFC/FFC of the truth's procedure fed the registered poses, against the stored truth."""
    f = cache / f"{subject}.pose-only.json"
    if f.is_file():
        return json.loads(f.read_text())
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        registered = {
            p: read_registered_pose(paths.registered_pose(subject, p)).T_world_bone
            for p in cfg.active_poses
        }
        got = bt.sample_truth(paths.inputs(subject).folder, poses=registered)
    stored = json.loads((paths.inputs(subject).truth_dir / "trochlea.json").read_text())["axes"]
    rows = []
    for a in RULE_AXES:
        t = {k: np.asarray(v, float) for k, v in stored[a].items()}
        d, c = bt.axis_errors(got["axes"][a], t)
        rows.append(dict(subject=subject, axis=a, dir=d, centre=c,
                         line=bt.line_error(got["axes"][a], t)))
    cache.mkdir(parents=True, exist_ok=True)
    f.write_text(json.dumps(rows))
    return rows


# --------------------------------------------------------------------------------------------
# Tables
# --------------------------------------------------------------------------------------------
def _gross(df: pd.DataFrame, a: str) -> pd.Series:
    return (df[f"{a}.dir"] > 5.0) | (df[f"{a}.centre"] > 5.0)


def axis_table(df: pd.DataFrame) -> pd.DataFrame:
    rows = []
    for rule, g in df.groupby("rule", sort=False):
        r = {"rule": rule, "n": len(g)}
        for a in RULE_AXES:
            r[f"{a} gross"] = int(_gross(g, a).sum())
            r[f"{a} line med"] = g[f"{a}.line"].median()
            r[f"{a} line p90"] = g[f"{a}.line"].quantile(0.9)
            r[f"{a} within"] = ((g[f"{a}.dir"] <= 2.0) & (g[f"{a}.line"] <= 1.0)).mean()
        rows.append(r)
    return pd.DataFrame(rows).set_index("rule").round(2)


def model_table(df: pd.DataFrame) -> pd.DataFrame:
    rows = []
    for rule, g in df.groupby("rule", sort=False):
        for side in ("pipe", "truth"):
            r = {"rule": rule, "inputs": "pipeline" if side == "pipe" else "truth"}
            cols = [f"{side}.{m}.ml" for m in MA_MODELS]
            r["undefined"] = int(g[cols].isna().to_numpy().sum())
            for meas in PF:
                v = pd.concat([g[f"{side}.{m}.{meas}"] for m in MA_MODELS]).dropna()
                r[meas] = f"{v.median():.2f} / {v.quantile(0.9):.2f} / {int((v > LIMIT).sum())}"
            rows.append(r)
    return pd.DataFrame(rows).set_index(["rule", "inputs"])


def main(argv: list[str]) -> int:
    args = [a for a in argv if not a.startswith("--")]
    study = Path(args[0]) if args else SAMPLE
    cfg = load_config(study)
    paths = StudyPaths.from_config(cfg)
    cache = Path(cfg.output) / ".bench-facet-rules-2"  # -2: the truth's own patches
    subjects = [
        s for s in cfg.subject_ids() if (paths.inputs(s).truth_dir / "poses.json").is_file()
    ]
    rows = []
    for s in subjects:
        rows += subject_rows(cfg, paths, s, cache)
    df = pd.DataFrame(rows)
    pd.set_option("display.width", 200)
    print(f"== {study}: {len(subjects)} subjects; facet rules (trochlea.facet_rule)")
    print("axes against the truth regenerated under each rule (deg / mm; gross = > 5 deg or "
          "> 5 mm; within = 2 deg and 1 mm of line error)")
    print(axis_table(df).to_string())
    print(f"PF moving-axis models ({', '.join(MA_MODELS)}) against the TRUE kinematics at the "
          f"evaluation poses: per-subject RMSE median / p90 / count > {LIMIT:g} (mm or deg), "
          "pipeline inputs (registered poses, the stage's axes) and truth inputs (true poses, "
          "the truth's axes)")
    print(model_table(df).to_string())
    if "--no-pose-only" not in argv:
        po = pd.DataFrame([r for s in subjects for r in pose_only_rows(cfg, paths, s, cache)])
        own = df[df.rule == ax.DEFAULT_FACET_RULE]
        print(f"the truth's procedure fed the REGISTERED poses against the stored truth "
              f"(rule {ax.DEFAULT_FACET_RULE}), beside the stage")
        for a in RULE_AXES:
            g = po[po.axis == a]
            gross = int(((g.dir > 5.0) | (g.centre > 5.0)).sum())
            print(f"  {a}: poses alone: line median {g.line.median():.2f} mm, p90 "
                  f"{g.line.quantile(0.9):.2f}, gross {gross} of {len(g)}; the stage: line median "
                  f"{own[f'{a}.line'].median():.2f} mm, gross {int(_gross(own, a).sum())}")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
