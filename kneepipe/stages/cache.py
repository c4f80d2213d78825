"""What a unit's cache key covers: the settings it may read and the code it runs.

A stage declares the config fields it reads (``READS``, dotted paths such as
``"registration"`` or ``"kinematics.pf_translations"``); the runner hands its ``run`` a
:class:`StageConfig`, a read-only view of the study config that answers those fields and
raises :class:`UndeclaredSetting` for any other. The settings hash is the hash of exactly the
declared values, so a stage cannot read a setting its cache key does not cover.

The code a stage runs is fingerprinted from source: the stage's module and every kneepipe module
it imports, transitively (function-level imports included, found in the sources, not by
importing them; a module loaded by name through importlib is not seen), plus the versions of
the third-party distributions those modules import and the floating-point code path
(:mod:`kneepipe.numerics`). An edit to ``kneepipe/models/tf.py`` thus re-runs the stages
that use it (calibrate, predict, ...) and nothing upstream, and no hand-kept version number is
needed. The scan is textual, so a docstring line that starts with ``import x`` counts too;
a name that is not installed costs nothing and records "not installed".
"""

from __future__ import annotations

import hashlib
import json
import re
import sys
from functools import cache
from importlib import metadata
from pathlib import Path
from typing import Any

from ..config import StudyConfig, _jsonable
from . import _MODULES

#: config attributes a stage may read without hashing them: they name the study file in
#: messages and reports, and moving a study folder must not invalidate its results
UNHASHED = frozenset({"config_path"})
_PACKAGE = "kneepipe"
_PACKAGE_DIR = Path(__file__).resolve().parents[1]


class UndeclaredSetting(AttributeError):
    """A stage read a config field that its ``READS`` (its cache key) does not declare."""


# ------------------------------------------------------------------------------------------
# The settings view
# ------------------------------------------------------------------------------------------
class StageConfig:
    """Read-only view of a :class:`~kneepipe.config.StudyConfig` limited to declared fields.

    Parameters
    ----------
    cfg : StudyConfig
        The validated study.
    reads : tuple of str
        Dotted field paths the stage reads (``"models"``, ``"kinematics.pf_translations"``,
        ``"raw.import"``). A declared field answers whole; the parents of a declared field
        answer only that path. Methods and properties of ``StudyConfig``
        (``active_poses``, ``side_of``) are evaluated on the view, so they may use only
        declared fields too.
    stage : str
        Stage name, for the error message.
    """

    __slots__ = ("_cfg", "_prefix", "_reads", "_stage")

    def __init__(
        self, cfg: Any, reads: tuple[str, ...], stage: str = "", _prefix: str = ""
    ) -> None:
        object.__setattr__(self, "_cfg", cfg)
        object.__setattr__(self, "_reads", tuple(reads))
        object.__setattr__(self, "_stage", stage)
        object.__setattr__(self, "_prefix", _prefix)

    def __getattr__(self, name: str) -> Any:
        path = f"{self._prefix}{name}"
        if not self._prefix and name in UNHASHED:
            return getattr(self._cfg, name)
        if not self._prefix:
            member = getattr(type(self._cfg), name, None)
            if isinstance(member, property):
                return member.fget(self)  # type: ignore[misc]
            if callable(member) and not isinstance(member, type):
                return member.__get__(self)
        if any(path == r or path.startswith(r + ".") for r in self._reads):
            return _resolve(self._cfg, name)
        if any(r.startswith(path + ".") for r in self._reads):
            return StageConfig(_resolve(self._cfg, name), self._reads, self._stage, path + ".")
        module = _MODULES.get(self._stage, self._stage)
        raise UndeclaredSetting(
            f"stage {self._stage!r} read the setting {path!r}, which its READS (its cache key) "
            f"does not declare: add it to READS in kneepipe/stages/{module}.py"
        )

    def get(self, key: str, default: Any = None) -> Any:
        """Dict-style access to a declared part of a mapping (``raw.import``)."""
        value = self.__getattr__(key)
        return default if value is None else value

    def __setattr__(self, name: str, value: Any) -> None:
        raise AttributeError("a stage's settings are read-only")

    def values(self) -> dict[str, Any]:
        """Declared path -> its value, JSON-able (what the cache key hashes)."""
        return {r: _jsonable(_resolve_path(self._cfg, r)) for r in sorted(self._reads)}

    def hash(self) -> str:
        """SHA-256 of :meth:`values`."""
        text = json.dumps(self.values(), sort_keys=True, default=str)
        return hashlib.sha256(text.encode()).hexdigest()

    def __reduce__(self) -> tuple:  # picklable for process pools and dask
        return (StageConfig, (self._cfg, self._reads, self._stage, self._prefix))

    def __repr__(self) -> str:
        return f"StageConfig({self._stage!r}, reads={list(self._reads)})"


