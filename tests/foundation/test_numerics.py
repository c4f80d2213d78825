"""The pinned floating-point code paths (kneepipe.numerics)."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

from kneepipe.numerics import (
    NATIVE_VARIABLE,
    OPENBLAS_CORE,
    pin_floating_point,
    pinnable,
)


def test_pins_both_variables_on_an_avx2_cpu() -> None:
    env: dict[str, str] = {}
    applied = pin_floating_point(env, can_pin=True)
    assert env["OPENBLAS_CORETYPE"] == OPENBLAS_CORE
    assert "AVX512_ICL" in env["NPY_DISABLE_CPU_FEATURES"]
    assert applied == env


def test_user_settings_win_and_native_turns_it_off() -> None:
    env = {"OPENBLAS_CORETYPE": "Zen"}
    pin_floating_point(env, can_pin=True)
    assert env["OPENBLAS_CORETYPE"] == "Zen" and "NPY_DISABLE_CPU_FEATURES" in env
    env = {NATIVE_VARIABLE: "1"}
    assert pin_floating_point(env, can_pin=True) == {} and set(env) == {NATIVE_VARIABLE}


def test_nothing_is_pinned_where_the_kernels_cannot_run() -> None:
    env: dict[str, str] = {}
    assert pin_floating_point(env, can_pin=False) == {} and env == {}
    assert not pinnable("aarch64", {"avx2", "fma"})
    assert not pinnable("x86_64", {"avx", "sse4_2"})
    assert pinnable("x86_64", {"avx2", "fma", "sse4_2"})


def test_a_new_process_importing_kneepipe_first_runs_the_pinned_kernels() -> None:
    code = (
        "import kneepipe, json; from kneepipe.numerics import numerics_report as r; "
        "print(json.dumps(r()))"
    )
    env = {
        k: v
        for k, v in __import__("os").environ.items()
        if k not in ("OPENBLAS_CORETYPE", "NPY_DISABLE_CPU_FEATURES", NATIVE_VARIABLE)
    }
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, env=env, check=True
    )
    report = json.loads(out.stdout)
    if not pinnable():
        pytest.skip("this CPU cannot run the pinned kernels (not x86-64 with AVX2 and FMA)")
    assert report["pinned"] is True
    assert report["openblas"] and all(line.endswith(OPENBLAS_CORE) for line in report["openblas"])
    assert not any("512" in t or t == "X86_V4" for t in report["numpy_dispatch"])
