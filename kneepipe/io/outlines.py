"""EOS bone outlines: CSV, JSON polylines or binary mask images -> polylines in detector mm.

Every outline comes out as one or more polylines of ``(u, v)`` detector coordinates in mm referred
to the isocentre plane (:mod:`kneepipe.geometry.projection`): ``u`` horizontal (world +y in the
frontal view, world +x in the lateral view), ``v`` up (world z). It is then checked and resampled
to a uniform arc spacing (study.yaml ``import.outline_spacing_mm``).

Formats
-------
CSV (``<view>_<bone>.csv``), one point per row, a header row naming the columns (case-insensitive,
lines starting with ``#`` are comments):

* ``u_mm, v_mm`` -- detector mm; or ``u_px, v_px`` -- the same coordinates counted in pixels
  (``u_mm = u_px * pixel_mm``; same origin and directions, v up), with the pixel size from an
  optional ``pixel_mm`` column (one value for the whole file) or else the study's
  ``imaging.<view>.pixel_mm``;
* optional ``polyline``: an id per row; rows with the same id form one polyline (ids in order of
  first appearance, rows in file order), for outlines traced in several pieces;
* optional ``closed``: ``true``/``false`` (or ``1``/``0``, ``yes``/``no``), the same on every row.
  Default: open.

JSON (``<view>_<bone>.json``, docs/formats.md)::

    {"view": "frontal", "bone": "femur", "pose": "EOS_0", "units": "mm",
     "frame": "detector_isocentre", "closed": false, "polylines": [[[u, v], ...], ...]}

``units`` is ``"mm"`` or ``"px"`` (then ``"pixel_mm"`` gives the pixel size, else the study's);
``view``, ``bone`` and ``pose`` are optional but must match the file's place when given.

Binary mask images (``<view>_<bone>.png`` / ``.tif`` / ``.tiff``): background 0, bone any one
nonzero value (at most two distinct values; colour images are converted to grey). The boundary of
each connected bone region (8-connected, holes filled) is traced with
:func:`skimage.measure.find_contours` at level 0.5; regions smaller than 1 % of the largest are
dropped as specks (recorded in the notes). Mask outlines are closed.

Pixel convention: array index ``(row, col)`` is the CENTRE of a pixel; row 0 is the top row of the
image, col 0 the left column. With ``(c0, r0)`` the (possibly fractional) column and row of the
detector origin ``u = v = 0``::

    u_mm = (col - c0) * pixel_mm          v_mm = (r0 - row) * pixel_mm

(the inverse of ``col = u / pixel_mm + c0``, ``row = r0 - v / pixel_mm`` in
:mod:`kneepipe.geometry.projection`). ``pixel_mm``, ``c0`` and ``r0`` come from an optional
sidecar ``<view>_<bone>.mask.json`` beside the image (the name avoids the outline JSON
``<view>_<bone>.json``)::

    {"pixel_mm": 0.179, "c0": 511.5, "r0": 1023.5}

All keys are optional: ``pixel_mm`` defaults to ``import.mask_pixel_mm`` and then to
``imaging.<view>.pixel_mm``; ``c0`` and ``r0`` default to the image centre ``((n_cols - 1) / 2,
(n_rows - 1) / 2)`` (recorded in the notes: the absolute position then depends on that guess).

Checks (each an :class:`~kneepipe.errors.InputError` naming the file): unreadable or garbage file,
NaN/inf, a polyline with fewer than :data:`MIN_POINTS` points as traced (consecutive duplicates
removed), a polyline that crosses or touches itself (shapely ``is_simple``; for closed polylines
the closing segment counts). A closed polyline is stored without repeating its first point.
"""

from __future__ import annotations

import csv
import io
import math
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ..errors import InputError
from ._schema import parse_json

MIN_POINTS = 10
#: Refuse outlines that would resample to more points than this (a unit error, not a bone).
MAX_RESAMPLED_POINTS = 200_000
#: Largest plausible |u| or |v| (mm): EOS detectors are under 1 m wide and 2 m tall.
MAX_ABS_MM = 1e5
IMAGE_SUFFIXES = (".png", ".tif", ".tiff")
_TRUE = {"true", "1", "yes", "y", "t"}
_FALSE = {"false", "0", "no", "n", "f", ""}


