"""Readers of the pipeline's own intermediate artefacts that more than one stage consumes.

Each reader names the file and the fix in its :class:`~kneepipe.errors.InputError` (a missing,
hand-edited or truncated artefact is an input problem of the stage that reads it).
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import InputError
from ..geometry.transforms import check_transform
from ..kinematics.acs import acs_from_landmarks
from ..paths import StudyPaths

FloatArray = np.ndarray


def read_json_artefact(path: Path, what: str, fix: str) -> dict:
    """The JSON object of an artefact.

    Parameters
    ----------
    path : Path
        The artefact.
    what : str
        What it is, for the message ("trochlea fits").
    fix : str
        What makes it ("run `kneepipe trochlea --subject S01`").

    Raises
    ------
    InputError
        The file is missing or not valid JSON.
    """
    if not path.is_file():
        raise InputError(path, f"{what} is missing", fix)
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise InputError(path, f"{what} is not valid JSON ({exc})", fix) from None


def read_canonical_landmarks(paths: StudyPaths, subject: str) -> dict[str, dict[str, FloatArray]]:
    """A subject's canonical landmarks (``import/<s>/landmarks.json``).

    Returns
    -------
    dict
        bone -> landmark name -> (3,) float, bone mesh frame, mm (a patch becomes its mean).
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

    Raises
    ------
    InputError
        The file is missing or not JSON, a bone's ``T_world_bone`` is missing or not rigid.
    """
    doc = read_json_artefact(path, "registered pose", "run `kneepipe register`")
    entries = doc.get("bones") if isinstance(doc.get("bones"), dict) else {}
    T: dict[str, FloatArray] = {}
    flagged = set()
    for bone in bones:
        field = f"bones.{bone}.T_world_bone"
        entry = entries.get(bone)
        if not isinstance(entry, dict) or "T_world_bone" not in entry:
            raise InputError(path, f"no pose of the {bone}", "re-run `kneepipe register`", field)
        try:
            T[bone] = check_transform(entry["T_world_bone"], f"{bone} T_world_bone")
        except ValueError as exc:
            raise InputError(path, str(exc), "re-run `kneepipe register`", field) from None
        if entry.get("flagged"):
            flagged.add(bone)
    return RegisteredPose(T, frozenset(flagged))
