"""Selection rule 1c: a side patch too small is widened until it covers an area.

Everything is in the FEMUR MESH FRAME (mm); nothing here opens a file. The order of the rule
is carried out by :func:`kneepipe.trochlea.selection.select_surfaces`; this module holds its
measures.

Rule 1c (``select_surfaces(min_area_mm2=..., margin_steps_mm=...)``)
    The order, shared with the synthetic truth (:func:`kneepipe.synth.truth.select_patch`, on
    dense exact samples): for each side on its own, at each margin in turn (``gap_margin_mm``,
    then the wider ``margin_steps_mm``), (i) select the side at that margin (rules 1b, 3; for
    the hinge its union over the hinge poses), (ii) apply the condylar arc window (rule 5,
    tf surfaces only), (iii) refine on dense samples (rule 6, when enabled), and only then
    (iv) measure the patch's area; stop at the first margin whose patch covers
    ``min_area_mm2`` (:data:`MIN_PATCH_AREA_MM2`), else keep the widest. With the dense
    refinement a widened patch is then cut back to the margin at which it just covers the area
    (its samples closest to the facing bone, :func:`area_margin`), between the last margin that
    fell short and the first that did not, so that the patch changes continuously with the
    poses instead of jumping to the next margin step. The area is that of the dense patch
    (samples x area per sample), without the refinement that of the vertices
    (:func:`vertex_areas`; no cut-back there). The criterion is an area, not a vertex count,
    so that it does not depend on the mesh resolution; without the dense refinement a side
    must also have ``min_points`` vertices, so that a fit to the vertices can run.

The history of the rule is in CHANGELOG.md, "Trochlea selection and fit rules: history".
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike

from ..geometry.mesh import Surface
from ._common import FloatArray

#: Default smallest area of a side patch before its margin is widened (mm^2), rule 1c.
MIN_PATCH_AREA_MM2 = 150.0
#: Wider selection margins tried in turn when a side patch is too small (mm), rule 1c.
MARGIN_STEPS_MM: tuple[float, ...] = (4.0, 6.0, 8.0, 10.0)


def vertex_areas(femur: Surface) -> FloatArray:
    """Surface area each vertex represents: a third of the area of each incident face.

    Parameters
    ----------
    femur : Surface
        A mesh (its own frame, mm).

    Returns
    -------
    (n_vertices,) float
        Area per vertex (mm^2); they sum to the mesh's area.
    """
    tri = femur.vertices[femur.faces]
    a = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    return np.bincount(femur.faces.ravel(), np.repeat(a / 3.0, 3), minlength=len(femur.vertices))


def area_margin(
    excess_mm: ArrayLike, area_per_point_mm2: float, min_area_mm2: float, floor_mm: float
) -> float:
    """Smallest margin (mm), at least ``floor_mm``, whose points cover ``min_area_mm2`` (rule 1c).

    Parameters
    ----------
    excess_mm : (n,) float
        Each point's distance above its side's smallest gap (mm).
    area_per_point_mm2 : float
        Surface area one point stands for (mm^2).
    min_area_mm2 : float
        Area to cover (mm^2).
    floor_mm : float
        The margin is never below this (the previous margin tried).

    Returns
    -------
    float
        The excess of the k-th closest point, ``k = ceil(min_area / area per point)``; the
        largest excess when there are fewer points (mm).
    """
    e = np.sort(np.asarray(excess_mm, dtype=float))
    if len(e) == 0 or area_per_point_mm2 <= 0:
        return float(floor_mm)
    k = int(np.ceil(min_area_mm2 / area_per_point_mm2))
    return float(max(floor_mm, e[min(k, len(e)) - 1]))
