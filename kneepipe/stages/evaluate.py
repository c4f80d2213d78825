"""Stage 6, ``kneepipe evaluate``: the paper's statistics from a tidy kinematics table.

Reads ``predict/kinematics.csv`` (or any tidy table of the documented schema, e.g. exported
from AnyBody or OpenSim: columns ``subject, source, pose, tf_flexion_deg, measure, value``) and
writes, under ``evaluate/``:

- ``rmse.csv`` (Table 1), ``mean_diff.csv`` (Table 2, model - reference), ``predictive.csv``
  (Table 3), ``descriptives.csv`` (Supplementary Tables 2-8), ``normality.csv`` (Shapiro-Wilk),
  ``anova.csv`` (RM-ANOVA, Mauchly, GG / HF), ``posthoc.csv`` (SPSS Bonferroni, Supp. Table 9);
- ``meta.json``: reference, poses, alpha, family, n per cell, excluded subjects and subject-poses
  with their reasons, kneepipe version;
- ``qc.csv`` (the stage; :mod:`kneepipe.qc`): every register flag and trochlea warning of the
  study with what it does to the statistics (``qc.exclude_flagged``).

Scope: measures default to the six PF measures present (TF ``tf_*`` rows are ignored); sources
to the reference plus every other source except ``truth``. Definitions: kneepipe.stats and
DESIGN.md "Statistics". Unrounded numbers; the report rounds.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import pandas as pd

import kneepipe
from kneepipe import qc
from kneepipe.config import StudyConfig
from kneepipe.errors import InputError
from kneepipe.io.artefacts import read_registered_pose_file
from kneepipe.io.atomic import write_csv
from kneepipe.io.models_file import read_models_file
from kneepipe.io.study_files import (
    read_evaluation_meta,
    read_excluded_subjects,
    read_prediction_checks,
    write_evaluation_meta,
)
from kneepipe.io.tables import read_kinematics
from kneepipe.io.trochlea_fits import read_trochlea_fits
from kneepipe.paths import StudyPaths, evaluation_file
from kneepipe.stats import agreement, anova, posthoc

from .cache import StageConfig, stage_config

STAGE = "evaluate"
PER_SUBJECT = False
TABLES = (
    "rmse",
    "mean_diff",
    "predictive",
    "normality",
    "anova",
    "posthoc",
    "descriptives",
)
DEFAULT_EVALUATION_POSES = ("EOS_20", "EOS_45", "EOS_60")


# --------------------------------------------------------------------------------------------
# Pure evaluation
# --------------------------------------------------------------------------------------------
def evaluate_frame(
    data: pd.DataFrame,
    *,
    reference: str = "EOS",
    evaluation_poses: Sequence[str],
    alpha: float = 0.05,
    family: int = 18,
    models: Sequence[str] | None = None,
    measures: Sequence[str] | None = None,
) -> dict[str, pd.DataFrame]:
    """Every evaluation table from a tidy DataFrame (no I/O). Keys: :data:`TABLES`.

    Parameters
    ----------
    data : pandas.DataFrame
        Tidy kinematics table (``subject, source, pose, tf_flexion_deg, measure, value``; values in
        mm or deg by measure).
    reference : str
        Reference source (default ``'EOS'``).
    evaluation_poses : sequence of str
        Poses the agreement and ANOVA tables cover.
    alpha : float
        Family-wise level (per-test level ``alpha / family``).
    family : int
        Number of ANOVAs in the family (18 in the paper: 6 measures x 3 poses).
    models : sequence of str, optional
        Model sources (the reference is dropped from it); default: every source except the
        reference and ``truth`` (:func:`kneepipe.stats.agreement.select_sources`).
    measures : sequence of str, optional
        Measures to evaluate, each present; default: the PF measures present, in the paper's
        order (:func:`kneepipe.stats.agreement.select_measures`).

    Returns
    -------
    dict of str to pandas.DataFrame
        Table name (:data:`TABLES`, in that order) -> table.

    Raises
    ------
    ValueError
        A requested model source or measure is absent from ``data``.
    """
    sources = None if models is None else [m for m in models if m != reference]
    kw: dict[str, Any] = dict(
        reference=reference, poses=list(evaluation_poses), measures=measures, sources=sources
    )
    all_poses = reference_poses(data, reference)
    desc_sources = [reference, *agreement.select_sources(data, reference, sources)]
    return {
        "rmse": agreement.rmse(data, **kw),
        "mean_diff": agreement.mean_difference(data, **kw),
        "predictive": agreement.predictive(data, **kw),
        "normality": anova.normality(data, alpha=alpha, **kw),
        "anova": anova.rm_anova(data, alpha=alpha, **kw),
        "posthoc": posthoc.pairwise_bonferroni(data, alpha=alpha, family=family, **kw),
        "descriptives": agreement.descriptives(
            data, list(evaluation_poses), poses=all_poses, measures=measures, sources=desc_sources
        ),
    }


def reference_poses(data: pd.DataFrame, reference: str) -> list[str]:
    """Every pose with reference values, ordered by mean TF flexion.

    Parameters
    ----------
    data : pandas.DataFrame
        Tidy kinematics table (``subject, source, pose, tf_flexion_deg, measure, value``).
    reference : str
        Reference source, e.g. ``'EOS'``.

    Returns
    -------
    list of str
        Poses of the reference rows (curve rows, with no pose, left out), by mean
        ``tf_flexion_deg``, ties by name.
    """
    ref = data[data["source"] == reference]
    return agreement.pose_order(ref, list(dict.fromkeys(ref["pose"].dropna())))


def _default_poses(data: pd.DataFrame, reference: str, path: Path) -> list[str]:
    present = set(data.loc[data["source"] == reference, "pose"].dropna())
    if all(p in present for p in DEFAULT_EVALUATION_POSES):
        return list(DEFAULT_EVALUATION_POSES)
    raise InputError(
        path,
        f"cannot tell the evaluation poses: {list(DEFAULT_EVALUATION_POSES)} are not all present "
        f"for {reference} (poses: {sorted(present)})",
        "pass the evaluation poses, e.g. --poses EOS_20,EOS_45,EOS_60",
        "pose",
    )


def evaluate_file(
    kinematics_csv: Path,
    out_dir: Path,
    *,
    reference: str = "EOS",
    evaluation_poses: list[str] | None = None,
    alpha: float = 0.05,
    family: int = 18,
    models: list[str] | None = None,
    excluded: dict[str, str] | None = None,
    subjects: list[str] | None = None,
    excluded_poses: dict[tuple[str, str], str] | None = None,
) -> dict[str, Path]:
    """Evaluate one tidy kinematics CSV and write the evaluation tables into ``out_dir``.

    Parameters
    ----------
    kinematics_csv : Path
        Tidy kinematics table.
    out_dir : Path
        Output folder (``evaluate/``); created if needed.
    reference : str
        Reference source (default ``'EOS'``).
    evaluation_poses : list of str, optional
        Default ``['EOS_20', 'EOS_45', 'EOS_60']`` when all present, else an InputError.
    alpha, family : float, int
        Family-wise level and number of ANOVAs (per-test level ``alpha / family``).
    models : list of str, optional
        Model sources (default: every source except the reference and ``truth``).
    excluded : dict, optional
        ``{subject: reason}``: subjects left out (recorded in meta.json).
    subjects : list of str, optional
        Keep only these subjects; listed subjects absent from the table are recorded as excluded.
    excluded_poses : dict, optional
        ``{(subject, pose): reason}``: subject-poses left out (every source; recorded in
        meta.json as ``excluded_poses``).

    Returns
    -------
    files : dict
        Table name (and ``'meta'``) -> written path.
    """
    kinematics_csv = Path(kinematics_csv)
    data = read_kinematics(kinematics_csv)
    excluded = dict(excluded or {})
    if subjects is not None:
        wanted = [str(s) for s in subjects]
        present = set(data["subject"])
        for s in wanted:
            if s not in present:
                excluded.setdefault(s, "no rows in the kinematics table")
        data = data[data["subject"].isin(wanted)]
    excluded_poses = dict(excluded_poses or {})
    before_qc = data
    data = qc.drop_excluded(data, qc.Exclusions(excluded, excluded_poses, pd.DataFrame()))
    # every subject excluded (e.g. by QC): evaluate the table before the exclusions for its
    # columns only, and write the tables empty with a note, instead of failing
    nothing_left = reference in set(before_qc["source"]) and reference not in set(data["source"])
    if nothing_left:
        data, empty = before_qc, True
    else:
        empty = False
    if reference not in set(data["source"]):
        raise InputError(
            kinematics_csv,
            f"no rows of the reference source {reference!r} "
            f"(sources: {sorted(set(data['source']))})",
            "pass --reference with one of the sources, or add the measured rows",
            "source",
        )
    if models is not None:
        missing = [m for m in models if m != reference and m not in set(data["source"])]
        if missing:
            raise InputError(
                kinematics_csv, f"model source(s) {missing} have no rows",
                "run predict for them or leave them out of --models", "source",
            )  # fmt: skip
    if evaluation_poses is None:
        evaluation_poses = _default_poses(data, reference, kinematics_csv)
    ref_poses = set(data.loc[data["source"] == reference, "pose"].dropna())
    absent = [p for p in evaluation_poses if p not in ref_poses]
    before_poses = set(before_qc.loc[before_qc["source"] == reference, "pose"].dropna())
    emptied = [p for p in absent if p in before_poses]  # every subject's pose left out by QC
    if emptied and len(emptied) < len(evaluation_poses):
        evaluation_poses = [p for p in evaluation_poses if p not in emptied]
        absent = [p for p in absent if p not in emptied]
    elif emptied:
        data, empty = before_qc, True
        ref_poses, absent = before_poses, []
    if absent:
        raise InputError(
            kinematics_csv, f"evaluation pose(s) {absent} have no {reference} values",
            f"choose among {sorted(ref_poses)}", "pose",
        )  # fmt: skip
    measures = agreement.select_measures(data)
    if not measures:
        raise InputError(
            kinematics_csv,
            "no patellofemoral measures (ml, ap, si, flexion, rotation, tilt) in column 'measure'",
            "export the six PF measures under these names", "measure",
        )  # fmt: skip
    try:
        tables = evaluate_frame(
            data, reference=reference, evaluation_poses=evaluation_poses, alpha=alpha,
            family=family, models=models, measures=measures,
        )  # fmt: skip
    except ValueError as exc:
        raise InputError(
            kinematics_csv,
            str(exc),
            "check the table against the documentation (File formats, 'Kinematics table')",
        ) from None
    if empty:
        tables = {name: frame.iloc[0:0] for name, frame in tables.items()}
        data = data.iloc[0:0]
    out_dir = Path(out_dir)
    files: dict[str, Path] = {}
    for name in TABLES:
        files[name] = write_csv(evaluation_file(out_dir, name), tables[name])
    meta = _meta(tables, kinematics_csv, reference, evaluation_poses, alpha, family, excluded, data)
    meta["excluded_poses"] = {f"{s}/{p}": r for (s, p), r in sorted(excluded_poses.items())}
    if emptied and not empty:
        meta["emptied_poses"] = emptied
        meta["note"] = (
            f"no subject is left at {', '.join(emptied)} after the exclusions: the statistics "
            "cover the other evaluation poses (the study's report/qc.md says why)"
        )
    if empty:
        meta["note"] = (
            "no subject is left in the statistics: every one was excluded (meta.json excluded "
            "and excluded_poses; the study's report/qc.md says why)"
        )
    files["meta"] = write_evaluation_meta(out_dir / "meta.json", meta)
    return files


def _meta(tables, kinematics_csv, reference, poses, alpha, family, excluded, data) -> dict:
    aov = tables["anova"]
    n_cells = {f"{r.measure}/{r.pose}": int(r.n) for r in aov.itertuples(index=False)}
    dropped = {}
    cells = anova.wide_cells(
        data, reference, list(poses), list(aov["measure"].unique()) or None,
        [s for s in tables["predictive"]["source"].unique()] or None,
    ) if len(data) else []  # fmt: skip
    for mea, pose, _, drop in cells:
        if drop:
            dropped[f"{mea}/{pose}"] = drop
    sources = list(dict.fromkeys(tables["predictive"]["source"]))
    return {
        "kneepipe_version": kneepipe.__version__,
        "kinematics_csv": str(Path(kinematics_csv).resolve()),
        "reference": reference,
        "evaluation_poses": list(poses),
        "all_poses": reference_poses(data, reference),
        "models": sources,
        "measures": list(dict.fromkeys(tables["rmse"]["measure"])),
        "alpha": float(alpha),
        "family": int(family),
        "per_test_alpha": float(alpha) / int(family),
        "n_subjects": int(data["subject"].nunique()),
        "n_per_cell": n_cells,
        "dropped_listwise": dropped,
        "excluded": {str(k): str(v) for k, v in excluded.items()},
        "mean_diff_sign": "model - reference (the paper's Table 2 prints reference - model)",
        "posthoc_sign": "level_i - level_j, level_i = reference (as Supplementary Table 9)",
    }


# --------------------------------------------------------------------------------------------
# Stage interface
# --------------------------------------------------------------------------------------------
#: The config fields this stage reads (its cache key; kneepipe.stages.cache).
READS = ("stats", "qc.exclude_flagged", "models.ids", "poses")


def settings(cfg: StudyConfig) -> StageConfig:
    """The part of the study config this stage reads besides its input file.

    Parameters
    ----------
    cfg : StudyConfig
        The validated study config.

    Returns
    -------
    StageConfig
        The read-only view of the fields in ``READS``; part of the stage's cache key.
    """
    return stage_config(cfg, READS, STAGE)


def _qc_sources(cfg: StageConfig, paths: StudyPaths, subjects: list[str]) -> list[Path]:
    """The files the QC table is built from: every register pose file and trochlea fit."""
    files = [paths.registered_pose(s, p) for s in subjects for p in cfg.active_poses]
    files += [paths.trochlea_fits(s) for s in subjects]
    files += [paths.models_file(s) for s in subjects]
    files += [paths.prediction_checks(s) for s in subjects]
    return [f for f in files if f.is_file()]


def inputs(cfg: StageConfig, paths: StudyPaths, subjects: list[str]) -> list[Path]:
    """The study's tidy kinematics table and the flags of every subject (register, trochlea).

    Parameters
    ----------
    cfg : StageConfig
        This stage's settings (:func:`settings`); reading an undeclared field raises
        ``UndeclaredSetting``.
    paths : StudyPaths
        The study's input and output paths (:mod:`kneepipe.paths`).
    subjects : list of str
        The subject ids of the study (in order).

    Returns
    -------
    list of Path
        The files the stage reads; their hashes are part of the cache key.
    """
    extra = [paths.excluded_subjects] if paths.excluded_subjects.is_file() else []
    return [paths.kinematics, *extra, *_qc_sources(cfg, paths, subjects)]


def outputs(cfg: StageConfig, paths: StudyPaths, subjects: list[str]) -> list[Path]:
    """The evaluation tables, meta.json and the QC table.

    Parameters
    ----------
    cfg : StageConfig
        This stage's settings (:func:`settings`); reading an undeclared field raises
        ``UndeclaredSetting``.
    paths : StudyPaths
        The study's input and output paths (:mod:`kneepipe.paths`).
    subjects : list of str
        The subject ids of the study (in order).

    Returns
    -------
    list of Path
        The files the stage writes; a unit re-runs when one is missing or modified.
    """
    return [evaluation_file(paths.evaluate_dir, n) for n in TABLES] + [
        paths.evaluate_dir / "meta.json",
        paths.evaluate_dir / "qc.csv",
    ]


def study_qc(cfg: StageConfig, paths: StudyPaths, subjects: list[str]) -> qc.Exclusions:
    """The study's findings (register flags, trochlea warnings) and what leaves the statistics.

    Parameters
    ----------
    cfg : StageConfig
        This stage's settings (:func:`settings`); reading an undeclared field raises
        ``UndeclaredSetting``.
    paths : StudyPaths
        The study's input and output paths (:mod:`kneepipe.paths`).
    subjects : list of str
        The subject ids of the study (in order).

    Returns
    -------
    qc.Exclusions
        The subjects and subject-poses that leave the statistics, with reasons, and every
        finding with its action (:func:`kneepipe.qc.decide`).

    Raises
    ------
    InputError
        A register, trochlea, calibrate or predict file that exists does not match its schema.
    """
    findings: list[qc.Finding] = []
    for s in subjects:
        for pose in cfg.active_poses:
            f = paths.registered_pose(s, pose)
            if f.is_file():
                findings += qc.register_findings(s, pose, read_registered_pose_file(f).document())
        f = paths.trochlea_fits(s)
        if f.is_file():
            findings += qc.trochlea_findings(s, read_trochlea_fits(f, s).document())
        f = paths.models_file(s)
        if f.is_file():
            findings += qc.calibrate_findings(s, read_models_file(f, s).document())
        f = paths.prediction_checks(s)
        if f.is_file():
            findings += qc.predict_findings(s, read_prediction_checks(f, s).document())
    roles = {p: spec.role for p, spec in cfg.poses.items()}
    return qc.decide(findings, roles, cfg.qc.exclude_flagged)


def run(cfg: StageConfig, paths: StudyPaths, subjects: list[str]) -> dict:
    """Evaluate ``subjects`` of the study; returns a summary.

    Subjects that ``kneepipe run`` left out (a unit failed; ``excluded_subjects.json``) are
    recorded in ``meta.json`` with the reason, and the report says so.

    Parameters
    ----------
    cfg : StageConfig
        This stage's settings (:func:`settings`); reading an undeclared field raises
        ``UndeclaredSetting``.
    paths : StudyPaths
        The study's input and output paths (:mod:`kneepipe.paths`).
    subjects : list of str
        The subject ids of the study (in order).

    Returns
    -------
    dict
        Summary: ``stage``, ``files`` (written paths), ``n_subjects``,
        ``n_subjects_in_statistics`` and ``qc`` counts (flags, warnings, undefined models,
        excluded subjects and poses).

    Raises
    ------
    InputError
        The kinematics table or a QC source is unusable, or the evaluation poses are absent.
    """
    excluded = read_excluded_subjects(paths.excluded_subjects)
    decided = study_qc(cfg, paths, list(subjects))
    for s, reason in decided.subjects.items():
        excluded.setdefault(s, f"QC: {reason}")
    write_csv(paths.evaluate_dir / "qc.csv", decided.table)
    files = evaluate_file(
        paths.kinematics,
        paths.evaluate_dir,
        reference=cfg.stats.reference,
        evaluation_poses=list(cfg.evaluation_poses),
        alpha=cfg.stats.alpha,
        family=cfg.stats.family,
        models=list(cfg.models.ids),
        subjects=list(subjects),
        excluded=excluded,
        excluded_poses=decided.poses,
    )
    flags = decided.table[decided.table["kind"] == "flag"]
    n_undefined = int((decided.table["kind"] == "undefined").sum())
    meta = read_evaluation_meta(files["meta"], "re-run `kneepipe evaluate --force`")
    return {
        "stage": STAGE,
        "files": [str(p) for p in files.values()],
        "n_subjects": len(subjects),
        "n_subjects_in_statistics": meta.n_subjects,
        "qc": {
            "flags": len(flags),
            "warnings": int((decided.table["kind"] == "warning").sum()),
            "undefined_models": n_undefined,
            "excluded_subjects": len(decided.subjects),
            "excluded_poses": len(decided.poses),
        },
    }
