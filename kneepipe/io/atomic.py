"""Atomic writes: a reader never sees a half-written file.

Every output goes to a temporary file in the destination folder, is flushed and fsync'ed, then
renamed over the destination (``os.replace`` is atomic on POSIX and Windows within one file
system). If anything fails before the rename, the temporary file is removed and any existing
destination is left intact.
"""

from __future__ import annotations

import contextlib
import errno
import json
import os
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import IO, Any

import numpy as np

from ..errors import output_error

_UMASK = os.umask(0)
os.umask(_UMASK)
#: errnos of a write that the user can fix (reported as OutputError, not a traceback)
_OUTPUT_ERRNOS = {
    errno.ENOTDIR, errno.EACCES, errno.EPERM, errno.EROFS, errno.ENAMETOOLONG, errno.ENOSPC,
    errno.EDQUOT,
}  # fmt: skip


def make_output_folder(folder: str | Path) -> Path:
    """Create a study's output folder (and parents) and check that files can be written in it.

    Parameters
    ----------
    folder : str or Path
        The output folder.

    Returns
    -------
    Path
        ``folder``.

    Raises
    ------
    OutputError
        A file in the way, permissions, a read-only disk, a name too long: with the fix.
    """
    folder = Path(folder)
    try:
        folder.mkdir(parents=True, exist_ok=True)
        fd, probe = tempfile.mkstemp(prefix=".kneepipe-write-test-", dir=folder)
        os.close(fd)
        os.unlink(probe)
    except FileExistsError as exc:  # the folder's name is taken by a file
        raise output_error(folder, exc) from None
    except OSError as exc:
        raise output_error(folder, exc) from None
    return folder


@contextlib.contextmanager
def atomic_path(dest: str | Path, suffix: str | None = None) -> Iterator[Path]:
    """Yield a temporary path beside ``dest``; rename it onto ``dest`` on success.

    Use this for writers that insist on a file name (matplotlib, trimesh exporters). The
    temporary name keeps ``dest``'s suffix (or ``suffix``) so format detection by extension works.

    Parameters
    ----------
    dest : str or Path
        The final file; its folder is created if needed.
    suffix : str, optional
        Suffix of the temporary name (default: ``dest``'s).

    Yields
    ------
    Path
        The temporary path to write; it is removed if the block raises.

    Raises
    ------
    OutputError
        The folder or the file cannot be written (with the fix).
    """
    dest = Path(dest)
    sfx = dest.suffix if suffix is None else suffix
    try:
        dest.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=f".{dest.name}.", suffix=f".tmp{sfx}", dir=dest.parent)
    except OSError as exc:
        raise output_error(dest, exc) from None
    os.close(fd)
    tmp_path = Path(tmp)
    os.chmod(tmp_path, 0o666 & ~_UMASK)  # mkstemp makes 0600; outputs get the usual mode
    try:
        try:
            yield tmp_path
            with open(tmp_path, "rb+") as fh:
                fh.flush()
                os.fsync(fh.fileno())
            os.replace(tmp_path, dest)
            _fsync_dir(dest.parent)
        except OSError as exc:
            if exc.errno in _OUTPUT_ERRNOS:
                raise output_error(dest, exc) from None
            raise
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            tmp_path.unlink()
        raise


@contextlib.contextmanager
def atomic_open(dest: str | Path, mode: str = "w", encoding: str | None = "utf-8") -> Iterator[IO]:
    """Open a temporary file for writing; it replaces ``dest`` only if the block succeeds.

    Parameters
    ----------
    dest : str or Path
        The final file.
    mode : str
        ``"w"`` (text, ``newline=""``) or ``"wb"``.
    encoding : str or None
        Text encoding (ignored in binary mode).

    Yields
    ------
    file object
        The open temporary file.

    Raises
    ------
    ValueError
        ``mode`` reads or appends.
    OutputError
        The file cannot be written.
    """
    if "r" in mode or "a" in mode:
        raise ValueError("atomic_open is for writing only (mode 'w' or 'wb')")
    with atomic_path(dest) as tmp:
        kwargs = {} if "b" in mode else {"encoding": encoding, "newline": ""}
        with open(tmp, mode, **kwargs) as fh:
            yield fh
            fh.flush()
            os.fsync(fh.fileno())


