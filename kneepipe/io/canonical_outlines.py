"""``import/<s>/outlines.json``: the imported outlines, as register reads them (reader and writer).

Schema (detector mm referred to the isocentre plane, ``(u, v)``; docs/contributing.md)::

    {"outlines": {pose: {view: {bone: {"closed": bool, "polylines": [[[u, v], ...], ...],
                                      "source": str}}}},
     "mirrored": bool, "mirror": {...} | null, "units": "mm", "frame": "detector_isocentre",
     "spacing_mm": float}

``outlines`` is the contract; the other keys describe the import and are optional when reading
(a test study may give the outlines alone).
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any, Literal

from ._schema import Artefact, ArtefactPart, command_fix, read_artefact, write_artefact


class OutlineEntry(ArtefactPart):
    """One bone's outline in one view: polylines of ``(u, v)`` points (mm)."""

    closed: bool
    polylines: list[list[tuple[float, float]]]
    source: str | None = None


class CanonicalOutlines(Artefact):
    """A subject's ``import/<s>/outlines.json`` (module docstring)."""

    WHAT = "canonical outlines"

    outlines: dict[str, dict[str, dict[str, OutlineEntry]]]
    mirrored: bool | None = None
    mirror: dict[str, Any] | None = None
    units: Literal["mm"] = "mm"
    frame: Literal["detector_isocentre"] = "detector_isocentre"
    spacing_mm: float | None = None


def read_canonical_outlines(path: Path, subject: str | None = None) -> CanonicalOutlines:
    """Read and validate an ``outlines.json`` (InputError naming the field and the fix).

    Parameters
    ----------
    path : Path
        ``import/<s>/outlines.json``.
    subject : str, optional
        Subject id, named in the fix.

    Returns
    -------
    CanonicalOutlines
        The validated, read-only document (outlines in detector mm at the isocentre, ``(u, v)``).

    Raises
    ------
    InputError
        Missing, not JSON, or a field that does not match the schema.
    """
    return read_artefact(CanonicalOutlines, path, command_fix("import", subject),
                         command_fix("import", subject, force=False) + " first")


def write_canonical_outlines(path: Path, doc: CanonicalOutlines | Mapping[str, Any]) -> Path:
    """Validate and atomically write an ``outlines.json``.

    Parameters
    ----------
    path : Path
        ``import/<s>/outlines.json``.
    doc : CanonicalOutlines or mapping
        The typed document, or the one the import stage built.

    Returns
    -------
    Path
        ``path``.

    Raises
    ------
    ValueError
        The document does not match the schema (nothing is written).
    """
    return write_artefact(CanonicalOutlines, path, doc)
