"""Stage ``calibrate``: every requested joint model's parameters, per subject.

Reads ``register/<s>/<pose>.json`` for every active pose (the measured femur, tibia and patella
poses), ``trochlea/<s>/fits.json`` (fitted axes, femur mesh frame) and
``import/<s>/landmarks.json``; writes ``calibrate/<s>/models.json``.

models.json: mm and deg, every transform a 4x4 list, femur mesh frame unless named otherwise;
its schema, reader and writer are :mod:`kneepipe.io.models_file`. fits.json is read with
:mod:`kneepipe.io.trochlea_fits`, the registered poses with :mod:`kneepipe.io.artefacts`.

The extension and flexion calibration poses are the calibration-role poses of lowest and highest
nominal flexion (EOS_0 and EOS_90 by default). Poses flagged by registration are used, and listed
in the summary.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ..config import StudyConfig
from ..errors import InputError
from ..geometry.transforms import invert_transform
from ..io.artefacts import acs_frames, read_canonical_landmarks, read_registered_pose
from ..io.models_file import write_models_file
from ..io.opensim_knee import read_knee_translation_splines
from ..io.trochlea_fits import read_trochlea_fits
from ..kinematics.jcs import tf_flexion_deg
from ..log import get_logger
from ..models import build_available_models, split_model_id
from ..models.base import CalibrationData, FloatArray, ModelError
from ..models.pf import tendon_length_from_poses
from ..paths import StudyPaths
from .cache import StageConfig, stage_config

STAGE = "calibrate"
PER_SUBJECT = True
log = get_logger("calibrate")
BONES = ("femur", "tibia", "patella")
AXIS_NAMES = ("hinge", "efc", "ffc", "tf_extension", "tf_flexion")


#: The config fields this stage reads (its cache key; kneepipe.stages.cache).
READS = (
    "models.ids", "models.moving_axis_offset", "models.opensim_knee", "models.coupling_sd", "poses"
)


def settings(cfg: StudyConfig) -> StageConfig:
    """The part of the study config this stage reads: model ids, offset mode, the OpenSim
    knee of the ``delp`` model and its ``±k SD`` variant, poses and their roles.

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


def _uses_opensim_knee(cfg: StageConfig) -> bool:
    """A model of models.ids reads the OpenSim knee curves (TF 'delp')."""
    return any(m.partition("-")[0] == "delp" for m in cfg.models.ids)


def inputs(cfg: StageConfig, paths: StudyPaths, subject: str) -> list[Path]:
    """The registered poses of the active poses, fits.json, the canonical landmarks and, for the
    ``delp`` models, the OpenSim knee file.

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
    knee = cfg.models.opensim_knee
    osim = [Path(knee)] if knee and _uses_opensim_knee(cfg) else []
    return [
        *(paths.registered_pose(subject, p) for p in cfg.active_poses),
        paths.trochlea_fits(subject),
        paths.canonical_landmarks(subject),
        *osim,
    ]


def outputs(cfg: StageConfig, paths: StudyPaths, subject: str) -> list[Path]:
    """``calibrate/<s>/models.json``.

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
    return [paths.models_file(subject)]


# --------------------------------------------------------------------------------------------
# Readers shared with the predict stage
# --------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class MeasuredPoses:
    """Registered poses of one subject, relative to the femur (femur mesh frame, mm)."""

    pose_names: tuple[str, ...]
    T_femur_tibia: FloatArray  # (k, 4, 4)
    T_femur_patella: FloatArray  # (k, 4, 4)
    flagged: tuple[str, ...]  # "pose/bone" entries flagged by registration


