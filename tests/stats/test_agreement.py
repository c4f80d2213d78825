"""RMSE, mean difference, Pearson R / R² / adjusted R², descriptives (kneepipe.stats.agreement),
each against an independent numpy computation, and the paper's own tables against each other
(Dzialo et al. 2019, doi:10.1016/j.medengphy.2019.08.001; values in kneepipe/data/paper_values.csv).
"""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from kneepipe.stages.report import paper_values
from kneepipe.stats import agreement as ag

MODELS = ["hinge-hinge", "hinge-ma", "ma-hinge", "ma-ma", "int-hinge", "int-ma"]
POSES = {"EOS_0": 0.0, "EOS_20": 20.0, "EOS_45": 45.0, "EOS_60": 60.0, "EOS_90": 90.0}
EVAL = ["EOS_20", "EOS_45", "EOS_60"]
MEASURES = ["ml", "ap", "si", "flexion", "rotation", "tilt"]


def tidy_cohort(n: int = 10, seed: int = 0) -> tuple[pd.DataFrame, np.ndarray]:
    """Tidy table and the array values[subject, source, pose, measure] (source 0 = EOS)."""
    rng = np.random.default_rng(seed)
    sources = ["EOS", *MODELS]
    vals = rng.normal(size=(n, 7, 5, 6)) * 4 + np.arange(7)[None, :, None, None] * 0.7
    rows = []
    for i in range(n):
        for j, src in enumerate(sources):
            for k, (pose, nom) in enumerate(POSES.items()):
                for m, mea in enumerate(MEASURES):
                    rows.append((f"S{i:02d}", src, pose, nom + 0.1 * i, mea, vals[i, j, k, m]))
    cols = ["subject", "source", "pose", "tf_flexion_deg", "measure", "value"]
    return pd.DataFrame(rows, columns=cols), vals


@pytest.fixture(scope="module")
def cohort():
    return tidy_cohort()


def _cell(frame, **kw):
    sel = np.ones(len(frame), bool)
    for k, v in kw.items():
        sel &= frame[k].to_numpy() == v
    assert sel.sum() == 1, kw
    return frame[sel].iloc[0]


def test_rmse_against_numpy(cohort):
    data, vals = cohort
    out = ag.rmse(data, poses=EVAL)
    eval_idx = [1, 2, 3]
    for j, src in [(1, "hinge-hinge"), (6, "int-ma")]:
        for m, mea in [(0, "ml"), (5, "tilt")]:
            d = vals[:, j, eval_idx, m] - vals[:, 0, eval_idx, m]  # (subjects, poses)
            for p, pose in enumerate(EVAL):
                row = _cell(out, source=src, measure=mea, pose=pose)
                assert row["mean"] == pytest.approx(np.abs(d[:, p]).mean())
                assert row["sd"] == pytest.approx(np.abs(d[:, p]).std(ddof=1))
                assert row["n"] == 10
            avg = _cell(out, source=src, measure=mea, pose="Average")
            assert avg["mean"] == pytest.approx(np.abs(d).mean(axis=0).mean())
            sds = np.abs(d).std(axis=0, ddof=1)
            assert avg["sd"] == pytest.approx(np.sqrt((sds**2).sum()) / 3)
            per_subject = np.sqrt((d**2).mean(axis=1))
            allrow = _cell(out, source=src, measure=mea, pose="All")
            assert allrow["mean"] == pytest.approx(per_subject.mean())
            assert allrow["sd"] == pytest.approx(per_subject.std(ddof=1))
            assert allrow["n_points"] == 30
    assert len(out) == 6 * 6 * 5


def test_mean_difference_against_numpy(cohort):
    data, vals = cohort
    out = ag.mean_difference(data, poses=EVAL)
    d = vals[:, 3, 1:4, 2] - vals[:, 0, 1:4, 2]  # ma-hinge, si
    means = d.mean(axis=0)
    ses = d.std(axis=0, ddof=1) / np.sqrt(10)
    for p, pose in enumerate(EVAL):
        row = _cell(out, source="ma-hinge", measure="si", pose=pose)
        assert row["mean_diff"] == pytest.approx(means[p])
        assert row["se"] == pytest.approx(ses[p])
    avg = _cell(out, source="ma-hinge", measure="si", pose="Average")
    assert avg["mean_diff"] == pytest.approx(means.mean())
    assert avg["se"] == pytest.approx(ses.mean())
    assert (out["sign"] == "model-reference").all()
    flipped = ag.mean_difference(data, poses=EVAL, sign="reference-model")
    np.testing.assert_allclose(flipped["mean_diff"], -out["mean_diff"])
    np.testing.assert_allclose(flipped["se"], out["se"])
    with pytest.raises(ValueError, match="sign"):
        ag.mean_difference(data, poses=EVAL, sign="model-EOS")


