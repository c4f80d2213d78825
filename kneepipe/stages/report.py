"""Stage 7, ``kneepipe report``: the paper's tables and Figure 3 from an evaluation folder.

Reads the files written by ``kneepipe evaluate`` (``rmse.csv`` ... ``descriptives.csv``,
``meta.json``) and writes, under ``report/``:

- ``table1`` (RMSE), ``table2`` (mean difference, model - reference, ``*`` where the post-hoc p
  < alpha / family), ``table3`` (R, R², adjusted R², category), ``supp_table1`` (model list),
  ``supp_table2`` ... ``supp_table8`` (descriptives of the reference and each model, in
  order; sources beyond seven get ``supp_table_descriptives_<source>``), ``supp_table9``
  (post-hoc, reference vs models) and ``anova_table`` (the omnibus RM-ANOVAs behind it),
  each as ``.csv``, ``.md`` and ``.tex``;
- ``figure3.png`` and ``figure3.svg``: subject-mean curves of the six PF measures against TF
  flexion (lines: ``predict/curves.csv`` when given, mean over subjects on the grid; markers: the
  measured points, subject means of value and TF flexion at each pose);
- with ``compare_paper``: ``paper_comparison.csv`` / ``.md``, our values beside the published
  ones (``kneepipe/data/paper_values.csv``; Table 2 compared in the paper's sign).
"""

from __future__ import annotations

from importlib import resources
from pathlib import Path

import numpy as np
import pandas as pd

from kneepipe.config import VIEWS, StudyConfig
from kneepipe.errors import InputError
from kneepipe.io.atomic import write_csv, write_figure, write_text
from kneepipe.io.html_report import write_html_report
from kneepipe.io.study_files import read_evaluation_meta
from kneepipe.io.tables import read_curves, read_kinematics
from kneepipe.models import leave_one_out_model_ids
from kneepipe.paths import StudyPaths, evaluation_file, report_file
from kneepipe.qc import QC_COLUMNS
from kneepipe.stats import tables as tb

from .cache import StageConfig, stage_config
from .evaluate import TABLES as EVALUATION_TABLES

STAGE = "report"
PER_SUBJECT = False
TABLE_NAMES = (
    "table1", "table2", "table3", *(f"supp_table{i}" for i in range(1, 10)), "anova_table"
)  # fmt: skip
FORMATS = ("csv", "md", "tex")


# --------------------------------------------------------------------------------------------
# Reading
# --------------------------------------------------------------------------------------------
def read_evaluation(evaluation_dir: Path) -> tuple[dict[str, pd.DataFrame], dict]:
    """Load the evaluate stage's tables and meta.json; InputError when one is missing.

    Parameters
    ----------
    evaluation_dir : Path
        The evaluate stage's folder (``evaluate/``).

    Returns
    -------
    frames : dict of str to pandas.DataFrame
        Table name (``EVALUATION_TABLES``) -> table (an empty file gives an empty table).
    meta : dict
        The content of ``meta.json``.

    Raises
    ------
    InputError
        A table is missing or not a readable CSV, or meta.json does not match its schema.
    """
    evaluation_dir = Path(evaluation_dir)
    fix = f"run `kneepipe evaluate --kinematics FILE --out {evaluation_dir}` first"
    frames = {}
    for name in EVALUATION_TABLES:
        path = evaluation_file(evaluation_dir, name)
        if not path.is_file():
            raise InputError(path, "evaluation table not found", fix)
        try:
            frames[name] = pd.read_csv(path, keep_default_na=True)
        except pd.errors.EmptyDataError:
            frames[name] = pd.DataFrame()
        except pd.errors.ParserError as exc:
            raise InputError(path, f"not a readable CSV ({exc})", fix) from None
    meta = read_evaluation_meta(evaluation_dir / "meta.json", fix).document()
    for name in ("rmse", "mean_diff", "predictive", "descriptives"):
        if "category" in frames[name]:
            frames[name]["category"] = frames[name]["category"].fillna("")
    return frames, meta


