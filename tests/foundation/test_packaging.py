"""The wheel: everything kneepipe needs is in it, the command works from it, extras are declared."""

from __future__ import annotations

import subprocess
import sys
import tomllib
import zipfile
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def wheel(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("wheel")
    res = subprocess.run(
        [sys.executable, "-m", "pip", "wheel", "--no-deps", "--quiet", "-w", str(out), str(REPO)],
        capture_output=True,
        text=True,
    )
    assert res.returncode == 0, res.stderr
    (path,) = out.glob("kneepipe-*.whl")
    return path


@pytest.mark.slow
def test_the_wheel_holds_every_package_and_data_file(wheel: Path) -> None:
    names = set(zipfile.ZipFile(wheel).namelist())
    packages = {p.parent.relative_to(REPO).as_posix() for p in (REPO / "kneepipe").rglob("*.py")}
    for pkg in packages:
        assert f"{pkg}/__init__.py" in names, pkg
    assert "kneepipe/data/paper_values.csv" in names
    entry = next(n for n in names if n.endswith("entry_points.txt"))
    assert "kneepipe = kneepipe.cli:main" in zipfile.ZipFile(wheel).read(entry).decode()


@pytest.mark.slow
def test_the_installed_wheel_runs_on_its_own(wheel: Path, tmp_path: Path) -> None:
    target = tmp_path / "site"
    subprocess.run(
        [sys.executable, "-m", "pip", "install", "--no-deps", "--quiet", "--target",
         str(target), str(wheel)], check=True,
    )  # fmt: skip
    code = (
        "import kneepipe, sys; assert kneepipe.__file__.startswith(sys.argv[1]); "
        "from kneepipe.stages.report import paper_values; assert len(paper_values()) > 100; "
        "print(kneepipe.load_config.__doc__.splitlines()[0])"
    )
    res = subprocess.run(
        [sys.executable, "-c", code, str(target)], capture_output=True, text=True,
        cwd=tmp_path, env={"PYTHONPATH": str(target), "PATH": "/usr/bin:/bin"},
    )  # fmt: skip
    assert res.returncode == 0, res.stderr
    sample = REPO / "configs" / "sample-study.yaml"
    res = subprocess.run(
        [sys.executable, "-m", "kneepipe", "validate", str(sample)], capture_output=True,
        text=True, cwd=tmp_path, env={"PYTHONPATH": str(target), "PATH": "/usr/bin:/bin"},
    )  # fmt: skip
    assert res.returncode == 0 and "valid" in res.stdout, res.stderr


def test_the_documented_extras_are_declared() -> None:
    extras = tomllib.loads((REPO / "pyproject.toml").read_text())["project"][
        "optional-dependencies"
    ]
    assert {"dicom", "dask", "opensim", "docs", "dev"} <= set(extras)
    install = (REPO / "docs" / "install.md").read_text()
    for name in extras:
        assert f"| `{name}` |" in install, f"extra {name} is not documented in docs/install.md"
