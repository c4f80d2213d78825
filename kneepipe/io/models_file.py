"""``calibrate/<s>/models.json``: a subject's calibrated knee models (reader and writer).

Schema (mm and deg; every transform a 4x4 list, femur mesh frame unless named otherwise;
docs/formats.md "calibrate/<s>/models.json")::

    {"subject": str, "units": "mm, deg", "frame": "femur mesh frame",
     "model_ids": ["hinge-hinge", ...], "moving_axis_offset": "interpolate" | "fixed",
     "calibration": {"poses": [str, ...], "tf_flexion_deg": {pose: deg},
                     "extension_pose": str, "flexion_pose": str},
     "tf": {name: {"kind": "tf", "name": name, "params": {...}}},
     "pf": {name: {"kind": "pf", "name": name, "params": {...}}},
     "undefined": {model id: reason}}

A model entry's ``params`` belong to the model (``kneepipe.models``, ``from_params``), which
checks them when the model is rebuilt (``kneepipe.stages.predict.load_models``); this module
checks the document around them. Every key is required: calibrate always writes them all.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any, Literal

from ._schema import Artefact, ArtefactPart, command_fix, read_artefact, write_artefact


class ModelEntry(ArtefactPart):
    """One calibrated TF or PF model: kind, registry name and its parameters."""

    kind: Literal["tf", "pf"]
    name: str
    params: dict[str, Any]

    def as_dict(self) -> dict[str, Any]:
        """The entry as ``kneepipe.models.model_from_dict`` takes it."""
        return {"kind": self.kind, "name": self.name, "params": self.params}


class CalibrationPoses(ArtefactPart):
    """The poses a subject's models were calibrated on."""

    poses: list[str]
    tf_flexion_deg: dict[str, float]
    extension_pose: str
    flexion_pose: str


class CalibratedModels(Artefact):
    """A subject's ``models.json`` (module docstring)."""

    WHAT = "calibrated models"

    subject: str
    units: Literal["mm, deg"]
    frame: Literal["femur mesh frame"]
    model_ids: list[str]
    moving_axis_offset: Literal["interpolate", "fixed"]
    calibration: CalibrationPoses
    tf: dict[str, ModelEntry]
    pf: dict[str, ModelEntry]
    undefined: dict[str, str]


def read_models_file(path: Path, subject: str | None = None) -> CalibratedModels:
    """Read and validate a ``models.json``.

    Parameters
    ----------
    path : Path
        ``calibrate/<s>/models.json``.
    subject : str, optional
        Named in the fix.

    Returns
    -------
    CalibratedModels
        The validated, read-only document (model parameters in the femur mesh frame, mm and deg).

    Raises
    ------
    InputError
        Missing, not JSON, or a field that does not match the schema.
    """
    return read_artefact(CalibratedModels, path, command_fix("calibrate", subject),
                         command_fix("calibrate", subject, force=False))


def write_models_file(path: Path, models: CalibratedModels | Mapping[str, Any]) -> Path:
    """Validate and atomically write a ``models.json``.

    Parameters
    ----------
    path : Path
        ``calibrate/<s>/models.json``.
    models : CalibratedModels or mapping
        The typed document, or the one the calibrate stage built.

    Returns
    -------
    Path
        ``path``.

    Raises
    ------
    ValueError
        The document does not match the schema (nothing is written).
    """
    return write_artefact(CalibratedModels, path, models)
