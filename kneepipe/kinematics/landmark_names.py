"""Canonical landmark names per bone, and the point a landmark (a point or a patch) stands for.

The landmark contract of docs/contributing.md "Landmarks": :data:`LANDMARKS` names every
landmark the frames (:mod:`kneepipe.kinematics.acs`), the models and the file readers
(:mod:`kneepipe.io.landmarks`) use, and :func:`landmark_point` is the rule that a patch stands
for its mean. It imports nothing of kneepipe, so that :mod:`.acs` (frames from landmarks) and
:mod:`.landmarks` (estimates, which need the frames) can both use it.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

FloatArray = NDArray[np.float64]

__all__ = ["LANDMARKS", "landmark_point"]

LANDMARKS: dict[str, tuple[str, ...]] = {
    "femur": ("medial_epicondyle", "lateral_epicondyle", "hip_centre"),
    "patella": ("superior", "inferior", "medial", "lateral", "tendon_origin"),
    "tibia": (
        "medial_condyle",
        "lateral_condyle",
        "medial_malleolus",
        "lateral_malleolus",
        "ankle_centre",
        "tuberosity",
    ),
}
"""Canonical landmark names per bone (docs/formats.md)."""


def landmark_point(value: ArrayLike) -> FloatArray:
    """The point a landmark stands for: itself, or the mean of a patch.

    Parameters
    ----------
    value : (3,) or (k, 3) float
        One point or a patch of ``k >= 1`` points (mm, any one frame).

    Returns
    -------
    (3,) float
        A new array.

    Raises
    ------
    ValueError
        Wrong shape, an empty patch, or non-finite values.

    Examples
    --------
    >>> landmark_point([[0, 0, 0], [2, 4, 6]]).tolist()
    [1.0, 2.0, 3.0]
    """
    try:
        p = np.array(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ValueError(
            f"a landmark must be numbers [x, y, z] or [[x, y, z], ...]: {exc}"
        ) from None
    if p.ndim == 2 and p.shape[1] == 3 and p.shape[0] >= 1:
        p = p.mean(axis=0)
    if p.shape != (3,):
        raise ValueError(f"a landmark must have shape (3,) or (k, 3) with k >= 1, got {p.shape}")
    if not np.all(np.isfinite(p)):
        raise ValueError("a landmark contains NaN or inf")
    return p