def read_measured_poses(cfg: StageConfig, paths: StudyPaths, subject: str) -> MeasuredPoses:
    """Read ``register/<s>/<pose>.json`` of every active pose (InputError when unusable).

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
    MeasuredPoses
        ``T_femur_tibia`` and ``T_femur_patella``, (k, 4, 4) float in the femur mesh frame (mm),
        k = the number of active poses in ``cfg.active_poses`` order; flagged ``"pose/bone"``.

    Raises
    ------
    InputError
        A register file is missing or does not match its schema.
    """
    names = tuple(cfg.active_poses)
    T_femur_tibia, T_femur_patella, flagged = [], [], []
    for pose in names:
        reg = read_registered_pose(paths.registered_pose(subject, pose), BONES)
        T_world_bone = reg.T_world_bone
        flagged += [f"{pose}/{bone}" for bone in BONES if bone in reg.flagged]
        T_femur_world = invert_transform(T_world_bone["femur"])
        T_femur_tibia.append(T_femur_world @ T_world_bone["tibia"])
        T_femur_patella.append(T_femur_world @ T_world_bone["patella"])
    return MeasuredPoses(
        names, np.stack(T_femur_tibia), np.stack(T_femur_patella), tuple(flagged)
    )


def read_axes(paths: StudyPaths, subject: str) -> dict[str, tuple[FloatArray, FloatArray]]:
    """Fitted axes of fits.json (femur mesh frame, mm); axes with non-finite centres are left
    out (InputError when the file does not match its schema, :mod:`kneepipe.io.trochlea_fits`).

    Parameters
    ----------
    paths : StudyPaths
        The study's input and output paths (:mod:`kneepipe.paths`).
    subject : str
        Subject id.

    Returns
    -------
    dict of str to (ndarray, ndarray)
        Axis name (``"hinge"``, ``"efc"``, ...) -> (medial, lateral) centre, each (3,) float,
        femur mesh frame, mm.

    Raises
    ------
    InputError
        fits.json is missing or does not match its schema.
    """
    return read_trochlea_fits(paths.trochlea_fits(subject), subject).finite_axes_mm()


def calibration_pose_pair(cfg: StageConfig) -> tuple[str, str]:
    """(extension, flexion) calibration poses: lowest and highest nominal flexion.

    Parameters
    ----------
    cfg : StageConfig
        This stage's settings (:func:`settings`); reading an undeclared field raises
        ``UndeclaredSetting``.

    Returns
    -------
    extension_pose, flexion_pose : str
        The calibration poses (role ``calibration``) of lowest and highest
        ``nominal_flexion_deg``.

    Raises
    ------
    InputError
        Fewer than two calibration poses.
    """
    cal = sorted(
        (cfg.poses[p].nominal_flexion_deg, p) for p in cfg.calibration_poses
        if cfg.poses[p].role != "ignore"
    )
    if len(cal) < 2:
        raise InputError(cfg.config_path, "the models need two calibration poses (e.g. EOS_0 and "
                         "EOS_90)", "give two poses role: calibration", "poses")
    return cal[0][1], cal[-1][1]


def calibration_data(
    cfg: StageConfig, paths: StudyPaths, subject: str
) -> tuple[CalibrationData, tuple[str, ...]]:
    """One subject's :class:`CalibrationData` from the stage inputs, and the flagged poses.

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
    data : CalibrationData
        Poses relative to the femur ((k, 4, 4), femur mesh frame, mm), their TF flexion (k,)
        in degrees, the three ACS frames, the landmarks and the fitted axes.
    flagged : tuple of str
        ``"pose/bone"`` entries flagged by registration.

    Raises
    ------
    InputError
        An input file is unusable, or fewer than two calibration poses.
    """
    poses = read_measured_poses(cfg, paths, subject)
    landmarks = read_canonical_landmarks(paths, subject)
    T_femur_acs, T_tibia_acs, T_patella_acs = acs_frames(
        landmarks, paths.canonical_landmarks(subject)
    )
    ext, flex = calibration_pose_pair(cfg)
    data = CalibrationData(
        pose_names=poses.pose_names,
        tf_flexion_deg=tf_flexion_deg(poses.T_femur_tibia, T_femur_acs, T_tibia_acs),
        T_femur_tibia=poses.T_femur_tibia,
        T_femur_patella=poses.T_femur_patella,
        extension_pose=ext,
        flexion_pose=flex,
        T_femur_acs=T_femur_acs,
        T_tibia_acs=T_tibia_acs,
        T_patella_acs=T_patella_acs,
        landmarks=landmarks,
        axes=read_axes(paths, subject),
        subject=subject,
    )
    return data, poses.flagged


