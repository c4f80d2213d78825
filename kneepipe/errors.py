"""The project's own exceptions.

Every problem a user can fix (a bad file, a bad config key, a missing input) is raised as a
:class:`KneepipeError` subclass whose message names the file, the field and the fix. The CLI prints
these in one or two lines and exits non-zero; any other exception is a bug in kneepipe.
"""

from __future__ import annotations

from pathlib import Path

#: Exit codes of the ``kneepipe`` command (one table; docs/cli.md).
EXIT_CODES = {
    0: "success (every unit ok or up to date)",
    1: "failure: an input or config problem, or a unit failed (also with --keep-going, after "
    "every other unit ran), or no usable subject",
    2: "usage: a bad command line (unknown option, missing argument)",
    3: "a requested stage is not built yet (nothing written for it)",
    4: "the study is locked by another kneepipe run (its pid and start time are named)",
    130: "interrupted (Ctrl-C): finished units are kept, the next run resumes",
}
EXIT_INTERRUPTED = 130


class KneepipeError(Exception):
    """Base class for errors a user can act on."""

    exit_code = 1


class InputError(KneepipeError):
    """An input file is missing, unreadable or invalid.

    Parameters
    ----------
    path : str or Path or None
        The offending file (or folder).
    problem : str
        What is wrong, in words.
    fix : str, optional
        What the user should do about it.
    field : str, optional
        The field, column or key inside the file, when there is one.
    """

    def __init__(
        self, path: str | Path | None, problem: str, fix: str = "", field: str | None = None
    ) -> None:
        self.path = None if path is None else Path(path)
        self.problem = problem
        self.fix = fix
        self.field = field
        where = str(self.path) if self.path is not None else "<input>"
        if field:
            where += f" [{field}]"
        msg = f"{where}: {problem}"
        if fix:
            msg += f" -> {fix}"
        super().__init__(msg)


class ConfigError(KneepipeError):
    """The study config is invalid; ``problems`` lists every problem found."""

    def __init__(self, path: str | Path, problems: list[str]) -> None:
        self.path = Path(path)
        self.problems = list(problems)
        lines = [f"{path}: {len(problems)} problem(s)"] + [f"  - {p}" for p in problems]
        super().__init__("\n".join(lines))


class StageNotBuilt(KneepipeError):
    """A pipeline stage that is not implemented yet (exit code 3, writes nothing)."""

    exit_code = 3


class StageFailed(KneepipeError):
    """One or more units of work failed; the summary says which."""


class OutputError(KneepipeError):
    """An output file or folder cannot be written (a file in the way, permissions, a full disk,
    a name too long); the message names the path and the fix."""


#: errno -> what it means for an output path, and the fix.
_OUTPUT_ERRNO = {
    "ENOTDIR": ("a parent of it is a file, not a folder", "choose another output folder"),
    "EEXIST": ("a file of that name is in the way", "remove it or choose another output folder"),
    "EACCES": ("permission denied", "make the folder writable or choose another output folder"),
    "EPERM": ("permission denied", "make the folder writable or choose another output folder"),
    "EROFS": ("the file system is read-only", "choose an output folder on a writable disk"),
    "ENAMETOOLONG": (
        "a path component is longer than the file system allows (usually 255 bytes)",
        "use shorter folder names (study.yaml output, subject ids)",
    ),
    "ENOSPC": ("no space left on the disk", "free space or choose another output folder"),
    "EDQUOT": ("disk quota exceeded", "free space or choose another output folder"),
}


def output_error(path: str | Path, exc: OSError) -> OutputError:
    """An :class:`OutputError` for an ``OSError`` raised while writing ``path``.

    Parameters
    ----------
    path : str or Path
        The file or folder being written.
    exc : OSError
        The error; its errno picks the explanation and the fix.

    Returns
    -------
    OutputError
        ``"<path>: cannot write (<what>) -> <fix>"`` (not raised here).
    """
    import errno

    name = errno.errorcode.get(exc.errno or 0, "")
    what, fix = _OUTPUT_ERRNO.get(name, (exc.strerror or str(exc), "check the output folder"))
    return OutputError(f"{path}: cannot write ({what}) -> {fix}")
