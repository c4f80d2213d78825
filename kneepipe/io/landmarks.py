"""Landmark files: read JSON, CSV and 3D Slicer markups (.fcsv, .mrk.json); write canonical JSON.

Every reader returns ``{bone: {name: (3,) float}}`` in the bone's mesh frame (mm), a patch (several
points with one name) replaced by its mean. Names must be canonical
(:data:`kneepipe.kinematics.landmarks.LANDMARKS`); anything wrong with a file, including garbage
bytes, raises :class:`kneepipe.errors.InputError` naming the file, the field and the fix.

Formats (chosen by the file name)

``*.json`` (docs/formats.md)
    ``{"units": "mm", "landmarks": {"femur": {"medial_epicondyle": [x, y, z] or [[x, y, z], ...]},
    ...}, "source": {...}}``. ``units`` may be omitted (mm assumed) but if present must be ``"mm"``.
    ``source`` (canonical import output) is optional; :func:`read_landmark_file` returns it.
``*.csv``
    A header row with at least the columns ``bone,name,x_mm,y_mm,z_mm`` (any order, extra columns
    ignored), one point per row; several rows with the same bone and name form a patch.
``*.fcsv`` (3D Slicer markups fiducial list)
    ``#`` header lines, one of them ``# columns = id,x,y,z,...,label,...`` (the Slicer default
    order is assumed without it) and ``# CoordinateSystem = RAS|LPS|0|1`` (0 = RAS, 1 = LPS; RAS
    when absent). The ``label`` is ``bone.name`` or just ``name`` (the bone is inferred: canonical
    names are unique across bones). Repeated labels form a patch.
``*.mrk.json`` (3D Slicer markups JSON)
    ``{"markups": [{"coordinateSystem": "LPS", "controlPoints": [{"label": ..., "position":
    [x, y, z]}, ...]}, ...]}``, labels as for .fcsv.

Coordinates: Slicer files are returned in RAS, the frame Slicer displays and nibabel uses for
meshes built from NIfTI: the only conversion anywhere is that an LPS Slicer file has x and y
negated. JSON and CSV files are taken as they are, in the bone's mesh frame.
"""

from __future__ import annotations

import csv
import difflib
import io
import math
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from kneepipe.errors import InputError
from kneepipe.io._schema import parse_json
from kneepipe.io.atomic import write_json
from kneepipe.kinematics.landmarks import LANDMARKS, landmark_point

FloatArray = NDArray[np.float64]
Landmarks = dict[str, dict[str, FloatArray]]

SOURCES: tuple[str, ...] = ("file", "auto")
"""Valid values of the canonical file's ``source`` entries."""

_SLICER_COLUMNS = (
    "id,x,y,z,ow,ox,oy,oz,vis,sel,lock,label,desc,associatedNodeID".split(",")
)  # fmt: skip
_NAME_TO_BONE = {name: bone for bone, names in LANDMARKS.items() for name in names}

__all__ = ["SOURCES", "read_landmark_file", "read_landmarks", "write_landmarks"]


# ---------------------------------------------------------------------------------------------
# helpers
# ---------------------------------------------------------------------------------------------
def _did_you_mean(word: str, valid: list[str]) -> str:
    close = difflib.get_close_matches(word, valid, n=1, cutoff=0.6)
    if not close and word:  # abbreviations: "hip" -> "hip_centre"
        close = [v for v in valid if v.startswith(word) or word in v][:1]
    hint = f"did you mean {close[0]!r}? " if close else ""
    return f"{hint}valid: {', '.join(valid)}"


def _check_name(path: Path, bone: str, name: str, field: str) -> None:
    if bone not in LANDMARKS:
        raise InputError(
            path, f"unknown bone {bone!r}", _did_you_mean(str(bone), list(LANDMARKS)), field
        )
    if name not in LANDMARKS[bone]:
        raise InputError(
            path,
            f"unknown {bone} landmark {name!r}",
            _did_you_mean(str(name), list(LANDMARKS[bone])),
            field,
        )


def _number(value: Any, path: Path, field: str) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float | str):
        raise InputError(
            path, f"expected a number, got {value!r:.60}", "write mm as numbers", field
        )
    try:
        x = float(value)
    except (ValueError, OverflowError):
        raise InputError(
            path, f"not a number: {value!r:.60}", "write mm as numbers", field
        ) from None
    if not math.isfinite(x):
        raise InputError(path, f"non-finite coordinate {value!r:.60}", "use finite mm", field)
    return x


