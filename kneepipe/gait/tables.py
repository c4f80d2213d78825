"""The study's tables on one trial (pure pandas; Pietersma 2014, Tables 2, 3, 5, 6, 7).

Definitions (section 2.5 of the study):
- joint-centre difference: the distance between the FC and the MB centre (mm), the hip in the
  pelvis frame, the knee in the femur frame; the axis difference: the angle between the FC and
  MB knee axes (deg);
- peak MT length difference: |peak(model) - peak(reference)| as % of the reference's peak MT
  length (FC models against MB, sliding-knee models against KF);
- peak MT velocity difference: |peak(model) - peak(reference)| as % of the reference's range of
  MT velocity (max - min);
- clinical decision: a muscle is "too short" ("too slow") when its peak normalised MT length
  (lengthening velocity) is below the unimpaired mean - 2 SD (the study's criterion, after
  Arnold et al. 2006 and Delp et al. 1996). A model's decision is "altered" when it differs from
  the reference model's (MB for every model here, as in the study's Table 7).
"""

from __future__ import annotations

import numpy as np
import pandas as pd

#: The study's values (Pietersma 2014, abstract and Tables 2-3; 3 subjects, both legs)
PAPER_JOINT_DIFFERENCES = {
    "hip_centre_mm": (51.0, 19.5),
    "knee_centre_mm": (38.7, 21.7),
    "knee_axis_deg": (14.3, 8.2),
}

#: Mean peak MT length difference, UI gait, % of the reference peak (Table 5): model -> muscle
PAPER_LENGTH_DIFF_PCT = {
    "HF": {"psoas": 2.37, "semimem": 12.48, "rect_fem": 10.73, "med_gas": 0.17},
    "KF": {"psoas": 1.09, "semimem": 2.19, "rect_fem": 2.50, "med_gas": 3.61},
    "HKF": {"psoas": 15.33, "semimem": 8.62, "rect_fem": 4.39, "med_gas": 6.44},
    "KF-D": {"psoas": 0.02, "semimem": 0.05, "rect_fem": 0.28, "med_gas": 0.02},
    "KF-S": {"psoas": 0.06, "semimem": 0.03, "rect_fem": 0.25, "med_gas": 0.05},
}
#: Mean peak MT velocity difference, UI gait, % of the reference velocity range (Table 6)
PAPER_VELOCITY_DIFF_PCT = {
    "HF": {"psoas": 6.57, "semimem": 2.39, "rect_fem": 0.87, "med_gas": 2.34},
    "KF": {"psoas": 2.13, "semimem": 2.79, "rect_fem": 1.04, "med_gas": 6.37},
    "HKF": {"psoas": 9.85, "semimem": 1.77, "rect_fem": 2.50, "med_gas": 3.65},
    "KF-D": {"psoas": 0.65, "semimem": 16.85, "rect_fem": 10.89, "med_gas": 7.11},
    "KF-S": {"psoas": 0.90, "semimem": 6.84, "rect_fem": 12.97, "med_gas": 9.32},
}


def mean_sd(values: pd.Series) -> str:
    """'mean +/- SD' (sample SD; n = number of values) or the single value.

    Parameters
    ----------
    values : pandas.Series
        Numbers; NaN are dropped.

    Returns
    -------
    str
        ``"m ± s"`` with one decimal, the single value, or ``"-"`` when there is none.
    """
    v = values.dropna().to_numpy(dtype=float)
    if len(v) == 0:
        return "-"
    if len(v) == 1:
        return f"{v[0]:.1f}"
    return f"{v.mean():.1f} ± {v.std(ddof=1):.1f}"


