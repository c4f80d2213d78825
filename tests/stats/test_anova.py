"""Shapiro-Wilk and repeated-measures ANOVA (kneepipe.stats.anova): against statsmodels AnovaRM,
a by-hand numpy computation, and published values (JAMOVI via pingouin's validated tests;
pingouin's documented examples)."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest
from scipy import stats
from statsmodels.stats.anova import AnovaRM

from kneepipe.stats.anova import normality, rm_anova

LEVELS = ["EOS", "hinge-hinge", "hinge-ma", "ma-hinge", "ma-ma", "int-hinge", "int-ma"]


def tidy_from_wide(wide: np.ndarray | pd.DataFrame, levels=None, pose="EOS_20", measure="ml"):
    wide = pd.DataFrame(wide)
    if levels is not None:
        wide.columns = levels
    rows = []
    for i, (_, subj) in enumerate(wide.iterrows()):
        for lev, v in subj.items():
            rows.append((f"S{i:02d}", str(lev), pose, 20.0, measure, v))
    cols = ["subject", "source", "pose", "tf_flexion_deg", "measure", "value"]
    return pd.DataFrame(rows, columns=cols)


@pytest.fixture(scope="module")
def seven_levels():
    rng = np.random.default_rng(11)
    subject = rng.normal(size=(10, 1)) * 3
    # unequal variances across levels -> non-spherical, so GG/HF matter
    wide = subject + np.arange(7) * 0.5 + rng.normal(size=(10, 7)) * np.linspace(0.5, 3, 7)
    return wide


def _by_hand(wide: np.ndarray) -> dict:
    n, k = wide.shape
    grand = wide.mean()
    ss_cond = n * ((wide.mean(0) - grand) ** 2).sum()
    ss_subj = k * ((wide.mean(1) - grand) ** 2).sum()
    ss_total = ((wide - grand) ** 2).sum()
    ss_err = ss_total - ss_cond - ss_subj
    df1, df2 = k - 1, (k - 1) * (n - 1)
    f_val = (ss_cond / df1) / (ss_err / df2)
    # Greenhouse-Geisser: eigenvalues of the covariance of orthonormal contrasts
    helmert = np.linalg.qr(np.column_stack([np.ones(k), np.eye(k)[:, : k - 1]]))[0][:, 1:]
    cov = helmert.T @ np.cov(wide, rowvar=False) @ helmert
    lam = np.linalg.eigvalsh(cov)
    eps_gg = lam.sum() ** 2 / (df1 * (lam**2).sum())
    eps_hf = min(1.0, (n * df1 * eps_gg - 2) / (df1 * (n - 1 - df1 * eps_gg)))
    # Mauchly (1940): W = prod(lam) / mean(lam)^p, chi2 = -(n - 1 - (2p^2 + p + 2)/(6p)) ln W
    p = df1
    w = np.prod(lam) / lam.mean() ** p
    with np.errstate(invalid="ignore", divide="ignore"):  # singular when n - 1 < k - 1
        chi2 = -(n - 1 - (2 * p * p + p + 2) / (6 * p)) * np.log(w)
    dfm = p * (p + 1) / 2 - 1
    return {
        "F": f_val,
        "p_unc": stats.f.sf(f_val, df1, df2),
        "eps_gg": eps_gg,
        "p_gg": stats.f.sf(f_val, eps_gg * df1, eps_gg * df2),
        "eps_hf": eps_hf,
        "p_hf": stats.f.sf(f_val, eps_hf * df1, eps_hf * df2),
        "mauchly_W": w,
        "mauchly_chi2": chi2,
        "mauchly_df": dfm,
        "mauchly_p_chi2": stats.chi2.sf(chi2, dfm),
        "np2": ss_cond / (ss_cond + ss_err),
    }


def test_rm_anova_matches_statsmodels_anovarm(seven_levels):
    data = tidy_from_wide(seven_levels, LEVELS)
    ours = rm_anova(data).iloc[0]
    sm = AnovaRM(data, depvar="value", subject="subject", within=["source"]).fit().anova_table
    assert ours["F"] == pytest.approx(sm["F Value"].iloc[0], rel=1e-10)
    assert ours["p_unc"] == pytest.approx(sm["Pr > F"].iloc[0], rel=1e-8)
    assert ours["ddof1"] == sm["Num DF"].iloc[0] == 6
    assert ours["ddof2"] == sm["Den DF"].iloc[0] == 54
    assert ours["n"] == 10 and ours["n_levels"] == 7


def test_rm_anova_matches_by_hand(seven_levels):
    data = tidy_from_wide(seven_levels, LEVELS)
    ours = rm_anova(data).iloc[0]
    hand = _by_hand(seven_levels)
    for key, value in hand.items():
        assert ours[key] == pytest.approx(value, rel=1e-7), key
    assert ours["eps_lb"] == pytest.approx(1 / 6)
    # pingouin's p adds R's second-order term to the chi-square p: close, not equal
    assert ours["mauchly_p"] == pytest.approx(hand["mauchly_p_chi2"], rel=2)
    assert ours["sphericity"] == (ours["mauchly_p"] > 0.05)


def test_greenhouse_geisser_published_jamovi():
    """pingouin's dataset 'rm_anova_wide' (4 time points, one subject with a missing value),
    validated against JAMOVI in pingouin's tests/test_parametric.py::test_rm_anova:
    F = 5.20065, p-unc = 0.00656, eps = 0.69433, W-spher = 0.30678, p-GG-corr = 0.01670."""
    import pingouin as pg

    wide = pg.read_dataset("rm_anova_wide")
    data = tidy_from_wide(wide)
    out = rm_anova(data, reference=str(wide.columns[0])).iloc[0]
    assert out["n_dropped"] == wide.isna().any(axis=1).sum() >= 1  # listwise, as JAMOVI
    np.testing.assert_allclose(out["F"], 5.20065, atol=5e-6)
    np.testing.assert_allclose(out["p_unc"], 0.00656, atol=5e-6)
    np.testing.assert_allclose(out["eps_gg"], 0.69433, atol=5e-6)
    np.testing.assert_allclose(out["mauchly_W"], 0.30678, atol=5e-6)
    np.testing.assert_allclose(out["p_gg"], 0.01670, atol=5e-6)
    assert (out["ddof1"], out["ddof2"]) == (3, 24)


def test_sphericity_and_epsilons_documented_example():
    """pingouin docs (pingouin.sphericity / pingouin.epsilon examples):
    >>> data = pd.DataFrame({"A": [2.2, 3.1, 4.3, 4.1, 7.2], "B": [1.1, 2.5, 4.1, 5.2, 6.4],
    ...                      "C": [8.2, 4.5, 3.4, 6.2, 7.2]})
    sphericity -> True 0.21 4.677 2 0.096; epsilon lb, gg, hf -> 0.50 0.56 0.62"""
    wide = pd.DataFrame(
        {
            "A": [2.2, 3.1, 4.3, 4.1, 7.2],
            "B": [1.1, 2.5, 4.1, 5.2, 6.4],
            "C": [8.2, 4.5, 3.4, 6.2, 7.2],
        }
    )
    out = rm_anova(tidy_from_wide(wide), reference="A").iloc[0]
    np.testing.assert_allclose(out["mauchly_W"], 0.21, atol=0.005)
    np.testing.assert_allclose(out["mauchly_chi2"], 4.677, atol=0.0005)
    assert out["mauchly_df"] == 2
    np.testing.assert_allclose(out["mauchly_p"], 0.096, atol=0.0005)
    assert bool(out["sphericity"])
    np.testing.assert_allclose(
        [out["eps_lb"], out["eps_gg"], out["eps_hf"]], [0.50, 0.56, 0.62], atol=0.005
    )


def test_listwise_deletion_per_cell(seven_levels):
    data = pd.concat(
        [
            tidy_from_wide(seven_levels, LEVELS, pose="EOS_20"),
            tidy_from_wide(seven_levels[::-1] * 1.1, LEVELS, pose="EOS_45"),
        ],
        ignore_index=True,
    )
    gone = (data["subject"] == "S02") & (data["source"] == "ma-ma") & (data["pose"] == "EOS_20")
    out = rm_anova(data[~gone]).set_index("pose")
    assert out.loc["EOS_20", "n"] == 9 and out.loc["EOS_20", "n_dropped"] == 1
    assert out.loc["EOS_45", "n"] == 10 and out.loc["EOS_45", "n_dropped"] == 0
    # identical to the ANOVA of the complete cases
    complete = rm_anova(tidy_from_wide(np.delete(seven_levels, 2, axis=0), LEVELS)).iloc[0]
    assert out.loc["EOS_20", "F"] == pytest.approx(complete["F"])
    assert out.loc["EOS_20", "p_gg"] == pytest.approx(complete["p_gg"])


def test_normality_against_scipy(seven_levels):
    data = tidy_from_wide(seven_levels, LEVELS)
    out = normality(data)
    assert len(out) == 7 + 6  # each level, and each model's difference
    lev = out[(out["source"] == "ma-ma") & (out["kind"] == "level")].iloc[0]
    res = stats.shapiro(seven_levels[:, 4])
    assert lev["W"] == pytest.approx(res.statistic)
    assert lev["p"] == pytest.approx(res.pvalue)
    dif = out[(out["source"] == "ma-ma") & (out["kind"] == "difference")].iloc[0]
    res = stats.shapiro(seven_levels[:, 4] - seven_levels[:, 0])
    assert dif["W"] == pytest.approx(res.statistic)
    assert dif["normal"] == (res.pvalue > 0.05)
    assert (out["n"] == 10).all()


def test_normality_small_or_constant_is_nan():
    wide = np.array([[1.0, 1.0], [2.0, 2.0]])
    out = normality(tidy_from_wide(wide, ["EOS", "m"]))
    assert out["W"].isna().all() and not out["normal"].any()


def test_fewer_subjects_than_levels(seven_levels):
    """n - 1 < k - 1: the contrast covariance is singular; Mauchly and HF are NaN, F and GG not."""
    out = rm_anova(tidy_from_wide(seven_levels[:5], LEVELS)).iloc[0]
    assert out["n"] == 5
    assert np.isnan(out["mauchly_W"]) and np.isnan(out["eps_hf"]) and not out["sphericity"]
    hand = _by_hand(seven_levels[:5])
    assert out["F"] == pytest.approx(hand["F"])
    assert out["eps_gg"] == pytest.approx(hand["eps_gg"])
