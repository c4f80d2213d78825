"""One floating-point code path on every x86-64 CPU, so that a study's numbers do not depend on it.

Why: OpenBLAS and NumPy choose their kernels at run time from the CPU (OpenBLAS: ``Haswell`` on an
AVX2 machine, ``SkylakeX`` on an AVX-512 one; NumPy: its AVX-512 loops for ``exp``, ``log``,
``sin``, ``sort``...). The kernels round differently in the last bit, and the registration's
piecewise-smooth outline cost turns such a bit into a different stopping point (measured on the
committed sample: forcing OpenBLAS's Sandybridge kernels instead of Haswell moved registered
patellae by up to 3.9 deg / 6.5 mm and femora by 0.2 deg; docs/numerics.md). Pinning the kernels
makes the numbers of a study a function of its inputs, its settings and the locked dependency
versions (``requirements.lock``) alone.

What: before NumPy is first imported, :func:`pin_floating_point` sets

* ``OPENBLAS_CORETYPE=Haswell``: the AVX2/FMA kernels, which every x86-64 CPU since 2013 (Intel
  Haswell, AMD Zen) runs; an AVX-512 machine runs them too instead of its own;
* ``NPY_DISABLE_CPU_FEATURES`` = NumPy's AVX-512 dispatch targets, so NumPy's loops are its AVX2
  ones everywhere.

Only where the CPU has AVX2 and FMA (read from ``/proc/cpuinfo``; elsewhere nothing is set) and
only for variables the user has not set. ``KNEEPIPE_NATIVE_NUMERICS=1`` turns the pinning off
(the CPU's own kernels: a few per cent faster on AVX-512, numbers that differ from the goldens
in the last digits of the registration). :func:`numerics_report` says what is in effect; it is
written to every run's ``manifest.json``.

The pinning happens when ``kneepipe`` is imported (``kneepipe/__init__.py``), which is first in
the ``kneepipe`` command and its worker processes. In a Python session that imported NumPy before
kneepipe the kernels are already chosen: :func:`numerics_report` then says ``"pinned": false``.
"""

from __future__ import annotations

import os
import platform
import sys
from collections.abc import MutableMapping
from importlib import metadata
from pathlib import Path

#: Turn the pinning off with this environment variable set to 1.
NATIVE_VARIABLE = "KNEEPIPE_NATIVE_NUMERICS"
OPENBLAS_CORE = "Haswell"
#: NumPy's AVX-512 dispatch targets: NumPy >= 2.4 names x86-64 levels and groups, older NumPy
#: the single features.
_NUMPY_AVX512 = {
    "new": "X86_V4 AVX512_ICL AVX512_SPR",
    "old": "AVX512F AVX512CD AVX512_KNL AVX512_KNM AVX512_SKX AVX512_CLX AVX512_CNL "
    "AVX512_ICL AVX512_SPR",
}


def _cpu_flags(cpuinfo: Path = Path("/proc/cpuinfo")) -> set[str]:
    try:
        text = cpuinfo.read_text(encoding="ascii", errors="replace")
    except OSError:
        return set()
    for line in text.splitlines():
        if line.startswith("flags"):
            return set(line.partition(":")[2].split())
    return set()


def _numpy_targets() -> str:
    try:
        major, minor = (int(x) for x in metadata.version("numpy").split(".")[:2])
    except (metadata.PackageNotFoundError, ValueError):
        return _NUMPY_AVX512["new"]
    return _NUMPY_AVX512["new" if (major, minor) >= (2, 4) else "old"]


def pinnable(machine: str | None = None, flags: set[str] | None = None) -> bool:
    """True on an x86-64 CPU with AVX2 and FMA (the pinned kernels run there).

    Parameters
    ----------
    machine : str, optional
        ``platform.machine()`` value (default: this machine's).
    flags : set of str, optional
        CPU flags (default: this CPU's).

    Returns
    -------
    bool
        Whether the pinned kernels can run.
    """
    machine = platform.machine() if machine is None else machine
    if machine.lower() not in ("x86_64", "amd64"):
        return False
    flags = _cpu_flags() if flags is None else flags
    return {"avx2", "fma"} <= flags


def pin_floating_point(
    environ: MutableMapping[str, str] | None = None, *, can_pin: bool | None = None
) -> dict[str, str]:
    """Set the kernel-choosing environment variables that the user has not set.

    Parameters
    ----------
    environ : mapping, optional
        The environment to change (default ``os.environ``).
    can_pin : bool, optional
        Override the CPU check (:func:`pinnable`); for tests.

    Returns
    -------
    dict
        The variables set (empty when the pinning is off, the CPU cannot run the kernels, or the
        user set them all).
    """
    env = os.environ if environ is None else environ
    if env.get(NATIVE_VARIABLE, "") == "1":
        return {}
    if not (pinnable() if can_pin is None else can_pin):
        return {}
    wanted = {"OPENBLAS_CORETYPE": OPENBLAS_CORE, "NPY_DISABLE_CPU_FEATURES": _numpy_targets()}
    applied = {k: v for k, v in wanted.items() if k not in env}
    env.update(applied)
    return applied


def numerics_report() -> dict[str, object]:
    """The floating-point code paths in effect in this process (for ``manifest.json``).

    Returns
    -------
    dict
        ``pinned`` (both variables in effect and set before NumPy was loaded), the two
        variables, OpenBLAS's kernel family per library (threadpoolctl), NumPy's dispatch
        targets found on this CPU, and the versions of NumPy and SciPy.
    """
    import numpy as np
    from threadpoolctl import threadpool_info

    blas = sorted(
        {
            f"{Path(i.get('filepath', '')).name}: {i.get('architecture')}"
            for i in threadpool_info()
            if i.get("internal_api") == "openblas"
        }
    )
    try:
        from numpy._core._multiarray_umath import __cpu_dispatch__, __cpu_features__

        dispatch = [f for f in __cpu_dispatch__ if __cpu_features__.get(f)]
    except ImportError:  # pragma: no cover - NumPy < 2
        dispatch = []
    try:
        import scipy

        scipy_version = scipy.__version__
    except ImportError:  # pragma: no cover - scipy is a dependency
        scipy_version = None
    cores = {line.rpartition(": ")[2] for line in blas}
    return {
        "pinned": bool(
            _PINNED_AT_IMPORT
            and os.environ.get("OPENBLAS_CORETYPE") == OPENBLAS_CORE
            and cores <= {OPENBLAS_CORE}
        ),
        "OPENBLAS_CORETYPE": os.environ.get("OPENBLAS_CORETYPE"),
        "NPY_DISABLE_CPU_FEATURES": os.environ.get("NPY_DISABLE_CPU_FEATURES"),
        "openblas": blas,
        "numpy_dispatch": dispatch,
        "numpy": np.__version__,
        "scipy": scipy_version,
    }


#: Whether NumPy was still unloaded when kneepipe pinned the kernels (set by kneepipe/__init__).
_PINNED_AT_IMPORT = False


def pin_at_import() -> None:
    """Pin (see the module docstring) if NumPy is not loaded yet; called by ``kneepipe``."""
    global _PINNED_AT_IMPORT
    if "numpy" in sys.modules:
        return
    pin_floating_point()
    _PINNED_AT_IMPORT = os.environ.get("OPENBLAS_CORETYPE") == OPENBLAS_CORE
