"""Normality and one-way repeated-measures ANOVA per measure x evaluation pose (Supp. Table 9).

This is the ONLY module of kneepipe that imports pingouin (a 0.7.x range in pyproject.toml, the
exact release in requirements.lock); :func:`_pingouin_rm_anova` is the one adapter that reads
pingouin's output columns (pingouin 0.6 renamed ``p-unc`` to ``p_unc``; the adapter accepts both
spellings).

Missing values: a subject lacking a value of any level (reference or model) in a cell is dropped
from that cell's ANOVA and post-hoc tests (listwise / complete-case deletion, as SPSS's GLM
repeated measures and pingouin do). Every output row states the ``n`` it used.
"""

from __future__ import annotations

import warnings
from collections.abc import Iterator, Sequence

import numpy as np
import pandas as pd
from scipy import stats

from .agreement import _cells, check_tidy, select_measures, select_poses, select_sources


def levels_of(
    data: pd.DataFrame, reference: str = "EOS", sources: Sequence[str] | None = None
) -> list[str]:
    """ANOVA levels: the reference first, then the model sources (see ``select_sources``).

    Parameters
    ----------
    data : pandas.DataFrame
        Tidy kinematics table (``subject, source, pose, tf_flexion_deg, measure, value``; values
        in mm or deg by measure).
    reference : str
        Reference source (``'EOS'``).
    sources : list of str, optional
        Model sources (default: every model source, :func:`select_sources`).

    Returns
    -------
    list of str
        The reference, then the model sources.
    """
    return [reference, *select_sources(data, reference, sources)]


def wide_cells(
    data: pd.DataFrame,
    reference: str = "EOS",
    poses: Sequence[str] | None = None,
    measures: Sequence[str] | None = None,
    sources: Sequence[str] | None = None,
) -> Iterator[tuple[str, str, pd.DataFrame, list[str]]]:
    """Yield ``(measure, pose, wide, dropped)`` per cell, complete cases only.

    ``wide`` has one row per subject (index) and one column per level (reference first);
    ``dropped`` lists the subjects removed because a level's value is missing.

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

    Yields
    ------
    measure, pose : str
        The cell.
    wide : pandas.DataFrame
        Complete cases: index ``subject``, one column per level (mm or deg, the measure's unit).
    dropped : list of str
        Subjects left out of the cell.
    """
    check_tidy(data)
    measures = select_measures(data, measures)
    levels = levels_of(data, reference, sources)
    poses = select_poses(data, reference, poses)
    cells = _cells(data, levels, poses, measures)
    table = cells.set_index(["measure", "pose", "subject", "source"])["value"].unstack("source")
    table = table.reindex(columns=levels)
    groups = dict(iter(table.groupby(level=["measure", "pose"], sort=False)))
    for mea in measures:
        for pose in poses:
            wide = groups.get((mea, pose))
            if wide is None:
                wide = pd.DataFrame(columns=levels, dtype=float)
            else:
                wide = wide.droplevel(["measure", "pose"])
            wide.columns.name = None
            complete = wide.dropna(how="any")
            dropped = sorted(set(wide.index) - set(complete.index))
            yield mea, pose, complete, dropped


def normality(
    data: pd.DataFrame,
    reference: str = "EOS",
    poses: Sequence[str] | None = None,
    measures: Sequence[str] | None = None,
    sources: Sequence[str] | None = None,
    alpha: float = 0.05,
) -> pd.DataFrame:
    """Shapiro-Wilk test of each level's values and of each model's differences, per cell.

    Uses the complete cases of the cell (the subjects entering the ANOVA).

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
    alpha : float
        Significance level of the test.

    Returns
    -------
    normality : pandas.DataFrame
        * ``'measure'``, ``'pose'``
        * ``'source'``: level (reference or model)
        * ``'kind'``: ``'level'`` (the values) or ``'difference'`` (model - reference)
        * ``'n'``: subjects
        * ``'W'``: Shapiro-Wilk statistic (NaN when n < 3 or the values are constant)
        * ``'p'``: its p-value
        * ``'normal'``: ``p > alpha`` (False when W is NaN)
    """
    rows = []
    for mea, pose, wide, _ in wide_cells(data, reference, poses, measures, sources):
        for src in wide.columns:
            series = [("level", wide[src])]
            if src != reference:
                series.append(("difference", wide[src] - wide[reference]))
            for kind, vals in series:
                w, p = _shapiro(vals.to_numpy(float))
                rows.append((mea, pose, src, kind, len(vals), w, p, bool(p > alpha)))
    cols = ["measure", "pose", "source", "kind", "n", "W", "p", "normal"]
    return pd.DataFrame(rows, columns=cols)