def paper_values() -> pd.DataFrame:
    """The paper's published Table 1, 2, 3 and Supplementary Table 2 values (package data).

    Returns
    -------
    pandas.DataFrame
        One row per published value: ``table, source, row, measure, value, spread,
        spread_kind, mark, note`` (``value`` and ``spread`` NaN when blank; ``mark`` and
        ``note`` text).
    """
    ref = resources.files("kneepipe") / "data" / "paper_values.csv"
    with resources.as_file(ref) as path:
        return pd.read_csv(path, dtype={"mark": str, "note": str}, keep_default_na=False,
                           na_values={"value": [""], "spread": [""]})  # fmt: skip


# --------------------------------------------------------------------------------------------
# Tables
# --------------------------------------------------------------------------------------------
def leave_one_out_note(models: list[str]) -> list[str]:
    """The table note naming the models evaluated leave-one-pose-out (none: no note).

    Parameters
    ----------
    models : list of str
        Model ids of the report.

    Returns
    -------
    list of str
        One note, or empty when no model is evaluated leave-one-pose-out.
    """
    loo = leave_one_out_model_ids(models)
    if not loo:
        return []
    return [
        "Evaluated leave-one-pose-out: " + ", ".join(loo) + " (calibrated on evaluation poses "
        "too, so each evaluation pose is predicted by the model calibrated without it; the "
        "curves use the model calibrated on every pose)."
    ]


def build_tables(
    frames: dict[str, pd.DataFrame], meta: dict
) -> dict[str, tuple[pd.DataFrame, str, list[str]]]:
    """``name -> (table, caption, notes)`` for every report table.

    Parameters
    ----------
    frames : dict of str to pandas.DataFrame
        The evaluation tables (:func:`read_evaluation`).
    meta : dict
        The evaluation's meta.json (reference, alpha, family, poses, models, n, exclusions).

    Returns
    -------
    dict of str to (pandas.DataFrame, str, list of str)
        ``table1``, ``table2``, ``table3``, ``supp_table1``, ``supp_table9``, ``anova_table``
        -> (table, caption, notes).
    """
    ref = meta.get("reference", "EOS")
    alpha, family = meta.get("alpha", 0.05), meta.get("family", 18)
    poses = meta.get("evaluation_poses", [])
    level = alpha / family
    n_text = _n_sentence(meta)
    models = meta.get("models") or list(dict.fromkeys(frames["rmse"]["source"]))
    loo = leave_one_out_note(models)
    out: dict[str, tuple[pd.DataFrame, str, list[str]]] = {}
    out["table1"] = (
        tb.table1(frames["rmse"]),
        f"Table 1: RMSE between {ref} and each knee model, mean ± SD across subjects.",
        [
            n_text,
            "Per pose the subject's RMSE is |model - reference|. 'Average' is built as the paper's "
            "Table 1: mean of the pose means ± sqrt(sum of pose SD²) / number of poses.",
            "'RMSE over all poses': per-subject RMSE over all evaluation poses, mean ± SD.",
            *loo,
        ],
    )
    out["table2"] = (
        tb.table2(frames["mean_diff"], frames["posthoc"], ref),
        f"Table 2: mean difference (model - {ref}) ± standard error.",
        [
            n_text,
            "Average: mean of the pose means ± mean of the pose SEs.",
            f"* Bonferroni post-hoc p < alpha/family = {alpha:g}/{family} = {level:.6f} "
            f"(all pairwise comparisons among the levels).",
            f"Sign: model - {ref}; the paper printed {ref} - model "
            "(Supplementary Table 9, I - J with I = EOS).",
            *loo,
        ],
    )
    n_pairs = _n_text(frames["predictive"]["n"]) if len(frames["predictive"]) else "?"
    out["table3"] = (
        tb.table3(frames["predictive"]),
        f"Table 3: predictive capability vs {ref}: Pearson R, R², adjusted R² pooled over "
        f"subjects x evaluation poses (n = {n_pairs}).",
        [
            "R category: W weak |R| <= 0.35, M moderate <= 0.67, S strong <= 0.90, "
            "E excellent > 0.90.",
            "Adjusted R² = 1 - (1 - R²)(n - 1)/(n - 2).",
            *loo,
        ],
    )
    out["supp_table1"] = (
        tb.supp_table1(models),
        "Supplementary Table 1: knee joint models (tibiofemoral and patellofemoral joint types).",
        loo,
    )
    desc = frames["descriptives"]
    sources = list(dict.fromkeys(desc["source"])) if len(desc) else []
    for i, src in enumerate(sources):
        name = f"supp_table{i + 2}" if i < 7 else f"supp_table_descriptives_{src}"
        out[name] = (
            tb.supp_table_descriptives(desc, src, poses),
            f"Supplementary Table {i + 2 if i < 7 else ''}: kinematic measures of "
            f"{tb.model_label(src)}, mean ± SD across subjects.".replace("Table :", "Table:"),
            [
                n_text,
                "Averages: mean of the pose means ± mean of the pose SDs; min, max and ROM per "
                "subject over all poses, then mean ± SD.",
            ],
        )
    for i in range(len(sources), 7):
        out[f"supp_table{i + 2}"] = (
            pd.DataFrame(),
            f"Supplementary Table {i + 2}: (no source)",
            [],
        )
    ci = 100 * (1 - level)
    k = int(frames["posthoc"]["k"].iloc[0]) if len(frames["posthoc"]) else 0
    posthoc_notes = [n_text]
    if k:
        posthoc_notes += [
            f"p = min(1, {k} p_t); {ci:.3f}% interval: MD ± t(1 - {level:.6f}/{k}/2, n - 1) SE.",
            f"* p < {level:.6f}. Mean difference = I - J ({ref} - model).",
        ]
    else:
        posthoc_notes.append(
            "No comparison was made: paired post-hoc tests need at least 2 subjects per cell."
        )
    out["supp_table9"] = (
        tb.supp_table9(frames["posthoc"], ref),
        f"Supplementary Table 9: post-hoc pairwise comparisons ({ref} vs models) after the "
        "one-way repeated-measures ANOVAs"
        + (f"; Bonferroni adjustment for {k} comparisons." if k else "."),
        posthoc_notes,
    )
    out["anova_table"] = (
        tb.anova_table(frames["anova"], frames["normality"]),
        "One-way repeated-measures ANOVA per measure and pose over all levels "
        f"({ref} + models): Mauchly's test, Greenhouse-Geisser and Huynh-Feldt corrections.",
        [
            n_text,
            "p Mauchly: pingouin (R mauchly.test); anova.csv also has the first-order chi-square "
            "p (mauchly_p_chi2). non-normal: Shapiro-Wilk p <= 0.05 among the levels and the "
            "model - reference differences.",
        ],
    )
    return out


