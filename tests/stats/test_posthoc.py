"""SPSS-style Bonferroni post-hoc (kneepipe.stats.posthoc) against the paper's Supplementary
Table 9 and against an independent computation.

Supplementary Table 9 (Dzialo et al. 2019, doi:10.1016/j.medengphy.2019.08.001) prints, for
n = 10 subjects and 7 levels (EOS + 6 models), the SPSS "Pairwise Comparisons" rows EOS vs model:
mean difference (I - J), SE, Bonferroni p and the 99.722 % (= 1 - 0.05/18) interval. SPSS
multiplies by ALL 21 pairwise comparisons among the 7 levels and widens the interval the same way.
From the printed MD and SE we recompute p and the bounds; since MD and SE are themselves rounded
to 3 decimals, the tolerance is half a unit of the printed last digit (0.0005) plus the effect
of rounding the inputs (the range of the result over MD +/- 0.0005, SE +/- 0.0005).

Transcription: the OCR'd text of the table (../shared/papers/000_cc169285e990e6a6.txt); rows are
taken in the printed order (measure blocks ML, AP, SI, flexion, rotation, tilt; poses 20, 45, 60;
J = hinge-hinge, hinge-ma, ma-hinge, ma-ma, int-hinge, int-ma). The last row (tilt, 60 deg,
int-ma) is at the end of the text.
"""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest
from scipy import stats

from kneepipe.stats.posthoc import bonferroni_from_summary, pairwise_bonferroni