def test_predictive_against_numpy(cohort):
    data, vals = cohort
    out = ag.predictive(data, poses=EVAL)
    x = vals[:, 0, 1:4, 1].ravel()
    y = vals[:, 5, 1:4, 1].ravel()  # int-hinge, ap
    r = np.corrcoef(x, y)[0, 1]
    row = _cell(out, source="int-hinge", measure="ap")
    assert row["n"] == 30
    assert row["r"] == pytest.approx(r)
    assert row["r2"] == pytest.approx(r * r)
    assert row["r2_adj"] == pytest.approx(1 - (1 - r * r) * 29 / 28)
    assert row["category"] == ag.r_category(r)


def test_r_category_boundaries():
    assert ag.r_category(0.35) == "weak"
    assert ag.r_category(-0.351) == "moderate"
    assert ag.r_category(0.67) == "moderate"
    assert ag.r_category(0.9) == "strong"
    assert ag.r_category(-0.91) == "excellent"
    assert ag.r_category(np.nan) == ""


def test_descriptives_against_numpy(cohort):
    data, vals = cohort
    out = ag.descriptives(data, EVAL)
    v = vals[:, 0, :, 3]  # EOS flexion, (subjects, 5 poses)
    for k, pose in enumerate(POSES):
        row = _cell(out, source="EOS", measure="flexion", row=pose)
        assert row["mean"] == pytest.approx(v[:, k].mean())
        assert row["sd"] == pytest.approx(v[:, k].std(ddof=1))
        assert row["tf_flexion_deg"] == pytest.approx(POSES[pose] + 0.45)
    avg = _cell(out, source="EOS", measure="flexion", row="Average (eval)")
    assert avg["mean"] == pytest.approx(v[:, 1:4].mean())
    assert avg["sd"] == pytest.approx(v[:, 1:4].std(axis=0, ddof=1).mean())
    avg = _cell(out, source="EOS", measure="flexion", row="Average (all)")
    assert avg["sd"] == pytest.approx(v.std(axis=0, ddof=1).mean())
    for label, per_subject in (("min", v.min(1)), ("max", v.max(1)), ("ROM", np.ptp(v, axis=1))):
        row = _cell(out, source="EOS", measure="flexion", row=label)
        assert row["mean"] == pytest.approx(per_subject.mean())
        assert row["sd"] == pytest.approx(per_subject.std(ddof=1))
    assert set(out["source"]) == {"EOS", *MODELS}


def test_table1_from_table2_constructed():
    """Table 1 and Table 2 describe the same differences d: per pose, mean|d| and sd|d| against
    mean(d) and se(d). When every d has one sign they coincide (mean|d| = |mean d|, sd = se
    sqrt(n)); in general mean|d|^2 + (n-1)/n sd|d|^2 = mean(d^2) = mean(d)^2 + (n-1) se^2."""
    rng = np.random.default_rng(7)
    base, _ = tidy_cohort(n=8, seed=1)
    data = base[base["source"].isin(["EOS", "hinge-hinge", "ma-ma"])].copy()
    eos = data[data["source"] == "EOS"].set_index(["subject", "pose", "measure"])["value"]
    shift = {"hinge-hinge": 5.0 + rng.uniform(0, 2, len(eos)), "ma-ma": rng.normal(0, 2, len(eos))}
    for src, dv in shift.items():
        sel = data["source"] == src
        key = pd.MultiIndex.from_frame(data.loc[sel, ["subject", "pose", "measure"]])
        data.loc[sel, "value"] = eos.reindex(key).to_numpy() + dv
    t1 = ag.rmse(data, poses=EVAL)
    t2 = ag.mean_difference(data, poses=EVAL)
    merged = t1.merge(t2, on=["source", "measure", "pose"], suffixes=("", "_2"))
    merged = merged[merged["pose"].isin(EVAL)]
    n = 8
    one_sign = merged[merged["source"] == "hinge-hinge"]
    np.testing.assert_allclose(one_sign["mean"], one_sign["mean_diff"].abs())
    np.testing.assert_allclose(one_sign["sd"], one_sign["se"] * np.sqrt(n))
    lhs = merged["mean"] ** 2 + (n - 1) / n * merged["sd"] ** 2
    rhs = merged["mean_diff"] ** 2 + (n - 1) * merged["se"] ** 2
    np.testing.assert_allclose(lhs, rhs)
    # Average rows: Table 1 and Table 2 use the paper's (different) constructions
    avg1 = t1[t1["pose"] == "Average"].set_index(["source", "measure"])
    pose1 = t1[t1["pose"].isin(EVAL)].groupby(["source", "measure"])
    np.testing.assert_allclose(avg1["mean"], pose1["mean"].mean().reindex(avg1.index))