def _n_text(ns: pd.Series) -> str:
    vals = sorted({int(v) for v in ns.dropna()})
    if not vals:
        return "?"
    return str(vals[0]) if len(vals) == 1 else f"{vals[0]}-{vals[-1]}"


def _n_sentence(meta: dict) -> str:
    cells = meta.get("n_per_cell", {})
    ns = sorted(set(cells.values())) if cells else []
    n_text = (
        (str(ns[0]) if len(ns) == 1 else f"{ns[0]}-{ns[-1]}")
        if ns
        else str(meta.get("n_subjects", "?"))
    )
    text = f"n = {n_text} subjects (column n per row)."
    if meta.get("excluded"):
        text += " Excluded: " + "; ".join(f"{s} ({r})" for s, r in meta["excluded"].items()) + "."
    if meta.get("excluded_poses"):
        text += (
            " Flagged registrations left out (qc.md): "
            + "; ".join(f"{k.replace('/', ' ')} ({r})" for k, r in meta["excluded_poses"].items())
            + "."
        )
    if meta.get("dropped_listwise"):
        text += " Listwise deletion in " + ", ".join(meta["dropped_listwise"]) + "."
    if meta.get("note"):
        text += " Note: " + meta["note"] + "."
    return text


def write_qc(qc_csv: Path, out_dir: Path) -> dict[str, Path]:
    """``qc.csv`` / ``qc.md``: every flag and warning of the study and what it did (kneepipe.qc).

    Parameters
    ----------
    qc_csv : Path
        The evaluate stage's ``qc.csv``; when absent an empty table is written.
    out_dir : Path
        The report folder.

    Returns
    -------
    dict of str to Path
        ``"qc.csv"`` and ``"qc.md"`` -> written path.
    """
    if Path(qc_csv).is_file():
        table = pd.read_csv(qc_csv, dtype=str, keep_default_na=False)
    else:  # an evaluation folder from elsewhere: no QC was recorded
        table = pd.DataFrame(columns=list(QC_COLUMNS))
    n_flag = int((table["kind"] == "flag").sum()) if len(table) else 0
    n_warn = int((table["kind"] == "warning").sum()) if len(table) else 0
    notes = [
        f"{n_flag} flag(s), {n_warn} warning(s). A flag says the result may be wrong (register: "
        "not converged, outline RMS too high, a view missing, an ambiguous minimum, bones not "
        "placed as a knee's); a warning says it is worth a look (trochlea axes).",
        "Rule (study.yaml qc.exclude_flagged, default true): a flag at an evaluation pose leaves "
        "that subject's pose out of every statistic; at a calibration pose, the subject.",
    ]
    shown = table
    return {
        "qc.csv": write_csv(report_file(out_dir, "qc", "csv"), table),
        "qc.md": write_text(
            report_file(out_dir, "qc", "md"), tb.to_markdown(shown, "Quality control", notes)
        ),
    }


