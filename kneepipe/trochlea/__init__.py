"""Trochlear and condylar surface selection, cylinder fits and the PF/TF axes (pure, no I/O).

- :mod:`.selection`: femoral surfaces facing the patella / tibia at registered poses, split into
  medial and lateral, its numbered rules applied in order; one module per rule:
  :mod:`.contact` (rules 1, 1b, 3: facing vertices, each side's own gap, the union over poses),
  :mod:`.area` (1c: widening a small patch by area), :mod:`.split` (2, 2b: groove and notch
  planes), :mod:`.window` (5: the condylar arc window), :mod:`.dense` (6: dense face samples),
  :mod:`.user` (7: user selections).
- :mod:`.axes`: multi-start cylinder fits of those surfaces and the hinge / EFC / FFC /
  tf_extension / tf_flexion axes through the facet centres.

All arrays are in the femur mesh frame (mm).
"""

from .axes import (
    AXIS_SURFACES,
    SURFACE_NAMES,
    FacetFit,
    axes_from_facets,
    axis_direction,
    fit_facet,
)
from .selection import (
    ContactRegion,
    SurfaceSelection,
    facing_region,
    groove_position,
    select_surfaces,
    split_medial_lateral,
    vertex_ids_from_patch,
)

__all__ = [
    "AXIS_SURFACES",
    "SURFACE_NAMES",
    "ContactRegion",
    "FacetFit",
    "SurfaceSelection",
    "axes_from_facets",
    "axis_direction",
    "facing_region",
    "fit_facet",
    "groove_position",
    "select_surfaces",
    "split_medial_lateral",
    "vertex_ids_from_patch",
]
