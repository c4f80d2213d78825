"""The paper's tables as DataFrames of formatted cells, and their CSV / Markdown / LaTeX text.

This is the only place where numbers are rounded. Builders take the long tables written by the
evaluate stage (``rmse``, ``mean_diff``, ``predictive``, ``descriptives``, ``posthoc``) and return
the paper's layout: blocks of rows per model, one column per measure (ML | AP | SI | Flexion |
Rotation | Tilt), ``"mean ± sd"`` cells, a star where the post-hoc p < alpha / family, and the n.

Table 2 sign: cells are ``model - reference`` (DESIGN.md); the paper printed ``reference - model``
(its Supplementary Table 9 is I - J with I = EOS, and its Table 2 values equal those). The
caption says so, and :func:`paper_comparison` converts to the paper's sign before comparing.
"""

from __future__ import annotations

import re
from collections.abc import Sequence

import numpy as np
import pandas as pd

MEASURE_LABELS = {
    "ml": "ML",
    "ap": "AP",
    "si": "SI",
    "flexion": "Flexion",
    "rotation": "Rotation",
    "tilt": "Tilt",
}
MEASURE_UNITS = {
    "ml": "mm",
    "ap": "mm",
    "si": "mm",
    "flexion": "deg",
    "rotation": "deg",
    "tilt": "deg",
}


def column_label(measure: str) -> str:
    """A table column's header: the measure's label with its unit, e.g. ``"ML (mm)"``.

    Parameters
    ----------
    measure : str
        A measure name (``ml``, ``tf_flexion``, ...); unknown names are used as they are.

    Returns
    -------
    str
        The label, with the unit in parentheses when the measure has one.
    """
    label = MEASURE_LABELS.get(measure, measure)
    unit = MEASURE_UNITS.get(measure)
    return f"{label} ({unit})" if unit else label


SPSS_MEASURE_NAMES = {
    "ml": "Lateral Shift (mm)",
    "ap": "Anterior-Posterior Displacement (mm)",
    "si": "Proximal-Distal Displacement (mm)",
    "flexion": "Patellar Flexion (deg)",
    "rotation": "Patellar Rotation (deg)",
    "tilt": "Patellar Tilt (deg)",
}
MODEL_LABELS = {
    "hinge-hinge": "Hinge: TF & PF",
    "hinge-ma": "Hinge TF: MA PF",
    "ma-hinge": "MA TF: Hinge PF",
    "ma-ma": "MA: TF & PF",
    "int-hinge": "Int. TF: Hinge PF",
    "int-ma": "Int. TF: MA PF",
}
TF_JOINTS = {
    "hinge": "Hinge",
    "ma": "Moving-Axis",
    "int": "EOS Interpolation",
    "fha": "Functional hinge (helical axis, EOS_0-EOS_90)",
    "fhas": "Sliding functional hinge (helical axis + slide, EOS_0-EOS_90)",
    "mfha": "Functional hinge (mean helical axis, all poses)",
    "sara": "Functional hinge (SARA, all poses)",
    "delp": "Coupled translations (Yamaguchi-Zajac / Delp, gait2392)",
}
PF_JOINTS = {
    "hinge": "Hinge",
    "ma": "Moving-Axis",
    "fha": "Functional hinge (helical axis, EOS_0-EOS_90)",
    "fhas": "Sliding functional hinge (helical axis + slide, EOS_0-EOS_90)",
    "ma5": "Moving-Axis through all poses",
}
CATEGORY_LETTERS = {"weak": "W", "moderate": "M", "strong": "S", "excellent": "E", "": ""}


def model_label(source: str) -> str:
    """The paper's name of a model id (the id itself when unknown).

    Parameters
    ----------
    source : str
        A model id (``'ma-ma'``) or another source.

    Returns
    -------
    str
        The paper's abbreviation (``'MA: TF & PF'``), or ``source`` unchanged.
    """
    return MODEL_LABELS.get(source, source)


