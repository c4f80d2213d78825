"""kneepipe: knee imaging data to joint-model evaluation tables (Dzialo et al. 2019).

The documented API, imported on first use (so that ``import kneepipe`` stays fast)::

    cfg = kneepipe.load_config("study.yaml")
    results = kneepipe.run_study(cfg, kneepipe.RunOptions(stages=kneepipe.ALL_UNITS))

and the packages ``kneepipe.geometry``, ``kinematics``, ``registration``, ``trochlea``,
``models``, ``stats``, ``io``, ``stages``, ``synth`` (pure functions apart from ``io`` and
``stages``; docs/api.md).
"""

from .numerics import pin_at_import

# first, before anything imports NumPy: one floating-point code path on every x86-64 CPU
pin_at_import()

__version__ = "0.1.0"

#: name -> (module, attribute) of the top-level API
_API = {
    "load_config": ("kneepipe.config", "load_config"),
    "StudyConfig": ("kneepipe.config", "StudyConfig"),
    "StudyPaths": ("kneepipe.paths", "StudyPaths"),
    "run_study": ("kneepipe.stages.runner", "run_study"),
    "RunOptions": ("kneepipe.stages.runner", "RunOptions"),
    "ALL_UNITS": ("kneepipe.stages.runner", "ALL_UNITS"),
    "evaluate_file": ("kneepipe.stages.evaluate", "evaluate_file"),
    "report_from_dir": ("kneepipe.stages.report", "report_from_dir"),
    "generate_cohort": ("kneepipe.synth", "generate_cohort"),
    "InputError": ("kneepipe.errors", "InputError"),
    "KneepipeError": ("kneepipe.errors", "KneepipeError"),
}
_PACKAGES = (
    "geometry", "kinematics", "registration", "trochlea", "models", "stats", "io", "stages",
    "synth", "qc", "sanity", "numerics",
)  # fmt: skip
__all__ = ["__version__", *_API, *_PACKAGES]


def __getattr__(name: str):  # PEP 562: the API on first use
    import importlib

    if name in _API:
        module, attr = _API[name]
        return getattr(importlib.import_module(module), attr)
    if name in _PACKAGES:
        return importlib.import_module(f"kneepipe.{name}")
    raise AttributeError(f"module 'kneepipe' has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(__all__)