def models_document(
    subject: str, data: CalibrationData, models: dict, moving_axis_offset: str
) -> dict[str, Any]:
    """The models.json document of calibrated models (see the module docstring).

    Parameters
    ----------
    subject : str
        Subject id.
    data : CalibrationData
        The calibration data the models were fitted to.
    models : dict of str to KneeModel
        Model id (``<tf>-<pf>``) -> calibrated model.
    moving_axis_offset : str
        The ``models.moving_axis_offset`` setting, recorded as is.

    Returns
    -------
    dict
        JSON-ready document: ``subject``, ``units``, ``frame``, ``model_ids``,
        ``moving_axis_offset``, ``calibration`` (poses, their TF flexion in deg, the pair used),
        and each distinct TF and PF model's parameters under ``tf`` and ``pf``.
    """
    tfs = {km.tf.name: km.tf.to_dict() for km in models.values()}
    pfs = {km.pf.name: km.pf.to_dict() for km in models.values()}
    return {
        "subject": subject,
        "units": "mm, deg",
        "frame": "femur mesh frame",
        "model_ids": list(models),
        "moving_axis_offset": moving_axis_offset,
        "calibration": {
            "poses": list(data.pose_names),
            "tf_flexion_deg": dict(zip(data.pose_names, data.tf_flexion_deg.tolist(), strict=True)),
            "extension_pose": data.extension_pose,
            "flexion_pose": data.flexion_pose,
        },
        "tf": tfs,
        "pf": pfs,
    }


def run(cfg: StageConfig, paths: StudyPaths, subject: str) -> dict[str, Any]:
    """Calibrate every model of ``cfg.models.ids`` for one subject; write models.json.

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
        Summary: ``models`` (ids calibrated), ``tf_flexion_deg`` per pose, ``calibration_poses``,
        ``tendon_length_mm`` per pose (empty without the tendon landmarks), ``flagged`` and
        ``undefined`` (model id -> reason).

    Raises
    ------
    InputError
        A model id is malformed or an input is unusable.
    ModelError
        A model cannot be calibrated (carries the subject).
    """
    for m in cfg.models.ids:
        try:
            split_model_id(m)
        except ValueError as exc:
            raise InputError(cfg.config_path, str(exc), "fix models.ids", "models.ids") from None
    data, flagged = calibration_data(cfg, paths, subject)
    extra: dict[str, Any] = {}
    if _uses_opensim_knee(cfg) and cfg.models.opensim_knee:
        extra["knee_splines"] = read_knee_translation_splines(cfg.models.opensim_knee)
        extra["coupling_sd"] = cfg.models.coupling_sd
    try:
        models, undefined = build_available_models(
            cfg.models.ids, data, moving_axis_offset=cfg.models.moving_axis_offset, **extra
        )
    except ModelError as exc:
        raise (exc if exc.subject else exc.with_subject(subject)) from None
    for m, reason in undefined.items():
        log.warning("%s: model %s is undefined: %s", subject, m, reason)
    doc = models_document(subject, data, models, cfg.models.moving_axis_offset)
    doc["undefined"] = undefined
    write_models_file(paths.models_file(subject), doc)
    i0, i1 = data.i_ext, data.i_flex
    lengths: dict[str, float] = {}
    try:
        p, q = data.landmark("patella", "tendon_origin"), data.landmark("tibia", "tuberosity")
        L = tendon_length_from_poses(data.T_femur_patella, data.T_femur_tibia, p, q)
        lengths = dict(zip(data.pose_names, np.round(L, 3).tolist(), strict=True))
    except ModelError:
        pass
    return {
        "models": list(models),
        "tf_flexion_deg": dict(zip(data.pose_names, np.round(data.tf_flexion_deg, 3).tolist(),
                                   strict=True)),
        "calibration_poses": [data.pose_names[i0], data.pose_names[i1]],
        "tendon_length_mm": lengths,
        "flagged": list(flagged),
        "undefined": undefined,
    }