def test_missing_values_are_pairwise_per_cell(cohort):
    data, vals = cohort
    gone = (data["subject"] == "S04") & (data["source"] == "ma-ma") & (data["pose"] == "EOS_45")
    gone &= data["measure"] == "ml"
    holes = data.copy()
    holes.loc[gone, "value"] = np.nan
    out = ag.rmse(holes, poses=EVAL)
    assert _cell(out, source="ma-ma", measure="ml", pose="EOS_45")["n"] == 9
    assert _cell(out, source="ma-ma", measure="ml", pose="EOS_20")["n"] == 10
    assert _cell(out, source="ma-ma", measure="ml", pose="All")["n_points"] == 29
    assert _cell(out, source="hinge-ma", measure="ml", pose="EOS_45")["n"] == 10
    d = np.delete(vals[:, 4, 2, 0] - vals[:, 0, 2, 0], 4)
    assert _cell(out, source="ma-ma", measure="ml", pose="EOS_45")["mean"] == pytest.approx(
        np.abs(d).mean()
    )
    # removing the row altogether is the same as a NaN value
    out2 = ag.rmse(data[~gone], poses=EVAL)
    pd.testing.assert_frame_equal(out, out2)


def test_extra_sources_and_tf_measures_ignored(cohort):
    data, _ = cohort
    extra = data[data["source"] == "EOS"].assign(source="truth")
    tf = data[data["measure"] == "ml"].assign(measure="tf_flexion")
    wider = pd.concat([data, extra, tf], ignore_index=True)
    out = ag.rmse(wider, poses=EVAL)
    assert "truth" not in set(out["source"])
    assert set(out["measure"]) == set(MEASURES)
    pd.testing.assert_frame_equal(out, ag.rmse(data, poses=EVAL))
    # ...unless requested
    both = ag.rmse(wider, poses=EVAL, sources=["truth", "ma-ma"], measures=["ml"])
    assert set(both["source"]) == {"truth", "ma-ma"}
    assert (both.loc[both["source"] == "truth", "mean"] == 0).all()
    tf_only = ag.rmse(wider, poses=EVAL, sources=["ma-ma"], measures=["tf_flexion"])
    assert set(tf_only["measure"]) == {"tf_flexion"}


def test_bad_arguments_raise_valueerror(cohort):
    data, _ = cohort
    with pytest.raises(ValueError, match="reference"):
        ag.rmse(data, reference="CT")
    with pytest.raises(ValueError, match="poses"):
        ag.rmse(data, poses=["EOS_30"])
    with pytest.raises(ValueError, match="lacks column"):
        ag.rmse(data.drop(columns="value"))
    with pytest.raises(ValueError, match="duplicated"):
        ag.rmse(pd.concat([data, data[data["pose"] == "EOS_20"].iloc[:1]]), poses=EVAL)


# --------------------------------------------------------------------------------------------
# The paper's printed tables against each other
# --------------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def paper():
    return paper_values()


def _paper(paper, table):
    sub = paper[paper["table"] == table].copy()
    sub["value"] = sub["value"].astype(float)
    return sub