def _point(value: Any, path: Path, field: str) -> list[float]:
    if not isinstance(value, list | tuple) or len(value) != 3:
        raise InputError(path, "a point must be [x, y, z]", "write three numbers (mm)", field)
    return [_number(v, path, field) for v in value]


def _json_value(value: Any, path: Path, field: str) -> FloatArray:
    """A point [x, y, z] or a patch [[x, y, z], ...] -> (3,) mean."""
    if isinstance(value, list) and value and all(isinstance(v, list) for v in value):
        pts = [_point(v, path, field) for v in value]
    else:
        pts = [_point(value, path, field)]
    return _mean(pts, path, field)


def _mean(pts: list[list[float]], path: Path, field: str) -> FloatArray:
    with np.errstate(over="ignore", invalid="ignore"):
        try:
            return landmark_point(pts)
        except ValueError as exc:  # e.g. a patch whose mean overflows
            raise InputError(path, str(exc), "use coordinates in mm", field) from None


def _decode(path: Path) -> str:
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise InputError(
            path, f"cannot read the file: {exc.strerror or exc}", "check the path"
        ) from None
    try:
        text = data.decode("utf-8-sig")
    except UnicodeDecodeError:
        raise InputError(path, "not UTF-8 text", "save the landmark file as UTF-8 text") from None
    if "\x00" in text:
        raise InputError(path, "binary data (NUL bytes) in a text file", "save it as UTF-8 text")
    return text


def _group(
    path: Path, rows: list[tuple[str, str, list[float], str]]
) -> dict[str, dict[str, FloatArray]]:
    """(bone, name, point, field) rows -> patches -> means."""
    patches: dict[str, dict[str, list[list[float]]]] = {}
    fields: dict[tuple[str, str], str] = {}
    for bone, name, pt, field in rows:
        _check_name(path, bone, name, field)
        patches.setdefault(bone, {}).setdefault(name, []).append(pt)
        fields.setdefault((bone, name), field)
    return {
        b: {n: _mean(p, path, fields[(b, n)]) for n, p in d.items()} for b, d in patches.items()
    }


def _split_label(path: Path, label: str, field: str) -> tuple[str, str]:
    label = label.strip()
    if "." in label:
        bone, _, name = label.partition(".")
        return bone.strip(), name.strip()
    if label in _NAME_TO_BONE:
        return _NAME_TO_BONE[label], label
    raise InputError(
        path,
        f"label {label!r} is not a landmark name",
        "label control points 'bone.name' or 'name'; " + _did_you_mean(label, list(_NAME_TO_BONE)),
        field,
    )


def _coordinate_system(path: Path, value: Any, field: str) -> str:
    code = str(value).strip().upper()
    mapping = {"RAS": "RAS", "0": "RAS", "LPS": "LPS", "1": "LPS"}
    if code not in mapping:
        raise InputError(
            path, f"unknown coordinate system {value!r:.40}", "use RAS or LPS", field
        )  # fmt: skip
    return mapping[code]


def _to_ras(pt: list[float], system: str) -> list[float]:
    return [-pt[0], -pt[1], pt[2]] if system == "LPS" else pt


# ---------------------------------------------------------------------------------------------
# readers
# ---------------------------------------------------------------------------------------------
def _landmarks_from_json(path: Path) -> tuple[Landmarks, dict[str, dict[str, str]] | None]:
    doc = parse_json(path, _decode(path), "invalid JSON")
    if not isinstance(doc, dict):
        raise InputError(path, "the top level must be an object", 'write {"landmarks": {...}}')
    if "units" in doc and doc["units"] != "mm":
        raise InputError(
            path, f"units must be 'mm', got {doc['units']!r:.40}", "convert to mm", "units"
        )
    lms = doc.get("landmarks")
    if not isinstance(lms, dict):
        raise InputError(
            path, "missing or invalid 'landmarks' object",
            'write {"units": "mm", "landmarks": {"femur": {"medial_epicondyle": [x, y, z]}}}',
            "landmarks"
        )
    out: Landmarks = {}
    for bone, pts in lms.items():
        if bone not in LANDMARKS:
            _check_name(path, bone, "", f"landmarks.{bone}")
        if not isinstance(pts, dict):
            raise InputError(
                path, "expected {name: point}", 'write {"medial_epicondyle": [x, y, z], ...}',
                f"landmarks.{bone}"
            )
        for name, value in pts.items():
            field = f"landmarks.{bone}.{name}"
            _check_name(path, bone, name, field)
            out.setdefault(bone, {})[name] = _json_value(value, path, field)
    sources = None
    if "source" in doc:
        sources = _sources(path, doc["source"], out)
    return out, sources


