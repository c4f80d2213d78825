"""Typed, schema-validated JSON artefacts: the base model, the one JSON reader and the writer.

Every intermediate artefact that a later stage reads (``trochlea/<s>/fits.json``,
``calibrate/<s>/models.json``, ``register/<s>/<pose>.json``, ...) has a pydantic model here or
in a sibling module of :mod:`kneepipe.io`; its reader and writer go through
:func:`read_artefact` and :func:`write_artefact`, so that

* a missing, truncated, hand-edited or old file is an :class:`~kneepipe.errors.InputError`
  naming the file, the field (dotted path, list positions as ``[i]``) and the fix (re-run the
  stage that writes it), never a ``KeyError`` or ``TypeError`` from deep inside a consumer;
* a writer cannot write a file its reader would refuse (the text is validated before the
  atomic write, :mod:`kneepipe.io.atomic`);
* the bytes a stage writes are exactly ``dumps_json`` of the document it built.

Schema versions: the files of this version carry no version key (version 1). A file with
``"schema_version"`` other than one its model lists (``SCHEMA_VERSIONS``) is refused with the
fix; a file from an older kneepipe that lacks a field is refused by that field. Validation is
strict and in JSON mode: ``"1.5"`` is not a number, ``1`` is not ``true``, ``[x, y]`` is not a
point.
"""

from __future__ import annotations

import difflib
import json
import re
from collections.abc import Mapping
from pathlib import Path
from typing import Any, ClassVar, TypeVar

from pydantic import BaseModel, ConfigDict, PrivateAttr, ValidationError

from ..errors import InputError
from .atomic import dumps_json, write_text

__all__ = [
    "Artefact", "ArtefactPart", "parse_json", "read_artefact", "read_json_artefact",
    "write_artefact",
]  # fmt: skip

A = TypeVar("A", bound="Artefact")
#: the key a future format change adds to the files it writes (absent: version 1)
VERSION_KEY = "schema_version"


class ArtefactPart(BaseModel):
    """A nested object of an artefact: strict, read-only, unknown keys refused."""

    model_config = ConfigDict(strict=True, frozen=True, extra="forbid")


class Artefact(ArtefactPart):
    """A whole artefact file. Subclasses set ``WHAT`` (its name in messages)."""

    #: what the file is, for messages ("trochlea fits")
    WHAT: ClassVar[str] = "artefact"
    #: the schema versions this kneepipe reads (1: the files without a version key)
    SCHEMA_VERSIONS: ClassVar[tuple[int, ...]] = (1,)

    #: the document as read (its key order; pydantic dumps declared fields first, then extras)
    _read: dict[str, Any] | None = PrivateAttr(default=None)

    def document(self) -> dict[str, Any]:
        """The JSON document of this artefact: the keys it was read or built with, in the order
        of the file it was read from (writing what was read gives the same bytes)."""
        out = self.model_dump(mode="json", exclude_unset=True, by_alias=True)
        return _in_order_of(out, self._read) if self._read is not None else out


def command_fix(stage: str, subject: str | None = None, *, force: bool = True) -> str:
    """The fix that recreates a stage's artefact, e.g. ``"re-run `kneepipe trochlea --force
    --subject S01`"`` (``force``) or ``"run `kneepipe trochlea --subject S01`"``.

    Parameters
    ----------
    stage : str
        The stage command (``import``, ``trochlea``, ``calibrate``, ``predict``, ...).
    subject : str, optional
        Subject id; None: the command without ``--subject``.
    force : bool
        A re-run with ``--force`` (the file exists but is wrong), else a first run (missing).

    Returns
    -------
    str
    """
    who = f" --subject {subject}" if subject else ""
    return f"re-run `kneepipe {stage} --force{who}`" if force else f"run `kneepipe {stage}{who}`"