def fmt_number(value: float, decimals: int = 2) -> str:
    """``value`` rounded to ``decimals`` (``''`` for NaN; no ``-0.00``).

    Parameters
    ----------
    value : float or None
        The number.
    decimals : int
        Decimals of every number.

    Returns
    -------
    str
        ``f"{value:.{decimals}f}"``; ``''`` for None or NaN; a rounded negative zero loses its
        sign.
    """
    if value is None or not np.isfinite(value):
        return ""
    text = f"{value:.{decimals}f}"
    return text[1:] if re.fullmatch(r"-0\.?0*", text) else text


def fmt_p(value: float) -> str:
    """A p-value as reported: three decimals, ``"< 0.001"`` below that (``''`` for NaN).

    Parameters
    ----------
    value : float or None
        A p-value.

    Returns
    -------
    str
        ``"0.123"``, ``"< 0.001"`` or ``''`` (None or NaN).
    """
    if value is None or not np.isfinite(value):
        return ""
    return "< 0.001" if value < 0.001 else f"{value:.3f}"


def fmt_mean_spread(mean: float, spread: float, decimals: int = 2, star: bool = False) -> str:
    """``"mean ± spread"`` with an optional trailing ``*``.

    Parameters
    ----------
    mean, spread : float or None
        The value and its SD or SE (same unit); no ``±`` part when ``spread`` is None or NaN.
    decimals : int
        Decimals of every number.
    star : bool
        Append ``*`` (a significant difference).

    Returns
    -------
    str
        ``''`` when ``mean`` is None or NaN.
    """
    if mean is None or not np.isfinite(mean):
        return ""
    cell = fmt_number(mean, decimals)
    if spread is not None and np.isfinite(spread):
        cell += f" ± {fmt_number(spread, decimals)}"
    return cell + ("*" if star else "")


def pose_label_range(poses: Sequence[str]) -> str:
    """``'20-60'`` from ``['EOS_20', ..., 'EOS_60']`` (trailing numbers), else the names.

    Parameters
    ----------
    poses : sequence of str
        Pose names in order.

    Returns
    -------
    str
        ``'<first>-<last>'`` of their trailing numbers when every name has one, else the names
        joined by commas; ``'none'`` for no pose.
    """
    nums = [re.search(r"(\d+(?:\.\d+)?)$", p) for p in poses]
    if poses and all(nums):
        return f"{nums[0].group(1)}-{nums[-1].group(1)}"
    return ", ".join(poses) if poses else "none"


def _measures(frame: pd.DataFrame) -> list[str]:
    present = list(dict.fromkeys(frame["measure"].astype(str)))
    known = [m for m in MEASURE_LABELS if m in present]
    return known + [m for m in present if m not in known]


def _wide_block(
    long: pd.DataFrame, row_col: str, cell_fn, row_order: Sequence[str] | None = None
) -> pd.DataFrame:
    """One model block: rows from ``row_col``, a column per measure with ``cell_fn(record)``."""
    measures = _measures(long)
    rows = list(dict.fromkeys(long[row_col].astype(str))) if row_order is None else row_order
    records: dict[str, dict[str, pd.Series]] = {}
    for _, rec in long.iterrows():
        records.setdefault(str(rec[row_col]), {}).setdefault(str(rec["measure"]), rec)
    out = []
    for row in rows:
        by_measure = records.get(row)
        if not by_measure:
            continue
        ns = pd.Series([r["n"] for r in by_measure.values()])
        rec = {"Row": row, "n": _n_text(ns)}
        for mea in measures:
            hit = by_measure.get(mea)
            rec[column_label(mea)] = cell_fn(hit) if hit is not None else ""
        out.append(rec)
    return pd.DataFrame(out)


def _n_text(ns: pd.Series) -> str:
    vals = sorted({int(v) for v in ns.dropna()})
    if not vals:
        return ""
    return str(vals[0]) if len(vals) == 1 else f"{vals[0]}-{vals[-1]}"


