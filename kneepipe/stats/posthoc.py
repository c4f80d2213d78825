"""Bonferroni post-hoc comparisons exactly as SPSS prints them (paper Supplementary Table 9).

SPSS's "Pairwise Comparisons" of a repeated-measures GLM with Bonferroni adjustment, for k levels
and n complete-case subjects, for every pair (I, J):

* mean difference ``MD = mean(x_I - x_J)``, standard error ``SE = sd(x_I - x_J) / sqrt(n)``;
* ``t = MD / SE`` with ``df = n - 1``; ``p = min(1, m * p_t)`` with ``p_t`` the two-sided
  paired-t p-value and ``m = k (k - 1) / 2`` ALL pairwise comparisons among the levels (21 for
  7 levels), even when only the reference-vs-model rows are printed;
* the confidence interval at the requested level ``1 - alpha'`` (the paper: alpha' = 0.05/18,
  printed as "99.722% Confidence Interval") Bonferroni-adjusted the same way:
  ``MD +/- t_{1 - alpha'/(2 m), n - 1} SE``.

A comparison is significant when ``p < alpha'`` (the paper stars it), which is the same as its
interval excluding zero. The paper's numbers are reproduced from its printed MD and SE to the
printed three decimals by the tests (tests/stats/test_posthoc.py).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import pandas as pd
from scipy import stats

from .anova import wide_cells


def bonferroni_from_summary(
    mean_diff: float | np.ndarray,
    se: float | np.ndarray,
    n: int,
    n_comparisons: int,
    alpha: float,
) -> pd.DataFrame:
    """SPSS Bonferroni p and CI from a paired mean difference and its standard error.

    Parameters
    ----------
    mean_diff : float or (m,) array
        Mean paired difference (I - J).
    se : float or (m,) array
        Its standard error ``sd / sqrt(n)``.
    n : int
        Subjects; the t distribution has ``n - 1`` degrees of freedom.
    n_comparisons : int
        Bonferroni multiplier: all pairwise comparisons among the levels (21 for 7 levels).
    alpha : float
        Significance level of the interval and the test (the paper: 0.05 / 18).

    Returns
    -------
    result : pandas.DataFrame
        * ``'mean_diff'``, ``'se'``: the inputs
        * ``'t'``: ``mean_diff / se``; ``'df'``: ``n - 1``
        * ``'p_unc'``: two-sided p of t
        * ``'p_bonf'``: ``min(1, n_comparisons * p_unc)``
        * ``'ci_low'``, ``'ci_high'``: ``mean_diff -/+ t_{1 - alpha/(2 n_comparisons), df} se``
        * ``'significant'``: ``p_bonf < alpha``

    Examples
    --------
    First row of the paper's Supplementary Table 9 (ML at 20 deg, EOS vs hinge-hinge), from its
    printed (rounded) MD and SE; the paper prints 0.155, -11.250 and 3.344, computed from the
    unrounded values (the difference is within the rounding of the inputs):

    >>> r = bonferroni_from_summary(-3.953, 1.148, n=10, n_comparisons=21, alpha=0.05 / 18)
    >>> print(r[["p_bonf", "ci_low", "ci_high"]].round(3).to_string(index=False))
     p_bonf  ci_low  ci_high
      0.154 -11.247    3.341
    """
    if n < 2:
        raise ValueError(f"n must be at least 2, got {n}")
    if n_comparisons < 1:
        raise ValueError(f"n_comparisons must be at least 1, got {n_comparisons}")
    if not 0 < alpha < 1:
        raise ValueError(f"alpha must be in (0, 1), got {alpha}")
    md = np.atleast_1d(np.asarray(mean_diff, dtype=float))
    se = np.atleast_1d(np.asarray(se, dtype=float))
    df = n - 1
    with np.errstate(divide="ignore", invalid="ignore"):
        t = md / se
    p_unc = 2.0 * stats.t.sf(np.abs(t), df)
    p_bonf = np.minimum(1.0, n_comparisons * p_unc)
    q = stats.t.ppf(1.0 - alpha / n_comparisons / 2.0, df)
    return pd.DataFrame(
        {
            "mean_diff": md,
            "se": se,
            "t": t,
            "df": df,
            "p_unc": p_unc,
            "p_bonf": p_bonf,
            "ci_low": md - q * se,
            "ci_high": md + q * se,
            "significant": p_bonf < alpha,
        }
    )


def pairwise_bonferroni(
    data: pd.DataFrame,
    reference: str = "EOS",
    poses: Sequence[str] | None = None,
    measures: Sequence[str] | None = None,
    sources: Sequence[str] | None = None,
    alpha: float = 0.05,
    family: int = 18,
) -> pd.DataFrame:
    """All pairwise post-hoc comparisons among the levels of each measure x pose cell.

    Parameters
    ----------
    data : pandas.DataFrame
        Tidy kinematics table.
    reference, poses, measures, sources
        As in :func:`kneepipe.stats.agreement.rmse`; levels are the reference then the models.
    alpha : float
        Family-wise level; with ``family`` it gives the per-test level ``alpha / family``.
    family : int
        Number of ANOVAs in the family (18 in the paper: 6 measures x 3 poses).

    Returns
    -------
    posthoc : pandas.DataFrame
        One row per cell and unordered pair (I before J in level order, so reference-vs-model
        rows have I = reference and ``mean_diff`` = reference - model, as Supp. Table 9 prints):

        * ``'measure'``, ``'pose'``
        * ``'level_i'``, ``'level_j'``
        * ``'n'``: complete-case subjects of the cell
        * ``'mean_diff'``: mean of (I - J); ``'se'``: its standard error
        * ``'t'``, ``'df'``, ``'p_unc'``, ``'p_bonf'``, ``'ci_low'``, ``'ci_high'``,
          ``'significant'``: see :func:`bonferroni_from_summary`
        * ``'k'``: Bonferroni multiplier (all pairs among the levels)
        * ``'ci_level'``: nominal interval level ``1 - alpha / family``
    """
    if family < 1:
        raise ValueError(f"family must be a positive integer, got {family}")
    level = alpha / family
    frames = []
    for mea, pose, wide, _ in wide_cells(data, reference, poses, measures, sources):
        levels = list(wide.columns)
        k = len(levels) * (len(levels) - 1) // 2
        n = len(wide)
        pairs = [(a, b) for i, a in enumerate(levels) for b in levels[i + 1 :]]
        if n < 2 or not pairs:
            continue
        diffs = np.column_stack(
            [wide[a].to_numpy(float) - wide[b].to_numpy(float) for a, b in pairs]
        )
        md = diffs.mean(axis=0)
        se = diffs.std(axis=0, ddof=1) / np.sqrt(n)
        res = bonferroni_from_summary(md, se, n, k, level)
        res.insert(0, "level_j", [b for _, b in pairs])
        res.insert(0, "level_i", [a for a, _ in pairs])
        res.insert(0, "pose", pose)
        res.insert(0, "measure", mea)
        res.insert(4, "n", n)
        res["k"] = k
        res["ci_level"] = 1.0 - level
        frames.append(res)
    cols = [
        "measure", "pose", "level_i", "level_j", "n", "mean_diff", "se", "t", "df", "p_unc",
        "p_bonf", "ci_low", "ci_high", "significant", "k", "ci_level",
    ]  # fmt: skip
    if not frames:
        return pd.DataFrame(columns=cols)
    return pd.concat(frames, ignore_index=True)[cols]
