"""The project's own exceptions.

Every problem a user can fix (a bad file, a bad config key, a missing input) is raised as a
:class:`KneepipeError` subclass whose message names the file, the field and the fix. The CLI prints
these in one or two lines and exits non-zero; any other exception is a bug in kneepipe.
"""

from __future__ import annotations

from pathlib import Path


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
    """A pipeline stage that is not implemented yet (exit code 2, writes nothing)."""

    exit_code = 2


class StageFailed(KneepipeError):
    """One or more units of work failed; the summary says which."""