def _sources(path: Path, src: Any, landmarks: Landmarks) -> dict[str, dict[str, str]]:
    if not isinstance(src, dict):
        raise InputError(
            path, "'source' must be an object", 'write {"femur": {"hip_centre": "file"}}', "source"
        )
    out: dict[str, dict[str, str]] = {}
    for bone, d in src.items():
        if not isinstance(d, dict):
            raise InputError(
                path, "expected {name: source}", 'write {"hip_centre": "file" | "auto"}',
                f"source.{bone}"
            )
        for name, s in d.items():
            field = f"source.{bone}.{name}"
            _check_name(path, bone, name, field)
            if s not in SOURCES:
                raise InputError(path, f"source must be one of {SOURCES}, got {s!r:.40}", "", field)
            out.setdefault(bone, {})[name] = s
    return out


def _read_csv(path: Path) -> Landmarks:
    text = _decode(path)
    try:
        rows = list(csv.reader(io.StringIO(text)))
    except csv.Error as exc:
        raise InputError(path, f"invalid CSV: {exc}", "write plain comma-separated rows") from None
    rows = [r for r in rows if any(c.strip() for c in r)]
    need = ["bone", "name", "x_mm", "y_mm", "z_mm"]
    if not rows:
        raise InputError(path, "empty file", f"write a header row {','.join(need)}")
    header = [c.strip() for c in rows[0]]
    missing = [c for c in need if c not in header]
    if missing:
        raise InputError(
            path, f"missing columns {missing}", f"the header needs {','.join(need)}", "header"
        )
    idx = [header.index(c) for c in need]
    out = []
    for line_no, r in enumerate(rows[1:], start=2):
        field = f"line {line_no}"
        if len(r) < len(header):
            raise InputError(
                path, f"{len(r)} values for {len(header)} columns", "fill every column", field
            )
        bone, name = r[idx[0]].strip(), r[idx[1]].strip()
        pt = [_number(r[i].strip(), path, field) for i in idx[2:]]
        out.append((bone, name, pt, field))
    return _group(path, out)


def _read_fcsv(path: Path) -> Landmarks:
    text = _decode(path)
    columns = list(_SLICER_COLUMNS)
    system = "RAS"
    data_lines: list[tuple[int, str]] = []
    for line_no, line in enumerate(text.splitlines(), start=1):
        s = line.strip()
        if not s:
            continue
        if s.startswith("#"):
            key, sep, value = s[1:].partition("=")
            key = key.strip().lower()
            if sep and key == "coordinatesystem":
                system = _coordinate_system(path, value, f"line {line_no}")
            elif sep and key == "columns":
                columns = [c.strip() for c in value.split(",")]
            continue
        data_lines.append((line_no, line))
    for c in ("x", "y", "z", "label"):
        if c not in columns:
            raise InputError(
                path, f"no {c!r} column in '# columns'", "export from Slicer again", "columns"
            )
    ix, iy, iz, il = (columns.index(c) for c in ("x", "y", "z", "label"))
    try:
        parsed = list(csv.reader(io.StringIO("\n".join(line for _, line in data_lines))))
    except csv.Error as exc:
        raise InputError(path, f"invalid CSV: {exc}", "export from Slicer again") from None
    out = []
    for (line_no, _), r in zip(data_lines, parsed, strict=False):
        field = f"line {line_no}"
        if len(r) <= max(ix, iy, iz, il):
            raise InputError(
                path, f"{len(r)} values, expected {len(columns)}", "export again", field
            )
        pt = _to_ras([_number(r[i].strip(), path, field) for i in (ix, iy, iz)], system)
        bone, name = _split_label(path, r[il], field)
        out.append((bone, name, pt, field))
    return _group(path, out)


def _read_mrk_json(path: Path) -> Landmarks:
    doc = parse_json(path, _decode(path), "invalid JSON")
    if not isinstance(doc, dict) or not isinstance(doc.get("markups"), list):
        raise InputError(
            path, "not a Slicer markups file", "expected {'markups': [...]}", "markups"
        )
    out = []
    for i, mk in enumerate(doc["markups"]):
        f_mk = f"markups[{i}]"
        if not isinstance(mk, dict):
            raise InputError(path, "a markup must be an object", "export from Slicer again", f_mk)
        system = _coordinate_system(
            path, mk.get("coordinateSystem", "LPS"), f_mk + ".coordinateSystem"
        )
        cps = mk.get("controlPoints", [])
        if not isinstance(cps, list):
            raise InputError(path, "controlPoints must be a list", "export again", f_mk)
        for j, cp in enumerate(cps):
            field = f"{f_mk}.controlPoints[{j}]"
            if not isinstance(cp, dict) or not isinstance(cp.get("label"), str):
                raise InputError(path, "a control point needs a string 'label'", "label it", field)
            pt = _to_ras(_point(cp.get("position"), path, field + ".position"), system)
            bone, name = _split_label(path, cp["label"], field + ".label")
            out.append((bone, name, pt, field))
    return _group(path, out)