def test_paper_table3_adjusted_r2_from_r2(paper):
    """Table 3: R²adj = 1 - (1 - R²)(n - 1)/(n - 2) with n = 30 (10 subjects x 3 poses), from the
    printed R² (2 decimals): tolerance 0.005 (printed R²adj) + 0.005 * 29/28 (rounded R²)."""
    t3 = _paper(paper, "table3").pivot_table(
        index=["source", "measure"], columns="row", values="value"
    )
    predicted = ag.adjusted_r2(t3["r2"].to_numpy(), 30)
    np.testing.assert_allclose(t3["r2_adj"], predicted, atol=0.005 + 0.005 * 29 / 28 + 1e-9)
    assert len(t3) == 36

    # R^2 = (R)^2 within rounding for every cell once the two INT R rows, printed swapped, are
    # exchanged (data README); as printed, 10 of their 12 cells fail
    def r_ok(r):
        return np.abs(r**2 - t3["r2"]) <= 2 * 0.005 * r.abs() + 0.005 + 1e-9

    assert (~r_ok(t3["r"])).sum() == 10
    assert set(t3.index[~r_ok(t3["r"])].get_level_values(0)) == {"int-hinge", "int-ma"}
    r = t3["r"].copy()
    for mea in set(t3.index.get_level_values(1)):
        r[("int-hinge", mea)], r[("int-ma", mea)] = r[("int-ma", mea)], r[("int-hinge", mea)]
    assert r_ok(r).all()


def test_paper_table1_vs_table2(paper):
    """mean|d|² + 0.9 sd|d|² = mean(d)² + 9 se² (n = 10) on the printed per-pose cells, with the
    rounding of the four printed numbers propagated; 3 cells are Table 2 typos (data README)."""
    t1 = _paper(paper, "table1")
    t2 = _paper(paper, "table2")
    m = t1.merge(t2, on=["source", "row", "measure"], suffixes=("_1", "_2"))
    m = m[m["row"] != "Average"]
    v1, s1 = m["value_1"], m["spread_1"].astype(float)
    v2, s2 = m["value_2"], m["spread_2"].astype(float)
    lhs = v1**2 + 0.9 * s1**2
    rhs = v2**2 + 9 * s2**2
    h = 0.005
    tol = 2 * h * (v1.abs() + 0.9 * s1 + v2.abs() + 9 * s2) + 4 * h**2 * 10
    bad = m.loc[(lhs - rhs).abs() > tol, ["source", "row", "measure"]]
    assert sorted(map(tuple, bad.to_numpy())) == [
        ("ma-hinge", "EOS_60", "si"),
        ("ma-ma", "EOS_20", "flexion"),
        ("ma-ma", "EOS_60", "rotation"),
    ]
    assert len(m) == 108


def test_paper_average_rows(paper):
    """Average rows as the paper built them: Table 1 mean of pose means +/- sqrt(sum sd²)/3;
    Table 2 mean of pose means +/- mean of pose SEs; Supp. Table 2 mean of means +/- mean of SDs.
    Tolerance: the printed rounding (0.005) propagated."""
    h = 0.005
    for table, spread_rule in (("table1", "rss"), ("table2", "mean")):
        t = _paper(paper, table)
        t["spread"] = t["spread"].astype(float)
        noted = t[t["note"] != ""][["source", "measure"]].drop_duplicates()
        for (src, mea), grp in t.groupby(["source", "measure"]):
            if ((noted["source"] == src) & (noted["measure"] == mea)).any():
                continue  # a typo cell (see data README) feeds this average
            poses = grp[grp["row"] != "Average"]
            avg = grp[grp["row"] == "Average"].iloc[0]
            assert avg["value"] == pytest.approx(poses["value"].mean(), abs=2 * h), (
                table,
                src,
                mea,
            )
            if spread_rule == "rss":
                expect = np.sqrt((poses["spread"] ** 2).sum()) / 3
            else:
                expect = poses["spread"].mean()
            assert avg["spread"] == pytest.approx(expect, abs=2 * h), (table, src, mea)
    s2 = _paper(paper, "supp_table2")
    s2["spread"] = s2["spread"].astype(float)
    for _mea, grp in s2.groupby("measure"):
        rows = grp.set_index("row")
        for label, poses in (("Average (20-60)", EVAL), ("Average (0-90)", list(POSES))):
            assert rows.loc[label, "value"] == pytest.approx(
                rows.loc[poses, "value"].mean(), abs=2 * h
            )
            assert rows.loc[label, "spread"] == pytest.approx(
                rows.loc[poses, "spread"].mean(), abs=2 * h
            )
        assert rows.loc["ROM", "value"] == pytest.approx(
            rows.loc["max", "value"] - rows.loc["min", "value"], abs=3 * h + 1e-9
        )