def _shapiro(x: np.ndarray) -> tuple[float, float]:
    if len(x) < 3 or np.ptp(x) <= 1e-12 * max(1.0, np.abs(x).max()):
        return np.nan, np.nan
    res = stats.shapiro(x)
    return float(res.statistic), float(res.pvalue)


def rm_anova(
    data: pd.DataFrame,
    reference: str = "EOS",
    poses: Sequence[str] | None = None,
    measures: Sequence[str] | None = None,
    sources: Sequence[str] | None = None,
    alpha: float = 0.05,
) -> pd.DataFrame:
    """One-way repeated-measures ANOVA over all levels (reference + models), per measure x pose.

    Parameters
    ----------
    data : pandas.DataFrame
        Tidy kinematics table.
    reference, poses, measures, sources
        As in :func:`kneepipe.stats.agreement.rmse`.
    alpha : float
        Level of Mauchly's test (``'sphericity'`` column).

    Returns
    -------
    anova : pandas.DataFrame
        * ``'measure'``, ``'pose'``
        * ``'n'``: complete-case subjects; ``'n_dropped'``: subjects dropped (listwise)
        * ``'n_levels'``: levels (7 in the paper)
        * ``'ddof1'``, ``'ddof2'``: ``k - 1`` and ``(k - 1)(n - 1)``
        * ``'F'``, ``'p_unc'``: F statistic and uncorrected p
        * ``'np2'``: partial eta-squared
        * ``'mauchly_W'``, ``'mauchly_chi2'``, ``'mauchly_df'``: Mauchly's W, its approximate
          chi-square ``-(n - 1 - (2p^2 + p + 2)/(6p)) ln W`` (p = k - 1) and degrees of freedom
        * ``'mauchly_p'``: pingouin's p (with the second-order term, as R's ``mauchly.test``)
        * ``'mauchly_p_chi2'``: first-order p ``chi2.sf(mauchly_chi2, mauchly_df)``, the
          "Approx. Chi-Square" significance (SPSS-style); the two differ slightly for small n
        * ``'sphericity'``: ``mauchly_p > alpha``

        With fewer subjects than levels (``n - 1 < k - 1``) the contrast covariance is singular:
        Mauchly's test and the HF epsilon are NaN (``sphericity`` False); GG is still given.
        * ``'eps_gg'``, ``'p_gg'``: Greenhouse-Geisser epsilon and corrected p
        * ``'eps_hf'``, ``'p_hf'``: Huynh-Feldt epsilon (capped at 1) and corrected p
        * ``'eps_lb'``: lower-bound epsilon ``1 / (k - 1)``

    Notes
    -----
    The corrected p uses the F distribution with ``eps * ddof1`` and ``eps * ddof2`` degrees of
    freedom (Greenhouse & Geisser 1959; Huynh & Feldt 1976). F, p and GG are pingouin's
    (validated against JAMOVI, and cross-checked here against statsmodels ``AnovaRM`` in the
    tests); HF uses ``pingouin.epsilon(correction='hf')``.
    """
    rows = []
    for mea, pose, wide, dropped in wide_cells(data, reference, poses, measures, sources):
        res = _pingouin_rm_anova(wide)
        rows.append({"measure": mea, "pose": pose, "n_dropped": len(dropped), **res})
    out = pd.DataFrame(rows)
    if out.empty:
        out = pd.DataFrame(columns=["measure", "pose", "n_dropped", *_ANOVA_KEYS])
    out["sphericity"] = out["mauchly_p"] > alpha
    cols = [
        "measure", "pose", "n", "n_dropped", "n_levels", "ddof1", "ddof2", "F", "p_unc", "np2",
        "mauchly_W", "mauchly_chi2", "mauchly_df", "mauchly_p", "mauchly_p_chi2", "sphericity",
        "eps_gg", "p_gg", "eps_hf", "p_hf", "eps_lb",
    ]  # fmt: skip
    return out[cols]