def _stack_models(blocks: list[tuple[str, pd.DataFrame]]) -> pd.DataFrame:
    frames = []
    for label, block in blocks:
        if block.empty:
            continue
        frames.append(block.assign(Model=label)[["Model", *block.columns]])
    return pd.concat(frames, ignore_index=True) if frames else pd.DataFrame()


def _sources(frame: pd.DataFrame) -> list[str]:
    return list(dict.fromkeys(frame["source"].astype(str)))


# --------------------------------------------------------------------------------------------
# Builders
# --------------------------------------------------------------------------------------------
def table1(rmse: pd.DataFrame, decimals: int = 2, include_all: bool = True) -> pd.DataFrame:
    """Table 1: RMSE mean ± SD per model, pose and Average (and the pooled ``All`` row).

    Parameters
    ----------
    rmse : pandas.DataFrame
        :func:`kneepipe.stats.rmse` (``source, measure, pose, n, mean, sd``; mm or deg).
    decimals : int
        Decimals of every number.
    include_all : bool
        Keep the pooled ``All`` row (labelled ``RMSE over all poses``).

    Returns
    -------
    table : pandas.DataFrame
        Columns ``Model, Row, n, ML, AP, SI, Flexion, Rotation, Tilt`` (measures present).
    """
    data = rmse if include_all else rmse[rmse["pose"] != "All"]
    blocks = []
    for src in _sources(data):
        sub = data[data["source"] == src]
        block = _wide_block(sub, "pose", lambda r: fmt_mean_spread(r["mean"], r["sd"], decimals))
        block["Row"] = block["Row"].replace({"All": "RMSE over all poses"})
        blocks.append((model_label(src), block))
    return _stack_models(blocks)


def significant_cells(posthoc: pd.DataFrame, reference: str) -> set[tuple[str, str, str]]:
    """``(source, measure, pose)`` whose reference-vs-model post-hoc comparison is significant.

    Parameters
    ----------
    posthoc : pandas.DataFrame
        :func:`kneepipe.stats.pairwise_bonferroni` (``measure, pose, level_i, level_j,
        significant``).
    reference : str
        The reference level (``'EOS'``).

    Returns
    -------
    set of (str, str, str)
        ``(source, measure, pose)`` of every significant reference-vs-model comparison.
    """
    sig = posthoc[posthoc["significant"].astype(bool)]
    out = set()
    for r in sig.itertuples(index=False):
        if r.level_i == reference:
            out.add((str(r.level_j), str(r.measure), str(r.pose)))
        elif r.level_j == reference:
            out.add((str(r.level_i), str(r.measure), str(r.pose)))
    return out


def table2(
    mean_diff: pd.DataFrame, posthoc: pd.DataFrame, reference: str = "EOS", decimals: int = 2
) -> pd.DataFrame:
    """Table 2: mean difference ± SE per model and pose, Average row, ``*`` where significant.

    Parameters
    ----------
    mean_diff : pandas.DataFrame
        :func:`kneepipe.stats.mean_difference` (``source, measure, pose, n, mean_diff, se``).
    posthoc : pandas.DataFrame
        Post-hoc comparisons for the stars (may be empty: no stars).
    reference : str
        The reference level (``'EOS'``).
    decimals : int
        Decimals of every number.

    Returns
    -------
    table : pandas.DataFrame
        Columns ``Model, Row, n, ML, AP, SI, Flexion, Rotation, Tilt``.
    """
    stars = significant_cells(posthoc, reference) if len(posthoc) else set()
    blocks = []
    for src in _sources(mean_diff):
        sub = mean_diff[mean_diff["source"] == src]

        def cell(r, src=src):
            star = (src, str(r["measure"]), str(r["pose"])) in stars
            return fmt_mean_spread(r["mean_diff"], r["se"], decimals, star)

        blocks.append((model_label(src), _wide_block(sub, "pose", cell)))
    return _stack_models(blocks)