@dataclass
class Outline:
    """One bone's outline in one view and pose.

    Attributes
    ----------
    polylines_mm : list of (n_i, 2) float ndarray
        Detector ``(u, v)`` mm at the isocentre plane; closed polylines do not repeat the first
        point.
    closed : bool
        Whether every polyline is a closed loop.
    source : str
        File name.
    units : str
        Units of the file (``"mm"``, ``"px"`` or ``"mask"``).
    pixel_mm : float or None
        Pixel size used for px or mask input.
    notes : list of str
        Remarks for the import report (defaults used, specks dropped, ...).
    """

    polylines_mm: list[NDArray[np.float64]]
    closed: bool
    source: str
    units: str
    pixel_mm: float | None = None
    notes: list[str] = field(default_factory=list)

    @property
    def n_points(self) -> int:
        return int(sum(len(p) for p in self.polylines_mm))

    def to_canonical(self) -> dict[str, Any]:
        """Entry of ``import/<subject>/outlines.json``."""
        return {"closed": self.closed,
                "polylines": [np.round(p, 6).tolist() for p in self.polylines_mm],
                "source": self.source}

    def mirrored_v(self) -> Outline:
        """The outline with ``v -> -v`` (world z mirrored; see kneepipe.stages.import_)."""
        return Outline([p * np.array([1.0, -1.0]) for p in self.polylines_mm], self.closed,
                       self.source, self.units, self.pixel_mm, list(self.notes))


# ------------------------------------------------------------------------------------------
# public API
# ------------------------------------------------------------------------------------------
def read_outline(
    path: str | Path, *, default_pixel_mm: float | None = None,
    mask_pixel_mm: float | None = None, spacing_mm: float | None = None,
    view: str | None = None, bone: str | None = None, pose: str | None = None,
) -> Outline:
    """Read, check and (optionally) resample one outline file.

    Parameters
    ----------
    path : str or Path
        ``.csv``, ``.json``, ``.png``, ``.tif`` or ``.tiff`` (see the module docstring).
    default_pixel_mm : float or None, keyword-only
        Pixel size (mm) when a px file or mask does not give one (study
        ``imaging.<view>.pixel_mm``).
    mask_pixel_mm : float or None, keyword-only
        Pixel size for mask images (study ``import.mask_pixel_mm``), before ``default_pixel_mm``.
    spacing_mm : float or None, keyword-only
        Resample every polyline to this arc spacing (mm); None keeps the points as read.
    view, bone, pose : str or None, keyword-only
        Expected place of the file; a JSON naming another view, bone or pose is refused.

    Returns
    -------
    Outline

    Raises
    ------
    InputError
        Any unreadable, malformed or invalid outline.
    """
    path = Path(path)
    sfx = path.suffix.lower()
    if sfx == ".csv":
        outline = _read_csv(path, default_pixel_mm)
    elif sfx == ".json":
        outline = _outline_from_json(
            path, default_pixel_mm, {"view": view, "bone": bone, "pose": pose}
        )
    elif sfx in IMAGE_SUFFIXES:
        px = mask_pixel_mm if mask_pixel_mm is not None else default_pixel_mm
        outline = _read_mask(path, px)
    else:
        raise InputError(path, f"unsupported outline format {path.suffix!r}",
                         "give the outline as .csv, .json, .png or .tif")
    checked = [check_polyline(p, outline.closed, source=path, index=i)
               for i, p in enumerate(outline.polylines_mm)]
    outline.polylines_mm = checked
    if spacing_mm is not None:
        for i, p in enumerate(checked):
            length = float(np.sum(np.hypot(*np.diff(p, axis=0).T)))
            if not math.isfinite(length) or length / spacing_mm > MAX_RESAMPLED_POINTS:
                raise InputError(path, f"polyline {i} is {length:.4g} mm long: implausible for a "
                                 "bone outline (wrong units or pixel size?)",
                                 "give the outline in detector mm, or pixels with the right "
                                 "pixel_mm")
        resampled = [resample_polyline(p, spacing_mm, closed=outline.closed) for p in checked]
        for i, p in enumerate(resampled):
            if len(p) >= 3 and not _is_simple(p, outline.closed):
                raise InputError(path, f"polyline {i} crosses itself after resampling at "
                                 f"{spacing_mm:g} mm (two stretches lie closer than that)",
                                 "lower import.outline_spacing_mm or re-trace the outline")
        outline.polylines_mm = resampled
    return outline