def write_tables(tables: dict, out_dir: Path) -> dict[str, Path]:
    """Write every table as CSV, Markdown and LaTeX; returns ``'<name>.<fmt>' -> path``.

    Parameters
    ----------
    tables : dict of str to (pandas.DataFrame, str, list of str)
        Name -> (table, caption, notes), as :func:`build_tables` returns.
    out_dir : Path
        The report folder.

    Returns
    -------
    dict of str to Path
        ``"<name>.csv"``, ``"<name>.md"``, ``"<name>.tex"`` -> written path.
    """
    files = {}
    for name, (table, caption, notes) in tables.items():
        files[f"{name}.csv"] = write_csv(report_file(out_dir, name, "csv"), table)
        files[f"{name}.md"] = write_text(
            report_file(out_dir, name, "md"), tb.to_markdown(table, caption, notes)
        )
        files[f"{name}.tex"] = write_text(
            report_file(out_dir, name, "tex"), tb.to_latex(table, caption, notes)
        )
    return files


# --------------------------------------------------------------------------------------------
# Figure 3
# --------------------------------------------------------------------------------------------
_STYLE = {
    "hinge-hinge": ("tab:red", "--", "s"),
    "hinge-ma": ("tab:red", "-", "D"),
    "ma-hinge": ("tab:blue", "--", "^"),
    "ma-ma": ("tab:blue", "-", "v"),
    "int-hinge": ("tab:green", "--", "<"),
    "int-ma": ("tab:green", "-", ">"),
}


def figure3_points(descriptives: pd.DataFrame, kinematics: pd.DataFrame | None, measures, sources):
    """Subject means at the measured points: ``source, measure, pose, tf_flexion_deg, value``.

    Parameters
    ----------
    descriptives : pandas.DataFrame
        The evaluation's descriptives table (used when ``kinematics`` is None).
    kinematics : pandas.DataFrame or None
        Tidy kinematics table; when given, the means are taken from it over subjects.
    measures, sources : sequence of str
        Measures and sources to keep from ``kinematics``.

    Returns
    -------
    pandas.DataFrame
        Columns ``source, measure, pose, tf_flexion_deg, value`` (deg or mm by measure).
    """
    if kinematics is not None:
        sub = kinematics[kinematics["measure"].isin(measures) & kinematics["source"].isin(sources)]
        sub = sub.dropna(subset=["pose"])
        return (
            sub.groupby(["source", "measure", "pose"])[["tf_flexion_deg", "value"]]
            .mean()
            .reset_index()
        )
    d = descriptives[descriptives["tf_flexion_deg"].notna()]
    return d.rename(columns={"row": "pose", "mean": "value"})[
        ["source", "measure", "pose", "tf_flexion_deg", "value"]
    ]


