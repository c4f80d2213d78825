"""Formatting of the paper-layout tables (kneepipe.stats.tables): the only place that rounds."""

from __future__ import annotations

import doctest

import numpy as np
import pandas as pd

import kneepipe.stats.posthoc
from kneepipe.stats import tables as tb


def test_number_formats():
    assert tb.fmt_number(1.005, 2) in ("1.00", "1.01")  # binary float; no custom rounding
    assert tb.fmt_number(-0.001, 2) == "0.00"  # no "-0.00"
    assert tb.fmt_number(np.nan) == ""
    assert tb.fmt_mean_spread(4.5361, 2.764) == "4.54 ± 2.76"
    assert tb.fmt_mean_spread(9.297, 1.078, 3, star=True) == "9.297 ± 1.078*"
    assert tb.fmt_mean_spread(np.nan, 1.0) == ""
    assert tb.pose_label_range(["EOS_20", "EOS_45", "EOS_60"]) == "20-60"
    assert tb.pose_label_range(["flexed", "deep"]) == "flexed, deep"


def test_markdown_and_latex():
    table = pd.DataFrame({"Model": ["Hinge: TF & PF"], "Row": ["EOS_20"], "ML": ["1.00 ± 0.50*"]})
    md = tb.to_markdown(table, "Table 1", ["n = 10"])
    assert md.splitlines()[0] == "**Table 1**"
    assert "| Hinge: TF & PF | EOS_20 | 1.00 ± 0.50* |" in md and md.endswith("n = 10\n")
    tex = tb.to_latex(table, "R² of 20° & more", ["50% of_x"])
    assert r"Hinge: TF \& PF" in tex
    assert r"1.00 $\pm$ 0.50$^{*}$" in tex
    assert r"R$^2$ of 20$^\circ$ \& more" in tex and r"50\% of\_x" in tex


def test_table2_stars_and_table3_letters():
    md = pd.DataFrame(
        {
            "source": ["ma-ma", "ma-ma"],
            "measure": ["si", "si"],
            "pose": ["EOS_60", "Average"],
            "n": [10, 10],
            "mean_diff": [-0.283, 1.0],
            "se": [0.497, 0.5],
            "sd": [1.0, 1.0],
            "sign": ["model-reference"] * 2,
        }
    )
    ph = pd.DataFrame(
        {"measure": ["si"], "pose": ["EOS_60"], "level_i": ["EOS"], "level_j": ["ma-ma"],
         "significant": [True]}
    )  # fmt: skip
    t2 = tb.table2(md, ph)
    assert list(t2["SI (mm)"]) == ["-0.28 ± 0.50*", "1.00 ± 0.50"]
    assert list(t2["Model"]) == ["MA: TF & PF"] * 2
    pred = pd.DataFrame(
        {"source": ["ma-ma"], "measure": ["ap"], "n": [30], "r": [0.99], "p": [0.0],
         "r2": [0.98], "r2_adj": [0.979], "category": ["excellent"]}
    )  # fmt: skip
    t3 = tb.table3(pred)
    assert list(t3["AP (mm)"]) == ["0.99 (E)", "0.98", "0.98"]
    assert list(t3["Statistic"]) == ["R", "R²", "R²adj"]


def test_supp_table1():
    t = tb.supp_table1(["int-ma", "hinge-hinge"])
    assert list(t["Tibiofemoral joint"]) == ["EOS Interpolation", "Hinge"]
    assert list(t["Patellofemoral joint"]) == ["Moving-Axis", "Hinge"]


def test_posthoc_docstring_example():
    result = doctest.testmod(kneepipe.stats.posthoc, verbose=False)
    assert result.attempted >= 2 and result.failed == 0


def test_latex_captions_carry_one_table_prefix() -> None:
    from kneepipe.stats.tables import to_latex

    tex = to_latex(pd.DataFrame({"ML (mm)": ["1.00"]}), "Table 1: RMSE between EOS and models.")
    assert r"\caption{RMSE between EOS and models.}" in tex  # LaTeX adds "Table 1:" itself
    assert r"\toprule" in tex and r"\bottomrule" in tex
