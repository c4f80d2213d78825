"""EOS radiographs as images in detector millimetres: DICOM, or TIFF with a JSON sidecar.

A radiograph of one pose and view is ``eos/<pose>/<view>.dcm`` (pixel data, pixel spacing and
distances: :mod:`kneepipe.io.dicom`) or ``eos/<pose>/<view>.tif``, each optionally with
``eos/<pose>/<view>_image.json``::

    {"pixel_mm": 0.179, "c0": 511.5, "r0": 1023.5}

(``pixel_mm`` required for a TIFF; for a DICOM its pixel spacing wins and the sidecar's must
agree), the detector origin ``u = v = 0`` at column ``c0``, row ``r0`` (pixel centres), as for
outline masks (:mod:`kneepipe.io.outlines`): ``u = (col - c0) pixel_mm``, ``v = (r0 - row)
pixel_mm``. Without ``c0``/``r0`` the origin is the image centre. Values are what the file's
``RescaleSlope``/``RescaleIntercept`` (DICOM) or the sidecar's ``rescale_slope``/
``rescale_intercept`` make of the stored numbers: bright where the body attenuates, as EOS
shows it.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from ..errors import InputError

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class Radiograph:
    """One view's image and where its pixels are.

    Attributes
    ----------
    image : (rows, cols) float
        Rescaled values, row 0 at the top.
    pixel_mm : float
        Pitch at the isocentre plane (mm).
    c0, r0 : float
        Column and row of the detector origin ``u = v = 0``.
    source : Path
    notes : tuple of str
        What was assumed (e.g. the origin at the image centre).
    """

    image: FloatArray
    pixel_mm: float
    c0: float
    r0: float
    source: Path
    notes: tuple[str, ...] = ()

    @property
    def extent_mm(self) -> tuple[float, float, float, float]:
        """(u_left, u_right, v_bottom, v_top) of the pixel edges, for ``imshow(extent=...)``."""
        rows, cols = self.image.shape
        p = self.pixel_mm
        return ((-0.5 - self.c0) * p, (cols - 0.5 - self.c0) * p,
                (self.r0 - rows + 0.5) * p, (self.r0 + 0.5) * p)

    def display_window(self, low: float = 1.0, high: float = 99.5) -> tuple[float, float]:
        """Grey levels for QC: the ``low`` and ``high`` percentiles of the image's values."""
        lo, hi = np.percentile(self.image, [low, high])
        return float(lo), float(hi) if hi > lo else float(lo) + 1.0


def read_radiograph(path: str | Path, grid: str | Path | None = None) -> Radiograph:
    """Read a radiograph and its pixel grid (module docstring).

    Parameters
    ----------
    path : str or Path
        ``.dcm`` (needs pydicom) or ``.tif``/``.tiff``.
    grid : str or Path, optional
        The ``<view>_image.json`` sidecar
        (:meth:`kneepipe.paths.SubjectInputs.eos_radiograph_grid`; default the file of that
        name beside ``path``). A missing file means no sidecar.

    Returns
    -------
    Radiograph
        Rescaled image (rows, cols) float, row 0 at the top, its pitch at the isocentre plane
        (mm) and the pixel of the detector origin ``u = v = 0``.

    Raises
    ------
    InputError
        Unreadable image, a TIFF without its sidecar's ``pixel_mm``, a sidecar that is not a
        JSON object or disagrees with the DICOM's pixel spacing, a non-2-D image.
    """
    path = Path(path)
    grid_path = Path(grid) if grid is not None else path.with_name(f"{path.stem}_image.json")
    sidecar = _read_sidecar(grid_path)
    notes = []
    if path.suffix.lower() == ".dcm":
        from .dicom import read_eos_dicom

        info, stored = read_eos_dicom(path, with_image=True)
        pixel_mm = info.isocentre_pixel_mm()
        image = np.asarray(stored, dtype=float) * info.rescale_slope + info.rescale_intercept
        given = sidecar.get("pixel_mm")
        if given is not None and pixel_mm is not None and abs(given - pixel_mm) > 1e-6:
            raise InputError(grid_path, f"pixel_mm {given:g} but the DICOM's pixel "
                             f"spacing is {pixel_mm:g} mm", "remove pixel_mm from the sidecar",
                             field="pixel_mm")
        pixel_mm = pixel_mm if pixel_mm is not None else given
    else:
        image = _read_tiff(path) * sidecar.get("rescale_slope", 1.0) + sidecar.get(
            "rescale_intercept", 0.0)
        pixel_mm = sidecar.get("pixel_mm")
    if pixel_mm is None:
        raise InputError(grid_path, "no pixel size for the image",
                         'write {"pixel_mm": ..., "c0": ..., "r0": ...} beside it',
                         field="pixel_mm")
    rows, cols = image.shape
    origin = []
    for key, centre in (("c0", (cols - 1) / 2.0), ("r0", (rows - 1) / 2.0)):
        if key in sidecar:
            origin.append(sidecar[key])
        else:
            origin.append(centre)
            notes.append(f"{key} not given: detector origin taken at the image centre")
    return Radiograph(image, float(pixel_mm), origin[0], origin[1], path, tuple(notes))


def _read_sidecar(path: Path) -> dict[str, float]:
    if not path.is_file():
        return {}
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise InputError(path, f"cannot read as JSON ({type(exc).__name__})",
                         'write {"pixel_mm": ..., "c0": ..., "r0": ...}') from None
    if not isinstance(doc, dict):
        raise InputError(path, "expected a JSON object", 'write {"pixel_mm": ..., "c0": ...}')
    out = {}
    for key in ("pixel_mm", "c0", "r0", "rescale_slope", "rescale_intercept"):
        if key not in doc:
            continue
        value = doc[key]
        positive = key in ("pixel_mm", "rescale_slope")
        is_number = not isinstance(value, bool) and isinstance(value, (int, float))
        if not is_number or not np.isfinite(value) or (positive and value <= 0):
            kind = "a finite positive number" if positive else "a finite number"
            raise InputError(path, f"{key} must be {kind}, got {value!r}",
                             f"fix {key} in the sidecar", field=key)
        out[key] = float(value)
    return out


def _read_tiff(path: Path) -> FloatArray:
    import tifffile

    try:
        image = np.asarray(tifffile.imread(path), dtype=float)
    except Exception as exc:
        raise InputError(path, f"cannot read as TIFF ({type(exc).__name__})",
                         "write the radiograph as a single-page greyscale TIFF") from None
    if image.ndim != 2:
        raise InputError(path, f"expected one 2-D greyscale image, got {image.ndim} dims",
                         "write the radiograph as a single-page greyscale TIFF")
    return image
