"""Selection rule 7: a user's selection replaces the automatic one for that surface.

A selection is given as vertex ids of the canonical femur mesh or as a patch (a mesh or points)
in its frame, the FEMUR MESH FRAME (mm); :func:`vertex_ids_from_patch` turns a patch into the
femur vertex ids it covers. The file format is in :mod:`kneepipe.stages.trochlea`. Nothing here
opens a file.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike

from ..geometry.mesh import Surface
from ._common import IntArray


def vertex_ids_from_patch(
    femur: Surface,
    patch_vertices: ArrayLike,
    patch_faces: ArrayLike | None = None,
    *,
    tolerance_mm: float = 0.25,
) -> IntArray:
    """Femur vertex ids lying on a user's patch (a hand selection exported as a mesh).

    Parameters
    ----------
    femur : Surface
        Canonical femur mesh (femur mesh frame, mm).
    patch_vertices : (m, 3) float
        Patch vertices in the same frame (mm).
    patch_faces : (f, 3) int, optional
        Patch triangles. Without them (a point cloud), femur vertices within ``tolerance_mm``
        of a patch vertex are taken; with them, femur vertices within ``tolerance_mm`` of the
        patch surface (so a remeshed patch also works).
    tolerance_mm : float
        Distance tolerance (mm).

    Returns
    -------
    (k,) int
        Sorted femur vertex ids.
    """
    pv = np.asarray(patch_vertices, dtype=float)
    if pv.ndim != 2 or pv.shape[1] != 3 or len(pv) == 0:
        raise ValueError(f"patch_vertices must be a non-empty (m, 3) array, got {pv.shape}")
    if patch_faces is None or len(np.asarray(patch_faces)) == 0:
        hits = femur.kdtree.query_ball_point(pv, r=tolerance_mm)
        ids = np.unique(np.concatenate([np.asarray(h, dtype=np.int64) for h in hits]))
        return ids
    patch = Surface(pv, patch_faces)
    d, _, _ = patch.closest_points(femur.vertices, max_distance_mm=tolerance_mm)
    return np.flatnonzero(np.isfinite(d)).astype(np.int64)