def stage_config(cfg: StudyConfig | StageConfig, reads: tuple[str, ...], stage: str) -> StageConfig:
    """The view of ``cfg`` that stage ``stage`` may read (a view of a view narrows it).

    Parameters
    ----------
    cfg : StudyConfig or StageConfig
        The study config, or a view of it (whose underlying config is used).
    reads : tuple of str
        The config fields the stage declares (``READS``), e.g. ``"kinematics.pf_translations"``.
    stage : str
        Stage name (named in ``UndeclaredSetting``).

    Returns
    -------
    StageConfig
        Read-only view that allows only ``reads``.
    """
    base = cfg._cfg if isinstance(cfg, StageConfig) else cfg
    return StageConfig(base, reads, stage)


def _resolve(obj: Any, name: str) -> Any:
    if isinstance(obj, dict):
        return obj.get(name)
    return getattr(obj, name)


def _resolve_path(obj: Any, path: str) -> Any:
    for name in path.split("."):
        obj = _resolve(obj, name)
    return obj


# ------------------------------------------------------------------------------------------
# The code fingerprint
# ------------------------------------------------------------------------------------------
def _module_file(module: str) -> Path | None:
    """Source file of a kneepipe module name ('' parts resolved), None when none exists."""
    rel = Path(*module.split(".")[1:])
    for candidate in (_PACKAGE_DIR / rel / "__init__.py", (_PACKAGE_DIR / rel).with_suffix(".py")):
        if candidate.is_file():
            return candidate
    return None


# an import statement at any indentation (function-level imports count): ``from X import a, b``
# (parenthesised over several lines too) or ``import X, Y``; regexes, not ast: every ``kneepipe
# run`` fingerprints ~60 modules, and a false match in a docstring only makes the key stricter
_FROM = re.compile(r"^[ \t]*from[ \t]+(\.*)([\w.]*)[ \t]+import[ \t]+(\([^)]*\)|[^\n#]*)", re.M)
_IMPORT = re.compile(r"^[ \t]*import[ \t]+([\w., \t]+)", re.M)


@cache
def _imports_of(module: str) -> tuple[frozenset[str], frozenset[str]]:
    """(kneepipe modules, third-party top-level names) imported anywhere in ``module``."""
    path = _module_file(module)
    source = path.read_text(encoding="utf-8") if path is not None else ""
    is_package = path is not None and path.name == "__init__.py"
    package = module if is_package else module.rpartition(".")[0]
    names: list[str] = []
    for dots, base, what in _FROM.findall(source):
        if dots:
            parts = package.split(".")
            root = ".".join(parts[: len(parts) - len(dots) + 1] + ([base] if base else []))
        else:
            root = base
        items = [w.split(" as ")[0].strip() for w in what.strip("()").split(",")]
        names += [root] + [f"{root}.{w}" for w in items if w.isidentifier()]
    for group in _IMPORT.findall(source):
        names += [w.split(" as ")[0].strip() for w in group.split(",")]
    own: set[str] = set()
    other: set[str] = set()
    for name in names:
        top = name.partition(".")[0]
        if top == _PACKAGE:
            if _module_file(name) is not None:
                own.add(name)
        elif top.isidentifier() and top not in sys.stdlib_module_names and top != "__future__":
            other.add(top)
    return frozenset(own), frozenset(other)


def _parents(module: str) -> list[str]:
    parts = module.split(".")
    return [".".join(parts[:i]) for i in range(1, len(parts))]


