"""Pipeline stages, one module each, in the order of :data:`STAGE_ORDER`.

Every stage module exposes ``STAGE``, ``PER_SUBJECT``, ``READS``, ``settings(cfg)``,
``inputs(...)``, ``outputs(...)`` and ``run(...)`` (docs/contributing.md); ``run`` is given only
the settings ``READS`` declares (:mod:`kneepipe.stages.cache`). :func:`load_stage` returns None
for a stage that is not built yet, so the CLI and the runner can say so instead of faking output.
"""

from __future__ import annotations

import importlib
import importlib.util
import re
from pathlib import Path
from types import ModuleType

#: The one list of stages (everything else derives from these three).
SUBJECT_STAGES = ("import", "register", "trochlea", "calibrate", "predict")
#: Study-level units: ``gather`` (predict's second half) then evaluate and report.
STUDY_STAGES = ("gather", "evaluate", "report")
#: The stage modules, in order (``gather`` lives in the predict module).
STAGE_ORDER = (*SUBJECT_STAGES, *STUDY_STAGES[1:])
#: Every unit ``kneepipe run`` knows, in order.
ALL_UNITS = (*SUBJECT_STAGES, *STUDY_STAGES)
_MODULES = {
    "import": "import_",
    "register": "register",
    "trochlea": "trochlea",
    "calibrate": "calibrate",
    "predict": "predict",
    "evaluate": "evaluate",
    "report": "report",
}


def load_stage(name: str) -> ModuleType | None:
    """Import the module of stage ``name``; None when that stage is not built yet.

    Parameters
    ----------
    name : str
        A stage name of ``STAGE_ORDER``.

    Returns
    -------
    module or None
        The stage module (it defines ``run``), or None when it is not built.

    Raises
    ------
    ValueError
        ``name`` is not a stage.
    """
    if name not in _MODULES:
        raise ValueError(f"unknown stage {name!r}; stages: {', '.join(STAGE_ORDER)}")
    try:
        module = importlib.import_module(f"{__name__}.{_MODULES[name]}")
    except ModuleNotFoundError as exc:
        if exc.name == f"{__name__}.{_MODULES[name]}":
            return None
        raise
    return module if hasattr(module, "run") else None


def built_stages() -> dict[str, bool]:
    """Stage name -> whether it is built (its module exists and defines ``run``).

    Read from the sources, not by importing them: ``kneepipe validate`` asks, and importing
    every stage (pingouin, trimesh, pandas) would take seconds.

    Returns
    -------
    dict of str to bool
        Every name of ``STAGE_ORDER``, in order, -> whether that stage is built.
    """
    return {name: _defines_run(f"{__name__}.{_MODULES[name]}") for name in STAGE_ORDER}


def _defines_run(module: str) -> bool:
    spec = importlib.util.find_spec(module)
    if spec is None or spec.origin is None:
        return False
    source = Path(spec.origin).read_text(encoding="utf-8")
    return re.search(r"^def run\(", source, re.M) is not None
