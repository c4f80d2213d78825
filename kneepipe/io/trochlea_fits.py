"""``trochlea/<s>/fits.json``: the trochlea stage's cylinder fits and axes (reader and writer).

Schema (femur mesh frame, mm; docs/formats.md "trochlea/<s>/fits.json")::

    {"units": "mm", "frame": "femur_mesh", "subject": str, "ml_direction": [x, y, z],
     "extension_pose": str, "flexion_pose": str, "hinge_poses": [str, ...],
     "surfaces": {name: {"point", "direction", "radius", "rms_mm", "n_points", "axis_sd_deg",
                         "fit_points": "dense" | "vertices", ...diagnostics}},
     "axes": {axis: {"medial_centre": [x, y, z], "lateral_centre": [x, y, z]}},
     "warnings": [str, ...]}

``surfaces`` and ``axes`` are the contract; the other keys describe the run and are optional
when reading (test studies and hand-made files give only those two). A surface entry's
diagnostics (``centre``, ``seed``, ``free_fit``, ...) are kept as they are, unchecked.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any, Literal

import numpy as np
from pydantic import ConfigDict, Field

from ._schema import Artefact, ArtefactPart, command_fix, read_artefact, write_artefact

FloatArray = np.ndarray
Point = tuple[float, float, float]


class FitAxis(ArtefactPart):
    """One axis: its medial and lateral facet centres (femur mesh frame, mm)."""

    medial_centre: Point
    lateral_centre: Point

    def centres_mm(self) -> tuple[FloatArray, FloatArray]:
        """(medial, lateral) centres, (3,) float each (femur mesh frame, mm)."""
        return np.array(self.medial_centre), np.array(self.lateral_centre)


class FitSurface(ArtefactPart):
    """One fitted surface (cylinder); the diagnostics beside the contract keys are kept."""

    model_config = ConfigDict(strict=True, frozen=True, extra="allow")

    point: Point
    direction: Point
    radius: float
    rms_mm: float
    n_points: int
    axis_sd_deg: float
    fit_points: Literal["dense", "vertices"]


class TrochleaFits(Artefact):
    """A subject's ``fits.json`` (module docstring)."""

    WHAT = "trochlea fits"

    units: Literal["mm"] = "mm"
    frame: Literal["femur_mesh"] = "femur_mesh"
    subject: str | None = None
    ml_direction: Point | None = None
    extension_pose: str | None = None
    flexion_pose: str | None = None
    hinge_poses: list[str] | None = None
    surfaces: dict[str, FitSurface]
    axes: dict[str, FitAxis]
    warnings: list[str] = Field(default_factory=list)

    def finite_axes_mm(self) -> dict[str, tuple[FloatArray, FloatArray]]:
        """Axis name -> (medial, lateral) centres of the axes whose centres are finite."""
        out = {}
        for name, axis in self.axes.items():
            m, lat = axis.centres_mm()
            if np.all(np.isfinite(m)) and np.all(np.isfinite(lat)):
                out[name] = (m, lat)
        return out


def read_trochlea_fits(path: Path, subject: str | None = None) -> TrochleaFits:
    """Read and validate a ``fits.json``.

    Parameters
    ----------
    path : Path
        ``trochlea/<s>/fits.json``.
    subject : str, optional
        Named in the fix.

    Returns
    -------
    TrochleaFits
        The validated, read-only document (femur mesh frame, mm).

    Raises
    ------
    InputError
        Missing, not JSON, or a field that does not match the schema.
    """
    return read_artefact(TrochleaFits, path, command_fix("trochlea", subject),
                         command_fix("trochlea", subject, force=False))


def write_trochlea_fits(path: Path, fits: TrochleaFits | Mapping[str, Any]) -> Path:
    """Validate and atomically write a ``fits.json`` (numpy arrays allowed in a mapping).

    Parameters
    ----------
    path : Path
        ``trochlea/<s>/fits.json``.
    fits : TrochleaFits or mapping
        The typed document, or the one the trochlea stage built.

    Returns
    -------
    Path
        ``path``.

    Raises
    ------
    ValueError
        The document does not match the schema (a bug in the caller: nothing is written).
    """
    return write_artefact(TrochleaFits, path, fits)