_ANOVA_KEYS = (
    "n", "n_levels", "ddof1", "ddof2", "F", "p_unc", "np2", "mauchly_W", "mauchly_chi2",
    "mauchly_df", "mauchly_p", "mauchly_p_chi2", "eps_gg", "p_gg", "eps_hf", "p_hf", "eps_lb",
)  # fmt: skip


def _col(frame: pd.DataFrame, *names: str) -> float:
    """First of ``names`` present in pingouin's output (its column names changed in 0.6)."""
    for name in names:
        if name in frame.columns:
            return float(frame[name].iloc[0])
    return np.nan


def _pingouin_rm_anova(wide: pd.DataFrame) -> dict:
    """The adapter: run pingouin on one complete-case wide table (subjects x levels)."""
    import pingouin as pg  # here, not at the top: importing it takes seconds (warm runs)

    n, k = wide.shape
    out = dict.fromkeys(_ANOVA_KEYS, np.nan)
    out.update(n=n, n_levels=k, ddof1=k - 1, ddof2=(k - 1) * (n - 1))
    if n < 2 or k < 2:
        return out
    long = wide.rename_axis(index="subject", columns="level").stack().rename("value").reset_index()
    with warnings.catch_warnings():
        # pingouin's own numerical and pandas-deprecation warnings are not the user's business
        warnings.simplefilter("ignore", RuntimeWarning)
        warnings.simplefilter("ignore", FutureWarning)
        warnings.simplefilter("ignore", DeprecationWarning)
        aov = pg.rm_anova(
            data=long, dv="value", within="level", subject="subject",
            correction=True, detailed=False, effsize="np2",
        )  # fmt: skip
        f_val = _col(aov, "F")
        p_unc = _col(aov, "p_unc", "p-unc")
        eps_gg = _col(aov, "eps")
        p_gg = _col(aov, "p_GG_corr", "p-GG-corr")
        out.update(F=f_val, p_unc=p_unc, np2=_col(aov, "np2"), eps_gg=eps_gg, p_gg=p_gg)
        out["eps_lb"] = 1.0 / (k - 1)
        if k >= 3 and n - 1 >= k - 1:
            eps_hf = float(pg.epsilon(wide, correction="hf"))
            out["eps_hf"] = eps_hf
            out["p_hf"] = float(stats.f.sf(f_val, eps_hf * (k - 1), eps_hf * (k - 1) * (n - 1)))
            # Mauchly and HF need a full-rank contrast covariance: n - 1 >= k - 1
            spher = pg.sphericity(wide, method="mauchly")
            out.update(
                mauchly_W=float(spher[1]), mauchly_chi2=float(spher[2]),
                mauchly_df=float(spher[3]), mauchly_p=float(spher[4]),
                mauchly_p_chi2=float(stats.chi2.sf(float(spher[2]), float(spher[3]))),
            )  # fmt: skip
        elif k == 2:  # two levels: sphericity holds trivially
            out.update(eps_hf=1.0, p_hf=p_unc, p_gg=p_unc if np.isnan(p_gg) else p_gg)
            out.update(mauchly_W=1.0, mauchly_chi2=0.0, mauchly_df=0.0, mauchly_p=1.0)
            out["mauchly_p_chi2"] = 1.0
    return out