def check_polyline(points_mm: NDArray, closed: bool, *, source: str | Path, index: int = 0
                   ) -> NDArray[np.float64]:
    """Validate one polyline and return it cleaned.

    Parameters
    ----------
    points_mm : (n, 2) float
        Detector ``(u, v)`` mm.
    closed : bool
        Closed loop (a repeated last point equal to the first is dropped).
    source : str or Path
        File named in errors.
    index : int
        Polyline number named in errors.

    Returns
    -------
    (m, 2) float ndarray
        The points without consecutive duplicates (and without a repeated closing point).

    Raises
    ------
    InputError
        NaN/inf, fewer than :data:`MIN_POINTS` points, or self-intersection.
    """
    p = np.asarray(points_mm, dtype=float)
    label = f"polyline {index}"
    if p.ndim != 2 or p.shape[1] != 2:
        raise InputError(source, f"{label}: expected (u, v) pairs, got shape {p.shape}",
                         "give each point as two numbers")
    if not np.all(np.isfinite(p)):
        raise InputError(source, f"{label}: NaN or infinite coordinates",
                         "remove or re-trace the missing points")
    if len(p) and np.abs(p).max() > MAX_ABS_MM:
        raise InputError(source, f"{label}: coordinates reach {np.abs(p).max():.3g} mm, far "
                         "outside any X-ray detector", "check the units or the pixel size")
    if len(p) > 1:
        keep = np.ones(len(p), dtype=bool)
        keep[1:] = np.any(np.diff(p, axis=0) != 0, axis=1)
        p = p[keep]
    if closed and len(p) > 1 and np.array_equal(p[0], p[-1]):
        p = p[:-1]
    if len(p) < MIN_POINTS:
        raise InputError(source, f"{label}: only {len(p)} distinct points (at least {MIN_POINTS} "
                         "needed)", "trace the outline with more points")
    if not _is_simple(p, closed):
        raise InputError(source, f"{label}: the outline crosses or touches itself",
                         "re-trace the outline so that it does not self-intersect")
    return p