# (measure, pose, J model, MD (I-J), SE, p, CI lower, CI upper, starred), I = EOS
SUPP_TABLE_9 = [
    ("ml", "EOS_20", "hinge-hinge", -3.953, 1.148, 0.155, -11.250, 3.344, False),
    ("ml", "EOS_20", "hinge-ma", -3.295, 0.974, 0.170, -9.485, 2.896, False),
    ("ml", "EOS_20", "ma-hinge", -3.697, 1.134, 0.207, -10.902, 3.509, False),
    ("ml", "EOS_20", "ma-ma", -2.912, 0.981, 0.331, -9.146, 3.322, False),
    ("ml", "EOS_20", "int-hinge", -3.290, 1.078, 0.289, -10.141, 3.560, False),
    ("ml", "EOS_20", "int-ma", -2.673, 0.965, 0.457, -8.804, 3.458, False),
    ("ml", "EOS_45", "hinge-hinge", -5.811, 1.263, 0.027, -13.835, 2.212, False),
    ("ml", "EOS_45", "hinge-ma", -3.363, 1.246, 0.514, -11.283, 4.557, False),
    ("ml", "EOS_45", "ma-hinge", -5.510, 1.272, 0.040, -13.595, 2.575, False),
    ("ml", "EOS_45", "ma-ma", -3.053, 1.225, 0.720, -10.839, 4.732, False),
    ("ml", "EOS_45", "int-hinge", -5.126, 1.243, 0.054, -13.021, 2.770, False),
    ("ml", "EOS_45", "int-ma", -2.903, 1.199, 0.808, -10.518, 4.713, False),
    ("ml", "EOS_60", "hinge-hinge", -6.459, 1.262, 0.013, -14.479, 1.562, False),
    ("ml", "EOS_60", "hinge-ma", -2.365, 0.954, 0.737, -8.427, 3.698, False),
    ("ml", "EOS_60", "ma-hinge", -6.140, 1.273, 0.020, -14.228, 1.948, False),
    ("ml", "EOS_60", "ma-ma", -2.093, 0.918, 1.000, -7.925, 3.740, False),
    ("ml", "EOS_60", "int-hinge", -5.876, 1.258, 0.025, -13.871, 2.120, False),
    ("ml", "EOS_60", "int-ma", -1.981, 0.915, 1.000, -7.793, 3.831, False),
    ("ap", "EOS_20", "hinge-hinge", 1.044, 0.576, 1.000, -2.618, 4.706, False),
    ("ap", "EOS_20", "hinge-ma", 3.748, 0.529, 0.001, 0.386, 7.111, True),
    ("ap", "EOS_20", "ma-hinge", 0.589, 0.645, 1.000, -3.510, 4.689, False),
    ("ap", "EOS_20", "ma-ma", 3.127, 0.600, 0.012, -0.687, 6.941, False),
    ("ap", "EOS_20", "int-hinge", -1.502, 0.743, 1.000, -6.225, 3.222, False),
    ("ap", "EOS_20", "int-ma", 1.481, 0.743, 0.186, -1.349, 4.312, False),
    ("ap", "EOS_45", "hinge-hinge", 3.860, 0.443, 0.186, -1.437, 9.157, False),
    ("ap", "EOS_45", "hinge-ma", 7.031, 0.598, 0.020, 3.234, 10.829, True),
    ("ap", "EOS_45", "ma-hinge", 2.201, 0.602, 0.111, -1.626, 6.028, False),
    ("ap", "EOS_45", "ma-ma", 5.537, 0.455, 0.000, 2.648, 8.426, True),
    ("ap", "EOS_45", "int-hinge", -1.724, 0.648, 0.545, -5.840, 2.391, False),
    ("ap", "EOS_45", "int-ma", 3.102, 0.550, 0.007, -0.394, 6.598, False),
    ("ap", "EOS_60", "hinge-hinge", 3.347, 1.090, 0.279, -3.576, 10.271, False),
    ("ap", "EOS_60", "hinge-ma", 6.744, 0.872, 0.001, 1.205, 12.282, True),
    ("ap", "EOS_60", "ma-hinge", 0.841, 0.712, 1.000, -3.686, 5.368, False),
    ("ap", "EOS_60", "ma-ma", 4.611, 0.630, 0.001, 0.610, 8.612, True),
    ("ap", "EOS_60", "int-hinge", -1.558, 0.767, 1.000, -6.429, 3.314, False),
    ("ap", "EOS_60", "int-ma", 3.423, 0.706, 0.019, -1.062, 7.908, False),
    ("si", "EOS_20", "hinge-hinge", 7.438, 1.486, 0.015, -2.002, 16.879, False),
    ("si", "EOS_20", "hinge-ma", 5.157, 1.522, 0.169, -4.516, 14.830, False),
    ("si", "EOS_20", "ma-hinge", 5.291, 1.026, 0.013, -1.228, 11.809, False),
    ("si", "EOS_20", "ma-ma", 3.259, 1.167, 0.440, -4.155, 10.673, False),
    ("si", "EOS_20", "int-hinge", 4.284, 0.785, 0.008, -0.705, 9.273, False),
    ("si", "EOS_20", "int-ma", 3.681, 0.944, 0.076, -2.314, 9.677, False),
    ("si", "EOS_45", "hinge-hinge", 6.721, 1.188, 0.007, -0.826, 14.268, False),
    ("si", "EOS_45", "hinge-ma", 1.352, 1.019, 1.000, -5.122, 7.825, False),
    ("si", "EOS_45", "ma-hinge", 4.664, 0.898, 0.012, -1.042, 10.370, False),
    ("si", "EOS_45", "ma-ma", -0.164, 0.726, 1.000, -4.776, 4.448, False),
    ("si", "EOS_45", "int-hinge", 5.236, 0.813, 0.003, 0.072, 10.400, True),
    ("si", "EOS_45", "int-ma", 1.979, 0.761, 0.604, -2.858, 6.816, False),
    ("si", "EOS_60", "hinge-hinge", 9.297, 1.078, 0.000, 2.450, 16.144, True),
    ("si", "EOS_60", "hinge-ma", 1.396, 0.618, 1.000, -2.528, 5.320, False),
    ("si", "EOS_60", "ma-hinge", 7.463, 0.997, 0.001, 1.128, 13.797, True),
    ("si", "EOS_60", "ma-ma", 0.283, 0.497, 1.000, -2.877, 3.443, False),
    ("si", "EOS_60", "int-hinge", 7.187, 1.017, 0.001, 0.728, 13.646, True),
    ("si", "EOS_60", "int-ma", 1.040, 0.522, 1.000, -2.275, 4.356, False),
    ("flexion", "EOS_20", "hinge-hinge", 11.884, 2.388, 0.016, -3.286, 27.054, False),
    ("flexion", "EOS_20", "hinge-ma", 13.013, 3.478, 0.097, -9.084, 35.110, False),
    ("flexion", "EOS_20", "ma-hinge", 9.461, 2.026, 0.025, -3.413, 22.334, False),
    ("flexion", "EOS_20", "ma-ma", 9.905, 2.768, 0.125, -7.684, 27.495, False),
    ("flexion", "EOS_20", "int-hinge", 7.520, 2.106, 0.126, -5.862, 20.902, False),
    ("flexion", "EOS_20", "int-ma", 9.239, 2.827, 0.120, -8.722, 27.200, False),
    ("flexion", "EOS_45", "hinge-hinge", 19.807, 2.007, 0.204, 7.057, 32.557, True),
    ("flexion", "EOS_45", "hinge-ma", 16.731, 2.347, 0.001, 1.816, 31.647, True),
    ("flexion", "EOS_45", "ma-hinge", 16.612, 2.268, 0.001, 2.202, 31.022, True),
    ("flexion", "EOS_45", "ma-ma", 13.123, 1.897, 0.001, 1.072, 25.173, True),
    ("flexion", "EOS_45", "int-hinge", 14.487, 2.348, 0.003, -0.429, 29.403, False),
    ("flexion", "EOS_45", "int-ma", 12.855, 1.967, 0.002, 0.360, 25.351, True),
    ("flexion", "EOS_60", "hinge-hinge", 22.388, 2.335, 0.000, 7.554, 37.222, True),
    ("flexion", "EOS_60", "hinge-ma", 15.394, 2.385, 0.002, 0.237, 30.551, True),
    ("flexion", "EOS_60", "ma-hinge", 18.875, 2.603, 0.001, 2.334, 35.416, True),
    ("flexion", "EOS_60", "ma-ma", 11.654, 1.424, 0.000, 2.604, 20.704, True),
    ("flexion", "EOS_60", "int-hinge", 16.752, 2.594, 0.002, 0.269, 33.236, True),
    ("flexion", "EOS_60", "int-ma", 10.897, 1.549, 0.001, 1.054, 20.740, True),
    ("rotation", "EOS_20", "hinge-hinge", -1.019, 1.642, 1.000, -11.455, 9.417, False),
    ("rotation", "EOS_20", "hinge-ma", 3.706, 2.099, 1.000, -9.629, 17.042, False),
    ("rotation", "EOS_20", "ma-hinge", -0.748, 1.652, 1.000, -11.246, 9.750, False),
    ("rotation", "EOS_20", "ma-ma", 3.967, 2.210, 1.000, -10.075, 18.008, False),
    ("rotation", "EOS_20", "int-hinge", -0.487, 1.707, 1.000, -11.335, 10.361, False),
    ("rotation", "EOS_20", "int-ma", 3.819, 2.216, 1.000, -10.259, 17.896, False),
    ("rotation", "EOS_45", "hinge-hinge", -6.069, 1.526, 0.068, -15.765, 3.626, False),
    ("rotation", "EOS_45", "hinge-ma", 0.032, 1.562, 1.000, -9.895, 9.959, False),
    ("rotation", "EOS_45", "ma-hinge", -5.703, 1.589, 0.123, -15.798, 4.392, False),
    ("rotation", "EOS_45", "ma-ma", 0.427, 1.687, 1.000, -10.290, 11.145, False),
    ("rotation", "EOS_45", "int-hinge", -5.590, 1.719, 0.209, -16.512, 5.331, False),
    ("rotation", "EOS_45", "int-ma", 0.079, 1.804, 1.000, -11.385, 11.543, False),
    ("rotation", "EOS_60", "hinge-hinge", -7.030, 2.515, 0.438, -23.009, 8.950, False),
    ("rotation", "EOS_60", "hinge-ma", 0.323, 1.828, 1.000, -11.291, 11.938, False),
    ("rotation", "EOS_60", "ma-hinge", -6.610, 2.622, 0.686, -23.267, 10.046, False),
    ("rotation", "EOS_60", "ma-ma", 0.838, 1.966, 1.000, -11.655, 13.332, False),
    ("rotation", "EOS_60", "int-hinge", -6.481, 2.666, 0.796, -23.418, 10.457, False),
    ("rotation", "EOS_60", "int-ma", 0.672, 2.021, 1.000, -12.170, 13.515, False),
    ("tilt", "EOS_20", "hinge-hinge", 1.349, 2.216, 1.000, -12.731, 15.429, False),
    ("tilt", "EOS_20", "hinge-ma", 3.469, 2.625, 1.000, -13.209, 20.147, False),
    ("tilt", "EOS_20", "ma-hinge", 1.142, 2.236, 1.000, -13.068, 15.351, False),
    ("tilt", "EOS_20", "ma-ma", 2.709, 2.524, 1.000, -13.326, 18.745, False),
    ("tilt", "EOS_20", "int-hinge", 1.463, 2.309, 1.000, -13.208, 16.135, False),
    ("tilt", "EOS_20", "int-ma", 2.497, 2.449, 1.000, -13.061, 18.054, False),
    ("tilt", "EOS_45", "hinge-hinge", 2.011, 2.367, 1.000, -13.029, 17.051, False),
    ("tilt", "EOS_45", "hinge-ma", 4.742, 2.892, 1.000, -13.633, 23.117, False),
    ("tilt", "EOS_45", "ma-hinge", 1.912, 2.216, 1.000, -12.169, 15.994, False),
    ("tilt", "EOS_45", "ma-ma", 3.986, 2.693, 1.000, -13.122, 21.095, False),
    ("tilt", "EOS_45", "int-hinge", 2.542, 2.134, 1.000, -11.018, 16.101, False),
    ("tilt", "EOS_45", "int-ma", 3.665, 2.701, 1.000, -13.494, 20.824, False),
    ("tilt", "EOS_60", "hinge-hinge", 1.549, 2.307, 1.000, -13.112, 16.210, False),
    ("tilt", "EOS_60", "hinge-ma", 5.167, 2.301, 1.000, -9.453, 19.787, False),
    ("tilt", "EOS_60", "ma-hinge", 1.485, 2.263, 1.000, -12.895, 15.864, False),
    ("tilt", "EOS_60", "ma-ma", 4.409, 2.100, 1.000, -8.935, 17.753, False),
    ("tilt", "EOS_60", "int-hinge", 1.756, 2.265, 1.000, -12.635, 16.147, False),
    ("tilt", "EOS_60", "int-ma", 3.930, 2.079, 1.000, -9.282, 17.142, False),
]

