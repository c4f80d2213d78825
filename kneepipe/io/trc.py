"""Motion-capture marker files (.trc) and OpenSim tables (.mot, .sto).

``.trc`` (tab-separated, the format of the OpenSim examples and most mocap exports)::

    PathFileType  4  (X/Y/Z)  <name>
    DataRate  CameraRate  NumFrames  NumMarkers  Units  OrigDataRate  OrigDataStartFrame  ...
    60.00     60.00       151        41          mm     ...
    Frame#  Time  R.ASIS      L.ASIS ...
                  X1  Y1  Z1  X2 ...
    <blank line, optional>
    1  0.000000  617.2  1055.3  170.8 ...

Marker coordinates are returned in millimetres (``m`` and ``cm`` files are converted), in the
lab frame of the file. Empty cells (a marker not seen in a frame) become NaN. Anything malformed
raises :class:`kneepipe.errors.InputError` naming the file, the line or field, and the fix.

``.mot`` / ``.sto``: a header ending with ``endheader``, then a tab-separated table with a
``time`` column; read into a pandas DataFrame (angles as written, ``inDegrees`` reported).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from kneepipe.errors import InputError

FloatArray = NDArray[np.float64]

_UNIT_TO_MM = {"mm": 1.0, "m": 1000.0, "cm": 10.0}

__all__ = ["MarkerTrial", "read_opensim_table", "read_trc", "read_vertical_grf"]


@dataclass(frozen=True)
class MarkerTrial:
    """Marker trajectories of one trial.

    Attributes
    ----------
    path : Path
    names : tuple of str
        Marker names, in file order.
    time_s : (n,) float
        Time of each frame (s).
    points_mm : (n, m, 3) float
        Positions in the file's lab frame (mm); NaN where a marker is missing.
    rate_hz : float
        DataRate of the header.
    """

    path: Path
    names: tuple[str, ...]
    time_s: FloatArray
    points_mm: FloatArray
    rate_hz: float

    def marker(self, name: str) -> FloatArray:
        """(n, 3) trajectory of one marker (mm); InputError naming the file if absent."""
        try:
            return self.points_mm[:, self.names.index(name)]
        except ValueError:
            raise InputError(
                self.path,
                f"no marker {name!r} (the file has {len(self.names)}: "
                f"{', '.join(self.names[:12])}{' ...' if len(self.names) > 12 else ''})",
                "check the marker names of the gait config against the file",
                field=name,
            ) from None

    def markers(self, names: list[str] | tuple[str, ...]) -> FloatArray:
        """(n, len(names), 3) trajectories (mm)."""
        return np.stack([self.marker(n) for n in names], axis=1)

    def mean_position(self, name: str) -> FloatArray:
        """(3,) mean position of a marker over the frames where it is seen (mm)."""
        p = self.marker(name)
        seen = np.all(np.isfinite(p), axis=1)
        if not seen.any():
            raise InputError(self.path, f"marker {name!r} is never seen", "", field=name)
        return p[seen].mean(axis=0)


def _fail(path: Path, problem: str, fix: str = "", field: str | None = None) -> InputError:
    return InputError(path, problem, fix or "export the trial as an OpenSim .trc file", field)


def read_trc(path: str | Path) -> MarkerTrial:
    """Read a .trc marker file (see the module docstring for the layout).

    Parameters
    ----------
    path : str or Path

    Returns
    -------
    MarkerTrial
        Positions in mm in the file's lab frame.

    Raises
    ------
    InputError
        Missing or unreadable file, a header without DataRate/Units/NumMarkers, an unknown
        unit, a row of the wrong length, non-numeric values.
    """
    path = Path(path)
    try:
        lines = path.read_text(encoding="utf-8", errors="strict").splitlines()
    except FileNotFoundError:
        raise _fail(path, "file not found", "check the path in the gait config") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise _fail(path, f"cannot read ({exc})") from None
    if len(lines) < 6 or not lines[0].startswith("PathFileType"):
        raise _fail(path, "not a .trc file (the first line must start with PathFileType)")
    keys = lines[1].split("\t")
    vals = lines[2].split("\t")
    header = {k.strip(): v.strip() for k, v in zip(keys, vals, strict=False)}
    for key in ("DataRate", "NumMarkers", "Units"):
        if key not in header:
            raise _fail(path, f"header line 2-3 has no {key}", field=key)
    try:
        rate = float(header["DataRate"])
        n_markers = int(float(header["NumMarkers"]))
    except ValueError:
        raise _fail(path, "DataRate/NumMarkers are not numbers", field="DataRate") from None
    units = header["Units"].lower()
    if units not in _UNIT_TO_MM:
        raise _fail(path, f"unknown Units {header['Units']!r}", "use mm, cm or m", "Units")
    name_cells = lines[3].split("\t")
    if len(name_cells) < 2 or name_cells[0].strip() != "Frame#":
        raise _fail(path, "line 4 must start with Frame# and Time", field="Frame#")
    names = tuple(c.strip() for c in name_cells[2:] if c.strip())
    if len(names) != n_markers:
        raise _fail(
            path,
            f"NumMarkers is {n_markers} but line 4 names {len(names)} markers",
            field="NumMarkers",
        )
    if len(set(names)) != len(names):
        dup = sorted({n for n in names if names.count(n) > 1})
        raise _fail(path, f"duplicate marker names {dup}", "rename them", "Frame#")
    rows = []
    times = []
    for i, line in enumerate(lines[5:], start=6):
        if not line.strip():
            continue
        cells = line.split("\t")
        want = 2 + 3 * n_markers
        cells = cells + [""] * (want - len(cells)) if len(cells) < want else cells[:want]
        try:
            times.append(float(cells[1]))
            rows.append([float(c) if c.strip() else np.nan for c in cells[2:]])
        except ValueError:
            raise _fail(path, f"line {i}: a value is not a number", field=f"line {i}") from None
    if not rows:
        raise _fail(path, "no data rows")
    pts = np.asarray(rows, dtype=float).reshape(len(rows), n_markers, 3)
    return MarkerTrial(
        path=path,
        names=names,
        time_s=np.asarray(times),
        points_mm=pts * _UNIT_TO_MM[units],
        rate_hz=rate,
    )


def read_opensim_table(path: str | Path):
    """Read an OpenSim .mot/.sto table into a pandas DataFrame (columns as in the file).

    Parameters
    ----------
    path : str or Path
        A tab-separated ``.mot`` or ``.sto`` file.

    Returns
    -------
    pandas.DataFrame
        One float column per file column (names stripped), one row per non-blank data line;
        units as in the file (OpenSim: deg or rad per ``inDegrees``, m).

    Raises
    ------
    InputError
        Unreadable file, no ``endheader`` line, or a non-numeric table.
    """
    import pandas as pd

    path = Path(path)
    try:
        lines = path.read_text(encoding="utf-8").splitlines()
    except OSError as exc:
        raise InputError(path, f"cannot read ({exc})", "check the path") from None
    try:
        end = next(i for i, ln in enumerate(lines) if ln.strip().lower() == "endheader")
    except StopIteration:
        raise InputError(path, "no 'endheader' line", "write it with OpenSim") from None
    cols = lines[end + 1].split("\t")
    data = [ln.split("\t") for ln in lines[end + 2 :] if ln.strip()]
    try:
        frame = pd.DataFrame(np.asarray(data, dtype=float), columns=[c.strip() for c in cols])
    except ValueError:
        raise InputError(path, "the table is not numeric", "write it with OpenSim") from None
    return frame


def read_vertical_grf(setup_xml: str | Path) -> tuple[FloatArray, dict[str, FloatArray]]:
    """Vertical ground reaction force per body from an OpenSim ExternalLoads set-up.

    Parameters
    ----------
    setup_xml : str or Path
        An ``ExternalLoads`` XML (e.g. ``subject01_walk1_grf.xml``): its ``<datafile>`` (a .mot,
        relative to the XML's folder) and, per ``ExternalForce``, ``<applied_to_body>`` and
        ``<force_identifier>`` (the column prefix; the vertical component is ``<prefix>y``,
        OpenSim's y-up ground frame).

    Returns
    -------
    time_s : (k,) float
    vertical_n : dict
        body name (e.g. ``calcn_r``) -> (k,) vertical force (N).
    """
    import xml.etree.ElementTree as ET

    setup_xml = Path(setup_xml)
    try:
        root = ET.parse(setup_xml).getroot()
    except (OSError, ET.ParseError) as exc:
        raise InputError(setup_xml, f"cannot read the ExternalLoads XML ({exc})", "") from None
    datafile = root.findtext(".//ExternalLoads/datafile") or root.findtext(".//datafile")
    if not datafile or not datafile.strip():
        raise InputError(setup_xml, "no <datafile>", "name the GRF .mot file", field="datafile")
    table = read_opensim_table(setup_xml.parent / datafile.strip())
    out: dict[str, FloatArray] = {}
    for force in root.iter("ExternalForce"):
        body = (force.findtext("applied_to_body") or "").strip()
        ident = (force.findtext("force_identifier") or "").strip()
        col = f"{ident}y"
        if col not in table.columns:
            raise InputError(
                setup_xml.parent / datafile.strip(),
                f"no column {col!r} for the force on {body}",
                "check force_identifier in the ExternalLoads XML",
                field=col,
            )
        out[body] = table[col].to_numpy(dtype=float)
    if not out:
        raise InputError(setup_xml, "no ExternalForce", "", field="ExternalForce")
    return table["time"].to_numpy(dtype=float), out
