"""Do a study's conclusions survive the pipeline? The statistics with the pipeline's inputs
against the same statistics with the synthetic truth's poses and axes swapped in (issue 19).

Usage: ``python tests/benchmarks/bench_conclusions.py [STUDY.yaml] [--csv FILE]`` (default: the
committed sample; the issue's cohort is ``kneepipe synth --subjects 100 --seed 11``). Runs
``kneepipe run`` on the study first (cached), then builds two tidy kinematics tables:

``pipeline``
    the study's own ``predict/kinematics.csv`` with its QC exclusions applied, exactly what
    ``kneepipe evaluate`` gave the statistics;
``truth``
    every subject recalibrated and predicted in-process from ``truth/poses.json`` (the reference
    EOS kinematics and every model's TF flexion) and ``truth/trochlea.json`` (the axes), with
    the pipeline's landmarks and model settings; no QC exclusion (nothing is flagged in the
    truth). Models the truth's own inputs leave undefined are missing there too.

and compares, per measure and evaluation pose:

1. the per-subject model error ``|model - EOS|`` (and the per-subject RMSE over the evaluation
   poses): median and max over subjects and models of ``pipeline - truth``, and the subjects in
   the statistics (i.e. not flagged) whose RMSE moved more than 3 mm / 5 deg;
2. which model is better: the sign of every paired difference of absolute errors between two
   models of one subject, and of the mean paired difference of each cell;
3. every RM-ANOVA decision (``p < alpha / family``, Greenhouse-Geisser corrected where Mauchly
   rejects sphericity, as Table 3 reports it) and every post-hoc decision (Bonferroni
   ``significant`` and the sign of the mean difference), on the truth with all subjects and on
   the truth restricted to the pipeline's subjects and poses (what exclusion alone changes);
4. whether the pooled table reverses the per-subject medians: for each pair of models and
   measure, the order of the pooled RMSE (``All`` row of Table 1) against the order of the
   per-subject median RMSE, in both tables.

The targets (issue 19 item 5) are printed beside the figures. Nothing here is tuned: the truth
is what ``kneepipe synth`` stored, the pipeline's numbers are the study's files.
"""

from __future__ import annotations

import dataclasses
import itertools
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(REPO))

import kneepipe  # noqa: E402, F401  (before numpy: pins the floating-point kernels)

# isort: split
import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402

from kneepipe import qc  # noqa: E402
from kneepipe.io.tables import read_kinematics  # noqa: E402
from kneepipe.models import build_available_models  # noqa: E402
from kneepipe.models.predict import flexion_grid_deg, predict_subject  # noqa: E402
from kneepipe.stages import calibrate, evaluate  # noqa: E402
from kneepipe.stats import agreement  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_calibration_sources import truth_inputs  # noqa: E402
from bench_truth_errors import run_study  # noqa: E402

PF = ["ml", "ap", "si", "flexion", "rotation", "tilt"]
TRANSLATIONS = {"ml", "ap", "si"}
#: issue 19 item 5 targets: median per-subject difference, largest unflagged subject (mm, deg)
MEDIAN_TARGET = {"mm": 0.5, "deg": 1.0}
SUBJECT_TARGET = {"mm": 3.0, "deg": 5.0}
SAME_DECISIONS_TARGET = 0.95
#: pooled / median orders closer than this (mm, deg) are ties, not reversals
TIE = 0.05


def unit(measure: str) -> str:
    return "mm" if measure in TRANSLATIONS else "deg"


# --------------------------------------------------------------------------------------------
# The two tables
# --------------------------------------------------------------------------------------------
def pipeline_table(cfg, paths, subjects: list[str]) -> tuple[pd.DataFrame, qc.Exclusions]:
    """The study's kinematics table and what its QC takes out of the statistics."""
    data = read_kinematics(paths.kinematics)
    data = data[data["subject"].isin(subjects)]
    decided = evaluate.study_qc(cfg, paths, subjects)
    return qc.drop_excluded(data, decided), decided