# Rows whose printed numbers are inconsistent with each other because the OCR'd (or printed)
# columns are shifted; only the named quantities are skipped, each with its reason.
MISALIGNED = {
    ("ap", "EOS_20", "int-ma"): (
        {"p", "ci"},
        "SE printed 0.743 repeats the row above; the printed CI implies SE 0.4455 (Table 2 prints "
        "1.48 +/- 0.45), and the p 0.186 then belongs to that SE",
    ),
    ("ap", "EOS_45", "hinge-hinge"): (
        {"p", "ci"},
        "SE 0.443 and p 0.186 are shifted from neighbouring rows; the CI implies SE 0.834, "
        "which Table 2 prints (3.86 +/- 0.83)",
    ),
    ("ap", "EOS_45", "hinge-ma"): (
        {"p"},
        "p printed 0.020 while MD/SE give 0.0000 (the row is starred, p < 0.002778); the p "
        "column is shifted by one row here; its CI matches",
    ),
    ("flexion", "EOS_20", "int-ma"): (
        {"p"},
        "p printed 0.120 while MD/SE give 0.204, the p printed on the next row: the p column is "
        "shifted down one row; its CI matches",
    ),
    ("flexion", "EOS_45", "hinge-hinge"): (
        {"p"},
        "p printed 0.204 belongs to the row above (see flexion 20 int-ma); MD/SE give 0.0001 "
        "and the row is starred; its CI matches (the OCR also labels J as 'TF (H)PF (MA)')",
    ),
}

