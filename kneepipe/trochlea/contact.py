"""Selection rules 1 and 1b: the femoral vertices that face another bone across the joint space.

Everything is in the FEMUR MESH FRAME (mm); the other bone enters with its pose in the femur,
``T_femur_other = inv(T_world_femur) @ T_world_other``. Nothing here opens a file.

Rule 1, contact at one pose (:func:`facing_region`)
    Bone meshes never touch: 4-7 mm of cartilage lie between them, so a fixed "within 3 mm"
    rule selects nothing. The smallest bone-to-bone gap ``g`` at the pose is computed exactly
    (python-fcl) and a femoral vertex is selected when its distance to the other bone is at
    most ``g + gap_margin_mm`` and it FACES that bone (:func:`facing_mask`): the angle between
    its outward normal and the direction ``u`` to its closest point on the other bone is below
    ``facing_angle_deg``, and so is the angle between the other bone's outward normal there and
    ``-u``. This keeps the femoral articular surface that looks at the patella's (tibia's)
    articular surface and drops side walls and the patella's rim.
Rule 1b, per-side gap (:func:`side_region`)
    The medial and the lateral part (split rule 2, :mod:`.split`) are selected against their
    OWN smallest gap: a side's vertex is kept when its distance is at most the smallest distance
    of that side's facing vertices + the margin. Each facet carries its own cartilage, and a
    patella riding laterally at extension, or a tibia in slight varus at flexion, is several mm
    farther from one facet than from the other: against the pose's single smallest gap that
    facet gets few or no vertices. The side regions are taken from one wide region per pose
    (:data:`SIDE_GAP_SEARCH_MM` + the largest margin above the pose's gap): a side whose
    closest facing vertex lies farther than that faces nothing.
Rule 3, union over poses (:func:`side_union`)
    A surface selected at several poses (the hinge: every hinge pose) is the union of the
    side's regions at those poses.

The history of these rules (what each replaced, measured on the sample and the cohorts) is in
CHANGELOG.md, "Trochlea selection and fit rules: history".
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from ..geometry.mesh import Surface, distances_to_posed_surface, min_gap
from ._common import BoolArray, FloatArray, IntArray

#: A side whose closest facing vertex lies more than this above the pose's smallest gap (plus
#: the largest margin) does not face the other bone at that pose (mm), rule 1b.
SIDE_GAP_SEARCH_MM = 8.0
#: Facing tolerance of rule 1 (deg): the stage's ``trochlea.facing_angle_deg`` default.
FACING_ANGLE_DEG = 60.0


@dataclass(frozen=True)
class ContactRegion:
    """Femoral vertices facing another bone at one pose (femur mesh frame, mm).

    Attributes
    ----------
    vertex_ids : (k,) int
        Selected femur vertex ids, ascending.
    distance_mm : (k,) float
        Their distances to the other bone's surface (mm).
    min_gap_mm : float
        Smallest bone-to-bone gap at this pose (mm; 0 = touching or interpenetrating).
    threshold_mm : float
        ``min_gap_mm + gap_margin_mm``, the distance cut-off used (mm).
    facing_normal : (k, 3) float, optional
        Outward unit normal of the other bone at each vertex's closest point (femur frame).
    """

    vertex_ids: IntArray
    distance_mm: FloatArray
    min_gap_mm: float
    threshold_mm: float
    facing_normal: FloatArray | None = None


def facing_mask(
    points: ArrayLike,
    normals: ArrayLike,
    closest: ArrayLike,
    other_normals: ArrayLike,
    facing_angle_deg: float,
) -> BoolArray:
    """The facing test of rule 1 (shared by the stage's vertex and dense selections and the truth).

    Parameters
    ----------
    points : (k, 3) float
        Femoral points (any one frame, mm).
    normals : (k, 3) float
        Their outward unit normals (same frame).
    closest : (k, 3) float
        Each point's closest point on the other bone (same frame, mm).
    other_normals : (k, 3) float
        Outward unit normal of the other bone at ``closest`` (same frame).
    facing_angle_deg : float
        Largest angle (deg) between ``normals`` and the direction ``u`` from the point to its
        closest point, and between ``other_normals`` and ``-u``.

    Returns
    -------
    (k,) bool
        True where both angles are within the limit. Where the two points coincide (touching
        bones, ``|closest - point| <= 1e-9`` mm) ``u`` is undefined and ``-other_normals`` is
        used.
    """
    p = np.asarray(points, dtype=float)
    n_f = np.asarray(normals, dtype=float)
    n_o = np.asarray(other_normals, dtype=float)
    to = np.asarray(closest, dtype=float) - p
    length = np.linalg.norm(to, axis=1)
    u = np.where(length[:, None] > 1e-9, to / np.maximum(length, 1e-300)[:, None], -n_o)
    cos_lim = np.cos(np.radians(facing_angle_deg))
    return (np.einsum("ij,ij->i", n_f, u) >= cos_lim) & (np.einsum("ij,ij->i", n_o, -u) >= cos_lim)


def facing_region(
    femur: Surface,
    other: Surface,
    T_femur_other: ArrayLike,
    *,
    gap_margin_mm: float,
    facing_angle_deg: float = FACING_ANGLE_DEG,
) -> ContactRegion:
    """Femoral vertices facing the other bone within (smallest gap + margin): rule 1.

    Parameters
    ----------
    femur : Surface
        Femur mesh (femur mesh frame, mm).
    other : Surface
        Patella or tibia mesh (its own mesh frame, mm).
    T_femur_other : (4, 4) float
        Pose of the other bone in the femur frame.
    gap_margin_mm : float
        Margin above the smallest gap (mm), ``trochlea.gap_margin_mm``.
    facing_angle_deg : float
        Largest angle between a normal and the line to the facing point (deg).

    Returns
    -------
    ContactRegion
        Possibly empty (``vertex_ids`` of length 0).
    """
    if not gap_margin_mm >= 0:
        raise ValueError(f"gap_margin_mm must be >= 0, got {gap_margin_mm}")
    gap, _, _ = min_gap(femur, other, T_femur_other)
    threshold = gap + float(gap_margin_mm)
    d, closest, normal_other = distances_to_posed_surface(
        femur.vertices, other, T_femur_other, max_distance_mm=threshold
    )
    near = np.flatnonzero(np.isfinite(d))
    facing = facing_mask(
        femur.vertices[near],
        femur.vertex_normals[near],
        closest[near],
        normal_other[near],
        facing_angle_deg,
    )
    ids = near[facing]
    return ContactRegion(
        vertex_ids=ids.astype(np.int64),
        distance_mm=d[ids],
        min_gap_mm=gap,
        threshold_mm=threshold,
        facing_normal=normal_other[ids],
    )


def facing_distances(
    points: FloatArray,
    normals: FloatArray,
    other: Surface,
    T_femur_other: ArrayLike,
    facing_angle_deg: float,
    max_distance_mm: float | None,
) -> tuple[FloatArray, FloatArray]:
    """Distances of femoral points to the posed other bone where they face it: rule 1 on points.

    Parameters
    ----------
    points : (n, 3) float
        Femoral points (femur mesh frame, mm), e.g. dense samples.
    normals : (n, 3) float
        Their outward unit normals (femur mesh frame).
    other : Surface
        Patella or tibia mesh (its own mesh frame, mm).
    T_femur_other : (4, 4) float
        Pose of the other bone in the femur mesh frame (mm).
    facing_angle_deg : float
        Facing tolerance of :func:`facing_mask` (deg).
    max_distance_mm : float or None
        Cut-off of the closest-point query (mm; None: none).

    Returns
    -------
    distance_mm : (n,) float
        Distance to the other bone's surface (mm); inf where the point does not face it or lies
        beyond ``max_distance_mm``.
    other_normals : (n, 3) float
        Outward unit normal of the other bone at each closest point (femur mesh frame); NaN
        beyond the cut-off.
    """
    d, closest, n_o = distances_to_posed_surface(
        points, other, T_femur_other, max_distance_mm=max_distance_mm
    )
    near = np.flatnonzero(np.isfinite(d))
    ok = np.zeros(len(d), dtype=bool)
    ok[near] = facing_mask(points[near], normals[near], closest[near], n_o[near], facing_angle_deg)
    return np.where(ok, d, np.inf), n_o


def side_region(wide: ContactRegion, mask: BoolArray, margin_mm: float) -> ContactRegion:
    """One side of a pose's facing region within (that side's smallest gap + margin): rule 1b.

    Parameters
    ----------
    wide : ContactRegion
        Facing vertices of the pose within a wide distance (``SIDE_GAP_SEARCH_MM`` above the
        pose's smallest gap plus the largest margin).
    mask : (k,) bool
        The side's vertices among ``wide.vertex_ids``.
    margin_mm : float
        Margin above the side's smallest gap (mm).

    Returns
    -------
    ContactRegion
        ``min_gap_mm`` is the SIDE's smallest vertex distance (inf when the side faces nothing).
    """
    ids, d = wide.vertex_ids[mask], wide.distance_mm[mask]
    fn = None if wide.facing_normal is None else wide.facing_normal[mask]
    if len(d) == 0:
        return ContactRegion(ids, d, float("inf"), float("inf"), fn)
    g = float(d.min())
    keep = d <= g + margin_mm
    return ContactRegion(
        ids[keep], d[keep], g, g + float(margin_mm), None if fn is None else fn[keep]
    )


def side_union(
    wides: dict[str, ContactRegion], masks: dict[str, BoolArray], margin_mm: float
) -> tuple[IntArray, dict[str, ContactRegion]]:
    """One side's regions at each pose within its own gap + margin and their union: rules 1b, 3.

    Parameters
    ----------
    wides : dict of str to ContactRegion
        Each pose's wide facing region (:func:`facing_region` with a large margin).
    masks : dict of str to (k_pose,) bool
        Per pose, the side's vertices among ``wides[pose].vertex_ids``.
    margin_mm : float
        Margin above the side's smallest gap at each pose (mm).

    Returns
    -------
    vertex_ids : (k,) int
        Union of the side's femur vertex ids over the poses, ascending (the hinge: over the hinge
        poses, rule 3).
    regions : dict of str to ContactRegion
        The side's region at each pose (:func:`side_region`).
    """
    regs = {p: side_region(w, masks[p], margin_mm) for p, w in wides.items()}
    ids = (
        np.unique(np.concatenate([r.vertex_ids for r in regs.values()]))
        if regs
        else np.zeros(0, np.int64)
    ).astype(np.int64)
    return ids, regs


def pose_gap_region(wide: ContactRegion, margin_mm: float) -> ContactRegion:
    """A pose's facing region within (the POSE's smallest gap + margin): rule 1 on a wide region.

    Parameters
    ----------
    wide : ContactRegion
        Facing vertices of the pose within a wide distance of its smallest gap
        (:func:`facing_region` with a large margin).
    margin_mm : float
        Margin above the pose's smallest gap (mm).

    Returns
    -------
    ContactRegion
        The vertices of ``wide`` within ``wide.min_gap_mm + margin_mm``; ``facing_normal`` is
        not carried over (None). Used to locate the split planes (rules 2, 2b).
    """
    keep = wide.distance_mm <= wide.min_gap_mm + margin_mm
    return ContactRegion(
        wide.vertex_ids[keep],
        wide.distance_mm[keep],
        wide.min_gap_mm,
        wide.min_gap_mm + margin_mm,
    )