def parse_json(
    path: Path, text: str, problem: str = "not valid JSON", fix: str = "fix the JSON syntax"
) -> Any:
    """The parsed JSON of a file's text (the one JSON parser of kneepipe's readers).

    Parameters
    ----------
    path : Path
        The file, named in the error.
    text : str
        Its text.
    problem, fix : str
        The words of the error ("not valid JSON", "fix the JSON syntax"); the parser's own
        message (its first 100 characters: line and column) follows ``problem``.

    Returns
    -------
    object
        The parsed document (dict, list, str, number, bool or None).

    Raises
    ------
    InputError
        The text is not JSON (or nested too deeply to parse).
    """
    try:
        return json.loads(text)
    except (ValueError, RecursionError) as exc:
        raise InputError(path, f"{problem} ({str(exc)[:100]})", fix) from None


def read_json_artefact(path: Path, what: str, fix: str) -> Any:
    """The parsed JSON of an artefact (the one JSON reader of the pipeline's own files).

    Parameters
    ----------
    path : Path
        The artefact.
    what : str
        What it is, for the message ("trochlea fits").
    fix : str
        What makes it ("run `kneepipe trochlea --subject S01`").

    Returns
    -------
    object
        The parsed document (not validated against a schema).

    Raises
    ------
    InputError
        The file is missing, not UTF-8 or not valid JSON.
    """
    path = Path(path)
    if not path.is_file():
        raise InputError(path, f"{what} is missing", fix)
    try:
        text = path.read_text(encoding="utf-8")
    except UnicodeDecodeError as exc:
        raise InputError(path, f"{what} is not valid JSON ({exc})", fix) from None
    return parse_json(path, text, f"{what} is not valid JSON", fix)


def read_artefact(cls: type[A], path: Path, fix: str, missing_fix: str | None = None) -> A:
    """Read and validate one artefact file.

    Parameters
    ----------
    cls : type of Artefact
        Its model.
    path : Path
        The file.
    fix : str
        What recreates it, e.g. "re-run `kneepipe trochlea --force --subject S01`".
    missing_fix : str, optional
        What makes it when it is missing (default ``fix``).

    Returns
    -------
    Artefact
        The validated, read-only document.

    Raises
    ------
    InputError
        Missing, not JSON, an unknown schema version, or a field that does not match the schema
        (the first such field is named; the message counts the others).
    """
    path = Path(path)
    if not path.is_file():
        raise InputError(path, f"{cls.WHAT} is missing", missing_fix or fix)
    doc = read_json_artefact(path, cls.WHAT, fix)
    if not isinstance(doc, dict):
        raise InputError(path, f"{cls.WHAT}: expected a JSON object, got {type(doc).__name__}",
                         fix)
    version = doc.get(VERSION_KEY, 1)
    if version not in cls.SCHEMA_VERSIONS:
        known = ", ".join(map(str, cls.SCHEMA_VERSIONS))
        raise InputError(
            path,
            f"{cls.WHAT} has schema version {version!r}; this kneepipe reads version {known}",
            f"{fix} (or use the kneepipe that wrote it)",
            VERSION_KEY,
        )
    body = {k: v for k, v in doc.items() if k != VERSION_KEY}
    try:
        out = cls.model_validate_json(json.dumps(body))
    except ValidationError as exc:
        raise _input_error(exc, path, cls, fix) from None
    out._read = body
    return out


def _in_order_of(value: Any, like: Any) -> Any:
    """``value`` with its mappings' keys in the order of ``like``'s (recursively)."""
    if isinstance(value, dict) and isinstance(like, dict):
        keys = [k for k in like if k in value] + [k for k in value if k not in like]
        return {k: _in_order_of(value[k], like.get(k)) for k in keys}
    if isinstance(value, list) and isinstance(like, list) and len(value) == len(like):
        return [_in_order_of(v, w) for v, w in zip(value, like, strict=True)]
    return value


