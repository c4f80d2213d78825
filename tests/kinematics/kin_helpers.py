"""Shared helpers for the kinematics tests (imported as a top-level module by pytest)."""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from kneepipe.geometry.transforms import make_transform


def random_rigid(rng: np.random.Generator, n: int | None = None, scale_mm: float = 200.0):
    """Random proper rigid transform(s): (4, 4) if n is None else (n, 4, 4)."""
    k = 1 if n is None else n
    R = Rotation.random(k, random_state=rng).as_matrix()
    T = make_transform(R, rng.uniform(-scale_mm, scale_mm, size=(k, 3)))
    return T[0] if n is None else T
