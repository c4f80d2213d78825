"""EOS DICOM images (optional extra ``kneepipe[dicom]``, pydicom): pixel spacing, distances, image.

Only these attributes are ever read from a file, by keyword (an allow-list):

===============================  ===========  =================================================
keyword                          tag          use
===============================  ===========  =================================================
``PixelSpacing``                 (0028,0030)  row, column pitch (mm); for EOS referred to the
                                              isocentre plane (kneepipe.geometry.projection)
``ImagerPixelSpacing``           (0018,1164)  row, column pitch at the detector (mm)
``DistanceSourceToIsocenter``    (0018,9402)  f, source-to-isocentre distance (mm)
``DistanceSourceToDetector``     (0018,1110)  D, source-to-detector distance (mm)
``Rows``, ``Columns``            (0028,0010/0011)  image size
``RescaleSlope``, ``RescaleIntercept``  (0028,1053/1052)  what a stored value means
``PixelData``                    (7FE0,0010)  the image (only when asked for)
===============================  ===========  =================================================

Privacy: patient-identifying attributes (PatientName, PatientID, PatientBirthDate, ...) are never
accessed, so they cannot reach an output, a report or a log. Error messages name the file and the
failing attribute's keyword but never quote values from the file or pydicom's own exception text
(which may contain element values). :meth:`EosDicomInfo.to_dict` holds only the fields above.
"""

from __future__ import annotations

import logging
import math
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ..errors import InputError

log = logging.getLogger(__name__)

ALLOWED_KEYWORDS = ("PixelSpacing", "ImagerPixelSpacing", "DistanceSourceToIsocenter",
                    "DistanceSourceToDetector", "Rows", "Columns", "RescaleSlope",
                    "RescaleIntercept")


def has_pydicom() -> bool:
    """True when the optional pydicom dependency is installed.

    Returns
    -------
    bool
        Whether ``import pydicom`` succeeds.
    """
    try:
        import pydicom  # noqa: F401
    except ImportError:
        return False
    return True


@dataclass(frozen=True)
class EosDicomInfo:
    """Geometry read from one EOS DICOM file (no patient data).

    Attributes
    ----------
    source : str
        File name.
    rows, columns : int or None
        Image size (pixels).
    pixel_spacing_mm : tuple of 2 float or None
        ``PixelSpacing`` (row pitch, column pitch), mm.
    imager_pixel_spacing_mm : tuple of 2 float or None
        ``ImagerPixelSpacing`` (row pitch, column pitch) at the detector, mm.
    source_isocentre_mm : float or None
        ``DistanceSourceToIsocenter`` f, mm.
    source_detector_mm : float or None
        ``DistanceSourceToDetector`` D, mm.
    rescale_slope, rescale_intercept : float
        ``RescaleSlope`` / ``RescaleIntercept`` (value = stored * slope + intercept; 1 and 0
        when absent).
    """

    source: str
    rows: int | None
    columns: int | None
    pixel_spacing_mm: tuple[float, float] | None
    imager_pixel_spacing_mm: tuple[float, float] | None
    source_isocentre_mm: float | None
    source_detector_mm: float | None
    rescale_slope: float = 1.0
    rescale_intercept: float = 0.0

    def isocentre_pixel_mm(self) -> float | None:
        """Horizontal pixel pitch at the isocentre plane (mm), or None when unknown.

        ``PixelSpacing`` when present (EOS stores it at the isocentre plane); else
        ``ImagerPixelSpacing * f / D`` when both distances are known.
        """
        if self.pixel_spacing_mm is not None:
            return self.pixel_spacing_mm[1]
        if (self.imager_pixel_spacing_mm is not None and self.source_isocentre_mm
                and self.source_detector_mm):
            return (self.imager_pixel_spacing_mm[1] * self.source_isocentre_mm
                    / self.source_detector_mm)
        return None

    def to_dict(self) -> dict[str, Any]:
        """JSON-able dict of the allow-listed geometry only."""
        return {
            "source": self.source, "rows": self.rows, "columns": self.columns,
            "pixel_spacing_mm": (None if self.pixel_spacing_mm is None
                                 else list(self.pixel_spacing_mm)),
            "imager_pixel_spacing_mm": (None if self.imager_pixel_spacing_mm is None
                                        else list(self.imager_pixel_spacing_mm)),
            "source_isocentre_mm": self.source_isocentre_mm,
            "source_detector_mm": self.source_detector_mm,
            "isocentre_pixel_mm": self.isocentre_pixel_mm(),
        }


