"""Physical plausibility of one pose's registered bones: bone gaps and TF flexion (pure).

After the three bones of a pose are registered, their relative placement must be a knee's:

* **No interpenetration.** The deepest vertex of the patella (tibia) inside the femur, or of the
  femur inside it, must be under :data:`PENETRATION_MAX_MM` (1 mm: a registration error of a
  few tenths of a mm makes bones touch, not overlap by a millimetre).
* **A physiological bone-to-bone gap.** The smallest femur-patella and femur-tibia distances
  (python-fcl, exact triangle-triangle) are the articular cartilage between the bones (and, for
  the TF joint, what the menisci leave): measured on the real Lenhart 2015 knee (../shared
  real-geometry) 5.2 mm PF and 2.7 mm TF; on the synthetic cohort (truth poses, 180 per joint)
  4.6-6.8 mm PF and 3.3-4.8 mm TF; healthy adult cartilage is 2-4 mm per surface. A gap above
  :data:`PF_GAP_MAX_MM` (12) or :data:`TF_GAP_MAX_MM` (10) means a bone is not where the joint
  is. No lower bound: an arthritic joint space can close (gap 0 without overlap).
* **TF flexion near the pose's nominal flexion.** A lunge pose named for 45 deg is not at 90:
  more than :data:`FLEXION_OFF_NOMINAL_DEG` (25 deg) off means the outlines of another pose, or
  a femur or tibia in a wrong minimum.

Each failed check flags the bone it concerns (the patella for a PF problem, the tibia for a TF
one; the femur is shared) with a reason a person can act on.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from ..geometry.mesh import Surface, distances_to_posed_surface, min_gap
from ..geometry.transforms import invert_transform

FloatArray = NDArray[np.float64]

PENETRATION_MAX_MM = 1.0
PF_GAP_MAX_MM = 12.0
TF_GAP_MAX_MM = 10.0
FLEXION_OFF_NOMINAL_DEG = 25.0
#: Vertices farther than this from the other surface are not searched for penetration (mm).
_SEARCH_MM = 20.0


@dataclass(frozen=True)
class Contact:
    """Placement of one bone against the femur.

    Attributes
    ----------
    gap_mm : float
        Smallest bone-to-bone distance (mm; 0 when the surfaces touch or cross).
    penetration_mm : float
        Deepest vertex of either bone inside the other (mm; 0 when none is).
    """

    gap_mm: float
    penetration_mm: float


def _depth_inside(a: Surface, b: Surface, T_a_b: FloatArray) -> float:
    """Deepest vertex of ``b`` (posed in frame A by ``T_a_b``) inside surface ``a`` (mm)."""
    Vb = b.vertices @ T_a_b[:3, :3].T + T_a_b[:3, 3]
    d, closest, normal = distances_to_posed_surface(Vb, a, np.eye(4), max_distance_mm=_SEARCH_MM)
    ok = np.isfinite(d)
    inside = ok.copy()
    inside[ok] = np.einsum("ij,ij->i", Vb[ok] - closest[ok], normal[ok]) < 0.0
    return float(d[inside].max()) if inside.any() else 0.0


def contact(
    femur: Surface, other: Surface, T_world_femur: FloatArray, T_world_other: FloatArray
) -> Contact:
    """Gap and penetration of ``other`` against the femur at one pose.

    Parameters
    ----------
    femur, other : Surface
        The two bones' meshes, each in its own mesh frame (mm).
    T_world_femur, T_world_other : (4, 4) float
        Their poses, bone-mesh frame -> world (mm).

    Returns
    -------
    Contact
        ``gap_mm`` (smallest distance, mm) and ``penetration_mm`` (deepest vertex of either bone
        inside the other, mm; computed only when the surfaces cross or nest).
    """
    T_femur_world = invert_transform(np.asarray(T_world_femur, float))
    T_femur_other = T_femur_world @ np.asarray(T_world_other, float)
    gap, _, _ = min_gap(femur, other, T_femur_other)
    # Surfaces that do not cross (gap > 0) are disjoint or nested; one vertex tells which, so
    # the vertex-wise depth (the slow part) is needed only when they cross or nest.
    if gap > 0.0 and not _nested(femur, other, T_femur_other):
        return Contact(gap, 0.0)
    depth = max(
        _depth_inside(femur, other, T_femur_other),
        _depth_inside(other, femur, invert_transform(T_femur_other)),
    )
    return Contact(gap, depth)


def _nested(a: Surface, b: Surface, T_a_b: FloatArray) -> bool:
    """Whether one closed surface lies inside the other (tested on one vertex of each)."""
    inv = invert_transform(T_a_b)
    for outer, inner, T in ((a, b, T_a_b), (b, a, inv)):
        v = inner.vertices[:1] @ T[:3, :3].T + T[:3, 3]
        _, closest, normal = distances_to_posed_surface(v, outer, np.eye(4))
        if float((v[0] - closest[0]) @ normal[0]) < 0.0:
            return True
    return False


def plausibility_flags(
    contacts: Mapping[str, Contact],
    tf_flexion_deg: float | None,
    nominal_flexion_deg: float | None,
) -> dict[str, list[str]]:
    """Flag reasons per bone from one pose's contacts and TF flexion (module docstring).

    Parameters
    ----------
    contacts : mapping ``"patella"`` / ``"tibia"`` -> Contact
        Each bone's contact with the femur (absent when the bone was not registered).
    tf_flexion_deg, nominal_flexion_deg : float or None
        Measured TF JCS flexion and the pose's nominal flexion (deg); None skips the check.

    Returns
    -------
    dict
        Bone -> reasons (only bones with at least one).
    """
    out: dict[str, list[str]] = {}
    limits = {"patella": PF_GAP_MAX_MM, "tibia": TF_GAP_MAX_MM}
    for bone, c in contacts.items():
        if c.penetration_mm > PENETRATION_MAX_MM:
            out.setdefault(bone, []).append(
                f"interpenetrates the femur by {c.penetration_mm:.1f} mm "
                f"(> {PENETRATION_MAX_MM:g} mm)"
            )
        if c.gap_mm > limits[bone]:
            out.setdefault(bone, []).append(
                f"{c.gap_mm:.1f} mm from the femur (bone gap > {limits[bone]:g} mm: not in "
                "contact through cartilage)"
            )
    if tf_flexion_deg is not None and nominal_flexion_deg is not None:
        off = tf_flexion_deg - nominal_flexion_deg
        if abs(off) > FLEXION_OFF_NOMINAL_DEG:
            out.setdefault("tibia", []).append(
                f"TF flexion {tf_flexion_deg:.0f} deg, {abs(off):.0f} deg from the pose's "
                f"nominal {nominal_flexion_deg:g} deg (> {FLEXION_OFF_NOMINAL_DEG:g})"
            )
    return out
