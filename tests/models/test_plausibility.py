"""Implausible model predictions are reported: off the femur, through it, sideways off the
trochlea (kneepipe.models.plausibility); the QC lists them as warnings, never exclusions."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest
from testkit import sphere_surface, translation_x

from kneepipe import qc
from kneepipe.models.plausibility import (
    ML_BEYOND_MEASURED_MM,
    PF_GAP_MAX_MM,
    PREDICTED_PENETRATION_MAX_MM,
    prediction_checks,
    sideways_checks,
)


def test_prediction_checks_report_a_patella_off_or_through_the_femur() -> None:
    femur, patella = sphere_surface(20.0), sphere_surface(10.0)
    # gaps 5 mm (a knee's), 25 mm (off); centres 22 mm apart: 8 mm deep (through); NaN: skipped
    poses = np.stack([translation_x(x) for x in (35.0, 55.0, 22.0)] + [np.full((4, 4), np.nan)])
    doc = prediction_checks(femur, patella, {"ma-ma": poses}, ["A", "B", "C", "D"])
    got = doc["models"]["ma-ma"]
    assert set(got) == {"A", "B", "C"}
    assert got["A"]["gap_mm"] == pytest.approx(5.0, abs=0.1)
    assert got["B"]["gap_mm"] == pytest.approx(25.0, abs=0.1)
    assert got["C"]["penetration_mm"] == pytest.approx(8.0, abs=0.2)
    reasons = {f["pose"]: f["reason"] for f in doc["implausible"]}
    assert set(reasons) == {"B", "C"}
    assert "25.0 mm from the femur at B" in reasons["B"]
    assert "mm into the femur at C" in reasons["C"]
    assert doc["limits"] == {
        "pf_gap_max_mm": PF_GAP_MAX_MM,
        "penetration_max_mm": PREDICTED_PENETRATION_MAX_MM,
    }


def _kin(rows: list[tuple[str, str, float]]) -> pd.DataFrame:
    return pd.DataFrame(
        [{"subject": "S1", "source": s, "pose": p, "measure": "ml", "value": v}
         for s, p, v in rows]
    )  # fmt: skip


def test_sideways_checks_against_the_measured_calibration_span() -> None:
    eos = [("EOS", "EOS_0", 5.0), ("EOS", "EOS_90", 10.0), ("EOS", "EOS_45", 40.0)]
    lim = ML_BEYOND_MEASURED_MM
    kin = _kin([*eos, ("ma-ma", "EOS_45", 10.0 + lim + 2.0), ("ma-ma", "EOS_20", 5.0 - lim + 1.0),
                ("hinge-hinge", "EOS_45", 7.0)])  # fmt: skip
    found = sideways_checks(kin, ["EOS_0", "EOS_90"])
    assert [(f["model"], f["pose"]) for f in found] == [("ma-ma", "EOS_45")]
    assert "17.0 mm outside the 5.0 to 10.0 mm measured at EOS_0 and EOS_90" in found[0]["reason"]
    # the measured rows themselves are never judged (EOS_45 measured at 40 mm)
    assert sideways_checks(_kin(eos), ["EOS_0", "EOS_90"]) == []
    # without two measured calibration values there is no span to judge against
    assert sideways_checks(_kin([eos[0], ("ma-ma", "EOS_45", 90.0)]), ["EOS_0", "EOS_90"]) == []


def test_implausible_predictions_are_warnings_in_the_qc_table() -> None:
    doc = {"implausible": [{"model": "ma-ma", "pose": "EOS_45", "reason": "off the trochlea"}]}
    findings = qc.predict_findings("S1", doc)
    assert findings == [
        qc.Finding("S1", "EOS_45", "ma-ma", "predict", "warning", "off the trochlea")
    ]
    decided = qc.decide(findings, {"EOS_45": "evaluation"})
    assert decided.subjects == {} and decided.poses == {}
    assert decided.table["action"].tolist() == ["listed (warnings are never excluded)"]