def truth_subject(cfg, paths, subject: str) -> pd.DataFrame:
    """One subject's EOS and model kinematics from the truth's poses and axes (tidy)."""
    data, _ = calibrate.calibration_data(cfg, paths, subject)
    T_ft, T_fp, axes = truth_inputs(paths.inputs(subject).truth_dir, data.pose_names)
    th = calibrate.tf_flexion_deg(T_ft, data.T_femur_acs, data.T_tibia_acs)
    data = dataclasses.replace(
        data, axes=axes, T_femur_tibia=T_ft, T_femur_patella=T_fp, tf_flexion_deg=th
    )
    models, _undefined = build_available_models(
        cfg.models.ids, data, moving_axis_offset=cfg.models.moving_axis_offset
    )
    grid = flexion_grid_deg(cfg.models.curve_range_deg, cfg.models.curve_step_deg)
    kin, _curves, _gaps = predict_subject(
        subject,
        models,
        data.pose_names,
        th,
        T_ft,
        T_fp,
        data.T_femur_acs,
        data.T_tibia_acs,
        data.T_patella_acs,
        grid,
        pf_translations=cfg.kinematics.pf_translations,
    )
    return kin


def truth_table(cfg, paths, subjects: list[str]) -> pd.DataFrame:
    frames = []
    for s in subjects:
        try:
            frames.append(truth_subject(cfg, paths, s))
        except Exception as exc:  # reported: a subject the truth cannot calibrate either
            print(f"{s}: no truth table ({type(exc).__name__}: {exc})")
    return pd.concat(frames, ignore_index=True)


def restrict(data: pd.DataFrame, like: pd.DataFrame) -> pd.DataFrame:
    """Rows of ``data`` whose (subject, pose) pair is present in ``like``."""
    keys = pd.MultiIndex.from_frame(like[["subject", "pose"]].drop_duplicates())
    return data[pd.MultiIndex.from_frame(data[["subject", "pose"]]).isin(keys)]


# --------------------------------------------------------------------------------------------
# Comparisons
# --------------------------------------------------------------------------------------------
def errors(data: pd.DataFrame, cfg) -> pd.DataFrame:
    """Absolute model error per model, measure, pose and subject (``abs``)."""
    pairs = agreement.paired_differences(
        data, cfg.stats.reference, list(cfg.evaluation_poses), PF, list(cfg.models.ids)
    )
    pairs["abs"] = pairs["difference"].abs()
    for c in ("source", "measure", "pose"):
        pairs[c] = pairs[c].astype(str)
    return pairs[["source", "measure", "pose", "subject", "abs"]]


def subject_rmse(err: pd.DataFrame) -> pd.DataFrame:
    """Per-subject RMSE over the evaluation poses, per model and measure (``rmse``)."""
    return (
        err.assign(sq=err["abs"] ** 2)
        .groupby(["source", "measure", "subject"])["sq"]
        .mean()
        .pow(0.5)
        .rename("rmse")
        .reset_index()
    )


def error_differences(pipe: pd.DataFrame, truth: pd.DataFrame) -> pd.DataFrame:
    keys = [c for c in pipe.columns if c not in ("abs", "rmse")]
    col = "abs" if "abs" in pipe else "rmse"
    both = pipe.merge(truth, on=keys, suffixes=("_pipe", "_truth"))
    both["diff"] = both[f"{col}_pipe"] - both[f"{col}_truth"]
    return both


def better_model_agreement(pe: pd.DataFrame, te: pd.DataFrame) -> tuple[float, float, int]:
    """Share of per-subject and of per-cell (mean) model-pair orders that agree."""
    keys = ["measure", "pose", "subject"]
    wide_p = pe.pivot_table(index=keys, columns="source", values="abs")
    wide_t = te.pivot_table(index=keys, columns="source", values="abs")
    common = wide_p.index.intersection(wide_t.index)
    wide_p, wide_t = wide_p.loc[common], wide_t.loc[common]
    same_subject, n_subject, same_cell, n_cell = 0, 0, 0, 0
    for a, b in itertools.combinations(wide_p.columns, 2):
        dp, dt = wide_p[a] - wide_p[b], wide_t[a] - wide_t[b]
        ok = dp.notna() & dt.notna()
        same_subject += int((np.sign(dp[ok]) == np.sign(dt[ok])).sum())
        n_subject += int(ok.sum())
        mp = dp[ok].groupby(level=["measure", "pose"]).mean()
        mt = dt[ok].groupby(level=["measure", "pose"]).mean()
        same_cell += int((np.sign(mp) == np.sign(mt)).sum())
        n_cell += len(mp)
    return same_subject / n_subject, same_cell / n_cell, n_cell


