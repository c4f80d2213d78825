"""Stage ``predict``: measured and model kinematics per subject, and the study tables (``gather``).

Per subject, reads ``calibrate/<s>/models.json``, the registered poses and the canonical landmarks;
writes ``predict/<s>/kinematics.csv`` (EOS rows and every model at every active pose's MEASURED TF
flexion) and ``predict/<s>/curves.csv`` (every model on the ``models.curve_range_deg`` /
``curve_step_deg`` grid). Layout: :mod:`kneepipe.models.predict`. ``gather`` concatenates the
per-subject files of the subjects it is given (the runner passes the ones that succeeded) into
``predict/kinematics.csv`` and ``predict/curves.csv``.

``kinematics.pf_translations`` (``jcs`` default | ``femur``) chooses the reading of the PF ml/ap/si
columns (:mod:`kneepipe.kinematics.jcs`); it is part of the cache key. Calibration does not depend
on it (the models are fitted to poses, not to measures).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from ..config import StudyConfig
from ..errors import InputError
from ..io.artefacts import read_acs_frames
from ..io.meshes import read_canonical_surface
from ..io.models_file import CalibratedModels, read_models_file
from ..io.study_files import write_prediction_checks
from ..io.tables import read_stage_table, write_table
from ..models import KneeModel, model_from_dict
from ..models.base import ModelError, PFModel, TFModel
from ..models.plausibility import prediction_checks, sideways_checks
from ..models.predict import (
    COLUMNS,
    flexion_grid_deg,
    predict_subject,
    predicted_patella_poses,
)
from ..paths import StudyPaths
from .cache import StageConfig, stage_config
from .calibrate import calibration_pose_pair, read_measured_poses, tf_flexion_deg

STAGE = "predict"
PER_SUBJECT = True


#: The config fields this stage reads (its cache key; kneepipe.stages.cache).
READS = (
    "kinematics.pf_translations", "models.ids", "models.curve_range_deg",
    "models.curve_step_deg", "poses",
)  # fmt: skip


def settings(cfg: StudyConfig) -> StageConfig:
    """The part of the study config this stage reads: model ids, curve grid, poses, PF
    translation reading.

    Parameters
    ----------
    cfg : StudyConfig
        The validated study config.

    Returns
    -------
    StageConfig
        The read-only view of the fields in ``READS``; part of the stage's cache key.
    """
    return stage_config(cfg, READS, STAGE)


def inputs(cfg: StageConfig, paths: StudyPaths, subject: str) -> list[Path]:
    """models.json, the registered poses of the active poses, the canonical landmarks and the femur
    and patella meshes.

    Parameters
    ----------
    cfg : StageConfig
        This stage's settings (:func:`settings`); reading an undeclared field raises
        ``UndeclaredSetting``.
    paths : StudyPaths
        The study's input and output paths (:mod:`kneepipe.paths`).
    subject : str
        Subject id.

    Returns
    -------
    list of Path
        The files the stage reads for ``subject``; their hashes are part of the cache key.
    """
    return [
        paths.models_file(subject),
        *(paths.registered_pose(subject, p) for p in cfg.active_poses),
        paths.canonical_landmarks(subject),
        paths.canonical_mesh(subject, "femur"),
        paths.canonical_mesh(subject, "patella"),
    ]


def outputs(cfg: StageConfig, paths: StudyPaths, subject: str) -> list[Path]:
    """The subject's kinematics and curves tables and ``prediction_checks.json``.

    Parameters
    ----------
    cfg : StageConfig
        This stage's settings (:func:`settings`); reading an undeclared field raises
        ``UndeclaredSetting``.
    paths : StudyPaths
        The study's input and output paths (:mod:`kneepipe.paths`).
    subject : str
        Subject id.

    Returns
    -------
    list of Path
        The files the stage writes for ``subject``; a unit re-runs when one is missing or modified.
    """
    return [
        paths.subject_kinematics(subject),
        paths.subject_curves(subject),
        paths.prediction_checks(subject),
    ]


def undefined_models(path: Path) -> dict[str, str]:
    """Model id -> reason of the models calibrate could not define (models.json ``undefined``).

    Parameters
    ----------
    path : Path
        ``calibrate/<s>/models.json``.

    Returns
    -------
    dict of str to str
        Model id -> reason it is undefined.

    Raises
    ------
    InputError
        models.json is missing or does not match its schema (:mod:`kneepipe.io.models_file`).
    """
    return dict(read_models_file(path).undefined)


def load_models(
    path: Path, model_ids: list[str], calibrated: CalibratedModels | None = None
) -> dict[str, KneeModel]:
    """Rebuild the requested ``<tf>-<pf>`` models from a models.json.

    Parameters
    ----------
    path : Path
        ``calibrate/<s>/models.json`` (named in errors).
    model_ids : list of str
        ``<tf>-<pf>`` ids.
    calibrated : CalibratedModels, optional
        The file's document when the caller has read it already.

    Returns
    -------
    dict of str to KneeModel
        Model id -> model, in ``model_ids`` order.

    Raises
    ------
    InputError
        Missing, not matching its schema, a model not calibrated or its parameters unusable.
    """
    doc = calibrated if calibrated is not None else read_models_file(path)
    try:
        tfs = {n: model_from_dict(d.as_dict()) for n, d in doc.tf.items()}
        pfs = {n: model_from_dict(d.as_dict()) for n, d in doc.pf.items()}
    except (KeyError, TypeError, ValueError) as exc:
        raise InputError(path, f"models.json is unreadable ({exc})",
                         "re-run `kneepipe calibrate --force`") from None
    out = {}
    for m in model_ids:
        tf, _, pf = m.partition("-")
        if tf not in tfs or pf not in pfs:
            raise InputError(path, f"model {m!r} was not calibrated", "re-run calibrate",
                             "model_ids")
        tf_model, pf_model = tfs[tf], pfs[pf]
        if not isinstance(tf_model, TFModel) or not isinstance(pf_model, PFModel):
            raise InputError(path, f"model {m!r}: tf/pf entries of the wrong kind",
                             "re-run calibrate", "tf|pf")
        out[m] = KneeModel(tf_model, pf_model)
    return out


def run(cfg: StageConfig, paths: StudyPaths, subject: str) -> dict[str, Any]:
    """Predict every model at every pose's measured TF flexion and on the curve grid (the
    models calibrate left undefined for the subject have no rows; the summary lists them).

    Parameters
    ----------
    cfg : StageConfig
        This stage's settings (:func:`settings`); reading an undeclared field raises
        ``UndeclaredSetting``.
    paths : StudyPaths
        The study's input and output paths (:mod:`kneepipe.paths`).
    subject : str
        Subject id.

    Returns
    -------
    dict
        Summary: ``models``, ``pf_translations``, ``rows`` and ``curve_rows`` written,
        ``tf_flexion_deg`` per pose, ``curve_gaps_deg``, ``undefined`` (id -> reason),
        ``implausible`` (``"<model> at <pose>"``) and ``leave_one_out`` (id -> held-out poses).

    Raises
    ------
    InputError
        An input file is missing or unusable.
    ModelError
        A model cannot be evaluated (carries the subject).
    """
    models_path = paths.models_file(subject)
    calibrated = read_models_file(models_path, subject)
    undefined = dict(calibrated.undefined)
    wanted = [m for m in cfg.models.ids if m not in undefined]
    models = load_models(models_path, wanted, calibrated)
    poses = read_measured_poses(cfg, paths, subject)
    T_femur_acs, T_tibia_acs, T_patella_acs = read_acs_frames(paths, subject)
    th = tf_flexion_deg(poses.T_femur_tibia, T_femur_acs, T_tibia_acs)
    grid = flexion_grid_deg(cfg.models.curve_range_deg, cfg.models.curve_step_deg)
    try:
        kin, curves, gaps = predict_subject(
            subject, models, poses.pose_names, th, poses.T_femur_tibia, poses.T_femur_patella,
            T_femur_acs, T_tibia_acs, T_patella_acs, grid,
            pf_translations=cfg.kinematics.pf_translations,
        )
    except ModelError as exc:
        raise exc.with_subject(subject) from None
    checks = prediction_checks(
        read_canonical_surface(paths.canonical_mesh(subject, "femur"), "femur"),
        read_canonical_surface(paths.canonical_mesh(subject, "patella"), "patella"),
        predicted_patella_poses(models, th, poses.pose_names),
        poses.pose_names,
    )
    checks["implausible"] += sideways_checks(kin, calibration_pose_pair(cfg))
    write_table(paths.subject_kinematics(subject), kin)
    write_table(paths.subject_curves(subject), curves)
    write_prediction_checks(paths.prediction_checks(subject), checks)
    return {
        "models": list(models),
        "pf_translations": cfg.kinematics.pf_translations,
        "rows": len(kin),
        "curve_rows": len(curves),
        "tf_flexion_deg": dict(zip(poses.pose_names, np.round(th, 3).tolist(), strict=True)),
        "curve_gaps_deg": gaps,
        "undefined": {m: r for m, r in undefined.items() if m in cfg.models.ids},
        "implausible": [f"{c['model']} at {c['pose']}" for c in checks["implausible"]],
        "leave_one_out": {m: list(km.held_out_poses()) for m, km in models.items()
                          if km.held_out_poses()},
    }


def gather(cfg: StageConfig, paths: StudyPaths, subjects: list[str]) -> dict[str, Any]:
    """Concatenate the per-subject kinematics and curves of ``subjects`` into the study tables.

    Parameters
    ----------
    cfg : StageConfig
        This stage's settings (:func:`settings`); reading an undeclared field raises
        ``UndeclaredSetting``.
    paths : StudyPaths
        The study's input and output paths (:mod:`kneepipe.paths`).
    subjects : list of str
        The subject ids of the study (in order).

    Returns
    -------
    dict
        ``subjects``, ``rows`` and ``curve_rows`` of the study tables written
        (``kinematics.csv``, ``curves.csv``).

    Raises
    ------
    InputError
        A subject's table is missing or unusable.
    """
    kin, cur = [], []
    for s in subjects:
        for src, dest in ((paths.subject_kinematics(s), kin), (paths.subject_curves(s), cur)):
            dest.append(read_stage_table(src, f"run `kneepipe predict --subject {s}`"))
    empty = pd.DataFrame(columns=list(COLUMNS))
    kin_all = pd.concat(kin, ignore_index=True) if kin else empty
    cur_all = pd.concat(cur, ignore_index=True) if cur else empty
    write_table(paths.kinematics, kin_all)
    write_table(paths.curves, cur_all)
    return {"subjects": list(subjects), "rows": len(kin_all), "curve_rows": len(cur_all)}