N, K, LEVEL = 10, 21, 0.05 / 18
HALF = 0.0005


def _range_over_input_rounding(md: float, se: float) -> pd.DataFrame:
    corners = [(md + a, se + b) for a in (-HALF, 0, HALF) for b in (-HALF, 0, HALF)]
    mds, ses = np.array(corners).T
    return bonferroni_from_summary(mds, ses, N, K, LEVEL)


def _inconsistent(quantity: str) -> list[tuple[str, str, str]]:
    """Rows whose printed ``quantity`` ('p' or 'ci') does not follow from the printed MD, SE."""
    bad = []
    for measure, pose, model, md, se, p, lo, hi, _starred in SUPP_TABLE_9:
        res = _range_over_input_rounding(md, se)
        if quantity == "p":
            ok = res["p_bonf"].min() - HALF <= p <= res["p_bonf"].max() + HALF
        else:
            ok = (res["ci_low"].min() - HALF <= lo <= res["ci_low"].max() + HALF) and (
                res["ci_high"].min() - HALF <= hi <= res["ci_high"].max() + HALF
            )
        if not ok:
            bad.append((measure, pose, model))
    return bad


def test_transcription_complete():
    assert len(SUPP_TABLE_9) == 108
    keys = {(m, p, j) for m, p, j, *_ in SUPP_TABLE_9}
    assert len(keys) == 108
    assert set(MISALIGNED) <= keys