def write_text(dest: str | Path, text: str) -> Path:
    """Write text atomically; returns ``dest``.

    Parameters
    ----------
    dest : str or Path
        The file.
    text : str
        Its content (UTF-8).

    Returns
    -------
    Path
        ``dest``.
    """
    with atomic_open(dest, "w") as fh:
        fh.write(text)
    return Path(dest)


def write_bytes(dest: str | Path, data: bytes) -> Path:
    """Write bytes atomically; returns ``dest``.

    Parameters
    ----------
    dest : str or Path
        The file.
    data : bytes
        Its content.

    Returns
    -------
    Path
        ``dest``.
    """
    with atomic_open(dest, "wb") as fh:
        fh.write(data)
    return Path(dest)


def _json_default(obj: Any) -> Any:
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, Path):
        return str(obj)
    raise TypeError(f"cannot serialise {type(obj).__name__} to JSON")


def dumps_json(obj: Any) -> str:
    """Deterministic JSON text (sorted keys off: callers order dicts; NaN rejected).

    Parameters
    ----------
    obj : object
        JSON-ready data; numpy arrays become lists, numpy scalars numbers and paths strings.

    Returns
    -------
    str
        Indented (2 spaces) JSON text ending in a newline.

    Raises
    ------
    ValueError
        ``obj`` holds NaN or infinity.
    TypeError
        ``obj`` holds a value that is not JSON-able.
    """
    return json.dumps(obj, indent=2, default=_json_default, allow_nan=False) + "\n"


def write_json(dest: str | Path, obj: Any) -> Path:
    """Write ``obj`` as pretty JSON atomically (numpy arrays become lists).

    Parameters
    ----------
    dest : str or Path
        The file.
    obj : object
        JSON-ready data (:func:`dumps_json`).

    Returns
    -------
    Path
        ``dest``.
    """
    return write_text(dest, dumps_json(obj))


def write_csv(dest: str | Path, frame: Any, **kwargs: Any) -> Path:
    """Write a pandas DataFrame as CSV atomically (``index=False`` unless given).

    Parameters
    ----------
    dest : str or Path
        The file.
    frame : pandas.DataFrame
        The table.
    **kwargs
        Passed to ``DataFrame.to_csv`` (``lineterminator`` defaults to ``"\\n"``).

    Returns
    -------
    Path
        ``dest``.
    """
    kwargs.setdefault("index", False)
    kwargs.setdefault("lineterminator", "\n")
    with atomic_open(dest, "w") as fh:
        frame.to_csv(fh, **kwargs)
    return Path(dest)


def _fsync_dir(folder: Path) -> None:
    # Make the rename itself durable; not supported on every platform.
    with contextlib.suppress(OSError):
        fd = os.open(folder, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)


#: Metadata that would make two saves of one figure differ (a date) or tie it to the machine.
_FIGURE_METADATA = {
    "svg": {"Date": None, "Creator": None},
    "pdf": {"CreationDate": None, "ModDate": None, "Creator": None, "Producer": None},
    "png": {"Software": None},
}


def write_figure(
    dest: str | Path, fig: object, fmt: str | None = None, **savefig_kw: object
) -> Path:
    """Save a matplotlib figure atomically and byte-reproducibly.

    The same figure gives the same bytes on every save: no date or software metadata, and the
    SVG element ids come from a fixed salt (``svg.hashsalt``) instead of a random one.

    Parameters
    ----------
    dest : path
        Destination; its suffix gives the format unless ``fmt`` does.
    fig : matplotlib.figure.Figure
    fmt : str, optional
        ``"png"``, ``"svg"`` or ``"pdf"``.
    **savefig_kw
        Passed to ``Figure.savefig`` (e.g. ``dpi``).

    Returns
    -------
    Path
        ``dest``.
    """
    import matplotlib as mpl

    dest = Path(dest)
    fmt = (fmt or dest.suffix.lstrip(".")).lower()
    with mpl.rc_context({"svg.hashsalt": "kneepipe"}), atomic_path(dest) as tmp:
        fig.savefig(tmp, format=fmt, metadata=_FIGURE_METADATA.get(fmt), **savefig_kw)
    return dest