def read_landmark_file(path: str | Path) -> tuple[Landmarks, dict[str, dict[str, str]]]:
    """Landmarks and their sources from any supported file.

    Parameters
    ----------
    path : str or Path
        ``.json``, ``.csv``, ``.fcsv`` or ``.mrk.json`` (module docstring).

    Returns
    -------
    landmarks : dict of bone to dict of name to (3,) float
        Mesh frame (RAS for Slicer files), mm; patches averaged.
    sources : dict of bone to dict of name to str
        From a canonical JSON's ``source`` object, else ``"file"`` for every landmark.

    Raises
    ------
    InputError
        Unreadable, malformed or unsupported file, unknown bone or landmark name (with the valid
        names and a did-you-mean), non-finite coordinates.
    """
    path = Path(path)
    name = path.name.lower()
    sources = None
    if name.endswith(".mrk.json"):
        landmarks = _read_mrk_json(path)
    elif name.endswith(".json"):
        landmarks, sources = _landmarks_from_json(path)
    elif name.endswith(".csv"):
        landmarks = _read_csv(path)
    elif name.endswith(".fcsv"):
        landmarks = _read_fcsv(path)
    else:
        raise InputError(
            path, "unsupported landmark file type", "use .json, .csv, .fcsv or .mrk.json"
        )  # fmt: skip
    all_sources = {b: {n: "file" for n in d} for b, d in landmarks.items()}
    for bone, d in (sources or {}).items():
        for n, s in d.items():
            if n in landmarks.get(bone, {}):
                all_sources[bone][n] = s
    return landmarks, all_sources


def read_landmarks(path: str | Path) -> Landmarks:
    """Landmarks ``{bone: {name: (3,) float}}`` (mm, mesh frame) from a supported file.

    See :func:`read_landmark_file` (same parameters and errors) and the module docstring for the
    formats.

    Parameters
    ----------
    path : str or Path
        ``.json``, ``.csv``, ``.fcsv`` or ``.mrk.json`` (module docstring).

    Returns
    -------
    Landmarks
        bone -> landmark name -> (3,) float, mesh frame (RAS for Slicer files), mm; patches
        averaged.

    Raises
    ------
    InputError
        As :func:`read_landmark_file`.
    """
    return read_landmark_file(path)[0]


def write_landmarks(
    path: str | Path,
    landmarks: Mapping[str, Mapping[str, ArrayLike]],
    sources: Mapping[str, Mapping[str, str]],
) -> Path:
    """Write the canonical landmark JSON atomically (``kneepipe.io.atomic.write_json``).

    Parameters
    ----------
    path : str or Path
        Destination ``.json``.
    landmarks : mapping bone -> name -> (3,) or (k, 3) float
        Canonical names only; patches are written as their mean (mm, mesh frame).
    sources : mapping bone -> name -> {"file", "auto"}
        Where each landmark came from; every landmark needs one.

    Returns
    -------
    Path
        ``path``. The file reads back with :func:`read_landmark_file`.

    Raises
    ------
    ValueError
        Unknown names, a missing or invalid source, bad coordinates.
    """
    lm_out: dict[str, dict[str, list[float]]] = {}
    src_out: dict[str, dict[str, str]] = {}
    for bone in LANDMARKS:  # canonical order
        for name in LANDMARKS[bone]:
            if name in landmarks.get(bone, {}):
                s = sources.get(bone, {}).get(name)
                if s not in SOURCES:
                    raise ValueError(f"source of {bone}.{name} must be one of {SOURCES}, got {s!r}")
                lm_out.setdefault(bone, {})[name] = landmark_point(landmarks[bone][name]).tolist()
                src_out.setdefault(bone, {})[name] = s
    for bone, d in landmarks.items():
        for name in d:
            if bone not in LANDMARKS or name not in LANDMARKS[bone]:
                raise ValueError(f"unknown landmark {bone}.{name}")
    return write_json(path, {"units": "mm", "landmarks": lm_out, "source": src_out})