@pytest.mark.parametrize("quantity", ["p", "ci"])
def test_supp_table9_from_printed_md_and_se(quantity):
    """Every row reproduces its printed p (resp. CI bounds) except the rows listed in MISALIGNED
    for that quantity, which are skipped for it (and only for it), each with its reason."""
    skipped = {key for key, (what, _) in MISALIGNED.items() if quantity in what}
    bad = set(_inconsistent(quantity))
    assert bad - skipped == set(), f"rows not reproduced: {sorted(bad - skipped)}"
    # the skips are needed: each skipped row really is inconsistent as printed
    assert skipped - bad == set(), f"skipped rows that reproduce after all: {sorted(skipped - bad)}"
    assert len(SUPP_TABLE_9) - len(skipped) == {"p": 103, "ci": 106}[quantity]


def test_supp_table9_stars():
    """SPSS stars MD when p < 0.05/18, i.e. when the 99.722 % interval excludes zero (rows with a
    misaligned SE, MISALIGNED 'ci', are left out)."""
    rows = [r for r in SUPP_TABLE_9 if "ci" not in MISALIGNED.get(r[:3], (set(), ""))[0]]
    md = np.array([r[3] for r in rows])
    se = np.array([r[4] for r in rows])
    starred = np.array([r[8] for r in rows])
    res = bonferroni_from_summary(md, se, N, K, LEVEL)
    np.testing.assert_array_equal(res["significant"].to_numpy(), starred)
    excludes_zero = (res["ci_low"] > 0) | (res["ci_high"] < 0)
    np.testing.assert_array_equal(excludes_zero.to_numpy(), starred)
    assert len(rows) == 106


def test_supp_table9_interval_implies_the_quantile():
    """From each consistent row's bounds: (upper - lower) / (2 SE) = t(1 - alpha/18/21/2, 9)."""
    q = stats.t.ppf(1 - LEVEL / K / 2, N - 1)
    ratios = []
    for measure, pose, model, md, se, _p, lo, hi, _s in SUPP_TABLE_9:
        if (measure, pose, model) in MISALIGNED and "ci" in MISALIGNED[(measure, pose, model)][0]:
            continue
        ratios.append((hi - lo) / (2 * se))
        np.testing.assert_allclose((hi + lo) / 2, md, atol=2 * HALF)
    ratios = np.array(ratios)
    assert len(ratios) == 106
    np.testing.assert_allclose(np.median(ratios), q, rtol=1e-3)
    assert q == pytest.approx(6.3538, abs=1e-4)