def anova_decisions(tables: dict, alpha: float, family: int) -> pd.Series:
    aov = tables["anova"]
    p = np.where(aov["sphericity"].astype(bool), aov["p_unc"], aov["p_gg"])
    return pd.Series(p < alpha / family, index=pd.MultiIndex.from_frame(aov[["measure", "pose"]]))


def posthoc_decisions(tables: dict) -> pd.Series:
    """Per cell and pair: -1 / +1 significant with that sign of the mean difference, 0 not."""
    ph = tables["posthoc"]
    d = np.where(ph["significant"].astype(bool), np.sign(ph["mean_diff"]), 0).astype(int)
    idx = pd.MultiIndex.from_frame(ph[["measure", "pose", "level_i", "level_j"]].astype(str))
    return pd.Series(d, index=idx)


def same_share(a: pd.Series, b: pd.Series) -> tuple[int, int]:
    common = a.index.intersection(b.index)
    return int((a.loc[common] == b.loc[common]).sum()), len(common)


def pooled_reversals(data: pd.DataFrame, cfg) -> dict[tuple[str, str, str], str]:
    """Model pairs and measures whose pooled RMSE order differs from the per-subject medians:
    ``{(measure, model a, model b): description}``."""
    rm = subject_rmse(errors(data, cfg))
    pooled = rm.assign(sq=rm["rmse"] ** 2).groupby(["source", "measure"])["sq"].mean() ** 0.5
    median = rm.groupby(["source", "measure"])["rmse"].median()
    out = {}
    models = [m for m in cfg.models.ids if m in set(rm["source"])]
    for a, b in itertools.combinations(models, 2):
        for m in PF:
            try:
                sp = np.sign(pooled[a, m] - pooled[b, m])
                sm = np.sign(median[a, m] - median[b, m])
            except KeyError:
                continue
            near_tie = min(abs(pooled[a, m] - pooled[b, m]), abs(median[a, m] - median[b, m]))
            if sp != sm and near_tie > TIE:
                out[m, a, b] = (
                    f"{m}: {a} vs {b} pooled {pooled[a, m]:.2f} / {pooled[b, m]:.2f}, "
                    f"medians {median[a, m]:.2f} / {median[b, m]:.2f}"
                )
    return out


# --------------------------------------------------------------------------------------------
# Report
# --------------------------------------------------------------------------------------------
def verdict(ok: bool) -> str:
    return "met" if ok else "NOT met"


def print_error_table(pose_diff: pd.DataFrame, subj_diff: pd.DataFrame) -> bool:
    print("per-subject model error, pipeline - truth (|model - EOS| at each pose; RMSE over poses)")
    print(
        f"{'measure':9s} {'median |d|':>10s} {'p90 |d|':>8s} {'max |d|':>8s}   "
        f"{'RMSE med':>8s} {'RMSE max':>8s} {'> limit':>7s}  unit"
    )
    ok = True
    for m in PF:
        d = pose_diff.loc[pose_diff["measure"] == m, "diff"].abs()
        r = subj_diff.loc[subj_diff["measure"] == m, "diff"].abs()
        u = unit(m)
        over = int((r > SUBJECT_TARGET[u]).sum())
        ok &= bool(d.median() <= MEDIAN_TARGET[u]) and over == 0
        print(
            f"{m:9s} {d.median():10.2f} {d.quantile(0.9):8.2f} {d.max():8.2f}   "
            f"{r.median():8.2f} {r.max():8.2f} {over:7d}  {u}"
        )
    return ok


