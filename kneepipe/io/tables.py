"""The tidy kinematics tables: ``predict/<s>/kinematics.csv``, ``predict/<s>/curves.csv`` and
the study's ``predict/kinematics.csv`` / ``predict/curves.csv`` (readers and writer).

Schema (docs/formats.md "Kinematics table"): columns :data:`COLUMNS` =
``subject, source, pose, tf_flexion_deg, measure, value``, one row per subject, source, pose and
measure; ``source`` is ``EOS``, a model id or ``truth``; ``pose`` is empty on curves rows;
``tf_flexion_deg`` in degrees, ``value`` in mm (``ml``, ``ap``, ``si``, ``tf_medial`` ...) or
degrees, empty where a model has no value. Extra columns are kept by the readers.

* :func:`read_kinematics`: any tidy table given to ``kneepipe evaluate`` (checked column by
  column; every problem an :class:`~kneepipe.errors.InputError` naming the column);
* :func:`read_curves`: a curves table (report's Figure 3, export's reproduction check);
* :func:`read_stage_table`: a table predict wrote, read back unchanged for ``gather``;
* :func:`write_table`: the atomic writer (the columns checked first).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

from ..errors import InputError
from .atomic import write_csv

#: The columns of every tidy kinematics table, in order.
COLUMNS: tuple[str, ...] = ("subject", "source", "pose", "tf_flexion_deg", "measure", "value")
#: The columns a curves table needs (``pose`` is empty on curves rows and may be left out).
CURVE_COLUMNS: tuple[str, ...] = ("subject", "source", "tf_flexion_deg", "measure", "value")
_STR = {"subject": str, "source": str, "pose": str, "measure": str}


def read_kinematics(path: Path, fix: str | None = None) -> pd.DataFrame:
    """Read and check a tidy kinematics CSV; every problem is an InputError naming the column.

    Parameters
    ----------
    path : Path
        The table (``predict/kinematics.csv``, or one made elsewhere).
    fix : str, optional
        The fix named in a schema problem (default: the documented header).

    Returns
    -------
    data : pandas.DataFrame
        Columns ``subject, source, pose`` (str), ``tf_flexion_deg, value`` (float), ``measure``
        (str); extra columns are kept.
    """
    path = Path(path)
    fix_schema = fix or (
        "give a CSV with header subject,source,pose,tf_flexion_deg,measure,value "
        "(documentation: File formats, 'Kinematics table')"
    )
    if not path.is_file():
        raise InputError(
            path, "kinematics table not found", "run `kneepipe predict` or pass --kinematics FILE"
        )
    try:
        data = pd.read_csv(path, dtype={"subject": str, "source": str, "pose": str, "measure": str})
    except pd.errors.EmptyDataError:
        raise InputError(path, "the file is empty", fix_schema) from None
    except (pd.errors.ParserError, UnicodeDecodeError) as exc:
        raise InputError(path, f"not a readable CSV ({exc})", fix_schema) from None
    data.columns = [str(c).strip() for c in data.columns]
    for col in COLUMNS:
        if col not in data.columns:
            raise InputError(
                path, f"missing column '{col}' (columns: {list(data.columns)})", fix_schema, col
            )
    for col in ("tf_flexion_deg", "value"):
        unit = "degrees" if col == "tf_flexion_deg" else "mm or degrees"
        converted = pd.to_numeric(data[col], errors="coerce")
        bad = converted.isna() & data[col].notna() & (data[col].astype(str).str.strip() != "")
        if bad.any():
            row = int(np.flatnonzero(bad.to_numpy())[0])
            raise InputError(
                path,
                f"non-numeric value {data[col].iloc[row]!r} on data row {row + 1}",
                f"'{col}' must be a number in {unit} (leave it empty when missing)",
                col,
            )
        data[col] = converted.astype(float)
    for col in ("subject", "source", "measure"):
        if data[col].isna().any():
            row = int(np.flatnonzero(data[col].isna().to_numpy())[0])
            raise InputError(
                path, f"empty {col} on data row {row + 1}", f"every row needs a {col}", col
            )
    if data.empty:
        raise InputError(path, "the table has no rows", fix_schema)
    key = ["subject", "source", "pose", "measure"]
    dup = data[data["pose"].notna()].duplicated(key, keep=False)
    if dup.any():
        first = data[data["pose"].notna()][dup].iloc[0]
        raise InputError(
            path,
            f"{int(dup.sum())} rows share (subject, source, pose, measure), e.g. "
            f"{first['subject']}, {first['source']}, {first['pose']}, {first['measure']}",
            "keep one value per subject, source, pose and measure",
            "pose",
        )
    return data


def read_curves(path: Path, fix: str) -> pd.DataFrame:
    """Read a curves table (``predict/curves.csv`` or a subject's).

    Parameters
    ----------
    path : Path
        The table.
    fix : str
        What recreates it (named in every error).

    Returns
    -------
    data : pandas.DataFrame
        Columns :data:`CURVE_COLUMNS` (and ``pose``, empty, when present): ``subject, source,
        measure`` str,
        ``tf_flexion_deg`` and ``value`` float (NaN where a model has no value).

    Raises
    ------
    InputError
        Missing, not a CSV, a missing column or a non-numeric number column.
    """
    path = Path(path)
    if not path.is_file():
        raise InputError(path, "curves table not found", fix)
    data = _read_csv(path, fix)
    for col in CURVE_COLUMNS:
        if col not in data:
            raise InputError(path, f"missing column '{col}'", fix, col)
    for col in ("tf_flexion_deg", "value"):
        try:
            data[col] = data[col].astype(float)
        except ValueError:
            raise InputError(path, f"column '{col}' is not numeric", fix, col) from None
    return data


def read_stage_table(path: Path, fix: str) -> pd.DataFrame:
    """A kinematics or curves table that predict wrote, as it was written (for ``gather``).

    Parameters
    ----------
    path : Path
        ``predict/<s>/kinematics.csv`` or ``predict/<s>/curves.csv``.
    fix : str
        What recreates it.

    Returns
    -------
    pandas.DataFrame
        Columns :data:`COLUMNS` (``subject, source, pose, tf_flexion_deg, measure, value``;
        values in mm or deg by measure).

    Raises
    ------
    InputError
        Missing, not a CSV, or not the columns :data:`COLUMNS`.
    """
    path = Path(path)
    if not path.is_file():
        raise InputError(path, "per-subject predict output is missing", fix)
    data = _read_csv(path, fix)
    if tuple(data.columns) != COLUMNS:
        missing = [c for c in COLUMNS if c not in data.columns]
        raise InputError(path, f"expected the columns {list(COLUMNS)}, got {list(data.columns)}",
                         fix, missing[0] if missing else None)
    return data


def _read_csv(path: Path, fix: str) -> pd.DataFrame:
    """Strings as written (empty ``pose`` stays ``""``), an empty ``value`` as NaN."""
    try:
        return pd.read_csv(path, dtype=_STR, keep_default_na=False, na_values={"value": [""]})
    except pd.errors.EmptyDataError:
        raise InputError(path, "the file is empty", fix) from None
    except (pd.errors.ParserError, UnicodeDecodeError, ValueError) as exc:
        raise InputError(path, f"not a readable CSV ({exc})", fix) from None


def write_table(path: Path, frame: pd.DataFrame) -> Path:
    """Atomically write a tidy kinematics or curves table; returns ``path``.

    Parameters
    ----------
    path : Path
        ``predict/<s>/kinematics.csv``, ``curves.csv`` or a study table.
    frame : pandas.DataFrame
        Columns :data:`COLUMNS` in that order (values in mm or deg by measure).

    Returns
    -------
    Path
        ``path``.

    Raises
    ------
    ValueError
        The frame's columns are not :data:`COLUMNS` (a bug in the caller: nothing is written).
    """
    if tuple(frame.columns) != COLUMNS:
        raise ValueError(f"{path}: a kinematics table has the columns {list(COLUMNS)}, "
                         f"got {list(frame.columns)}")
    return write_csv(path, frame)
