"""Agreement of model predictions with a reference: RMSE, mean difference, Pearson R, descriptives.

All functions take a tidy kinematics table (columns ``subject, source, pose, tf_flexion_deg,
measure, value``; docs/formats.md "Kinematics measures") and return a long DataFrame. Nothing
is rounded here; the report rounds.

Definitions (DESIGN.md "Statistics", checked against the paper's own tables, Dzialo et al. 2019,
doi:10.1016/j.medengphy.2019.08.001):

- per pose, a subject's RMSE is ``|model - reference|``; Table 1 prints its mean +/- SD across
  subjects (SD with ``ddof=1``), Table 2 the mean of ``model - reference`` +/- SE. The two are
  tied by ``mean|d|^2 + (n-1)/n sd|d|^2 = mean(d)^2 + (n-1) se^2`` (tests check it on the
  paper's printed values: it holds for 105 of 108 cells; the 3 others are Table 2 typos).
- the paper's Table 1 "Average" row is the mean of the pose means +/- ``sqrt(sum sd_p^2) / P``
  (every one of its 36 Average cells reproduces from the pose rows this way), whereas Table 2's
  Average row is the mean of the pose means +/- the mean of the pose SEs, and Supplementary
  Tables 2-8 average rows are the mean of pose means +/- the mean of the pose SDs.
  :func:`rmse` returns the paper's Average (``pose == "Average"``) AND the per-subject RMSE over
  all evaluation points, mean +/- SD across subjects (``pose == "All"``), which is the wording of
  DESIGN.md; the two differ (RMS >= mean of absolute values).
- sign: :func:`mean_difference` returns ``model - reference`` (DESIGN.md). The paper's printed
  Table 2 and Supplementary Table 9 are ``reference - model`` (I - J with I = EOS): e.g. EOS ML at
  20 deg is 2.12 mm (Supp. Table 2), hinge-hinge 6.08 mm (Supp. Table 3), Table 2 prints -3.95.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import pandas as pd
from scipy import stats

TIDY_COLUMNS = ("subject", "source", "pose", "tf_flexion_deg", "measure", "value")
PF_MEASURES = ("ml", "ap", "si", "flexion", "rotation", "tilt")
PAPER_MODELS = ("hinge-hinge", "hinge-ma", "ma-hinge", "ma-ma", "int-hinge", "int-ma")
NON_MODEL_SOURCES = ("truth",)
R_CATEGORIES = ((0.35, "weak"), (0.67, "moderate"), (0.90, "strong"), (np.inf, "excellent"))


# --------------------------------------------------------------------------------------------
# Selection helpers
# --------------------------------------------------------------------------------------------
def check_tidy(data: pd.DataFrame) -> None:
    """Raise ValueError unless ``data`` has the tidy columns with usable types.

    Parameters
    ----------
    data : pandas.DataFrame
        Tidy kinematics table.
    """
    if not isinstance(data, pd.DataFrame):
        raise ValueError(f"data must be a pandas DataFrame, got {type(data).__name__}")
    missing = [c for c in ("subject", "source", "pose", "measure", "value") if c not in data]
    if missing:
        raise ValueError(f"data lacks column(s) {missing}; expected {list(TIDY_COLUMNS)}")
    if not pd.api.types.is_numeric_dtype(data["value"]):
        raise ValueError("column 'value' must be numeric")


def select_measures(data: pd.DataFrame, measures: Sequence[str] | None = None) -> list[str]:
    """Measures to evaluate: ``measures`` as given, else the PF measures present (paper order).

    Parameters
    ----------
    data : pandas.DataFrame
        Tidy kinematics table (``subject, source, pose, tf_flexion_deg, measure, value``; values
        in mm or deg by measure).
    measures : list of str, optional
        Measures asked for; each must be present.

    Returns
    -------
    list of str
        ``measures`` as given, else the PF measures present in the paper's order.

    Raises
    ------
    ValueError
        A requested measure is absent.
    """
    present = set(data["measure"].astype(str))
    if measures is None:
        return [m for m in PF_MEASURES if m in present]
    unknown = [m for m in measures if m not in present]
    if unknown:
        raise ValueError(f"measures {unknown} are not in the data (present: {sorted(present)})")
    return list(measures)


def select_sources(
    data: pd.DataFrame, reference: str = "EOS", sources: Sequence[str] | None = None
) -> list[str]:
    """Model sources compared with ``reference``.

    Default: every source except the reference and ``truth``, paper models first in the paper's
    order, then the others sorted. Raises ValueError for a requested source that is absent.

    Parameters
    ----------
    data : pandas.DataFrame
        Tidy kinematics table (``subject, source, pose, tf_flexion_deg, measure, value``; values
        in mm or deg by measure).
    reference : str
        Reference source (``'EOS'``).
    sources : list of str, optional
        Model sources asked for; each must be present.

    Returns
    -------
    list of str
        The model sources, without the reference.
    """
    present = list(dict.fromkeys(data["source"].astype(str)))
    if reference not in present:
        raise ValueError(f"reference source {reference!r} is not in the data (sources: {present})")
    if sources is None:
        others = [s for s in present if s != reference and s not in NON_MODEL_SOURCES]
        first = [m for m in PAPER_MODELS if m in others]
        return first + sorted(s for s in others if s not in first)
    unknown = [s for s in sources if s not in present]
    if unknown:
        raise ValueError(f"sources {unknown} are not in the data (sources: {present})")
    return [s for s in sources if s != reference]


def select_poses(
    data: pd.DataFrame, reference: str = "EOS", poses: Sequence[str] | None = None
) -> list[str]:
    """Evaluation poses: ``poses`` as given (each must have reference values), else all poses of
    the reference ordered by mean TF flexion (callers drop calibration poses).

    Parameters
    ----------
    data : pandas.DataFrame
        Tidy kinematics table (``subject, source, pose, tf_flexion_deg, measure, value``; values
        in mm or deg by measure).
    reference : str
        Reference source (``'EOS'``).
    poses : list of str, optional
        Poses asked for; each must have reference values.

    Returns
    -------
    list of str
        The poses, given order or by mean TF flexion.

    Raises
    ------
    ValueError
        A requested pose has no reference values.
    """
    ref = data[data["source"] == reference]
    present = list(dict.fromkeys(ref["pose"].dropna().astype(str)))
    if poses is None:
        return pose_order(ref, present)
    unknown = [p for p in poses if p not in present]
    if unknown:
        raise ValueError(f"poses {unknown} have no {reference} values (poses: {present})")
    return list(poses)


def pose_order(data: pd.DataFrame, poses: Sequence[str]) -> list[str]:
    """``poses`` sorted by mean ``tf_flexion_deg`` (when present), ties by name.

    Parameters
    ----------
    data : pandas.DataFrame
        Tidy kinematics table (``subject, source, pose, tf_flexion_deg, measure, value``; values
        in mm or deg by measure).
    poses : sequence of str
        The poses to order.

    Returns
    -------
    list of str
        ``poses`` by mean ``tf_flexion_deg`` (deg) over ``data``'s rows of each pose, then by
        name; unchanged when the column is absent.
    """
    if "tf_flexion_deg" not in data or not len(poses):
        return list(poses)
    flex = data[data["pose"].isin(poses)].groupby("pose")["tf_flexion_deg"].mean()
    return sorted(poses, key=lambda p: (flex.get(p, np.inf), p))


def _cells(data: pd.DataFrame, sources: Sequence[str], poses, measures) -> pd.DataFrame:
    sub = data[
        data["source"].isin(list(sources))
        & data["pose"].isin(list(poses))
        & data["measure"].isin(list(measures))
    ]
    sub = sub[["subject", "source", "pose", "measure", "value"]].copy()
    sub["subject"] = sub["subject"].astype(str)
    dup = sub.duplicated(["subject", "source", "pose", "measure"])
    if dup.any():
        first = sub[dup].iloc[0]
        raise ValueError(
            f"{int(dup.sum())} duplicated (subject, source, pose, measure) rows, first: "
            f"{first['subject']}, {first['source']}, {first['pose']}, {first['measure']}"
        )
    return sub.dropna(subset=["value"])


def paired_differences(
    data: pd.DataFrame,
    reference: str = "EOS",
    poses: Sequence[str] | None = None,
    measures: Sequence[str] | None = None,
    sources: Sequence[str] | None = None,
) -> pd.DataFrame:
    """Model values paired with the reference value of the same subject, pose and measure.

    Pairs with a missing value on either side are dropped (pairwise for Tables 1-3).

    Parameters
    ----------
    data : pandas.DataFrame
        Tidy kinematics table (``subject, source, pose, tf_flexion_deg, measure, value``; values
        in mm or deg by measure).
    reference : str
        Reference source (``'EOS'``).
    poses : list of str, optional
        Evaluation poses (default: every pose of the reference, by mean TF flexion).
    measures, sources : list of str, optional
        Default: the PF measures present (paper order); every model source (paper models first).

    Returns
    -------
    pairs : pandas.DataFrame
        * ``'source'``: model id
        * ``'measure'``, ``'pose'``, ``'subject'``
        * ``'value'``: model value
        * ``'reference_value'``: reference value
        * ``'difference'``: ``value - reference_value`` (model - reference)
    """
    check_tidy(data)
    measures = select_measures(data, measures)
    sources = select_sources(data, reference, sources)
    poses = select_poses(data, reference, poses)
    cells = _cells(data, [reference, *sources], poses, measures)
    ref = cells[cells["source"] == reference].drop(columns="source")
    ref = ref.rename(columns={"value": "reference_value"})
    mod = cells[cells["source"] != reference]
    pairs = mod.merge(ref, on=["subject", "pose", "measure"], how="inner")
    pairs["difference"] = pairs["value"] - pairs["reference_value"]
    pairs["source"] = pd.Categorical(pairs["source"], categories=sources, ordered=True)
    pairs["measure"] = pd.Categorical(pairs["measure"], categories=measures, ordered=True)
    pairs["pose"] = pd.Categorical(pairs["pose"], categories=poses, ordered=True)
    pairs = pairs.sort_values(["source", "measure", "pose", "subject"]).reset_index(drop=True)
    cols = ["source", "measure", "pose", "subject", "value", "reference_value", "difference"]
    return pairs[cols]


def _uncategorize(frame: pd.DataFrame) -> pd.DataFrame:
    for col in frame.columns:
        if isinstance(frame[col].dtype, pd.CategoricalDtype):
            frame[col] = frame[col].astype(str)
    return frame


# --------------------------------------------------------------------------------------------
# Table 1: RMSE
# --------------------------------------------------------------------------------------------
def rmse(
    data: pd.DataFrame,
    reference: str = "EOS",
    poses: Sequence[str] | None = None,
    measures: Sequence[str] | None = None,
    sources: Sequence[str] | None = None,
) -> pd.DataFrame:
    """Root-mean-square error of each model against the reference (paper Table 1).

    Parameters
    ----------
    data : pandas.DataFrame
        Tidy kinematics table.
    reference : str
        Reference source (``'EOS'``).
    poses : list of str, optional
        Evaluation poses (default: every pose of the reference).
    measures, sources : list of str, optional
        Default: PF measures present; every model source.

    Returns
    -------
    rmse : pandas.DataFrame
        One row per source x measure x pose, plus ``'Average'`` and ``'All'`` rows:

        * ``'source'``, ``'measure'``
        * ``'pose'``: a pose name; ``'Average'`` (the paper's Average row: mean of the pose means,
          spread ``sqrt(sum of pose SD^2) / n_poses``); ``'All'`` (per-subject RMSE over all
          evaluation points of the subject, then mean and SD across subjects)
        * ``'n'``: subjects (for ``'Average'``: the smallest pose n)
        * ``'n_points'``: pairs used
        * ``'mean'``: mean of the per-subject RMSE (``|model - reference|`` for one pose)
        * ``'sd'``: its SD across subjects (``ddof=1``)

    Notes
    -----
    A subject with some poses missing contributes its available points to ``'All'``.
    """
    pairs = paired_differences(data, reference, poses, measures, sources)
    pairs["abs"] = pairs["difference"].abs()
    pairs["sq"] = pairs["difference"] ** 2
    keys = ["source", "measure"]
    per_pose = (
        pairs.groupby([*keys, "pose"], observed=True)
        .agg(n=("abs", "size"), n_points=("abs", "size"), mean=("abs", "mean"), sd=("abs", "std"))
        .reset_index()
    )
    grp = per_pose.groupby(keys, observed=True)
    avg = grp.agg(n=("n", "min"), n_points=("n_points", "sum"), mean=("mean", "mean")).reset_index()
    spread = grp["sd"].apply(lambda s: np.sqrt(np.sum(s.to_numpy() ** 2)) / len(s))
    avg["sd"] = spread.to_numpy()
    avg["pose"] = "Average"
    per_subj = (
        pairs.groupby([*keys, "subject"], observed=True)
        .agg(msq=("sq", "mean"), npts=("sq", "size"))
        .reset_index()
    )
    per_subj["rmse"] = np.sqrt(per_subj["msq"])
    allrow = (
        per_subj.groupby(keys, observed=True)
        .agg(
            n=("rmse", "size"), n_points=("npts", "sum"), mean=("rmse", "mean"), sd=("rmse", "std")
        )
        .reset_index()
    )
    allrow["pose"] = "All"
    out = pd.concat([_uncategorize(per_pose), _uncategorize(avg), _uncategorize(allrow)])
    out = _order(out, pairs)
    return out[["source", "measure", "pose", "n", "n_points", "mean", "sd"]]


def _order(out: pd.DataFrame, pairs: pd.DataFrame) -> pd.DataFrame:
    src = list(pairs["source"].cat.categories)
    mea = list(pairs["measure"].cat.categories)
    pos = [*pairs["pose"].cat.categories, "Average", "All"]
    out = out.assign(
        _s=out["source"].map({s: i for i, s in enumerate(src)}),
        _m=out["measure"].map({s: i for i, s in enumerate(mea)}),
        _p=out["pose"].map({s: i for i, s in enumerate(pos)}),
    )
    out = out.sort_values(["_s", "_m", "_p"]).drop(columns=["_s", "_m", "_p"])
    return out.reset_index(drop=True)


# --------------------------------------------------------------------------------------------
# Table 2: mean difference
# --------------------------------------------------------------------------------------------
def mean_difference(
    data: pd.DataFrame,
    reference: str = "EOS",
    poses: Sequence[str] | None = None,
    measures: Sequence[str] | None = None,
    sources: Sequence[str] | None = None,
    sign: str = "model-reference",
) -> pd.DataFrame:
    """Mean difference between each model and the reference +/- standard error (paper Table 2).

    Parameters
    ----------
    data : pandas.DataFrame
        Tidy kinematics table.
    reference, poses, measures, sources
        As in :func:`rmse`.
    sign : {'model-reference', 'reference-model'}
        ``'model-reference'`` (DESIGN.md, the default) or the sign the paper printed.

    Returns
    -------
    mean_diff : pandas.DataFrame
        * ``'source'``, ``'measure'``
        * ``'pose'``: a pose name or ``'Average'`` (mean of the pose means +/- mean of the pose SEs)
        * ``'n'``: subjects (``'Average'``: smallest pose n)
        * ``'mean_diff'``: mean difference (sign as requested)
        * ``'se'``: standard error ``sd / sqrt(n)``
        * ``'sd'``: SD of the differences (``'Average'``: mean of the pose SDs)
        * ``'sign'``: the sign convention
    """
    if sign not in ("model-reference", "reference-model"):
        raise ValueError("sign must be 'model-reference' or 'reference-model'")
    pairs = paired_differences(data, reference, poses, measures, sources)
    if sign == "reference-model":
        pairs["difference"] = -pairs["difference"]
    keys = ["source", "measure"]
    per_pose = (
        pairs.groupby([*keys, "pose"], observed=True)["difference"]
        .agg(n="size", mean_diff="mean", sd="std")
        .reset_index()
    )
    per_pose["se"] = per_pose["sd"] / np.sqrt(per_pose["n"])
    avg = (
        per_pose.groupby(keys, observed=True)
        .agg(n=("n", "min"), mean_diff=("mean_diff", "mean"), se=("se", "mean"), sd=("sd", "mean"))
        .reset_index()
    )
    avg["pose"] = "Average"
    out = _order(pd.concat([_uncategorize(per_pose), _uncategorize(avg)]), pairs)
    out["sign"] = sign
    return out[["source", "measure", "pose", "n", "mean_diff", "se", "sd", "sign"]]


# --------------------------------------------------------------------------------------------
# Table 3: Pearson R, R^2, adjusted R^2
# --------------------------------------------------------------------------------------------
def adjusted_r2(r2: float | np.ndarray, n: int | np.ndarray, n_predictors: int = 1):
    """Adjusted coefficient of determination ``1 - (1 - R^2)(n - 1)/(n - p - 1)``.

    Parameters
    ----------
    r2 : float or ndarray
        Coefficient(s) of determination.
    n : int or ndarray
        Number(s) of pairs; broadcast with ``r2``.
    n_predictors : int
        Predictors ``p`` of the regression (1 for a correlation).

    Returns
    -------
    float or ndarray
        ``1 - (1 - R^2)(n - 1)/(n - p - 1)`` (a float for scalar inputs; inf or NaN where
        ``n <= p + 1``).
    """
    r2 = np.asarray(r2, dtype=float)
    n = np.asarray(n, dtype=float)
    with np.errstate(divide="ignore", invalid="ignore"):
        out = 1.0 - (1.0 - r2) * (n - 1.0) / (n - n_predictors - 1.0)
    return out if out.ndim else float(out)


def r_category(r: float) -> str:
    """Category of ``|R|`` (paper, after Taylor 1990): weak <= 0.35 < moderate <= 0.67 < strong
    <= 0.90 < excellent; ``''`` for NaN.

    Parameters
    ----------
    r : float
        A correlation coefficient.

    Returns
    -------
    str
        ``'weak'``, ``'moderate'``, ``'strong'`` or ``'excellent'`` (of ``|r|``); ``''`` for NaN.
    """
    if not np.isfinite(r):
        return ""
    for upper, name in R_CATEGORIES:
        if abs(r) <= upper:
            return name
    return "excellent"


def predictive(
    data: pd.DataFrame,
    reference: str = "EOS",
    poses: Sequence[str] | None = None,
    measures: Sequence[str] | None = None,
    sources: Sequence[str] | None = None,
) -> pd.DataFrame:
    """Pearson R, R^2 and adjusted R^2 of model vs reference pooled over subjects x poses (Table 3).

    Parameters
    ----------
    data : pandas.DataFrame
        Tidy kinematics table (``subject, source, pose, tf_flexion_deg, measure, value``; values
        in mm or deg by measure).
    reference : str
        Reference source (``'EOS'``).
    poses : list of str, optional
        Evaluation poses (default: every pose of the reference, by mean TF flexion).
    measures, sources : list of str, optional
        Default: the PF measures present (paper order); every model source (paper models first).

    Returns
    -------
    predictive : pandas.DataFrame
        * ``'source'``, ``'measure'``
        * ``'n'``: pooled pairs (subjects x evaluation poses; 30 in the paper)
        * ``'r'``: Pearson correlation coefficient
        * ``'p'``: two-sided p-value of R (``scipy.stats.pearsonr``)
        * ``'r2'``: ``r ** 2``
        * ``'r2_adj'``: ``1 - (1 - r2)(n - 1)/(n - 2)`` (one predictor)
        * ``'category'``: weak / moderate / strong / excellent (of ``|r|``)
    """
    pairs = paired_differences(data, reference, poses, measures, sources)
    rows = []
    for (src, mea), grp in pairs.groupby(["source", "measure"], observed=True, sort=True):
        x = grp["reference_value"].to_numpy(float)
        y = grp["value"].to_numpy(float)
        n = len(x)
        if n >= 3 and np.ptp(x) > 0 and np.ptp(y) > 0:
            res = stats.pearsonr(x, y)
            r, p = float(res.statistic), float(res.pvalue)
        else:
            r = p = np.nan
        rows.append(
            {
                "source": str(src),
                "measure": str(mea),
                "n": n,
                "r": r,
                "p": p,
                "r2": r * r,
                "r2_adj": adjusted_r2(r * r, n),
                "category": r_category(r),
            }
        )
    cols = ["source", "measure", "n", "r", "p", "r2", "r2_adj", "category"]
    return pd.DataFrame(rows, columns=cols)


# --------------------------------------------------------------------------------------------
# Supplementary Tables 2-8: descriptives
# --------------------------------------------------------------------------------------------
def descriptives(
    data: pd.DataFrame,
    evaluation_poses: Sequence[str],
    poses: Sequence[str] | None = None,
    measures: Sequence[str] | None = None,
    sources: Sequence[str] | None = None,
) -> pd.DataFrame:
    """Subject mean +/- SD of each source at each pose, with the paper's summary rows.

    Parameters
    ----------
    data : pandas.DataFrame
        Tidy kinematics table.
    evaluation_poses : list of str
        Poses of the ``'Average (eval)'`` row (the paper's "Average (20-60)").
    poses : list of str, optional
        All poses (default: every pose in the data, ordered by mean TF flexion); the ``'Average
        (all)'`` row (paper: "Average (0-90)") and min / max / ROM use them.
    measures, sources : list of str, optional
        Default: PF measures present; every source except ``truth`` (reference included).

    Returns
    -------
    descriptives : pandas.DataFrame
        * ``'source'``, ``'measure'``
        * ``'row'``: a pose name, ``'Average (eval)'``, ``'Average (all)'`` (mean of the pose
          means +/- mean of the pose SDs, as the paper's tables do), ``'min'``, ``'max'``,
          ``'ROM'`` (per subject over ``poses``: min, max and max - min, then mean +/- SD)
        * ``'n'``: subjects
        * ``'mean'``, ``'sd'`` (``ddof=1``)
        * ``'tf_flexion_deg'``: mean measured TF flexion at the pose (NaN on summary rows)
    """
    check_tidy(data)
    measures = select_measures(data, measures)
    if sources is None:
        present = list(dict.fromkeys(data["source"].astype(str)))
        sources = [s for s in present if s not in NON_MODEL_SOURCES]
        first = [s for s in ("EOS", *PAPER_MODELS) if s in sources]
        sources = first + sorted(s for s in sources if s not in first)
    if poses is None:
        poses = pose_order(data, list(dict.fromkeys(data["pose"].dropna().astype(str))))
    cells = _cells(data, sources, poses, measures)
    has_flex = "tf_flexion_deg" in data
    flex = None
    if has_flex:
        flex = (
            data[data["pose"].isin(list(poses)) & data["source"].isin(list(sources))]
            .groupby(["source", "pose"])["tf_flexion_deg"]
            .mean()
        )
    table = cells.set_index(["source", "measure", "subject", "pose"])["value"].unstack("pose")
    groups = dict(iter(table.groupby(level=["source", "measure"], sort=False)))
    rows = []
    for src in sources:
        for mea in measures:
            if (src, mea) not in groups:
                continue
            wide = groups[(src, mea)].droplevel(["source", "measure"])
            wide = wide.reindex(columns=[p for p in poses if p in wide.columns])
            wide = wide.dropna(axis=1, how="all")
            stats_pose = {}
            for pose in wide.columns:
                v = wide[pose].dropna()
                stats_pose[pose] = (len(v), v.mean(), v.std(ddof=1))
                tf = float(flex.get((src, pose), np.nan)) if flex is not None else np.nan
                rows.append((src, mea, pose, len(v), v.mean(), v.std(ddof=1), tf))
            for label, chosen in (("Average (eval)", evaluation_poses), ("Average (all)", poses)):
                got = [stats_pose[p] for p in chosen if p in stats_pose]
                if got:
                    rows.append(
                        (
                            src,
                            mea,
                            label,
                            min(g[0] for g in got),
                            float(np.mean([g[1] for g in got])),
                            float(np.mean([g[2] for g in got])),
                            np.nan,
                        )
                    )
            lo, hi = wide.min(axis=1, skipna=True), wide.max(axis=1, skipna=True)
            for label, series in (("min", lo), ("max", hi), ("ROM", hi - lo)):
                s = series.dropna()
                rows.append((src, mea, label, len(s), s.mean(), s.std(ddof=1), np.nan))
    cols = ["source", "measure", "row", "n", "mean", "sd", "tf_flexion_deg"]
    return pd.DataFrame(rows, columns=cols)