def table3(predictive: pd.DataFrame, decimals: int = 2) -> pd.DataFrame:
    """Table 3: Pearson R (category letter), R² and adjusted R² per model and measure.

    Parameters
    ----------
    predictive : pandas.DataFrame
        :func:`kneepipe.stats.predictive` (``source, measure, n, r, r2, r2_adj, category``).
    decimals : int
        Decimals of every number.

    Returns
    -------
    table : pandas.DataFrame
        Columns ``Statistic, Model, n, ML, AP, SI, Flexion, Rotation, Tilt``.
    """
    measures = _measures(predictive)
    out = []
    for stat, label in (("r", "R"), ("r2", "R²"), ("r2_adj", "R²adj")):
        for src in _sources(predictive):
            sub = predictive[predictive["source"] == src]
            rec = {"Statistic": label, "Model": model_label(src), "n": _n_text(sub["n"])}
            for mea in measures:
                hit = sub[sub["measure"] == mea]
                if not len(hit):
                    rec[column_label(mea)] = ""
                    continue
                r = hit.iloc[0]
                text = fmt_number(r[stat], decimals)
                if stat == "r" and text:
                    text += f" ({CATEGORY_LETTERS.get(str(r['category']), '')})"
                rec[column_label(mea)] = text
            out.append(rec)
    return pd.DataFrame(out)


def supp_table1(models: Sequence[str]) -> pd.DataFrame:
    """Supplementary Table 1: the model list (id, the paper's abbreviation, TF and PF joints).

    Parameters
    ----------
    models : sequence of str
        Model ids (``'<tf>-<pf>'``), in table order.

    Returns
    -------
    table : pandas.DataFrame
        Columns ``Model id, Model abbreviation, Tibiofemoral joint, Patellofemoral joint``.
    """
    rows = []
    for mid in models:
        tf, _, pf = mid.partition("-")
        rows.append(
            {
                "Model id": mid,
                "Model abbreviation": model_label(mid),
                "Tibiofemoral joint": TF_JOINTS.get(tf, tf),
                "Patellofemoral joint": PF_JOINTS.get(pf, pf),
            }
        )
    return pd.DataFrame(rows)


def supp_table_descriptives(
    descriptives: pd.DataFrame, source: str, evaluation_poses: Sequence[str], decimals: int = 2
) -> pd.DataFrame:
    """Supplementary Tables 2-8: one source's subject mean ± SD per pose and summary rows.

    Parameters
    ----------
    descriptives : pandas.DataFrame
        :func:`kneepipe.stats.descriptives` (``source, row, measure, n, mean, sd``; mm or deg).
    source : str
        The source of the table (``'EOS'`` or a model id).
    evaluation_poses : sequence of str
        The poses of the ``Average (eval)`` row, for its label.
    decimals : int
        Decimals of every number.

    Returns
    -------
    table : pandas.DataFrame
        Columns ``Condition, n, ML, AP, SI, Flexion, Rotation, Tilt``; rows the poses, then
        ``Average (20-60)`` (evaluation poses), ``Average (0-90)`` (all poses), min, max, ROM.
    """
    sub = descriptives[descriptives["source"] == source]
    block = _wide_block(sub, "row", lambda r: fmt_mean_spread(r["mean"], r["sd"], decimals))
    poses = [r for r in dict.fromkeys(sub["row"]) if r not in _SUMMARY_ROWS]
    labels = {
        "Average (eval)": f"Average ({pose_label_range(list(evaluation_poses))})",
        "Average (all)": f"Average ({pose_label_range(poses)})",
    }
    block["Row"] = block["Row"].replace(labels)
    return block.rename(columns={"Row": "Condition"})


_SUMMARY_ROWS = ("Average (eval)", "Average (all)", "min", "max", "ROM")


