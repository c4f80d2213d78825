"""Small builders shared by test modules in several folders (importable as ``testkit``:
``tests/`` is on ``sys.path`` through its conftest)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
import trimesh

from kneepipe.export.coupling import COUPLING_COLUMNS
from kneepipe.geometry.mesh import Surface


def sphere_surface(radius: float, subdivisions: int = 3) -> Surface:
    """An icosphere of `radius` (mm) centred at the origin."""
    m = trimesh.creation.icosphere(subdivisions=subdivisions, radius=radius)
    return Surface(m.vertices, m.faces)


def translation_x(x: float) -> np.ndarray:
    """The (4, 4) rigid transform that moves by `x` mm along the x axis."""
    T = np.eye(4)
    T[0, 3] = x
    return T


def write_coupling_csv(
    path: Path,
    flexion_deg: np.ndarray,
    tx_mm: np.ndarray,
    ty_mm: np.ndarray,
    tz_mm: float | np.ndarray = 0.0,
    rot_y_deg: float | np.ndarray = 0.0,
    rot_x_deg: float | np.ndarray = 0.0,
) -> Path:
    """A right knee's coupling table in the columns `kneepipe export --format coupling` writes."""
    n = len(flexion_deg)
    values = [["r"] * n, flexion_deg, tx_mm, ty_mm] + [
        np.broadcast_to(np.asarray(v, dtype=float), (n,)) for v in (tz_mm, rot_y_deg, rot_x_deg)
    ]
    pd.DataFrame(dict(zip(COUPLING_COLUMNS, values, strict=True))).to_csv(path, index=False)
    return path
