"""Array aliases and the unit-vector check shared by the trochlea modules (pure, no I/O)."""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]
BoolArray = NDArray[np.bool_]


def unit_vector(v: ArrayLike, name: str) -> FloatArray:
    """``v / |v|`` for a finite non-zero vector.

    Parameters
    ----------
    v : (3,) float
        A direction in any frame (e.g. the femur mesh frame's medial-to-lateral direction).
    name : str
        The argument's name, for the error message.

    Returns
    -------
    (3,) float
        The unit vector, same frame.

    Raises
    ------
    ValueError
        ``v`` is not a finite non-zero (3,) vector (the message names ``name``).
    """
    v = np.asarray(v, dtype=float)
    if v.shape != (3,) or not np.all(np.isfinite(v)) or np.linalg.norm(v) == 0:
        raise ValueError(f"{name} must be a finite non-zero (3,) vector, got {v!r}")
    return v / np.linalg.norm(v)