def supp_table9(
    posthoc: pd.DataFrame, reference: str = "EOS", decimals: int = 3, all_pairs: bool = False
) -> pd.DataFrame:
    """Supplementary Table 9: SPSS-style post-hoc rows (reference vs each model by default).

    Parameters
    ----------
    posthoc : pandas.DataFrame
        :func:`kneepipe.stats.pairwise_bonferroni` rows (``measure, pose, level_i, level_j, n,
        mean_diff, se, p_bonf, ci_low, ci_high, ci_level, significant``).
    reference : str
        The reference level: only its rows (I = reference) unless ``all_pairs``.
    decimals : int
        Decimals of every number.
    all_pairs : bool
        Every pair of levels, as SPSS prints them.

    Returns
    -------
    table : pandas.DataFrame
        Columns ``Clinical measure, Pose, (I) model, (J) model, n, Mean Difference (I-J),
        Std. Error, P-value, <level>% CI Lower Bound, <level>% CI Upper Bound``; a ``*`` follows
        significant mean differences, as SPSS prints.
    """
    rows = posthoc if all_pairs else posthoc[posthoc["level_i"] == reference]
    if rows.empty:
        return pd.DataFrame()
    level = 100.0 * float(rows["ci_level"].iloc[0])
    lo, hi = f"{level:.3f}% CI Lower Bound", f"{level:.3f}% CI Upper Bound"
    out = []
    for r in rows.itertuples(index=False):
        out.append(
            {
                "Clinical measure": SPSS_MEASURE_NAMES.get(r.measure, r.measure),
                "Pose": r.pose,
                "(I) model": model_label(r.level_i),
                "(J) model": model_label(r.level_j),
                "n": int(r.n),
                "Mean Difference (I-J)": fmt_number(r.mean_diff, decimals)
                + ("*" if bool(r.significant) else ""),
                "Std. Error": fmt_number(r.se, decimals),
                "P-value": fmt_p(r.p_bonf),
                lo: fmt_number(r.ci_low, decimals),
                hi: fmt_number(r.ci_high, decimals),
            }
        )
    return pd.DataFrame(out)


def anova_table(anova: pd.DataFrame, normality: pd.DataFrame | None = None) -> pd.DataFrame:
    """The 18 RM-ANOVAs (the omnibus tests behind Supp. Table 9): F, Mauchly, GG / HF, normality.

    Parameters
    ----------
    anova : pandas.DataFrame
        :func:`kneepipe.stats.rm_anova` (one row per measure and pose).
    normality : pandas.DataFrame, optional
        :func:`kneepipe.stats.normality`; adds the ``non-normal`` column.

    Returns
    -------
    table : pandas.DataFrame
        Columns ``Clinical measure, Pose, n, F (df1, df2), p, Mauchly W, chi2 (df), p Mauchly,
        eps GG, p GG, eps HF, p HF, non-normal`` (the last: levels / differences whose
        Shapiro-Wilk p <= alpha, out of how many tested).
    """
    out = []
    for r in anova.itertuples(index=False):
        testable = int(r.n) >= 2 and np.isfinite(r.F)
        chi2 = (
            f"{fmt_number(r.mauchly_chi2, 3)} ({fmt_number(r.mauchly_df, 0)})"
            if np.isfinite(r.mauchly_chi2)
            else ""
        )
        rec = {
            "Clinical measure": SPSS_MEASURE_NAMES.get(r.measure, r.measure),
            "Pose": r.pose,
            "n": int(r.n),
            "F (df1, df2)": (
                f"{fmt_number(r.F, 3)} ({int(r.ddof1)}, {int(r.ddof2)})"
                if testable
                else f"not tested (n = {int(r.n)} < 2)"
            ),
            "p": fmt_p(r.p_unc),
            "Mauchly W": fmt_number(r.mauchly_W, 3),
            "chi2 (df)": chi2,
            "p Mauchly": fmt_p(r.mauchly_p),
            "eps GG": fmt_number(r.eps_gg, 3),
            "p GG": fmt_p(r.p_gg),
            "eps HF": fmt_number(r.eps_hf, 3),
            "p HF": fmt_p(r.p_hf),
        }
        if normality is not None and len(normality):
            cell = normality[(normality["measure"] == r.measure) & (normality["pose"] == r.pose)]
            tested = cell["W"].notna()
            bad = int((~cell.loc[tested, "normal"].astype(bool)).sum())
            rec["non-normal"] = f"{bad}/{int(tested.sum())}" if tested.any() else "not tested"
        out.append(rec)
    return pd.DataFrame(out)