def figure3_curves(curves: pd.DataFrame, measures, sources) -> pd.DataFrame:
    """Subject-mean curves on the flexion grid: ``source, measure, tf_flexion_deg, value``.

    A model may have no value for some subjects at some angles (a tendon that cannot close, a
    flexion its TF axis cannot reach). A mean over a changing set of subjects would jump where a
    subject drops out, so the mean is drawn only where every subject of that source has a value
    (NaN elsewhere: a gap in the line), and ``n`` says how many subjects that is.

    Parameters
    ----------
    curves : pandas.DataFrame
        Tidy curves table (``subject, source, tf_flexion_deg, measure, value``).
    measures, sources : sequence of str
        Measures and sources to keep.

    Returns
    -------
    pandas.DataFrame
        Columns ``source, measure, tf_flexion_deg, value, n`` (value in deg or mm by measure).
    """
    sub = curves[curves["measure"].isin(measures) & curves["source"].isin(sources)].copy()
    sub["tf_flexion_deg"] = sub["tf_flexion_deg"].astype(float).round(6)
    keys = ["source", "measure", "tf_flexion_deg"]
    out = sub.groupby(keys)["value"].agg(["mean", "count"]).reset_index()
    n_subjects = sub.groupby("source")["subject"].nunique()
    complete = out["count"].to_numpy() == out["source"].map(n_subjects).to_numpy()
    out["value"] = np.where(complete, out["mean"], np.nan)
    out["n"] = out["source"].map(n_subjects)
    return out[[*keys, "value", "n"]]