def read_eos_dicom(path: str | Path, *, with_image: bool = False
                   ) -> tuple[EosDicomInfo, NDArray | None]:
    """Read the geometry (and optionally the image) of an EOS DICOM file.

    Parameters
    ----------
    path : str or Path
    with_image : bool, keyword-only
        Also decode the pixel data.

    Returns
    -------
    info : EosDicomInfo
    image : (rows, columns) ndarray or None
        Stored pixel values, row 0 at the top (None unless ``with_image``).

    Raises
    ------
    InputError
        pydicom missing, not a DICOM file, unreadable or invalid geometry attributes.
    """
    path = Path(path)
    try:
        import pydicom
    except ImportError:
        raise InputError(path, "reading DICOM needs the optional pydicom package",
                         "pip install 'kneepipe[dicom]'") from None
    # pydicom's warnings may quote element values (a patient name with a bad VR): silence them
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        try:
            ds = pydicom.dcmread(str(path), stop_before_pixels=not with_image)
        except Exception as exc:  # never echo pydicom's text: it may quote element values
            raise InputError(path, f"cannot read as DICOM ({type(exc).__name__})",
                             "check that the file is a complete DICOM image") from None
        values: dict[str, Any] = {}
        for kw in ALLOWED_KEYWORDS:
            try:
                values[kw] = ds.get(kw, None)
            except Exception:
                raise InputError(path, f"attribute {kw} cannot be decoded",
                                 "re-export the image from the EOS workstation",
                                 field=kw) from None
    info = EosDicomInfo(
        source=path.name,
        rows=_int_or_none(path, values["Rows"], "Rows"),
        columns=_int_or_none(path, values["Columns"], "Columns"),
        pixel_spacing_mm=_pair(path, values["PixelSpacing"], "PixelSpacing"),
        imager_pixel_spacing_mm=_pair(path, values["ImagerPixelSpacing"], "ImagerPixelSpacing"),
        source_isocentre_mm=_positive(path, values["DistanceSourceToIsocenter"],
                                      "DistanceSourceToIsocenter"),
        source_detector_mm=_positive(path, values["DistanceSourceToDetector"],
                                     "DistanceSourceToDetector"),
        rescale_slope=_number(path, values["RescaleSlope"], "RescaleSlope", 1.0),
        rescale_intercept=_number(path, values["RescaleIntercept"], "RescaleIntercept", 0.0),
    )
    if info.rows is None or info.columns is None or (
        info.pixel_spacing_mm is None and info.imager_pixel_spacing_mm is None
    ):
        absent = [k for k, v in (("Rows", info.rows), ("Columns", info.columns)) if v is None]
        if info.pixel_spacing_mm is None and info.imager_pixel_spacing_mm is None:
            absent.append("PixelSpacing or ImagerPixelSpacing")
        raise InputError(
            path,
            f"not an image: no {', '.join(absent)} (a DICOM marker alone does not make an EOS "
            "radiograph)",
            "export the EOS image as DICOM from the workstation, or remove the file (the study's "
            "imaging.<view>.pixel_mm is then used)",
            field=absent[0].split()[0],
        )
    image = None
    if with_image:
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                image = np.asarray(ds.pixel_array)
        except Exception:
            raise InputError(path, "the pixel data cannot be decoded",
                             "export the image uncompressed or install the pydicom pixel "
                             "handlers", field="PixelData") from None
        if image.ndim != 2:
            raise InputError(path, f"expected one 2-D image, got pixel data of {image.ndim} dims",
                             "export one frame per file", field="PixelData")
    log.debug("DICOM geometry of %s: %s", path.name, info.to_dict())
    return info, image


def _positive(path: Path, value: Any, kw: str) -> float | None:
    if value is None or value == "":
        return None
    try:
        x = float(value)
    except (TypeError, ValueError):
        raise InputError(path, f"{kw} is not a number", "fix the DICOM header", field=kw) from None
    if not (math.isfinite(x) and x > 0):
        raise InputError(path, f"{kw} must be positive", "fix the DICOM header", field=kw)
    return x