# --------------------------------------------------------------------------------------------
# Comparison with the published values (kneepipe/data/paper_values.csv)
# --------------------------------------------------------------------------------------------
def paper_comparison(
    paper: pd.DataFrame,
    rmse: pd.DataFrame | None = None,
    mean_diff: pd.DataFrame | None = None,
    predictive: pd.DataFrame | None = None,
    descriptives: pd.DataFrame | None = None,
    reference: str = "EOS",
    evaluation_poses: Sequence[str] = ("EOS_20", "EOS_45", "EOS_60"),
) -> pd.DataFrame:
    """Our values beside the paper's, cell by cell (unrounded ours, the paper as printed).

    Table 2 values are converted to the paper's sign (reference - model) before comparing.

    Parameters
    ----------
    paper : pandas.DataFrame
        Published values (``kneepipe/data/paper_values.csv``: ``table, source, row, measure,
        value, spread, note``).
    rmse, mean_diff, predictive, descriptives : pandas.DataFrame, optional
        Our results (:mod:`kneepipe.stats` outputs); a table left out has no ``ours`` values.
    reference : str
        The reference source (``'EOS'``) whose descriptives are compared.
    evaluation_poses : sequence of str
        The poses of the ``Average (eval)`` row, for its label.

    Returns
    -------
    comparison : pandas.DataFrame
        * ``'table'``, ``'source'``, ``'row'``, ``'measure'``
        * ``'quantity'``: ``'value'`` (mean, R, ...) or ``'spread'`` (SD or SE)
        * ``'paper'``: the published number; ``'ours'``: ours (NaN when we have no such cell)
        * ``'difference'``: ``ours - paper``
        * ``'note'``: transcription / OCR notes from the data file
    """
    ours: dict[tuple[str, str, str, str], tuple[float, float]] = {}
    if rmse is not None:
        for r in rmse[rmse["pose"] != "All"].itertuples(index=False):
            ours[("table1", r.source, r.pose, r.measure)] = (r.mean, r.sd)
    if mean_diff is not None:
        for r in mean_diff.itertuples(index=False):
            value = r.mean_diff if r.sign == "reference-model" else -r.mean_diff
            ours[("table2", r.source, r.pose, r.measure)] = (value, r.se)
    if predictive is not None:
        for r in predictive.itertuples(index=False):
            for stat in ("r", "r2", "r2_adj"):
                ours[("table3", r.source, stat, r.measure)] = (getattr(r, stat), np.nan)
    if descriptives is not None:
        sub = descriptives[descriptives["source"] == reference]
        poses = [p for p in dict.fromkeys(sub["row"]) if p not in _SUMMARY_ROWS]
        labels = {
            "Average (eval)": f"Average ({pose_label_range(list(evaluation_poses))})",
            "Average (all)": f"Average ({pose_label_range(poses)})",
        }
        for r in sub.itertuples(index=False):
            ours[("supp_table2", "EOS", labels.get(r.row, r.row), r.measure)] = (r.mean, r.sd)
    rows = []
    for p in paper.itertuples(index=False):
        mine = ours.get((p.table, p.source, p.row, p.measure), (np.nan, np.nan))
        note = "" if pd.isna(p.note) else str(p.note)
        for qty, paper_val, our_val in (("value", p.value, mine[0]), ("spread", p.spread, mine[1])):
            if pd.isna(paper_val) or paper_val == "":
                continue
            pv = float(paper_val)
            rows.append((p.table, p.source, p.row, p.measure, qty, pv, our_val, our_val - pv, note))
    cols = ["table", "source", "row", "measure", "quantity", "paper", "ours", "difference", "note"]
    return pd.DataFrame(rows, columns=cols)