def plot_figure3(
    points: pd.DataFrame, curves: pd.DataFrame | None, reference: str, sources, measures
):
    """The matplotlib Figure (Agg): one panel per measure, reference black, models coloured.

    Parameters
    ----------
    points : pandas.DataFrame
        Subject means at the measured poses (:func:`figure3_points`).
    curves : pandas.DataFrame or None
        Subject-mean model curves (:func:`figure3_curves`); None: straight lines between poses.
    reference : str
        Reference source, e.g. ``'EOS'``.
    sources, measures : sequence of str
        Sources to draw and measures (one panel each, three per row).

    Returns
    -------
    matplotlib.figure.Figure
        x: TF flexion (deg); y: the measure (mm or deg).
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    ncols = 3
    nrows = max(1, int(np.ceil(len(measures) / ncols)))
    fig, axes = plt.subplots(nrows, ncols, figsize=(12, 3.6 * nrows), squeeze=False)
    for ax, mea in zip(axes.flat, measures, strict=False):
        for src in sources:
            color, ls, marker = (
                ("black", "-", "o") if src == reference else _STYLE.get(src, (None, "-", "x"))
            )
            pts = points[(points["source"] == src) & (points["measure"] == mea)].sort_values(
                "tf_flexion_deg"
            )
            label = reference if src == reference else tb.model_label(src)
            line = None
            if curves is not None and src != reference:
                cur = curves[(curves["source"] == src) & (curves["measure"] == mea)]
                if len(cur):
                    (line,) = ax.plot(
                        cur["tf_flexion_deg"], cur["value"], ls=ls, color=color, lw=1.4, label=label
                    )
            if line is None and len(pts):
                (line,) = ax.plot(
                    pts["tf_flexion_deg"],
                    pts["value"],
                    ls=ls,
                    color=color,
                    lw=1.0 if src != reference else 1.8,
                    label=label,
                )
            if len(pts):
                ax.plot(pts["tf_flexion_deg"], pts["value"], ls="none", marker=marker, ms=5,
                        color=line.get_color() if line is not None else color)  # fmt: skip
        unit = tb.MEASURE_UNITS.get(mea, "")
        ax.set_title(tb.MEASURE_LABELS.get(mea, mea))
        ax.set_xlabel("TF flexion (deg)")
        ax.set_ylabel(f"{tb.MEASURE_LABELS.get(mea, mea)} ({unit})" if unit else mea)
        ax.grid(True, lw=0.3, alpha=0.5)
    for ax in list(axes.flat)[len(measures) :]:
        ax.set_visible(False)
    handles, labels = axes.flat[0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="lower center", ncol=min(7, len(labels)), frameon=False)
    lines = "model curves" if curves is not None else "straight lines between poses"
    fig.suptitle(
        f"Subject-mean patellofemoral kinematics: markers at the measured poses, lines {lines}"
    )
    fig.subplots_adjust(
        left=0.07, right=0.98, bottom=0.16 if nrows == 2 else 0.25, top=0.9, wspace=0.3, hspace=0.45
    )  # fixed layout: tight_layout is slow
    return fig


def write_figure3(fig, out_dir: Path) -> dict[str, Path]:
    """Save the figure as PNG and SVG atomically.

    Parameters
    ----------
    fig : matplotlib.figure.Figure
        The figure (:func:`plot_figure3`); closed after saving.
    out_dir : Path
        The report folder.

    Returns
    -------
    dict of str to Path
        ``"figure3.png"`` and ``"figure3.svg"`` -> written path.
    """
    import matplotlib.pyplot as plt

    files = {}
    for fmt in ("png", "svg"):
        dest = report_file(out_dir, "figure3", fmt)
        files[f"figure3.{fmt}"] = write_figure(dest, fig, fmt, dpi=120)
    plt.close(fig)
    return files


def _read_tidy(path: Path, what: str) -> pd.DataFrame:
    if not Path(path).is_file():
        raise InputError(
            path, f"{what} not found", f"give an existing {what} or leave the option out"
        )
    if what == "curves table":
        return read_curves(path, "regenerate it with `kneepipe predict --force`")
    return read_kinematics(path)


# --------------------------------------------------------------------------------------------
# Entry points
# --------------------------------------------------------------------------------------------
def report_from_dir(
    evaluation_dir: Path,
    out_dir: Path,
    *,
    kinematics_csv: Path | None = None,
    curves_csv: Path | None = None,
    compare_paper: bool = False,
    page: dict | None = None,
) -> dict[str, Path]:
    """Write the paper-layout tables and Figure 3 from an evaluation folder.

    Parameters
    ----------
    evaluation_dir : Path
        Folder written by ``kneepipe evaluate``.
    out_dir : Path
        Report folder.
    kinematics_csv : Path, optional
        Tidy kinematics table for Figure 3's markers (default: the subject means stored in
        ``descriptives.csv``, which are the same numbers).
    curves_csv : Path, optional
        Model curves on a TF flexion grid (``predict/curves.csv``) for Figure 3's lines; without
        it the markers are joined by straight lines.
    compare_paper : bool
        Also write ``paper_comparison.csv`` / ``.md``.
    page : dict, optional
        ``title``, ``subject_pictures`` and ``provenance`` of ``index.html``
        (:func:`kneepipe.io.html_report.write_html_report`); without it the page has the
        tables, Figure 3 and the QC table only.

    Returns
    -------
    files : dict
        ``'<name>.<fmt>'`` -> written path.
    """
    frames, meta = read_evaluation(evaluation_dir)
    out_dir = Path(out_dir)
    tables = build_tables(frames, meta)
    files = write_tables(tables, out_dir)
    files.update(write_qc(Path(evaluation_dir) / "qc.csv", out_dir))
    qc_table = pd.read_csv(files["qc.csv"], dtype=str, keep_default_na=False)
    ref = meta.get("reference", "EOS")
    desc = frames["descriptives"]
    measures = [m for m in tb.MEASURE_LABELS if m in set(desc["measure"])] if len(desc) else []
    sources = list(dict.fromkeys(desc["source"])) if len(desc) else []
    kin = _read_tidy(kinematics_csv, "kinematics table") if kinematics_csv is not None else None
    cur = None
    if curves_csv is not None:
        cur = figure3_curves(_read_tidy(curves_csv, "curves table"), measures, sources)
    if measures:
        fig = plot_figure3(
            figure3_points(desc, kin, measures, sources), cur, ref, sources, measures
        )
        files.update(write_figure3(fig, out_dir))
    page = page or {}
    files["index.html"] = write_html_report(
        report_file(out_dir, "index", "html"),
        title=page.get("title", "kneepipe report"),
        tables=tables,
        figure_png=files.get("figure3.png"),
        qc=qc_table,
        subject_pictures=page.get("subject_pictures", {}),
        provenance=page.get("provenance", {"evaluation": str(evaluation_dir)}),
    )
    if compare_paper:
        comp = tb.paper_comparison(
            paper_values(), frames["rmse"], frames["mean_diff"], frames["predictive"], desc,
            reference=ref, evaluation_poses=meta.get("evaluation_poses", []),
        )  # fmt: skip
        files["paper_comparison.csv"] = write_csv(
            report_file(out_dir, "paper_comparison", "csv"), comp
        )
        shown = comp.assign(
            paper=comp["paper"].map(lambda v: tb.fmt_number(v, 2)),
            ours=comp["ours"].map(lambda v: tb.fmt_number(v, 2)),
            difference=comp["difference"].map(lambda v: tb.fmt_number(v, 2)),
        )
        notes = [
            "Source: Dzialo et al. 2019, Med Eng Phys, doi:10.1016/j.medengphy.2019.08.001 "
            "(kneepipe/data/README.md). Table 2 in the paper's sign (reference - model).",
        ]
        files["paper_comparison.md"] = write_text(
            report_file(out_dir, "paper_comparison", "md"),
            tb.to_markdown(shown, "Our values beside the published ones", notes),
        )
    return files


#: The config fields this stage reads (its cache key; kneepipe.stages.cache).
READS = ("study", "stats.reference", "models.ids", "poses")


def settings(cfg: StudyConfig) -> StageConfig:
    """The part of the study config this stage reads (names and labels; the numbers come
    from its inputs).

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