def main(argv: list[str]) -> int:
    csv = None
    if "--csv" in argv:
        i = argv.index("--csv")
        csv = Path(argv[i + 1])
        argv = argv[:i] + argv[i + 2 :]
    cfg, paths = run_study(argv)
    subjects = [
        s
        for s in sorted(p.name for p in Path(cfg.subjects.root).iterdir() if p.is_dir())
        if (paths.inputs(s).truth_dir / "poses.json").is_file()
        and "left" not in (paths.inputs(s).folder / "subject.yaml").read_text()
        and paths.models_file(s).is_file()
    ]
    pipe, decided = pipeline_table(cfg, paths, subjects)
    truth = truth_table(cfg, paths, subjects)
    truth_same = restrict(truth, pipe)
    n_pipe = pipe["subject"].nunique()
    print(
        f"== {cfg.study}: {len(subjects)} subjects; the pipeline's statistics keep {n_pipe} "
        f"({len(decided.subjects)} excluded, {len(decided.poses)} subject-poses excluded by QC)"
    )

    pe, te = errors(pipe, cfg), errors(truth, cfg)
    pose_diff = error_differences(pe, te)
    subj_diff = error_differences(subject_rmse(pe), subject_rmse(te))
    errors_ok = print_error_table(pose_diff, subj_diff)
    worst = subj_diff.reindex(subj_diff["diff"].abs().sort_values(ascending=False).index).head(5)
    print("largest per-subject RMSE changes (subject in the statistics):")
    for r in worst.itertuples():
        print(
            f"  {r.subject} {r.source:9s} {r.measure:8s} pipeline {r.rmse_pipe:6.2f}  "
            f"truth {r.rmse_truth:6.2f}  {unit(r.measure)}"
        )

    same_subj, same_cell, n_cells = better_model_agreement(pe, te)
    print(
        f"\nwhich model is better (sign of the paired |error| difference, {len(cfg.models.ids)} "
        f"models): per subject {same_subj:.1%} the same, per cell mean {same_cell:.1%} "
        f"of {n_cells}"
    )

    kw = dict(
        reference=cfg.stats.reference,
        evaluation_poses=list(cfg.evaluation_poses),
        alpha=cfg.stats.alpha,
        family=cfg.stats.family,
        models=list(cfg.models.ids),
    )
    tables = {
        "pipeline": evaluate.evaluate_frame(pipe, **kw),
        "truth": evaluate.evaluate_frame(truth, **kw),
        "truth, same subjects": evaluate.evaluate_frame(truth_same, **kw),
    }
    a, f = cfg.stats.alpha, cfg.stats.family
    decisions_ok = True
    print("\nsignificance decisions, pipeline against:")
    for name in ("truth", "truth, same subjects"):
        sa, na = same_share(
            anova_decisions(tables["pipeline"], a, f), anova_decisions(tables[name], a, f)
        )
        sp, np_ = same_share(posthoc_decisions(tables["pipeline"]), posthoc_decisions(tables[name]))
        share = (sa + sp) / (na + np_)
        if name == "truth":
            decisions_ok = share >= SAME_DECISIONS_TARGET
        print(
            f"  {name:21s} RM-ANOVA {sa}/{na} the same, post-hoc {sp}/{np_}; all "
            f"{share:.1%} (target >= {SAME_DECISIONS_TARGET:.0%})"
        )

    print("\npooled RMSE order against the per-subject median order (model pairs x measures):")
    reversals = {}
    for name, data in (("pipeline", pipe), ("truth", truth)):
        reversals[name] = pooled_reversals(data, cfg)
        print(f"  {name}: {len(reversals[name])} reversed")
        for line in reversals[name].values():
            print(f"    {line}")

    print("\ntargets (issue 19 item 5):")
    print(
        f"  per-subject differences (median <= 0.5 mm / 1 deg, no subject in the statistics "
        f"above 3 mm / 5 deg): {verdict(errors_ok)}"
    )
    print(f"  the same decision in >= 95 % of cells: {verdict(decisions_ok)}")
    print(
        f"  the pooled table does not reverse the per-subject medians where the truth does "
        f"not: {verdict(set(reversals['pipeline']) <= set(reversals['truth']))}"
    )
    if csv is not None:
        subj_diff.to_csv(csv, index=False)
        print(f"per-subject RMSE differences written to {csv}")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv))