def peak_table(mt: pd.DataFrame) -> pd.DataFrame:
    """Per model, side and muscle: peak MT length (mm), peak, min and range of MT velocity
    (mm/s), and the normalised peaks (rest lengths, rest lengths/s).

    ``mt`` is the tidy MT table: model, side, muscle, time_s, length_mm, velocity_mm_s,
    length_norm, velocity_norm_per_s.

    Parameters
    ----------
    mt : pandas.DataFrame
        The tidy MT table (also ``rest_length_mm``).

    Returns
    -------
    pandas.DataFrame
        ``model, side, muscle, peak_length_mm, peak_velocity_mm_s, min_velocity_mm_s,
        peak_length_norm, peak_velocity_norm_per_s, rest_length_mm, velocity_range_mm_s``.
    """
    g = mt.groupby(["model", "side", "muscle"], sort=False)
    out = g.agg(
        peak_length_mm=("length_mm", "max"),
        peak_velocity_mm_s=("velocity_mm_s", "max"),
        min_velocity_mm_s=("velocity_mm_s", "min"),
        peak_length_norm=("length_norm", "max"),
        peak_velocity_norm_per_s=("velocity_norm_per_s", "max"),
        rest_length_mm=("rest_length_mm", "first"),
    ).reset_index()
    out["velocity_range_mm_s"] = out["peak_velocity_mm_s"] - out["min_velocity_mm_s"]
    return out


def peak_differences(peaks: pd.DataFrame, references: dict[str, str]) -> pd.DataFrame:
    """Peak MT length and velocity differences of every model against its reference.

    Parameters
    ----------
    peaks : DataFrame
        :func:`peak_table`.
    references : dict
        model -> reference model (HF, KF, HKF -> MB; KF-D, KF-S -> KF).

    Returns
    -------
    DataFrame
        model, reference, side, muscle, length_diff_mm, length_diff_pct (of the reference's
        peak length), velocity_diff_mm_s, velocity_diff_pct (of the reference's velocity
        range); differences are absolute values, as in the study.
    """
    key = ["side", "muscle"]
    rows = []
    for model, ref in references.items():
        a = peaks[peaks.model == model].set_index(key)
        b = peaks[peaks.model == ref].set_index(key)
        d = pd.DataFrame(index=a.index)
        d["length_diff_mm"] = (a.peak_length_mm - b.peak_length_mm).abs()
        d["length_diff_pct"] = 100 * d.length_diff_mm / b.peak_length_mm
        d["velocity_diff_mm_s"] = (a.peak_velocity_mm_s - b.peak_velocity_mm_s).abs()
        d["velocity_diff_pct"] = 100 * d.velocity_diff_mm_s / b.velocity_range_mm_s
        d = d.reset_index()
        d.insert(0, "reference", ref)
        d.insert(0, "model", model)
        rows.append(d)
    return pd.concat(rows, ignore_index=True)


def differences_beside_paper(diffs: pd.DataFrame, quantity: str) -> pd.DataFrame:
    """Mean +/- SD over sides of ``length_diff_pct`` or ``velocity_diff_pct`` per model and
    muscle, beside the study's mean (UI gait, Tables 5 and 6).

    Parameters
    ----------
    diffs : pandas.DataFrame
        Per model, reference, side and muscle the differences in percent.
    quantity : str
        ``"length_diff_pct"`` or ``"velocity_diff_pct"``.

    Returns
    -------
    pandas.DataFrame
        ``model, reference, muscle, this_trial_pct`` (text ``mean ± SD``), ``right_pct``,
        ``left_pct`` and ``paper_mean_pct`` (NaN when the study has no value).
    """
    paper = PAPER_LENGTH_DIFF_PCT if quantity == "length_diff_pct" else PAPER_VELOCITY_DIFF_PCT
    rows = []
    for (model, muscle), g in diffs.groupby(["model", "muscle"], sort=False):
        rows.append(
            {
                "model": model,
                "reference": g.reference.iloc[0],
                "muscle": muscle,
                "this_trial_pct": mean_sd(g[quantity]),
                "right_pct": _side_value(g, "r", quantity),
                "left_pct": _side_value(g, "l", quantity),
                "paper_mean_pct": paper.get(model, {}).get(muscle, np.nan),
            }
        )
    return pd.DataFrame(rows)


