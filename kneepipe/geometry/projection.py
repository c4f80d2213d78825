"""Projection models of the two X-ray views: world points (mm) -> detector coordinates (mm).

World frame (EOS cabin): origin at the isocentre, z vertical (up, the scan direction).

* frontal view: source at ``(-f, 0, z)``, beam along +x, detector plane at ``x = D - f``;
* lateral view: source at ``(0, -f, z)``, beam along +y, detector plane at ``y = D - f``.

``f`` = source-to-isocentre and ``D`` = source-to-detector distance (study.yaml ``imaging``).

Detector coordinates ``(u, v)`` are millimetres **referred to the isocentre plane** (the plane
through the origin perpendicular to the beam): ``u`` is the world horizontal coordinate where the
ray through the point crosses that plane (world +y for the frontal view, world +x for the lateral
view) and ``v`` is the world height where it crosses it. A point on the isocentre plane therefore
projects onto its own (horizontal, z) coordinates, whatever the model. A pixel size from a DICOM
header or study.yaml ``pixel_mm`` is taken to be the pitch at the isocentre plane (EOS images are
resampled that way: research/registration-anchors.md section 3.1), so ``col = u / pixel_mm + c0``
and ``row = r0 - v / pixel_mm`` (conversion in :mod:`kneepipe.io`).

Models
------
``eos`` (slot scanner, a "pushbroom" camera whose centre is a vertical line):
    perspective horizontally, parallel vertically: ``u = h f / (f + d)``, ``v = z``.
``pinhole`` (cone beam, point source at height 0):
    ``u = h f / (f + d)``, ``v = z f / (f + d)``.
``parallel``:
    ``u = h``, ``v = z``.

with ``d`` the depth coordinate along the beam (x frontal, y lateral) and ``h`` the horizontal
coordinate (y frontal, x lateral). ``D`` does not enter referred-to-isocentre coordinates; it is
kept for converting detector-plane pixel pitches.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

FloatArray = NDArray[np.float64]
_AXES = {"frontal": (0, 1), "lateral": (1, 0)}  # view -> (depth axis, horizontal axis)


@dataclass(frozen=True)
class Projection:
    """One view's projection model.

    Parameters
    ----------
    view : {'frontal', 'lateral'}
    kind : {'eos', 'pinhole', 'parallel'}
    source_isocentre_mm : float
        f, source-to-isocentre distance (mm).
    source_detector_mm : float
        D, source-to-detector distance (mm).
    """

    view: str
    kind: str = "eos"
    source_isocentre_mm: float = 987.0
    source_detector_mm: float = 1300.0

    def __post_init__(self) -> None:
        if self.view not in _AXES:
            raise ValueError(f"view must be 'frontal' or 'lateral', got {self.view!r}")
        if self.kind not in ("eos", "pinhole", "parallel"):
            raise ValueError(f"kind must be eos, pinhole or parallel, got {self.kind!r}")
        if not 0 < self.source_isocentre_mm < self.source_detector_mm:
            raise ValueError("need 0 < source_isocentre_mm < source_detector_mm")

    @property
    def depth_axis(self) -> int:
        """World axis index along the beam (0 = x for frontal, 1 = y for lateral)."""
        return _AXES[self.view][0]

    @property
    def horizontal_axis(self) -> int:
        """World axis index that ``u`` measures (1 = y for frontal, 0 = x for lateral)."""
        return _AXES[self.view][1]

    @property
    def beam_direction(self) -> FloatArray:
        """Unit vector of the central beam in the world frame."""
        e = np.zeros(3)
        e[self.depth_axis] = 1.0
        return e

    # ---- forward ---------------------------------------------------------------------------
    def project(self, points_world_mm: ArrayLike) -> FloatArray:
        """Project world points (n, 3) mm to detector coordinates (n, 2) mm (isocentre plane)."""
        return self.project_with_jacobian(points_world_mm, jacobian=False)[0]

    def project_with_jacobian(
        self, points_world_mm: ArrayLike, jacobian: bool = True
    ) -> tuple[FloatArray, FloatArray | None]:
        """Project points and return d(u, v)/d(x, y, z).

        Returns
        -------
        uv_mm : (n, 2) float
            Detector coordinates, mm at the isocentre plane.
        J : (n, 2, 3) float or None
            Jacobian of (u, v) with respect to the world point (dimensionless).
        """
        P = np.asarray(points_world_mm, dtype=float)
        da, ha = self.depth_axis, self.horizontal_axis
        d, h, z = P[..., da], P[..., ha], P[..., 2]
        f = self.source_isocentre_mm
        uv = np.empty((*P.shape[:-1], 2))
        J = np.zeros((*P.shape[:-1], 2, 3)) if jacobian else None
        if self.kind == "parallel":
            uv[..., 0], uv[..., 1] = h, z
            if J is not None:
                J[..., 0, ha] = 1.0
                J[..., 1, 2] = 1.0
            return uv, J
        denom = f + d
        if np.any(denom <= 0):
            raise ValueError("a point lies at or behind the X-ray source")
        m = f / denom
        uv[..., 0] = h * m
        uv[..., 1] = z * m if self.kind == "pinhole" else z
        if J is not None:
            dm = -f / denom**2
            J[..., 0, ha] = m
            J[..., 0, da] = h * dm
            if self.kind == "pinhole":
                J[..., 1, 2] = m
                J[..., 1, da] = z * dm
            else:
                J[..., 1, 2] = 1.0
        return uv, J

    # ---- rays ----------------------------------------------------------------------------
    def ray_directions(self, points_world_mm: ArrayLike) -> FloatArray:
        """Direction (n, 3) of the X-ray through each world point, source -> point (not unit).

        The EOS source is a vertical line, so the ray is horizontal and depends on the point's
        position; for the pinhole it points away from the single source; for parallel it is the
        beam direction. Used to find silhouette edges (faces turning opposite ways to the ray).
        """
        P = np.asarray(points_world_mm, dtype=float)
        out = np.zeros_like(P)
        da = self.depth_axis
        if self.kind == "parallel":
            out[..., da] = 1.0
            return out
        out[...] = P
        out[..., da] = P[..., da] + self.source_isocentre_mm
        if self.kind == "eos":
            out[..., 2] = 0.0
        return out

    def back_project(self, uv_mm: ArrayLike) -> tuple[FloatArray, FloatArray]:
        """Rays through detector points: origins on the source (n, 3) and unit directions (n, 3)."""
        uv = np.asarray(uv_mm, dtype=float)
        f = self.source_isocentre_mm
        da, ha = self.depth_axis, self.horizontal_axis
        n = uv.shape[:-1]
        origin = np.zeros((*n, 3))
        target = np.zeros((*n, 3))  # the ray's point on the isocentre plane
        target[..., ha] = uv[..., 0]
        target[..., 2] = uv[..., 1]
        if self.kind == "parallel":
            origin[...] = target
            origin[..., da] = -f
        elif self.kind == "eos":
            origin[..., da] = -f
            origin[..., 2] = uv[..., 1]
        else:
            origin[..., da] = -f
        direction = target - origin
        direction /= np.linalg.norm(direction, axis=-1, keepdims=True)
        return origin, direction

    def detector_magnification(self) -> float:
        """D / f: scale from the isocentre plane to the physical detector plane."""
        return self.source_detector_mm / self.source_isocentre_mm


def projection_from_geometry(view: str, geometry: object) -> Projection:
    """Build a :class:`Projection` from a ``config.ViewGeometry`` (or an object with its fields).

    Parameters
    ----------
    view : {"frontal", "lateral"}
        The view.
    geometry : object
        With ``projection`` (kind), ``source_isocentre_mm`` and ``source_detector_mm`` (mm).

    Returns
    -------
    Projection
    """
    return Projection(
        view=view,
        kind=geometry.projection,
        source_isocentre_mm=float(geometry.source_isocentre_mm),
        source_detector_mm=float(geometry.source_detector_mm),
    )