def resample_polyline(points_mm: NDArray, spacing_mm: float, *, closed: bool
                      ) -> NDArray[np.float64]:
    """Resample a polyline to uniform arc-length spacing.

    Parameters
    ----------
    points_mm : (n, 2) float
        Polyline vertices (mm); a closed loop without its repeated first point.
    spacing_mm : float
        Target spacing along the curve (mm); the actual spacing is ``L / round(L / spacing_mm)``.
    closed : keyword-only bool
        Include the closing segment; the result then does not repeat its first point.

    Returns
    -------
    (m, 2) float ndarray
        Open: first and last points kept exactly. Closed: starts at the first input point.
    """
    if not spacing_mm > 0:
        raise ValueError(f"spacing_mm must be positive, got {spacing_mm}")
    p = np.asarray(points_mm, dtype=float)
    if closed:
        p = np.vstack([p, p[:1]])
    seg = np.linalg.norm(np.diff(p, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    length = s[-1]
    n_seg = max(round(length / spacing_mm), 3 if closed else 1)
    s_new = np.linspace(0.0, length, n_seg + 1)
    if closed:
        s_new = s_new[:-1]
    return np.column_stack([np.interp(s_new, s, p[:, 0]), np.interp(s_new, s, p[:, 1])])


def mask_sidecar_path(mask_path: str | Path) -> Path:
    """``<view>_<bone>.mask.json`` beside a mask image ``<view>_<bone>.png|.tif|.tiff``.

    Parameters
    ----------
    mask_path : str or Path
        The mask image.

    Returns
    -------
    Path
        The sidecar's path (it may not exist).
    """
    mask_path = Path(mask_path)
    return mask_path.with_name(mask_path.stem + ".mask.json")


def outline_from_mask(mask: NDArray, *, pixel_mm: float, c0: float, r0: float
                      ) -> tuple[list[NDArray[np.float64]], list[str]]:
    """Trace the boundary of a binary mask into detector-mm polylines (closed).

    Parameters
    ----------
    mask : (n_rows, n_cols) bool
        True on bone pixels; ``mask[row, col]``, row 0 at the top.
    pixel_mm : float
        Pixel size at the isocentre plane (mm).
    c0, r0 : float
        Column and row (pixel-centre convention) of the detector origin ``u = v = 0``.

    Returns
    -------
    polylines_mm : list of (n, 2) float ndarray
        One closed boundary per retained region, ``(u, v)`` mm, no repeated closing point.
    notes : list of str
    """
    from scipy import ndimage
    from skimage.measure import find_contours, label

    notes: list[str] = []
    mask = np.asarray(mask, dtype=bool)
    rows_any, cols_any = np.flatnonzero(mask.any(axis=1)), np.flatnonzero(mask.any(axis=0))
    if len(rows_any) == 0:
        return [], notes
    if mask[0, :].any() or mask[-1, :].any() or mask[:, 0].any() or mask[:, -1].any():
        notes.append("the mask touches the image border: the outline runs along it there")
    # work on the bounding box of the bone pixels (EOS images are ~8 Mpx, a bone a few %)
    r_lo, c_lo = rows_any[0], cols_any[0]
    mask = mask[r_lo:rows_any[-1] + 1, c_lo:cols_any[-1] + 1]
    regions = label(mask, connectivity=2)
    areas = np.bincount(regions.ravel())[1:]
    if len(areas) == 0:
        return [], notes
    keep = [i + 1 for i, a in enumerate(areas) if a >= 0.01 * areas.max()]
    n_drop = len(areas) - len(keep)
    if n_drop:
        notes.append(f"dropped {n_drop} specks smaller than 1% of the largest region")
    polylines = []
    for region in keep:
        filled = ndimage.binary_fill_holes(regions == region)
        padded = np.pad(filled, 1).astype(np.float64)
        contours = find_contours(padded, 0.5, fully_connected="high")
        # (row, col) pixel centres of the full image: undo the padding and the crop
        rc = max(contours, key=len) - 1.0 + np.array([r_lo, c_lo], dtype=float)
        if len(rc) > 1 and np.array_equal(rc[0], rc[-1]):
            rc = rc[:-1]
        u = (rc[:, 1] - c0) * pixel_mm
        v = (r0 - rc[:, 0]) * pixel_mm
        polylines.append(np.column_stack([u, v]))
    return polylines, notes


# ------------------------------------------------------------------------------------------
# readers
# ------------------------------------------------------------------------------------------
def _read_text(path: Path) -> str:
    try:
        return path.read_bytes().decode("utf-8-sig")
    except OSError as exc:
        raise InputError(path, f"cannot read the file ({exc.strerror or exc})",
                         "check that the file exists and is readable") from None
    except UnicodeDecodeError:
        raise InputError(path, "not a text file (not UTF-8)",
                         "save the outline as UTF-8 text") from None


def _positive(value: Any, path: Path, name: str) -> float:
    try:
        x = float(value)
    except (TypeError, ValueError):
        raise InputError(path, f"{name} must be a number, got {value!r}", f"give {name} in mm",
                         field=name) from None
    if not (math.isfinite(x) and x > 0):
        raise InputError(path, f"{name} must be a positive number, got {value!r}",
                         f"give {name} in mm", field=name)
    return x


def _pixel_size(path: Path, given: Any, default: float | None) -> float:
    if given is not None:
        return _positive(given, path, "pixel_mm")
    if default is None:
        raise InputError(path, "outline in pixels but no pixel size is known",
                         "add pixel_mm to the file or set imaging.<view>.pixel_mm", "pixel_mm")
    return _positive(default, path, "pixel_mm")


def _read_csv(path: Path, default_pixel_mm: float | None) -> Outline:
    text = _read_text(path)
    lines = [ln for ln in text.splitlines() if ln.strip() and not ln.lstrip().startswith("#")]
    if not lines:
        raise InputError(path, "empty outline CSV", "write a header (u_mm,v_mm) and the points")
    try:
        rows = list(csv.reader(io.StringIO("\n".join(lines))))
    except csv.Error as exc:
        raise InputError(path, f"not a valid CSV file ({exc})", "save the outline as CSV") from None
    header = [h.strip().lower() for h in rows[0]]
    if "u_mm" in header and "v_mm" in header:
        cu, cv, units = header.index("u_mm"), header.index("v_mm"), "mm"
    elif "u_px" in header and "v_px" in header:
        cu, cv, units = header.index("u_px"), header.index("v_px"), "px"
    else:
        raise InputError(path, f"no coordinate columns: header is {rows[0][:6]}",
                         "name the columns u_mm,v_mm (or u_px,v_px with a pixel size)",
                         field="header")
    c_poly = header.index("polyline") if "polyline" in header else None
    c_closed = header.index("closed") if "closed" in header else None
    c_pix = header.index("pixel_mm") if "pixel_mm" in header else None
    groups: dict[str, list[tuple[float, float]]] = {}
    closed_values: set[bool] = set()
    pix_values: set[str] = set()
    for n, row in enumerate(rows[1:], start=2):
        if len(row) != len(header):
            raise InputError(path, f"row {n} has {len(row)} fields, the header {len(header)}",
                             "give every row the same columns", field=f"row {n}")
        try:
            u, v = float(row[cu]), float(row[cv])
        except ValueError:
            raise InputError(path, f"row {n}: coordinates {row[cu]!r}, {row[cv]!r} are not "
                             "numbers", "fix or remove the row", field=f"row {n}") from None
        key = row[c_poly].strip() if c_poly is not None else "0"
        groups.setdefault(key, []).append((u, v))
        if c_closed is not None:
            val = row[c_closed].strip().lower()
            if val in _TRUE:
                closed_values.add(True)
            elif val in _FALSE:
                closed_values.add(False)
            else:
                raise InputError(path, f"row {n}: closed must be true or false, got {val!r}",
                                 "use true/false", field="closed")
        if c_pix is not None:
            pix_values.add(row[c_pix].strip())
    if not groups:
        raise InputError(path, "the CSV holds a header but no points", "add the outline points")
    if len(closed_values) > 1:
        raise InputError(path, "the closed column mixes true and false",
                         "an outline is either closed or open: use one value", field="closed")
    closed = closed_values.pop() if closed_values else False
    pixel_mm = None
    polylines = [np.asarray(g, dtype=float) for g in groups.values()]
    if units == "px":
        if len(pix_values) > 1:
            raise InputError(path, "the pixel_mm column has several values",
                             "use one pixel size per file", field="pixel_mm")
        pixel_mm = _pixel_size(path, pix_values.pop() if pix_values else None, default_pixel_mm)
        with np.errstate(over="ignore"):  # absurd pixel values: inf, refused below
            polylines = [p * pixel_mm for p in polylines]
    return Outline(polylines, closed, path.name, units, pixel_mm)


def _outline_from_json(
    path: Path, default_pixel_mm: float | None, expected: dict[str, str | None]
) -> Outline:
    doc = parse_json(path, _read_text(path))
    if not isinstance(doc, dict):
        raise InputError(path, "expected a JSON object with 'polylines'",
                         'write {"units": "mm", "closed": false, "polylines": [[[u, v], ...]]}')
    for key, want in expected.items():
        got = doc.get(key)
        if want is not None and got is not None and got != want:
            raise InputError(path, f"the file says {key} {got!r} but lies in the place of {want!r}",
                             "move the file or correct the field", field=key)
    frame = doc.get("frame", "detector_isocentre")
    if frame != "detector_isocentre":
        raise InputError(path, f"unsupported frame {frame!r}",
                         "give detector coordinates referred to the isocentre plane "
                         '("frame": "detector_isocentre")', field="frame")
    units = doc.get("units", "mm")
    if units not in ("mm", "px"):
        raise InputError(path, f"units must be 'mm' or 'px', got {units!r}",
                         'set "units": "mm" (or "px" with "pixel_mm")', field="units")
    closed = doc.get("closed", False)
    if not isinstance(closed, bool):
        raise InputError(path, f"closed must be true or false, got {closed!r}",
                         "use a JSON boolean", field="closed")
    raw = doc.get("polylines")
    if not isinstance(raw, list) or not raw:
        raise InputError(path, "missing or empty 'polylines'",
                         "give polylines as [[[u, v], ...], ...]", field="polylines")
    polylines = []
    for i, line in enumerate(raw):
        try:
            ok = isinstance(line, list) and all(
                isinstance(pt, list) and len(pt) == 2 and
                all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in pt)
                for pt in line)
            arr = np.asarray(line, dtype=float) if ok else None
        except (TypeError, ValueError, OverflowError):
            arr = None
        if arr is None or arr.ndim != 2 or arr.shape[1:] != (2,):
            raise InputError(path, f"polyline {i} is not a list of [u, v] number pairs",
                             "give polylines as [[[u, v], ...], ...]", field=f"polylines[{i}]")
        polylines.append(arr)
    pixel_mm = None
    if units == "px":
        pixel_mm = _pixel_size(path, doc.get("pixel_mm"), default_pixel_mm)
        polylines = [p * pixel_mm for p in polylines]
    return Outline(polylines, closed, path.name, units, pixel_mm)


def _read_mask(path: Path, default_pixel_mm: float | None) -> Outline:
    image = _read_image(path)
    notes: list[str] = []
    side = mask_sidecar_path(path)
    meta: dict[str, Any] = {}
    if side.is_file():
        meta = parse_json(side, _read_text(side))
        if not isinstance(meta, dict):
            raise InputError(side, "expected a JSON object",
                             'write {"pixel_mm": ..., "c0": ..., "r0": ...}')
    pixel_mm = _pixel_size(side if "pixel_mm" in meta else path, meta.get("pixel_mm"),
                           default_pixel_mm)
    n_rows, n_cols = image.shape
    origin = []
    for key, default in (("c0", (n_cols - 1) / 2.0), ("r0", (n_rows - 1) / 2.0)):
        if key in meta:
            try:
                val = float(meta[key])
            except (TypeError, ValueError):
                val = math.nan
            if not math.isfinite(val):
                raise InputError(side, f"{key} must be a number, got {meta[key]!r}",
                                 f"give {key} in pixels", field=key)
            origin.append(val)
        else:
            origin.append(default)
            notes.append(f"{key} not given: detector origin taken at the image centre")
    if image.dtype.kind in "ub" and image.dtype.itemsize <= 2:
        uniq = np.flatnonzero(np.bincount(image.ravel().astype(np.int64)))
    else:
        uniq = np.unique(image)
    if len(uniq) > 2:
        raise InputError(path, f"not a binary mask: {len(uniq)} distinct pixel values",
                         "save the mask with two values (0 background, nonzero bone)")
    if len(uniq) == 1:
        what = "no bone pixels" if uniq[0] == 0 else "no background pixels"
        raise InputError(path, f"the mask has {what}", "save a mask of the bone's silhouette")
    mask = image == uniq[1]
    polylines, more = outline_from_mask(mask, pixel_mm=pixel_mm, c0=origin[0], r0=origin[1])
    return Outline(polylines, True, path.name, "mask", pixel_mm, notes + more)


def _read_image(path: Path) -> NDArray:
    """Read a 2-D image as a (n_rows, n_cols) array (row 0 on top); colour -> grey."""
    from PIL import Image

    Image.MAX_IMAGE_PIXELS = 200_000_000  # refuse decompression bombs early
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # Pillow warns on corrupt metadata; we raise instead
            with Image.open(path) as img:
                img.load()
                if img.mode not in ("1", "L", "I", "I;16", "I;16B", "I;16L", "F"):
                    img = img.convert("L")
                arr = np.array(img)
    except Exception as exc:  # Pillow raises many kinds (OSError, SyntaxError, ...) on garbage
        raise InputError(path, f"cannot read the image ({type(exc).__name__}); the file is "
                         "corrupt, truncated or not a PNG/TIFF", "re-export the mask") from None
    if arr.ndim == 3:
        arr = arr.max(axis=2)
    if arr.ndim != 2 or min(arr.shape) < 1:
        raise InputError(path, f"expected a 2-D image, got shape {arr.shape}",
                         "save a single-channel mask")
    if arr.dtype.kind == "f" and not np.all(np.isfinite(arr)):
        raise InputError(path, "the image holds NaN or infinite values", "re-export the mask")
    return arr


def _is_simple(points: NDArray, closed: bool) -> bool:
    from shapely.geometry import LinearRing, LineString

    geom = LinearRing(points) if closed else LineString(points)
    return bool(geom.is_simple)