def _side_value(g: pd.DataFrame, side: str, col: str) -> float:
    v = g.loc[g.side == side, col]
    return float(v.iloc[0]) if len(v) else float("nan")


def clinical_decisions(
    peaks: pd.DataFrame,
    reference: pd.DataFrame,
    baseline_model: str = "MB",
) -> pd.DataFrame:
    """Too short / too slow decisions of every model, and whether they differ from MB's.

    Parameters
    ----------
    peaks : DataFrame
        :func:`peak_table`.
    reference : DataFrame
        One row per muscle and quantity (``length`` or ``velocity``): ``muscle``,
        ``quantity``, ``mean`` (normalised: rest lengths, or rest lengths per second), ``sd``
        (same unit, NaN when unknown) and ``source`` (where the values come from).
    baseline_model : str
        The model whose decisions the others are compared with.

    Returns
    -------
    DataFrame
        model, side, muscle, quantity, peak (normalised), threshold = mean - 2 SD, decision
        (``too short``/``too slow``/``normal``, or ``no SD given``), altered (vs the
        baseline), critical_sd: the SD at which this model's decision and the baseline's would
        differ (the threshold falls between the two peaks when 2 SD lies between
        ``mean - peak_model`` and ``mean - peak_baseline``), and the reference's source.
    """
    col = {"length": "peak_length_norm", "velocity": "peak_velocity_norm_per_s"}
    word = {"length": "too short", "velocity": "too slow"}
    base = peaks[peaks.model == baseline_model].set_index(["side", "muscle"])
    rows = []
    for _, p in peaks.iterrows():
        for q in ("length", "velocity"):
            ref = reference[(reference.muscle == p.muscle) & (reference.quantity == q)]
            if ref.empty:
                continue
            mean, sd, source = float(ref["mean"].iloc[0]), float(ref.sd.iloc[0]), ref.source.iloc[0]
            value = float(p[col[q]])
            b = float(base.loc[(p.side, p.muscle), col[q]])
            lo, hi = sorted(((mean - value) / 2, (mean - b) / 2))
            critical = f"{max(lo, 0):.4f}-{max(hi, 0):.4f}" if hi > 0 and hi != lo else "-"
            if np.isfinite(sd):
                thr = mean - 2 * sd
                decision = word[q] if value < thr else "normal"
                altered = (value < thr) != (b < thr)
            else:
                thr, decision, altered = float("nan"), "no SD given", False
            rows.append(
                {
                    "model": p.model,
                    "side": p.side,
                    "muscle": p.muscle,
                    "quantity": q,
                    "peak_norm": value,
                    "reference_mean": mean,
                    "reference_sd": sd,
                    "threshold": thr,
                    "decision": decision,
                    "altered_vs_" + baseline_model: bool(altered),
                    "decision_differs_if_sd_in": critical,
                    "reference_source": source,
                }
            )
    return pd.DataFrame(rows)


def to_markdown(frame: pd.DataFrame, floatfmt: str = ".2f") -> str:
    """A GitHub-flavoured Markdown table (no tabulate dependency).

    Parameters
    ----------
    frame : pandas.DataFrame
        The table.
    floatfmt : str
        Format of float cells (non-finite floats print as ``-``).

    Returns
    -------
    str
        Header, separator and one line per row, ending in a newline.
    """

    def fmt(v: object) -> str:
        if isinstance(v, float | np.floating):
            return "-" if not np.isfinite(v) else format(float(v), floatfmt)
        return str(v)

    head = "| " + " | ".join(map(str, frame.columns)) + " |"
    sep = "|" + "|".join("---" for _ in frame.columns) + "|"
    body = ["| " + " | ".join(fmt(v) for v in row) + " |" for row in frame.itertuples(False)]
    return "\n".join([head, sep, *body]) + "\n"
