"""Readers of the pipeline's own intermediate artefacts that more than one stage consumes:
the canonical landmarks (``import/<s>/landmarks.json``) and the registered poses
(``register/<s>/<pose>.json``).

Each reader names the file, the field and the fix in its :class:`~kneepipe.errors.InputError`
(a missing, hand-edited or truncated artefact is an input problem of the stage that reads it).
The other artefacts have a module each, so that a stage's code fingerprint
(:mod:`kneepipe.stages.cache`) covers only the schemas it reads:
:mod:`kneepipe.io.trochlea_fits` (``fits.json``), :mod:`kneepipe.io.models_file`
(``models.json``), :mod:`kneepipe.io.tables` (the tidy kinematics and curves tables) and
:mod:`kneepipe.io.study_files` (``checks.json``, evaluate's ``meta.json``,
``excluded_subjects.json``, ``import_report.json``); the base is :mod:`kneepipe.io._schema`.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from pydantic import ConfigDict, Field

from ..errors import InputError
from ..geometry.transforms import check_transform
from ..kinematics.acs import acs_from_landmarks
from ..paths import StudyPaths
from ._schema import Artefact, ArtefactPart, read_artefact, read_json_artefact, write_artefact

__all__ = [
    "BoneRegistration", "RegisteredPose", "RegisteredPoseFile", "acs_frames",
    "read_acs_frames", "read_canonical_landmarks", "read_json_artefact",
    "read_registered_pose", "read_registered_pose_file", "write_registered_pose",
]  # fmt: skip

FloatArray = np.ndarray


def read_canonical_landmarks(paths: StudyPaths, subject: str) -> dict[str, dict[str, FloatArray]]:
    """A subject's canonical landmarks (``import/<s>/landmarks.json``).

    Parameters
    ----------
    paths : StudyPaths
        The study's input and output paths (:mod:`kneepipe.paths`).
    subject : str
        Subject id.

    Returns
    -------
    dict
        bone -> landmark name -> (3,) float, bone mesh frame, mm (a patch becomes its mean).

    Raises
    ------
    InputError
        The file is missing or not JSON, or a landmark is not ``[x, y, z]`` or a list of them
        with finite values.
    """
    path = paths.canonical_landmarks(subject)
    doc = read_json_artefact(
        path, "canonical landmarks", f"run `kneepipe import --subject {subject}`"
    )
    out: dict[str, dict[str, FloatArray]] = {}
    for bone, pts in doc.get("landmarks", {}).items():
        out[bone] = {}
        for name, value in pts.items():
            arr = np.asarray(value, dtype=float)
            if arr.ndim == 2:
                arr = arr.mean(axis=0)
            if arr.shape != (3,) or not np.all(np.isfinite(arr)):
                raise InputError(
                    path,
                    "a landmark must be [x, y, z] or a list of them",
                    "fix the landmark",
                    f"landmarks.{bone}.{name}",
                )
            out[bone][name] = arr
    return out


def acs_frames(
    landmarks: dict[str, dict[str, FloatArray]], path: Path
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """The three anatomical frames from canonical landmarks.

    Parameters
    ----------
    landmarks : dict
        As :func:`read_canonical_landmarks` returns.
    path : Path
        The landmarks file, named in the error.

    Returns
    -------
    T_femur_acs, T_tibia_acs, T_patella_acs : (4, 4) float
        ACS -> bone mesh frame (mm).

    Raises
    ------
    InputError
        A frame cannot be built (missing or degenerate landmarks).
    """
    frames = []
    for bone in ("femur", "tibia", "patella"):
        try:
            frames.append(acs_from_landmarks(bone, landmarks.get(bone, {})))
        except (ValueError, KeyError) as exc:
            raise InputError(
                path,
                f"cannot build the {bone} ACS: {exc}",
                "check the landmarks",
                f"landmarks.{bone}",
            ) from None
    return frames[0], frames[1], frames[2]


def read_acs_frames(paths: StudyPaths, subject: str) -> tuple[FloatArray, FloatArray, FloatArray]:
    """A subject's three anatomical frames from its canonical landmarks.

    Parameters
    ----------
    paths : StudyPaths
        The study's input and output paths (:mod:`kneepipe.paths`).
    subject : str
        Subject id.

    Returns
    -------
    T_femur_acs, T_tibia_acs, T_patella_acs : (4, 4) float
        ACS -> bone mesh frame (mm).

    Raises
    ------
    InputError
        The landmarks file is missing or unusable, or a frame cannot be built.
    """
    landmarks = read_canonical_landmarks(paths, subject)
    return acs_frames(landmarks, paths.canonical_landmarks(subject))


# ------------------------------------------------------------------------------------------
# register/<s>/<pose>.json
# ------------------------------------------------------------------------------------------
class ViewResidual(ArtefactPart):
    """Outline residuals of one bone in one view (detector mm at the isocentre plane)."""

    rms_mm: float
    p95_mm: float
    n_points: int


class PoseUncertainty(ArtefactPart):
    """Predicted pose uncertainty of a fit (``kneepipe.registration.pose_uncertainty``)."""

    vertex_rms_mm: float
    rotation_sd_deg: float
    translation_sd_mm: float


class BoneRegistration(ArtefactPart):
    """One bone's entry of a registered pose.

    The register stage writes every field; readers require only what they use
    (:func:`read_registered_pose`: ``T_world_bone`` of the bones asked for; the QC table: the
    flags), so a test study or a hand-made pose file may give less. The diagnostics beyond
    these (``competitor``: the closest competing minimum) are kept unchecked.
    """

    model_config = ConfigDict(strict=True, frozen=True, extra="allow")

    T_world_bone: tuple[
        tuple[float, float, float, float], tuple[float, float, float, float],
        tuple[float, float, float, float], tuple[float, float, float, float],
    ] | None = None  # fmt: skip
    views: dict[str, ViewResidual] = Field(default_factory=dict)
    iterations: int | None = None
    converged: bool | None = None
    seconds: float | None = None
    flagged: bool = False
    init: str | None = None
    flag_reasons: list[str] = Field(default_factory=list)
    uncertainty: PoseUncertainty | None = None
    competitor: dict[str, Any] | None = None


class RegisteredPoseFile(Artefact):
    """A whole ``register/<s>/<pose>.json``: bones, plausibility checks, unregistered bones.

    Attributes
    ----------
    bones : dict of str to BoneRegistration
        Per registered bone.
    checks : dict
        The pose's plausibility checks (contacts, TF flexion; register stage docstring).
    missing : dict of str to str
        Bone -> why it was not registered (a missing outline).
    """

    WHAT = "registered pose"

    bones: dict[str, BoneRegistration]
    checks: dict[str, Any] = Field(default_factory=dict)
    missing: dict[str, str] = Field(default_factory=dict)


def read_registered_pose_file(path: Path) -> RegisteredPoseFile:
    """Read and validate a whole ``register/<s>/<pose>.json``.

    Parameters
    ----------
    path : Path
        ``register/<s>/<pose>.json``.

    Returns
    -------
    RegisteredPoseFile
        The validated, read-only document.

    Raises
    ------
    InputError
        Missing, not JSON, or a field that does not match the schema.
    """
    return read_artefact(RegisteredPoseFile, path, _REGISTER_FIX, "run `kneepipe register`")


def write_registered_pose(path: Path, doc: RegisteredPoseFile | Mapping[str, Any]) -> Path:
    """Validate and atomically write a ``register/<s>/<pose>.json``.

    Parameters
    ----------
    path : Path
        ``register/<s>/<pose>.json``.
    doc : RegisteredPoseFile or mapping
        The typed document, or the one the register stage built (numpy arrays allowed).

    Returns
    -------
    Path
        ``path``.

    Raises
    ------
    ValueError
        The document does not match the schema (nothing is written).
    """
    return write_artefact(RegisteredPoseFile, path, doc)


_REGISTER_FIX = "re-run `kneepipe register --force`"


@dataclass(frozen=True)
class RegisteredPose:
    """The bone poses of one ``register/<s>/<pose>.json``.

    Attributes
    ----------
    T_world_bone : dict of str to (4, 4) float
        Bone mesh frame -> EOS world of the pose (mm), for the bones asked for.
    flagged : frozenset of str
        Those of them that registration flagged.
    """

    T_world_bone: dict[str, FloatArray]
    flagged: frozenset[str]


def read_registered_pose(
    path: Path, bones: Sequence[str] = ("femur", "tibia", "patella")
) -> RegisteredPose:
    """Read a registered pose, checking that every bone asked for has a rigid transform.

    Parameters
    ----------
    path : Path
        ``register/<s>/<pose>.json``.
    bones : sequence of str
        The bones the caller needs.

    Returns
    -------
    RegisteredPose
        ``T_world_bone`` (4, 4) per bone asked for (bone mesh frame -> EOS world, mm) and the
        flagged ones among them.

    Raises
    ------
    InputError
        The file is missing, not JSON or does not match the schema, a bone asked for is
        missing or its ``T_world_bone`` is not rigid.
    """
    doc = read_registered_pose_file(path)
    T: dict[str, FloatArray] = {}
    flagged = set()
    for bone in bones:
        field = f"bones.{bone}.T_world_bone"
        entry = doc.bones.get(bone)
        if entry is None or entry.T_world_bone is None:
            raise InputError(path, f"no pose of the {bone}", _REGISTER_FIX, field)
        try:
            T[bone] = check_transform(np.array(entry.T_world_bone), f"{bone} T_world_bone")
        except ValueError as exc:
            raise InputError(path, str(exc), _REGISTER_FIX, field) from None
        if entry.flagged:
            flagged.add(bone)
    return RegisteredPose(T, frozenset(flagged))
