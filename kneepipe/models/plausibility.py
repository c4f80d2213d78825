"""Is a model's predicted patella where a knee's patella can be? (pure, no I/O)

A calibrated model predicts the patella at every pose from its TF flexion alone. Nothing in the
model keeps the patella on the femur: a moving axis interpolated between the EFC and FFC with a
rigid tendon can swing it several centimetres off the trochlea between the calibration poses,
even with the true poses and axes as its inputs (an example is in CHANGELOG.md, "Module
docstrings: measured figures moved here"). Such a prediction is the model's result and stays in
its statistics (removing it would flatter the model), but it is reported, per model and pose, so
that a pooled RMSE dominated by it is read as what it is.

Two tests, per model and pose:

* **Off the femur or through it** (:func:`prediction_checks`), the registration's own test
  (:mod:`kneepipe.registration.plausibility`): the smallest femur-patella distance above
  :data:`PF_GAP_MAX_MM`, or the patella inside the femur by more than
  :data:`PREDICTED_PENETRATION_MAX_MM`.
* **Off the trochlea sideways** (:func:`sideways_checks`): a patella 40-60 mm lateral still
  touches the femur (beside the lateral condyle), so the gap alone misses it. The patella's
  mediolateral translation (the ``ml`` measure) over a 0-90 deg lunge spans a few mm in healthy
  knees (about 2-8 mm; Katchburian et al. 2003, Clin Orthop 412:241, review of in vivo
  studies); a prediction more than :data:`ML_BEYOND_MEASURED_MM` (15 mm) outside the span of the
  subject's own measured ``ml`` at the two calibration poses is off the trochlea.

The measured poses interpenetrate by at most the registration's 1 mm limit; a model is allowed
more (5 mm), since the paper's models are kinematic, not contact, models: a few mm of overlap is
their known approximation, a patella through the trochlea is not.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
import pandas as pd
from numpy.typing import NDArray

from ..geometry.mesh import Surface
from ..registration.plausibility import PF_GAP_MAX_MM, contact

FloatArray = NDArray[np.float64]

#: Deepest patella vertex inside the femur accepted for a model's prediction (mm).
PREDICTED_PENETRATION_MAX_MM = 5.0
#: Largest predicted ``ml`` outside the span of the measured calibration poses' ``ml`` (mm).
ML_BEYOND_MEASURED_MM = 15.0

__all__ = [
    "ML_BEYOND_MEASURED_MM",
    "PF_GAP_MAX_MM",
    "PREDICTED_PENETRATION_MAX_MM",
    "prediction_checks",
    "sideways_checks",
]


def sideways_checks(
    kinematics: pd.DataFrame, calibration_poses: Sequence[str], reference: str = "EOS"
) -> list[dict[str, str]]:
    """Model predictions whose patella lies sideways off the trochlea (module docstring).

    Parameters
    ----------
    kinematics : DataFrame
        One subject's tidy kinematics (``source``, ``pose``, ``measure``, ``value``; mm for
        ``ml``): the measured ``reference`` rows and every model's.
    calibration_poses : sequence of str
        The poses whose measured ``ml`` spans what the patella does (extension and flexion).
    reference : str
        Source of the measured rows.

    Returns
    -------
    list of dict
        ``{"model", "pose", "reason"}`` per implausible prediction.
    """
    ml = kinematics[kinematics["measure"] == "ml"]
    measured = ml[(ml["source"] == reference) & ml["pose"].isin(list(calibration_poses))]
    if measured["value"].notna().sum() < 2:
        return []
    lo, hi = float(measured["value"].min()), float(measured["value"].max())
    out = []
    for r in ml[ml["source"] != reference].itertuples(index=False):
        beyond = max(lo - r.value, r.value - hi, 0.0)
        if beyond > ML_BEYOND_MEASURED_MM:
            out.append({
                "model": str(r.source),
                "pose": str(r.pose),
                "reason": (
                    f"model {r.source} puts the patella {r.value:.1f} mm ML at {r.pose}, "
                    f"{beyond:.1f} mm outside the {lo:.1f} to {hi:.1f} mm measured at "
                    f"{' and '.join(calibration_poses)}: sideways off the trochlea"
                ),
            })  # fmt: skip
    return out


def prediction_checks(
    femur: Surface,
    patella: Surface,
    T_femur_patella: Mapping[str, FloatArray],
    pose_names: Sequence[str],
) -> dict[str, Any]:
    """Femur-patella gap and penetration of every model's predicted patella at every pose.

    Parameters
    ----------
    femur, patella : Surface
        Canonical meshes, each in its own mesh frame (mm).
    T_femur_patella : mapping model id -> (k, 4, 4) float
        Predicted patella poses in the femur mesh frame (mm); NaN where the model has none.
    pose_names : sequence of str (k)

    Returns
    -------
    dict
        ``{"limits": {...}, "models": {model: {pose: {"gap_mm", "penetration_mm"}}},
        "implausible": [{"model", "pose", "reason"}]}`` (mm), JSON-able.
    """
    models: dict[str, dict[str, dict[str, float]]] = {}
    implausible = []
    for model, poses in T_femur_patella.items():
        models[model] = {}
        for pose, T in zip(pose_names, np.asarray(poses, dtype=float), strict=True):
            if not np.all(np.isfinite(T)):
                continue
            c = contact(femur, patella, np.eye(4), T)
            models[model][pose] = {
                "gap_mm": round(c.gap_mm, 3),
                "penetration_mm": round(c.penetration_mm, 3),
            }
            reason = _reason(model, pose, c.gap_mm, c.penetration_mm)
            if reason:
                implausible.append({"model": model, "pose": pose, "reason": reason})
    return {
        "units": "mm",
        "limits": {
            "pf_gap_max_mm": PF_GAP_MAX_MM,
            "penetration_max_mm": PREDICTED_PENETRATION_MAX_MM,
        },
        "models": models,
        "implausible": implausible,
    }


def _reason(model: str, pose: str, gap: float, depth: float) -> str | None:
    if gap > PF_GAP_MAX_MM:
        return (
            f"model {model} puts the patella {gap:.1f} mm from the femur at {pose} (a knee's "
            f"PF gap is under {PF_GAP_MAX_MM:g} mm): the prediction is off the trochlea"
        )
    if depth > PREDICTED_PENETRATION_MAX_MM:
        return (
            f"model {model} puts the patella {depth:.1f} mm into the femur at {pose} (more than "
            f"{PREDICTED_PENETRATION_MAX_MM:g} mm): the prediction goes through the trochlea"
        )
    return None