def _number(path: Path, value: Any, kw: str, default: float) -> float:
    """A finite number, or ``default`` when the attribute is absent."""
    if value is None or value == "":
        return default
    try:
        number = float(value)
    except (TypeError, ValueError):
        raise InputError(path, f"{kw} is not a number", "re-export the image", field=kw) from None
    if not math.isfinite(number) or (kw == "RescaleSlope" and number == 0):
        raise InputError(path, f"{kw} must be a finite (non-zero) number", "re-export the image",
                         field=kw)
    return number


def _int_or_none(path: Path, value: Any, kw: str) -> int | None:
    if value is None or value == "":
        return None
    try:
        return int(value)
    except (TypeError, ValueError):
        raise InputError(path, f"{kw} is not an integer", "fix the DICOM header",
                         field=kw) from None


def _pair(path: Path, value: Any, kw: str) -> tuple[float, float] | None:
    if value is None or value == "":
        return None
    try:
        items = [float(v) for v in value]
    except (TypeError, ValueError):
        raise InputError(path, f"{kw} is not a pair of numbers", "fix the DICOM header",
                         field=kw) from None
    if len(items) != 2 or not all(math.isfinite(v) and v > 0 for v in items):
        raise InputError(path, f"{kw} must be two positive numbers", "fix the DICOM header",
                         field=kw)
    return (items[0], items[1])


def write_eos_dicom(
    path: str | Path,
    pixels: NDArray[np.uint16],
    *,
    pixel_mm: float,
    source_isocentre_mm: float,
    source_detector_mm: float,
    rescale_slope: float = 1.0,
    rescale_intercept: float = 0.0,
    description: str = "kneepipe synthetic EOS radiograph",
) -> Path:
    """Write a 16-bit EOS-like radiograph as a DICOM DX image (atomically).

    Parameters
    ----------
    path : str or Path
    pixels : (rows, columns) uint16
        Stored values, row 0 at the top.
    pixel_mm : float
        Pitch at the isocentre plane (``PixelSpacing``); ``ImagerPixelSpacing`` is written as
        ``pixel_mm * D / f`` (the detector-plane pitch), so either reading gives ``pixel_mm``.
    source_isocentre_mm, source_detector_mm : float
        f and D (``DistanceSourceToIsocenter``, ``DistanceSourceToDetector``).
    rescale_slope, rescale_intercept : float
        ``RescaleSlope`` / ``RescaleIntercept``: what a stored value means.
    description : str
        ``SeriesDescription``. No patient attribute is written.

    Returns
    -------
    Path
        ``path``.

    Raises
    ------
    InputError
        pydicom missing (with the fix).
    """
    try:
        from pydicom.dataset import Dataset, FileMetaDataset
        from pydicom.uid import ExplicitVRLittleEndian, generate_uid
    except ImportError as exc:
        raise InputError(path, "writing DICOM needs pydicom",
                         'pip install "kneepipe[dicom]"') from exc
    from io import BytesIO

    from .atomic import write_bytes

    image = np.ascontiguousarray(pixels, dtype=np.uint16)
    meta = FileMetaDataset()
    meta.MediaStorageSOPClassUID = "1.2.840.10008.5.1.4.1.1.1.1"  # digital X-ray, presentation
    meta.MediaStorageSOPInstanceUID = generate_uid()
    meta.TransferSyntaxUID = ExplicitVRLittleEndian
    ds = Dataset()
    ds.file_meta = meta
    ds.SOPClassUID = meta.MediaStorageSOPClassUID
    ds.SOPInstanceUID = meta.MediaStorageSOPInstanceUID
    ds.Modality = "DX"
    ds.SeriesDescription = description
    ds.PixelSpacing = [float(pixel_mm), float(pixel_mm)]
    imager = float(pixel_mm) * source_detector_mm / source_isocentre_mm
    ds.ImagerPixelSpacing = [imager, imager]
    ds.DistanceSourceToIsocenter = float(source_isocentre_mm)
    ds.DistanceSourceToDetector = float(source_detector_mm)
    ds.RescaleSlope = float(rescale_slope)
    ds.RescaleIntercept = float(rescale_intercept)
    ds.Rows, ds.Columns = image.shape
    ds.SamplesPerPixel = 1
    ds.PhotometricInterpretation = "MONOCHROME2"
    ds.BitsAllocated = 16
    ds.BitsStored = 16
    ds.HighBit = 15
    ds.PixelRepresentation = 0
    ds.PixelData = image.tobytes()
    buffer = BytesIO()
    ds.save_as(buffer, enforce_file_format=True)
    return write_bytes(path, buffer.getvalue())
