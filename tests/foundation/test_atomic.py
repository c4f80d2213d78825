from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from kneepipe.io.atomic import atomic_open, atomic_path, write_csv, write_json, write_text


def test_write_json_roundtrip_with_numpy(tmp_path: Path) -> None:
    dest = write_json(tmp_path / "a" / "b.json", {"T": np.eye(4), "x": np.float64(1.5)})
    assert json.loads(dest.read_text()) == {"T": np.eye(4).tolist(), "x": 1.5}


def test_exception_between_write_and_rename_keeps_old_file(tmp_path: Path) -> None:
    dest = write_text(tmp_path / "f.txt", "old")
    with pytest.raises(RuntimeError), atomic_open(dest) as fh:
        fh.write("new, half written")
        raise RuntimeError("interrupted")
    assert dest.read_text() == "old"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["f.txt"]  # no temp file left


def test_atomic_path_for_name_based_writers(tmp_path: Path) -> None:
    dest = tmp_path / "fig.png"
    with atomic_path(dest) as tmp:
        assert tmp.suffix == ".png" and tmp.parent == tmp_path
        tmp.write_bytes(b"png")
    assert dest.read_bytes() == b"png"
    with pytest.raises(ValueError), atomic_path(dest) as tmp:
        tmp.write_bytes(b"partial")
        raise ValueError
    assert dest.read_bytes() == b"png"
    assert [p.name for p in tmp_path.iterdir()] == ["fig.png"]


def test_nan_is_rejected_not_written(tmp_path: Path) -> None:
    with pytest.raises(ValueError):
        write_json(tmp_path / "n.json", {"x": float("nan")})
    assert not list(tmp_path.iterdir())


def test_write_csv(tmp_path: Path) -> None:
    df = pd.DataFrame({"a": [1, 2], "b": ["x", "y"]})
    dest = write_csv(tmp_path / "t.csv", df)
    assert dest.read_text() == "a,b\n1,x\n2,y\n"


def test_read_mode_refused(tmp_path: Path) -> None:
    with pytest.raises(ValueError), atomic_open(tmp_path / "x", "r"):
        pass


def test_outputs_get_the_usual_file_mode(tmp_path: Path) -> None:
    import os
    import stat

    umask = os.umask(0)
    os.umask(umask)
    dest = write_text(tmp_path / "m.txt", "x")
    assert stat.S_IMODE(dest.stat().st_mode) == 0o666 & ~umask