@cache
def code_closure(module: str) -> tuple[tuple[str, ...], tuple[str, ...]]:
    """kneepipe modules ``module`` runs (itself, its imports and their package ``__init__``
    files, transitively) and the third-party top-level packages they import, both sorted.

    Parameters
    ----------
    module : str
        Dotted name of a kneepipe module, e.g. ``"kneepipe.stages.calibrate"``.

    Returns
    -------
    modules : tuple of str
        Dotted names of the kneepipe modules, ``module`` included.
    third_party : tuple of str
        Top-level names of the third-party packages they import.
    """
    seen: set[str] = set()
    third: set[str] = set()
    todo = [module]
    while todo:
        name = todo.pop()
        if name in seen:
            continue
        seen.add(name)
        if _module_file(name) is None:
            continue
        own, other = _imports_of(name)
        third |= other
        todo.extend(own | set(_parents(name)))
    return tuple(sorted(seen)), tuple(sorted(third))


#: import name -> distribution name where they differ (the rest: the same name, else a scan)
_DISTRIBUTION_OF = {
    "yaml": "PyYAML", "skimage": "scikit-image", "fcl": "python-fcl", "PIL": "pillow",
    "nrrd": "pynrrd", "sklearn": "scikit-learn",
}  # fmt: skip


@cache
def _distributions() -> dict[str, list[str]]:
    return metadata.packages_distributions()  # slow (every installed file): a last resort


@cache
def _distribution_version(top: str) -> str:
    from importlib.util import find_spec

    if find_spec(top) is None:  # not importable: no scan of every installed distribution
        return "not installed"
    for dist in (_DISTRIBUTION_OF.get(top, top),):
        try:
            return f"{dist} {metadata.version(dist)}"
        except metadata.PackageNotFoundError:
            pass
    versions = []
    for dist in sorted(set(_distributions().get(top, []))):
        try:
            versions.append(f"{dist} {metadata.version(dist)}")
        except metadata.PackageNotFoundError:
            continue
    return ", ".join(versions) or "not installed"


@cache
def _file_digest(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


@cache
def code_fingerprint(module: str) -> dict[str, str]:
    """What the cache key records of the code a module runs.

    Parameters
    ----------
    module : str
        Dotted name of a kneepipe module, e.g. ``"kneepipe.stages.calibrate"``.

    Returns
    -------
    dict of str to str
        ``"kneepipe/<path>.py"`` -> SHA-256 of the source, for every kneepipe module in
        :func:`code_closure`; ``"dist:<top-level name>"`` -> the installed distribution and
        version; ``"numerics"`` -> the pinned floating-point code path.
    """
    modules, third = code_closure(module)
    out: dict[str, str] = {}
    for name in modules:
        path = _module_file(name)
        if path is not None:
            out[path.relative_to(_PACKAGE_DIR.parent).as_posix()] = _file_digest(path)
    for top in third:
        out[f"dist:{top}"] = _distribution_version(top)
    out["numerics"] = _numerics()
    return out


@cache
def _numerics() -> str:
    from ..numerics import numerics_report

    return json.dumps(numerics_report(), sort_keys=True, default=str)


def code_changes(old: dict[str, str] | None, new: dict[str, str]) -> list[str]:
    """Keys of ``new`` whose value differs from ``old`` (added or removed keys included),
    sorted: what changed in the code a unit runs since its record was written.

    Parameters
    ----------
    old : dict of str to str or None
        The fingerprint in a unit's record (:func:`code_fingerprint`); None when the record has
        none.
    new : dict of str to str
        The current fingerprint.

    Returns
    -------
    list of str
        Sorted changed keys; ``["(no code fingerprint recorded)"]`` when ``old`` is None.
    """
    if old is None:
        return ["(no code fingerprint recorded)"]
    keys = set(old) | set(new)
    return sorted(k for k in keys if old.get(k) != new.get(k))


def fingerprint_hash(code: dict[str, str]) -> str:
    """One SHA-256 of a code fingerprint (for ``manifest.json``).

    Parameters
    ----------
    code : dict of str to str
        A code fingerprint (:func:`code_fingerprint`).

    Returns
    -------
    str
        Hex SHA-256 of its key-sorted JSON.
    """
    return hashlib.sha256(json.dumps(code, sort_keys=True).encode()).hexdigest()