def write_artefact(cls: type[A], dest: Path, doc: A | Mapping[str, Any]) -> Path:
    """Validate and atomically write one artefact; returns ``dest``.

    Parameters
    ----------
    cls : type of Artefact
        Its model.
    dest : Path
        The file.
    doc : Artefact or mapping
        The typed artefact, or the document a stage built (numpy arrays allowed; written
        exactly as :func:`kneepipe.io.atomic.dumps_json` gives it).

    Returns
    -------
    Path
        ``dest``.

    Raises
    ------
    ValueError
        The document does not match the schema (a bug in the stage that built it: nothing is
        written).
    """
    text = dumps_json(doc.document() if isinstance(doc, Artefact) else doc)
    try:
        cls.model_validate_json(text)
    except ValidationError as exc:
        raise ValueError(f"{dest}: refusing to write an invalid {cls.WHAT}: {exc}") from None
    return write_text(dest, text)


# ------------------------------------------------------------------------------------------
# pydantic errors in kneepipe's words
# ------------------------------------------------------------------------------------------
def field_path(loc: tuple[int | str, ...]) -> str:
    """Dotted path of an error location (list positions as ``[i]``): ``axes.efc.medial_centre``.

    Parameters
    ----------
    loc : tuple of int or str
        A pydantic error location, e.g. ``("axes", "efc", "medial_centre")``.

    Returns
    -------
    str
        The dotted path, e.g. ``"polylines[0][3]"`` for ``("polylines", 0, 3)``.
    """
    out = ""
    for part in loc:
        out += f"[{part}]" if isinstance(part, int) else (f".{part}" if out else str(part))
    return out


_EXPECTED = {
    "float_type": "a number", "float_parsing": "a number", "int_type": "an integer",
    "int_from_float": "an integer", "string_type": "a string", "bool_type": "true or false",
    "dict_type": "a mapping", "model_type": "a mapping", "list_type": "a list",
    "tuple_type": "a list", "finite_number": "a finite number",
}  # fmt: skip
_OLD = "hand-edited, or written by an older kneepipe"


def _problem(err: dict[str, Any], cls: type[BaseModel]) -> tuple[str, str]:
    """(field, message) of one pydantic error."""
    loc, kind, value = tuple(err["loc"]), err["type"], err.get("input")
    if kind == "missing" and loc and isinstance(loc[-1], int):  # a point with too few numbers
        return field_path(loc[:-1]), f"too few numbers, got {value!r}"
    key = field_path(loc)
    if kind == "missing":
        return key, f"missing ({_OLD})"
    if kind == "extra_forbidden":
        known = _known_keys(cls, loc[:-1])
        close = difflib.get_close_matches(str(loc[-1]), known, n=1)
        hint = f" (did you mean '{close[0]}'?)" if close else ""
        return key, f"unknown key{hint} ({_OLD})"
    if kind == "literal_error":
        choices = re.findall(r"'([^']*)'", (err.get("ctx") or {}).get("expected", ""))
        return key, f"expected one of {', '.join(choices)}, got {value!r}"
    if kind in ("too_long", "too_short"):
        return key, f"wrong length: {err['msg'].lower()}, got {value!r}"
    if kind in _EXPECTED:
        return key, f"expected {_EXPECTED[kind]}, got {type(value).__name__} {value!r}"
    return key, err["msg"]


def _known_keys(cls: type[BaseModel], loc: tuple[int | str, ...]) -> list[str]:
    """The keys the model at ``loc`` knows (for did-you-mean); [] when not a model."""
    tp: Any = cls
    for part in loc:
        if isinstance(tp, type) and issubclass(tp, BaseModel):
            field = tp.model_fields.get(str(part))
            if field is None:
                return []
            tp = field.annotation
        else:  # dict / tuple: the value type
            args = getattr(tp, "__args__", ())
            tp = args[-1] if args else None
    if isinstance(tp, type) and issubclass(tp, BaseModel):
        return [f.alias or n for n, f in tp.model_fields.items()]
    return []


def _input_error(exc: ValidationError, path: Path, cls: type[Artefact], fix: str) -> InputError:
    errors = exc.errors()
    field, message = _problem(errors[0], cls)
    if len(errors) > 1:
        message += f" (and {len(errors) - 1} more problem(s) in the file)"
    return InputError(path, f"{cls.WHAT}: {message}", fix, field)