# --------------------------------------------------------------------------------------------
# Text formats
# --------------------------------------------------------------------------------------------
def to_markdown(table: pd.DataFrame, title: str = "", notes: Sequence[str] = ()) -> str:
    """GitHub-flavoured Markdown of a formatted table, with a title and notes.

    Parameters
    ----------
    table : pandas.DataFrame
        A formatted table (strings; NaN prints empty).
    title : str
        Bold first line (none when empty).
    notes : sequence of str
        Lines after the table.

    Returns
    -------
    str
        The Markdown text, ending in a newline; ``(no rows)`` for an empty table.
    """
    lines = [f"**{title}**", ""] if title else []
    if table.empty:
        lines.append("(no rows)")
    else:
        cols = [str(c) for c in table.columns]
        lines.append("| " + " | ".join(cols) + " |")
        lines.append("|" + "|".join("---" for _ in cols) + "|")
        for row in table.itertuples(index=False):
            cells = ["" if pd.isna(v) else str(v).replace("|", "\\|") for v in row]
            lines.append("| " + " | ".join(cells) + " |")
    if notes:
        lines.append("")
        lines.extend(notes)
    return "\n".join(lines) + "\n"


_LATEX_ESCAPES = {
    "\\": r"\textbackslash{}", "&": r"\&", "%": r"\%", "$": r"\$", "#": r"\#", "_": r"\_",
    "{": r"\{", "}": r"\}", "~": r"\textasciitilde{}", "^": r"\textasciicircum{}",
}  # fmt: skip
_LATEX_SYMBOLS = {"±": r"$\pm$", "°": r"$^\circ$", "²": r"$^2$", "*": r"$^{*}$"}


def latex_escape(text: str) -> str:
    """Escape LaTeX specials and map ± ° ² * to math.

    Parameters
    ----------
    text : str
        Any text (converted with ``str``).

    Returns
    -------
    str
        LaTeX specials escaped (``& % $ # _ { } ~ ^`` and the backslash), ``± ° ² *`` as math.
    """
    out = []
    for ch in str(text):
        out.append(_LATEX_ESCAPES.get(ch) or _LATEX_SYMBOLS.get(ch) or ch)
    return "".join(out)


def to_latex(table: pd.DataFrame, caption: str = "", notes: Sequence[str] = ()) -> str:
    """A booktabs ``table`` environment of a formatted table (needs ``\\usepackage{booktabs}``).

    Parameters
    ----------
    table : pandas.DataFrame
        A formatted table (strings; NaN prints empty). A ``Model`` column gets a rule between
        models.
    caption : str
        Caption; a leading ``Table N:`` is dropped (LaTeX numbers the table).
    notes : sequence of str
        Footnote lines after the tabular.

    Returns
    -------
    str
        The ``table`` environment, ending in a newline.
    """
    cols = [str(c) for c in table.columns]
    lines = [r"\begin{table}[htbp]", r"\centering", r"\small"]
    if caption:
        # LaTeX numbers the table itself: one prefix ("Table 1:"), not two
        text = re.sub(r"^(Supplementary )?Table \d+:\s*", "", caption)
        lines.append(r"\caption{" + latex_escape(text) + "}")
    lines.append(r"\begin{tabular}{" + "l" * max(len(cols), 1) + "}")
    lines.append(r"\toprule")
    lines.append(" & ".join(latex_escape(c) for c in cols) + r" \\")
    lines.append(r"\midrule")
    previous_model = None
    for row in table.itertuples(index=False):
        cells = ["" if pd.isna(v) else latex_escape(v) for v in row]
        if "Model" in cols:
            model = row[cols.index("Model")]
            if previous_model is not None and model != previous_model:
                lines.append(r"\midrule")
            previous_model = model
        lines.append(" & ".join(cells) + r" \\")
    lines.append(r"\bottomrule")
    lines.append(r"\end{tabular}")
    for note in notes:
        lines.append(r"\par\footnotesize " + latex_escape(note))
    lines.append(r"\end{table}")
    return "\n".join(lines) + "\n"