def test_bonferroni_from_summary_formulas():
    res = bonferroni_from_summary(
        [1.0, -2.0, 0.0], [0.5, 0.4, 0.3], n=12, n_comparisons=6, alpha=0.01
    )
    t = np.array([2.0, -5.0, 0.0])
    p_unc = 2 * stats.t.sf(np.abs(t), 11)
    np.testing.assert_allclose(res["t"], t)
    np.testing.assert_allclose(res["p_unc"], p_unc)
    np.testing.assert_allclose(res["p_bonf"], np.minimum(1, 6 * p_unc))
    q = stats.t.ppf(1 - 0.01 / 6 / 2, 11)
    np.testing.assert_allclose(res["ci_low"], [1 - q * 0.5, -2 - q * 0.4, -q * 0.3])
    np.testing.assert_allclose(res["ci_high"], [1 + q * 0.5, -2 + q * 0.4, q * 0.3])
    with pytest.raises(ValueError, match="n must"):
        bonferroni_from_summary(1.0, 1.0, n=1, n_comparisons=1, alpha=0.05)
    with pytest.raises(ValueError, match="alpha"):
        bonferroni_from_summary(1.0, 1.0, n=5, n_comparisons=1, alpha=1.5)


def _tidy(wide: np.ndarray, levels: list[str], pose: str = "EOS_20", measure: str = "ml"):
    rows = []
    for i, subj in enumerate(wide):
        for lev, v in zip(levels, subj, strict=True):
            rows.append((f"S{i:02d}", lev, pose, 20.0, measure, v))
    return pd.DataFrame(
        rows, columns=["subject", "source", "pose", "tf_flexion_deg", "measure", "value"]
    )


def test_pairwise_bonferroni_against_scipy_paired_t():
    rng = np.random.default_rng(3)
    levels = ["EOS", "hinge-hinge", "hinge-ma", "ma-hinge", "ma-ma", "int-hinge", "int-ma"]
    wide = rng.normal(size=(10, 7)) + np.arange(7) * 0.4 + rng.normal(size=(10, 1)) * 3
    ph = pairwise_bonferroni(_tidy(wide, levels), alpha=0.05, family=18)
    assert len(ph) == 21
    assert (ph["k"] == 21).all()
    row = ph[(ph["level_i"] == "EOS") & (ph["level_j"] == "ma-ma")].iloc[0]
    x, y = wide[:, 0], wide[:, 4]
    tt = stats.ttest_rel(x, y)
    d = x - y
    se = d.std(ddof=1) / np.sqrt(10)
    q = stats.t.ppf(1 - 0.05 / 18 / 21 / 2, 9)
    assert row["mean_diff"] == pytest.approx(d.mean())
    assert row["se"] == pytest.approx(se)
    assert row["p_bonf"] == pytest.approx(min(1.0, 21 * tt.pvalue))
    assert row["ci_low"] == pytest.approx(d.mean() - q * se)
    assert row["ci_high"] == pytest.approx(d.mean() + q * se)
    assert row["ci_level"] == pytest.approx(1 - 0.05 / 18)
    # significance <=> the interval excludes zero
    excl = (ph["ci_low"] > 0) | (ph["ci_high"] < 0)
    assert (ph["significant"] == excl).all()


def test_pairwise_bonferroni_k_follows_levels_and_listwise():
    rng = np.random.default_rng(4)
    wide = rng.normal(size=(8, 3))
    data = _tidy(wide, ["EOS", "a", "b"])
    ph = pairwise_bonferroni(data)
    assert len(ph) == 3 and (ph["k"] == 3).all()
    # a missing value of one level drops that subject from every comparison of the cell
    data.loc[(data["subject"] == "S03") & (data["source"] == "b"), "value"] = np.nan
    ph = pairwise_bonferroni(data)
    assert (ph["n"] == 7).all()
    keep = np.delete(wide, 3, axis=0)
    d = keep[:, 0] - keep[:, 1]
    row = ph[(ph["level_i"] == "EOS") & (ph["level_j"] == "a")].iloc[0]
    assert row["mean_diff"] == pytest.approx(d.mean())