def inputs(cfg: StageConfig, paths: StudyPaths, subjects: list[str]) -> list[Path]:
    """The evaluation tables, meta.json, and predict/curves.csv when it exists.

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
    files = [evaluation_file(paths.evaluate_dir, n) for n in EVALUATION_TABLES]
    files.append(paths.evaluate_dir / "meta.json")
    if (paths.evaluate_dir / "qc.csv").is_file():
        files.append(paths.evaluate_dir / "qc.csv")
    for pictures in _pictures(cfg, paths, list(subjects)).values():
        files += [p for _, p in pictures]
    if paths.curves.is_file():
        files.append(paths.curves)
    return files


def outputs(cfg: StageConfig, paths: StudyPaths, subjects: list[str]) -> list[Path]:
    """Every table in three formats and figure3.png / .svg.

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
    out = [report_file(paths.report_dir, n, f) for n in TABLE_NAMES for f in FORMATS]
    out += [report_file(paths.report_dir, "qc", f) for f in ("csv", "md")]
    out.append(report_file(paths.report_dir, "index", "html"))
    return out + [report_file(paths.report_dir, "figure3", f) for f in ("png", "svg")]


def _pictures(
    cfg: StageConfig, paths: StudyPaths, subjects: list[str]
) -> dict[str, list[tuple[str, Path]]]:
    """Per subject: its registration QC overlays and its trochlea picture, where they exist."""
    out = {}
    for s in subjects:
        pics = [
            (f"{pose} {view}", paths.register_qc(s, pose, view))
            for pose in cfg.active_poses
            for view in VIEWS
        ]
        pics.append(("trochlea", paths.trochlea_dir(s) / "qc.png"))
        out[s] = [(label, p) for label, p in pics if p.is_file()]
    return out


def _provenance(cfg: StageConfig, subjects: list[str]) -> dict[str, str]:
    from kneepipe import __version__
    from kneepipe.config import config_hash
    from kneepipe.numerics import numerics_report

    num = numerics_report()
    return {
        "kneepipe": __version__,
        "study file": str(cfg.config_path) if cfg.config_path else "(in memory)",
        "config hash": config_hash(cfg),
        "subjects": f"{len(subjects)}: {', '.join(subjects)}",
        "poses": ", ".join(f"{p} ({spec.role})" for p, spec in cfg.poses.items()),
        "models": ", ".join(cfg.models.ids),
        "numerics": (
            f"pinned={num['pinned']}, OpenBLAS {num['OPENBLAS_CORETYPE']}, "
            f"NumPy {num['numpy']}, SciPy {num['scipy']}"
        ),
        "inputs": "manifest.json beside this folder: every stage's input and output hashes",
    }


def run(cfg: StageConfig, paths: StudyPaths, subjects: list[str]) -> dict:
    """Write the study's report; returns a summary.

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
        ``stage``, ``files`` (written paths) and ``curves`` (whether curves.csv was drawn).

    Raises
    ------
    InputError
        An evaluation table or meta.json is missing or unusable.
    """
    curves = paths.curves if paths.curves.is_file() else None
    page = {
        "title": cfg.study,
        "subject_pictures": _pictures(cfg, paths, list(subjects)),
        "provenance": _provenance(cfg, list(subjects)),
    }
    files = report_from_dir(paths.evaluate_dir, paths.report_dir, curves_csv=curves, page=page)
    return {"stage": STAGE, "files": [str(p) for p in files.values()], "curves": curves is not None}
