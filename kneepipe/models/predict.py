"""Model predictions as tidy kinematics tables (pure: arrays in, DataFrames out).

Table layout (docs/formats.md, DESIGN.md "Files"): one row per value, columns
``subject, source, pose, tf_flexion_deg, measure, value``.

- ``source = 'EOS'``: the measured poses (registered femur, tibia and patella), one block per pose,
  ``tf_flexion_deg`` = that pose's measured TF JCS flexion.
- ``source = <model id>``: every model at every pose's MEASURED TF flexion (all active poses,
  calibration ones included, so evaluation can check the calibration reproduction and choose its
  own scope), same ``pose`` label as the EOS row it is compared with.
- ``measure``: the PF measures :data:`~kneepipe.kinematics.jcs.PF_MEASURES` (ml, ap, si in mm;
  flexion, rotation, tilt in deg) then the TF measures
  :data:`~kneepipe.kinematics.jcs.TF_MEASURES` (tf_flexion ... in deg and mm), all from the
  femur, tibia and patella ACS (Grood & Suntay JCS, DESIGN.md Conventions). ``pf_translations``
  chooses the reading of the PF ml/ap/si: ``"jcs"`` (default, along the JCS axes) or ``"femur"``
  (patella origin in femur ACS axes; :mod:`kneepipe.kinematics.jcs`); the PF angles and every TF
  measure are the same in both. For the INT TF model
  ``tf_flexion`` can differ slightly from ``tf_flexion_deg`` between knots and is clamped outside
  the measured range; for the hinge and moving axis it equals it.
- leave-one-pose-out models (a TF or PF part calibrated on evaluation poses too,
  :mod:`kneepipe.models.loo`): the row of each held-out (evaluation) pose comes from the model
  calibrated without that pose; calibration-pose rows and the curves from the all-poses model.
- curves: the same per model on a TF flexion grid; ``pose`` is empty. Grid angles where a PF model
  cannot close its tendon are left out of the curves (and reported), never faked.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
import pandas as pd
from numpy.typing import ArrayLike

from ..kinematics.jcs import (
    PF_MEASURES,
    PF_TRANSLATIONS,
    TF_MEASURES,
    measures_from_relative_poses,
)
from .base import FloatArray, KneeModel, TFFlexionUnreachable

MEASURES: tuple[str, ...] = (*PF_MEASURES, *TF_MEASURES)
COLUMNS: tuple[str, ...] = ("subject", "source", "pose", "tf_flexion_deg", "measure", "value")


def tidy_from_measures(
    subject: str,
    source: str,
    pose_names: Sequence[str] | None,
    tf_flexion_deg: ArrayLike,
    measures: ArrayLike,
) -> pd.DataFrame:
    """Long-format rows of a (n, 12) measure block.

    Parameters
    ----------
    subject, source : str
    pose_names : sequence of str (n) or None
        Pose label of each row block; None (curves) writes an empty pose.
    tf_flexion_deg : (n,) float
        Driving (model) or measured (EOS) TF flexion, deg.
    measures : (n, 12) float
        Columns :data:`MEASURES`.

    Returns
    -------
    DataFrame
        Columns :data:`COLUMNS`; rows ordered by pose/angle, then measure.
    """
    m = np.asarray(measures, dtype=float)
    th = np.asarray(tf_flexion_deg, dtype=float)
    n, k = m.shape[0], len(MEASURES)
    poses = [""] * n if pose_names is None else list(pose_names)
    return pd.DataFrame(
        {
            "subject": subject,
            "source": source,
            "pose": np.repeat(np.asarray(poses, dtype=object), k),
            "tf_flexion_deg": np.repeat(th, k),
            "measure": np.tile(np.asarray(MEASURES, dtype=object), n),
            "value": m.reshape(-1),
        },
        columns=list(COLUMNS),
    )


def flexion_grid_deg(range_deg: tuple[float, float], step_deg: float) -> FloatArray:
    """Inclusive TF flexion grid, e.g. (-10, 120) step 1 -> 131 angles.

    Parameters
    ----------
    range_deg : (float, float)
        First and last angle (deg); the last is included when the step reaches it (1e-9 slack).
    step_deg : float
        Spacing (deg), positive.

    Returns
    -------
    (n,) float
        ``lo + step_deg * arange(n)`` (deg).

    Raises
    ------
    ValueError
        A step <= 0 or an empty range.
    """
    lo, hi = float(range_deg[0]), float(range_deg[1])
    if step_deg <= 0 or hi < lo:
        raise ValueError(f"bad curve grid: range {range_deg}, step {step_deg}")
    n = int(np.floor((hi - lo) / step_deg + 1e-9)) + 1
    return lo + step_deg * np.arange(n)


def _tf_poses(models: Mapping[str, KneeModel], th: FloatArray) -> dict[int, FloatArray]:
    """Each distinct TF model evaluated once (models share TF parts).

    Flexions a TF model cannot produce (its axis is too far from the femoral ML axis to reach
    that JCS flexion) give NaN poses: that model then has no prediction there, and the other
    models and angles are unaffected.
    """
    out: dict[int, FloatArray] = {}
    for km in models.values():
        if id(km.tf) not in out:
            try:
                out[id(km.tf)] = km.tf.pose(th)
            except TFFlexionUnreachable:
                out[id(km.tf)] = _pose_each_or_nan(km.tf, th)
    return out


def predicted_patella_poses(
    models: Mapping[str, KneeModel],
    tf_flexion_deg: ArrayLike,
    pose_names: Sequence[str] | None = None,
) -> dict[str, FloatArray]:
    """Each model's patella pose in the femur mesh frame at the given TF flexions.

    Parameters
    ----------
    models : mapping model id -> KneeModel
    tf_flexion_deg : (k,) float
        TF flexion (deg) driving every model.
    pose_names : sequence of str (k), optional
        The measured pose of each flexion: then a leave-one-pose-out model's row at a held-out
        pose comes from the model calibrated without it, as in :func:`predict_subject`.

    Returns
    -------
    dict model id -> (k, 4, 4) float
        ``T_femur_patella`` (mm); NaN where the model has no prediction (TF flexion
        unreachable, or no tendon root).
    """
    th = np.asarray(tf_flexion_deg, dtype=float)
    tf_poses = _tf_poses(models, th)
    out = {}
    for model_id, km in models.items():
        T_femur_tibia = tf_poses[id(km.tf)]
        T_femur_patella = np.full_like(T_femur_tibia, np.nan)
        ok = np.all(np.isfinite(T_femur_tibia), axis=(1, 2))
        T_femur_patella[ok] = km.pf.pose(th[ok], T_femur_tibia[ok], on_no_root="nan")
        if pose_names is not None and km.held_out_poses():
            names = np.asarray(pose_names, dtype=object)
            _, T_femur_patella = _leave_one_pose_out(km, names, th, T_femur_tibia, T_femur_patella)
        out[model_id] = T_femur_patella
    return out


def _pose_each_or_nan(tf: object, th: FloatArray) -> FloatArray:
    # Only on the rare failure path: one angle at a time, NaN where unreachable.
    poses = np.full((len(th), 4, 4), np.nan)
    for i, t in enumerate(th):
        try:
            poses[i] = tf.pose(np.array([t]))[0]
        except TFFlexionUnreachable:
            continue
    return poses


def _leave_one_pose_out(
    km: KneeModel,
    pose_names: np.ndarray,
    th: FloatArray,
    T_femur_tibia: FloatArray,
    T_femur_patella: FloatArray,
) -> tuple[FloatArray, FloatArray]:
    """Replace the rows of the held-out poses by the model calibrated without each of them.

    ``T_femur_tibia``, ``T_femur_patella`` (k, 4, 4) are the all-poses model at the measured
    flexions ``th`` (k,); returns copies in which the row of every pose in
    ``km.held_out_poses()`` is predicted by ``km.without_pose(pose)`` (NaN where it cannot reach
    that flexion or close its tendon).
    """
    T_femur_tibia, T_femur_patella = T_femur_tibia.copy(), T_femur_patella.copy()
    held = set(km.held_out_poses())
    for i, pose in enumerate(pose_names):
        if pose not in held:
            continue
        sub = km.without_pose(str(pose))
        t = th[i : i + 1]
        T_femur_tibia[i] = _pose_each_or_nan(sub.tf, t)[0]
        T_femur_patella[i] = np.nan
        if np.all(np.isfinite(T_femur_tibia[i])):
            T_femur_patella[i] = sub.pf.pose(t, T_femur_tibia[i : i + 1], on_no_root="nan")[0]
    return T_femur_tibia, T_femur_patella


def predict_subject(
    subject: str,
    models: Mapping[str, KneeModel],
    pose_names: Sequence[str],
    tf_flexion_deg: ArrayLike,
    T_femur_tibia: ArrayLike,
    T_femur_patella: ArrayLike,
    T_femur_acs: ArrayLike,
    T_tibia_acs: ArrayLike,
    T_patella_acs: ArrayLike,
    grid_deg: ArrayLike,
    *,
    pf_translations: str = "jcs",
) -> tuple[pd.DataFrame, pd.DataFrame, dict[str, Any]]:
    """Measured and predicted kinematics of one subject.

    Parameters
    ----------
    subject : str
    models : mapping model id -> KneeModel
    pose_names : sequence of str (k)
    tf_flexion_deg : (k,) float
        Measured TF flexion of each pose (deg); drives every model.
    T_femur_tibia, T_femur_patella : (k, 4, 4) float
        Measured relative poses (femur mesh frame, mm).
    T_femur_acs, T_tibia_acs, T_patella_acs : (4, 4) float
        ACS in each bone's mesh frame.
    grid_deg : (g,) float
        TF flexion grid of the curves (deg).
    pf_translations : {"jcs", "femur"}, keyword-only
        Reading of the PF ml/ap/si of every row (EOS, models, curves); see
        :func:`measures_from_relative_poses`.

    Returns
    -------
    kinematics : DataFrame
        EOS rows then each model's rows (columns :data:`COLUMNS`).
    curves : DataFrame
        Each model on the grid (empty pose).
    curve_gaps : dict model id -> list of float
        Grid angles (deg) left out because the tendon could not be closed there or the TF
        model cannot reach that flexion; under ``"unreachable_poses"``, model id -> poses
        where the model has no prediction for either reason (those rows are absent, so the
        evaluation drops that subject from those cells and says so).

    Raises
    ------
    ValueError
        Unknown ``pf_translations`` (raised before any model is evaluated).
    """
    if pf_translations not in PF_TRANSLATIONS:
        raise ValueError(
            f"pf_translations must be one of {', '.join(map(repr, PF_TRANSLATIONS))}, "
            f"got {pf_translations!r}"
        )
    th = np.asarray(tf_flexion_deg, dtype=float)
    grid = np.asarray(grid_deg, dtype=float)
    acs = (T_femur_acs, T_tibia_acs, T_patella_acs)
    opt = {"pf_translations": pf_translations}
    blocks = [
        tidy_from_measures(
            subject, "EOS", pose_names, th,
            measures_from_relative_poses(T_femur_tibia, T_femur_patella, *acs, **opt),
        )
    ]
    tf_at_poses = _tf_poses(models, th)
    tf_on_grid = _tf_poses(models, grid)
    curve_blocks = []
    gaps: dict[str, Any] = {}
    missing: dict[str, list[str]] = {}
    names = np.asarray(pose_names, dtype=object)
    for model_id, km in models.items():
        T_femur_tibia = tf_at_poses[id(km.tf)]
        T_femur_patella = np.full_like(T_femur_tibia, np.nan)
        tf_ok = np.all(np.isfinite(T_femur_tibia), axis=(1, 2))
        T_femur_patella[tf_ok] = km.pf.pose(th[tf_ok], T_femur_tibia[tf_ok], on_no_root="nan")
        if km.held_out_poses():
            T_femur_tibia, T_femur_patella = _leave_one_pose_out(
                km, names, th, T_femur_tibia, T_femur_patella
            )
        reach = np.all(np.isfinite(T_femur_patella), axis=(1, 2))
        if not np.all(reach):
            missing[model_id] = [str(p) for p in names[~reach]]
        T_femur_tibia, T_femur_patella = T_femur_tibia[reach], T_femur_patella[reach]
        blocks.append(
            tidy_from_measures(
                subject, model_id, list(names[reach]), th[reach],
                measures_from_relative_poses(T_femur_tibia, T_femur_patella, *acs, **opt),
            )
        )
        T_ft_g = tf_on_grid[id(km.tf)]
        ok_tf = np.all(np.isfinite(T_ft_g), axis=(1, 2))
        T_fp_g = np.full_like(T_ft_g, np.nan)
        T_fp_g[ok_tf] = km.pf.pose(grid[ok_tf], T_ft_g[ok_tf], on_no_root="nan")
        ok = np.all(np.isfinite(T_fp_g), axis=(1, 2))
        if not np.all(ok):
            gaps[model_id] = grid[~ok].tolist()
        curve_blocks.append(
            tidy_from_measures(
                subject, model_id, None, grid[ok],
                measures_from_relative_poses(T_ft_g[ok], T_fp_g[ok], *acs, **opt),
            )
        )
    kin = pd.concat(blocks, ignore_index=True)
    curves = (
        pd.concat(curve_blocks, ignore_index=True)
        if curve_blocks
        else pd.DataFrame(columns=list(COLUMNS))
    )
    if missing:
        gaps["unreachable_poses"] = missing
    return kin, curves, gaps
