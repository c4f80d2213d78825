"""One logger for the whole package, and the progress display.

Library code logs through ``logging.getLogger("kneepipe")`` (or a child); only the CLI configures
handlers. Progress bars (rich) are shown only on an interactive terminal and never with --quiet.
"""

from __future__ import annotations

import logging
import sys
import warnings
from pathlib import Path

LOGGER_NAME = "kneepipe"


def get_logger(name: str | None = None) -> logging.Logger:
    """The package logger, or a child of it (``get_logger("register")``).

    Parameters
    ----------
    name : str, optional
        Child name; None or empty: the package logger.

    Returns
    -------
    logging.Logger
        ``kneepipe`` or ``kneepipe.<name>``.
    """
    return logging.getLogger(LOGGER_NAME if not name else f"{LOGGER_NAME}.{name}")


def setup_logging(verbosity: int = 0, log_file: str | Path | None = None) -> logging.Logger:
    """Configure console (stderr) and optional file logging.

    Parameters
    ----------
    verbosity : int
        -1 quiet (warnings and errors), 0 normal (info), 1 verbose (debug).
    log_file : path, optional
        Also write every record (debug and up) to this file.

    Returns
    -------
    logging.Logger
        The package logger (its previous handlers removed).
    """
    logger = get_logger()
    logger.handlers.clear()
    logger.setLevel(logging.DEBUG)
    logger.propagate = False
    console = logging.StreamHandler(sys.stderr)
    console.setLevel({-1: logging.WARNING, 0: logging.INFO}.get(verbosity, logging.DEBUG))
    console.setFormatter(logging.Formatter("%(message)s"))
    logger.addHandler(console)
    warnings.showwarning = _log_warning
    if log_file is not None:
        Path(log_file).parent.mkdir(parents=True, exist_ok=True)
        fh = logging.FileHandler(log_file, encoding="utf-8")
        fh.setLevel(logging.DEBUG)
        fh.setFormatter(logging.Formatter("%(asctime)s %(levelname)s %(name)s: %(message)s"))
        logger.addHandler(fh)
    return logger


def _log_warning(message, category, filename, lineno, file=None, line=None) -> None:
    """Route ``warnings.warn`` (e.g. a poorly determined fit) through the kneepipe logger."""
    get_logger("warnings").warning(f"warning: {message}")


def progress_enabled(quiet: bool) -> bool:
    """Show progress bars only on an interactive terminal and when not quiet.

    Parameters
    ----------
    quiet : bool
        The ``--quiet`` flag.

    Returns
    -------
    bool
        Whether to show progress bars.
    """
    return not quiet and sys.stderr.isatty()
