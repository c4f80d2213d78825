"""evaluate_file + report_from_dir end to end on a synthetic tidy table (10 subjects x 5 poses x
7 sources, plus 'truth' rows and TF measures that must be ignored), the stage interface, and
InputError for bad kinematics files."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from kneepipe.errors import InputError
from kneepipe.stages import evaluate, report

MODELS = ["hinge-hinge", "hinge-ma", "ma-hinge", "ma-ma", "int-hinge", "int-ma"]
POSES = {"EOS_0": 0.0, "EOS_20": 20.0, "EOS_45": 45.0, "EOS_60": 60.0, "EOS_90": 90.0}
MEASURES = ["ml", "ap", "si", "flexion", "rotation", "tilt"]
COLUMNS = ["subject", "source", "pose", "tf_flexion_deg", "measure", "value"]


def synthetic_table(n: int = 10, seed: int = 5) -> pd.DataFrame:
    """EOS values follow a trend in flexion; each model adds its own bias and noise."""
    rng = np.random.default_rng(seed)
    slope = dict(zip(MEASURES, [0.03, -0.35, -0.5, -0.6, 0.02, 0.01], strict=True))
    rows = []
    for i in range(n):
        subj = f"S{i + 1:02d}"
        offset = rng.normal(0, 3, len(MEASURES))
        for pose, nominal in POSES.items():
            flex = nominal + rng.normal(0, 2)
            for m, mea in enumerate(MEASURES):
                eos = offset[m] + slope[mea] * flex + rng.normal(0, 1)
                rows.append((subj, "EOS", pose, flex, mea, eos))
                rows.append((subj, "truth", pose, flex, mea, eos + rng.normal(0, 0.1)))
                for j, model in enumerate(MODELS):
                    bias = (j - 2.5) * (1.5 if pose in ("EOS_45", "EOS_60") else 0.5)
                    rows.append((subj, model, pose, flex, mea, eos + bias + rng.normal(0, 1)))
            rows.append((subj, "EOS", pose, flex, "tf_flexion", flex))
    return pd.DataFrame(rows, columns=COLUMNS)


def synthetic_curves(n: int = 10) -> pd.DataFrame:
    grid = np.arange(-10.0, 121.0, 5.0)
    rows = []
    for i in range(n):
        for model in MODELS:
            for mea in MEASURES:
                for f in grid:
                    rows.append((f"S{i + 1:02d}", model, "", f, mea, 0.01 * f * (i + 1)))
    return pd.DataFrame(rows, columns=COLUMNS)


@pytest.fixture(scope="module")
def evaluated(tmp_path_factory):
    root = tmp_path_factory.mktemp("study")
    kin = root / "kinematics.csv"
    synthetic_table().to_csv(kin, index=False)
    curves = root / "curves.csv"
    synthetic_curves().to_csv(curves, index=False)
    ev_files = evaluate.evaluate_file(kin, root / "evaluate")
    rep_files = report.report_from_dir(
        root / "evaluate",
        root / "report",
        kinematics_csv=kin,
        curves_csv=curves,
        compare_paper=True,
    )
    return root, ev_files, rep_files


def test_evaluate_writes_every_file(evaluated):
    root, files, _ = evaluated
    for name in evaluate.TABLES:
        path = root / "evaluate" / f"{name}.csv"
        assert files[name] == path and path.is_file() and path.stat().st_size > 0
    meta = json.loads((root / "evaluate" / "meta.json").read_text())
    assert meta["reference"] == "EOS"
    assert meta["evaluation_poses"] == ["EOS_20", "EOS_45", "EOS_60"]
    assert meta["all_poses"] == list(POSES)
    assert meta["alpha"] == 0.05 and meta["family"] == 18
    assert meta["models"] == MODELS  # 'truth' ignored
    assert meta["measures"] == MEASURES  # tf_flexion ignored
    assert set(meta["n_per_cell"].values()) == {10} and len(meta["n_per_cell"]) == 18
    assert meta["kneepipe_version"]
    rmse = pd.read_csv(root / "evaluate" / "rmse.csv")
    assert len(rmse) == 6 * 6 * 5
    anova = pd.read_csv(root / "evaluate" / "anova.csv")
    assert len(anova) == 18 and (anova["n_levels"] == 7).all()
    posthoc = pd.read_csv(root / "evaluate" / "posthoc.csv")
    assert len(posthoc) == 18 * 21
    desc = pd.read_csv(root / "evaluate" / "descriptives.csv")
    assert set(desc["source"]) == {"EOS", *MODELS}
    assert len(desc) == 7 * 6 * (5 + 5)


def test_report_writes_every_file(evaluated):
    root, _, files = evaluated
    out = root / "report"
    for name in report.TABLE_NAMES:
        for fmt in report.FORMATS:
            path = out / f"{name}.{fmt}"
            assert path.is_file() and path.stat().st_size > 0, path
            assert files[f"{name}.{fmt}"] == path
    for fmt in ("png", "svg"):
        assert (out / f"figure3.{fmt}").stat().st_size > 1000
    assert (out / "paper_comparison.csv").is_file() and (out / "paper_comparison.md").is_file()
    t1 = pd.read_csv(out / "table1.csv")
    assert list(t1.columns) == [
        "Model",
        "Row",
        "n",
        "ML (mm)",
        "AP (mm)",
        "SI (mm)",
        "Flexion (deg)",
        "Rotation (deg)",
        "Tilt (deg)",
    ]
    assert len(t1) == 6 * 5
    assert t1["ML (mm)"].str.fullmatch(r"-?\d+\.\d\d ± \d+\.\d\d").all()
    t2 = pd.read_csv(out / "table2.csv")
    assert (
        t2.filter(
            ["ML (mm)", "AP (mm)", "SI (mm)", "Flexion (deg)", "Rotation (deg)", "Tilt (deg)"]
        )
        .stack()
        .str.endswith("*")
        .any()
    )
    assert (t2["n"] == 10).all()
    s9 = pd.read_csv(out / "supp_table9.csv")
    assert len(s9) == 6 * 3 * 6
    assert "99.722% CI Lower Bound" in s9.columns
    assert (pd.read_csv(out / "supp_table1.csv")["Model id"] == MODELS).all()
    s2 = pd.read_csv(out / "supp_table2.csv")
    assert list(s2["Condition"]) == [
        *POSES,
        "Average (20-60)",
        "Average (0-90)",
        "min",
        "max",
        "ROM",
    ]
    md = (out / "table2.md").read_text()
    assert "| Model | Row | n | ML (mm) |" in md and "0.05/18" in md
    tex = (out / "table1.tex").read_text()
    assert r"\begin{tabular}" in tex and r"$\pm$" in tex


def test_stars_match_posthoc(evaluated):
    root, _, _ = evaluated
    ph = pd.read_csv(root / "evaluate" / "posthoc.csv")
    t2 = pd.read_csv(root / "report" / "table2.csv")
    sig = ph[(ph["level_i"] == "EOS") & ph["significant"]]
    n_stars = (
        t2.filter(
            ["ML (mm)", "AP (mm)", "SI (mm)", "Flexion (deg)", "Rotation (deg)", "Tilt (deg)"]
        )
        .stack()
        .str.endswith("*")
        .sum()
    )
    assert n_stars == len(sig) > 0
    assert (sig["p_bonf"] < 0.05 / 18).all()


def test_table2_average_and_sign_in_comparison(evaluated):
    root, _, _ = evaluated
    md = pd.read_csv(root / "evaluate" / "mean_diff.csv")
    comp = pd.read_csv(root / "report" / "paper_comparison.csv")
    row = md[(md["source"] == "ma-ma") & (md["measure"] == "si") & (md["pose"] == "EOS_45")].iloc[0]
    c = comp[
        (comp["table"] == "table2") & (comp["source"] == "ma-ma") & (comp["measure"] == "si")
        & (comp["row"] == "EOS_45") & (comp["quantity"] == "value")
    ].iloc[0]  # fmt: skip
    assert c["ours"] == pytest.approx(-row["mean_diff"])  # compared in the paper's sign
    assert c["paper"] == pytest.approx(-0.16)


def test_evaluate_poses_and_models_options(tmp_path):
    data = synthetic_table(n=6)
    kin = tmp_path / "k.csv"
    data.to_csv(kin, index=False)
    files = evaluate.evaluate_file(
        kin, tmp_path / "ev", evaluation_poses=["EOS_45", "EOS_60"], models=["ma-ma", "int-ma"],
        alpha=0.01, family=4, excluded={"S02": "registration failed"},
    )  # fmt: skip
    meta = json.loads(files["meta"].read_text())
    assert meta["excluded"] == {"S02": "registration failed"}
    assert meta["models"] == ["ma-ma", "int-ma"]
    ph = pd.read_csv(files["posthoc"])
    assert (ph["k"] == 3).all() and (ph["n"] == 5).all()
    assert ph["ci_level"].iloc[0] == pytest.approx(1 - 0.01 / 4)
    assert set(pd.read_csv(files["anova"])["pose"]) == {"EOS_45", "EOS_60"}
    # listwise deletion in one cell is recorded
    hole = (data["subject"] == "S03") & (data["source"] == "int-ma") & (data["pose"] == "EOS_60")
    holed = data[~(hole & (data["measure"] == "tilt"))]
    holed.to_csv(kin, index=False)
    files = evaluate.evaluate_file(kin, tmp_path / "ev2")
    meta = json.loads(files["meta"].read_text())
    assert meta["dropped_listwise"] == {"tilt/EOS_60": ["S03"]}
    assert meta["n_per_cell"]["tilt/EOS_60"] == 5 and meta["n_per_cell"]["tilt/EOS_45"] == 6
    rep = report.report_from_dir(tmp_path / "ev2", tmp_path / "rep")  # no curves: markers only
    assert rep["figure3.png"].is_file()
    assert "Listwise deletion in tilt/EOS_60" in (tmp_path / "rep" / "table1.md").read_text()


def test_stage_interface(tmp_path):
    from kneepipe.config import config_from_dict
    from kneepipe.paths import StudyPaths

    cfg = config_from_dict(
        {"study": "t", "subjects": {"root": str(tmp_path / "in")}, "output": str(tmp_path / "out")},
        check_files=False,
    )
    paths = StudyPaths.from_config(cfg)
    paths.kinematics.parent.mkdir(parents=True)
    synthetic_table(n=5).to_csv(paths.kinematics, index=False)
    subjects = ["S01", "S02", "S03", "S04", "S05", "S99"]
    for stage in (evaluate, report):
        assert stage.PER_SUBJECT is False and stage.STAGE in ("evaluate", "report")
        view = stage.settings(cfg)  # the runner hands run only the declared settings
        json.dumps(view.values())
        summary = stage.run(view, paths, subjects)
        assert summary["stage"] == stage.STAGE
        for path in stage.outputs(cfg, paths, subjects):
            assert path.is_file(), path
        assert all(p.is_file() for p in stage.inputs(cfg, paths, subjects))
    meta = json.loads((paths.evaluate_dir / "meta.json").read_text())
    assert meta["excluded"] == {"S99": "no rows in the kinematics table"}
    assert meta["n_subjects"] == 5


# --------------------------------------------------------------------------------------------
# Bad inputs
# --------------------------------------------------------------------------------------------
def _write(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "kin.csv"
    path.write_text(text)
    return path


GOOD_HEADER = "subject,source,pose,tf_flexion_deg,measure,value\n"


@pytest.mark.parametrize(
    ("text", "field", "match"),
    [
        ("", None, "empty"),
        (
            "subject,source,pose,measure,value\nS1,EOS,EOS_20,ml,1\n",
            "tf_flexion_deg",
            "missing column",
        ),
        (GOOD_HEADER + "S1,EOS,EOS_20,20,ml,abc\n", "value", "non-numeric"),
        (GOOD_HEADER + "S1,EOS,EOS_20,twenty,ml,1\n", "tf_flexion_deg", "non-numeric"),
        (GOOD_HEADER + "S1,EOS,EOS_20,20,ml,1\nS1,EOS,EOS_20,20,ml,2\n", "pose", "share"),
        (GOOD_HEADER + "S1,,EOS_20,20,ml,1\n", "source", "empty source"),
        (GOOD_HEADER, None, "no rows"),
    ],
)
def test_bad_kinematics_files(tmp_path, text, field, match):
    path = _write(tmp_path, text)
    with pytest.raises(InputError, match=match) as info:
        evaluate.evaluate_file(path, tmp_path / "out", evaluation_poses=["EOS_20"])
    assert info.value.path == path
    assert info.value.field == field
    assert info.value.fix


def test_bad_study_content(tmp_path):
    missing = tmp_path / "nope.csv"
    with pytest.raises(InputError, match="not found"):
        evaluate.evaluate_file(missing, tmp_path / "out")
    data = synthetic_table(n=4)
    path = tmp_path / "k.csv"
    data.to_csv(path, index=False)
    with pytest.raises(InputError, match="reference source") as info:
        evaluate.evaluate_file(path, tmp_path / "out", reference="CT")
    assert info.value.field == "source"
    with pytest.raises(InputError, match="--poses") as info:
        data[data["pose"] != "EOS_45"].to_csv(path, index=False)
        evaluate.evaluate_file(path, tmp_path / "out")
    assert info.value.field == "pose"
    with pytest.raises(InputError, match="EOS_30"):
        evaluate.evaluate_file(path, tmp_path / "out", evaluation_poses=["EOS_20", "EOS_30"])
    with pytest.raises(InputError, match="model source"):
        evaluate.evaluate_file(
            path, tmp_path / "out", evaluation_poses=["EOS_20"], models=["spline"]
        )
    data[data["measure"] == "tf_flexion"].to_csv(path, index=False)
    with pytest.raises(InputError, match="patellofemoral") as info:
        evaluate.evaluate_file(path, tmp_path / "out", evaluation_poses=["EOS_20"])
    assert info.value.field == "measure"
    with pytest.raises(InputError, match="evaluation table not found"):
        report.report_from_dir(tmp_path / "empty", tmp_path / "rep")


def test_one_subject_gives_notes_instead_of_empty_statistics(tmp_path):
    kin = tmp_path / "kin.csv"
    synthetic_table(n=1).to_csv(kin, index=False)
    evaluate.evaluate_file(kin, tmp_path / "ev")
    report.report_from_dir(tmp_path / "ev", tmp_path / "rep")
    aov = (tmp_path / "rep" / "anova_table.md").read_text()
    assert "not tested (n = 1 < 2)" in aov and "(6, 0)" not in aov and " () " not in aov
    s9 = (tmp_path / "rep" / "supp_table9.md").read_text()
    assert "No comparison was made" in s9 and "0 comparisons" not in s9


def test_p_values_below_a_thousandth_read_as_such(evaluated):
    from kneepipe.stats.tables import fmt_p

    root, _, _ = evaluated
    assert fmt_p(1e-9) == "< 0.001" and fmt_p(0.0123) == "0.012" and fmt_p(float("nan")) == ""
    for name in ("anova_table", "supp_table9"):
        text = (root / "report" / f"{name}.md").read_text()
        assert "| 0.000 |" not in text and "< 0.001" in text, name
