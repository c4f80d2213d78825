"""Competing minima of a registration, and whether the traced outlines can tell them apart.

The automatic search (:func:`kneepipe.registration.auto_register`) refines several candidate
starts and restarts, and they end in different local minima of the outline cost. The lowest one
wins; this module asks whether the outline noise could have made it win.

Test
----
For the winner ``A`` and a distinct competing minimum ``B`` (:func:`distinct_minima`: at least
``DISTINCT_DEG`` or ``DISTINCT_MM`` of mTRE away), both evaluated on the same traced points with
the independent-error Huber cost ``C = sum rho(r_i)`` of :mod:`.optimise`, a perturbation ``e``
of the traced points along their residual normals changes the cost difference by
``d(C_B - C_A) = g . e`` with ``g_i = psi(r_B,i) - psi(r_A,i)`` (``psi`` = Huber's influence,
``clip(r, -k, k)``). Under the outline error model estimated from the winner's residuals
(:func:`kneepipe.registration.estimate_error_model`: SD ``s``, correlation length ``l`` and
correlated fraction ``f`` along each traced polyline), ``Var(g . e) = s^2 g^T C g`` with ``C`` the
model's correlation matrix (:meth:`kneepipe.registration.cost.Whitener.quadratic`). The
separation of the two minima is

    ``z = (C_B - C_A) / sqrt(s^2 g^T C g)``

the cost difference in units of its own noise SD. ``z < Z_AMBIGUOUS`` (2: a 2.3 % chance that
noise alone reverses a difference that large): the outlines do not determine which minimum is
the bone's pose, and the registration is flagged ``ambiguous`` with the competitor's pose, cost
and ``z`` recorded. The threshold is a property of the noise model, not tuned on results.

Competitors are refined with the full stopping rule first (the search stops its candidates
early), so that both costs are minima to the same tolerance: the one closest in ``z`` always,
the others when their ``z`` before refinement is below ``REFINE_BELOW_Z``.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, replace

import numpy as np
from numpy.typing import NDArray

from ..geometry.silhouette import SilhouetteMesh
from ..geometry.transforms import rotation_angle_rad
from .cost import ViewData
from .optimise import (
    DEFAULT_REFINE,
    ERROR_CORRELATED_FRACTION,
    ERROR_CORRELATION_MM,
    ESTIMATE_MIN_FRACTION,
    FTOL,
    RefineOptions,
    RegistrationResult,
    estimate_error_model,
    refine_pose,
)

FloatArray = NDArray[np.float64]

#: Separation (cost difference in SDs of its noise) below which two minima are ambiguous.
Z_AMBIGUOUS = 2.0
#: A competing minimum is distinct from the winner beyond this rotation (deg) or mTRE (mm).
DISTINCT_DEG = 5.0
DISTINCT_MM = 2.0
#: Competitors (lowest cost first) tested; beyond the first, only those whose separation before
#: refinement is below REFINE_BELOW_Z are refined (refining lowers a competitor's cost, so the
#: separation before refinement is an upper estimate).
N_COMPETITORS = 3
REFINE_BELOW_Z = 3.0 * Z_AMBIGUOUS


@dataclass(frozen=True)
class Competitor:
    """The closest competing minimum of a registration.

    Attributes
    ----------
    T_world_bone : (4, 4) float
        Its pose (bone-mesh -> world, mm).
    cost, cost_best : float
        Independent-error Huber cost of the competitor and of the winner (mm^2).
    z : float
        Separation: ``(cost - cost_best)`` in SDs of its noise (module docstring).
    rotation_deg, mtre_mm : float
        How far it is from the winner (rotation angle; mean vertex displacement).
    rms_mm : float
        RMS over both views' traced points at the competitor (mm).
    """

    T_world_bone: FloatArray
    cost: float
    cost_best: float
    z: float
    rotation_deg: float
    mtre_mm: float
    rms_mm: float

    @property
    def ambiguous(self) -> bool:
        return self.z < Z_AMBIGUOUS

    def to_dict(self) -> dict:
        """JSON-ready (the register stage's ``ambiguity`` entry)."""
        return {
            "T_world_bone": np.round(self.T_world_bone, 10).tolist(),
            "cost": round(self.cost, 6),
            "cost_best": round(self.cost_best, 6),
            "z": round(self.z, 3),
            "rotation_deg": round(self.rotation_deg, 3),
            "mtre_mm": round(self.mtre_mm, 3),
            "rms_mm": round(self.rms_mm, 6),
            "ambiguous": self.ambiguous,
        }


def pose_distance(
    vertices: FloatArray, T_world_bone_a: FloatArray, T_world_bone_b: FloatArray
) -> tuple[float, float]:
    """Rotation angle and mean vertex displacement between two poses of one mesh.

    Parameters
    ----------
    vertices : (n, 3) float
        The mesh's vertices, bone-mesh frame (mm).
    T_world_bone_a, T_world_bone_b : (4, 4) float
        The two poses, bone-mesh frame -> world (mm).

    Returns
    -------
    rotation_deg : float
        Angle of the relative rotation ``R_a^T R_b`` (deg).
    mtre_mm : float
        Mean distance between each vertex's two world positions (mm).
    """
    a = vertices @ T_world_bone_a[:3, :3].T + T_world_bone_a[:3, 3]
    b = vertices @ T_world_bone_b[:3, :3].T + T_world_bone_b[:3, 3]
    R_bone_a_bone_b = T_world_bone_a[:3, :3].T @ T_world_bone_b[:3, :3]
    angle = float(np.rad2deg(rotation_angle_rad(R_bone_a_bone_b)))
    return angle, float(np.mean(np.linalg.norm(a - b, axis=1)))


def distinct_minima(
    best: RegistrationResult,
    minima: Sequence[RegistrationResult],
    vertices: FloatArray,
) -> list[RegistrationResult]:
    """The minima distinct from ``best`` and from each other, lowest cost first.

    Distinct: at least :data:`DISTINCT_DEG` rotation or :data:`DISTINCT_MM` mTRE apart
    (:func:`pose_distance`).

    Parameters
    ----------
    best : RegistrationResult
        The winner of the search.
    minima : sequence of RegistrationResult
        Every refinement of the search (``info["minima"]``), poses bone-mesh frame -> world (mm).
    vertices : (n, 3) float
        The bone's mesh vertices, bone-mesh frame (mm).

    Returns
    -------
    list of RegistrationResult
        Taken from ``minima``, lowest ``cost`` first.
    """
    kept: list[RegistrationResult] = []
    for m in sorted(minima, key=lambda r: r.cost):
        others = [best, *kept]
        if all(
            (lambda d: d[0] >= DISTINCT_DEG or d[1] >= DISTINCT_MM)(
                pose_distance(vertices, o.T_world_bone, m.T_world_bone)
            )
            for o in others
        ):
            kept.append(m)
    return kept


def separation(
    best: RegistrationResult,
    other: RegistrationResult,
    views: Sequence[ViewData],
    robust_scale_mm: float,
    error_model: dict,
) -> float:
    """``z`` of the module docstring: ``(C_other - C_best) / SD``.

    Parameters
    ----------
    best, other : RegistrationResult
        Two minima with ``residuals`` evaluated on the same traced points (same ``view_slices``).
    views : sequence of ViewData
        The traced points (detector mm).
    robust_scale_mm : float
        Huber scale ``k`` of the cost (mm).
    error_model : dict
        :func:`kneepipe.registration.estimate_error_model` of ``best`` (``correlation_mm``,
        ``correlated_fraction``, ``sd_mm``); correlated only from ``ESTIMATE_MIN_FRACTION``.

    Returns
    -------
    float
        The cost difference in SDs of its noise (dimensionless); inf when the SD is 0.
    """
    k = float(robust_scale_mm)
    g = np.clip(other.residuals.r, -k, k) - np.clip(best.residuals.r, -k, k)
    correlated = error_model["correlated_fraction"] >= ESTIMATE_MIN_FRACTION
    var = 0.0
    for v, sl in zip(views, best.residuals.view_slices, strict=True):
        W = (
            v.whitener(error_model["correlation_mm"], error_model["correlated_fraction"])
            if correlated
            else None
        )
        gv = g[sl]
        var += W.quadratic(gv) if W is not None else float(gv @ gv)
    sd = float(error_model["sd_mm"]) * np.sqrt(var)
    return float((other.cost - best.cost) / sd) if sd > 0 else float("inf")


def closest_competitor(
    smesh: SilhouetteMesh,
    views: Sequence[ViewData],
    best: RegistrationResult,
    minima: Sequence[RegistrationResult],
    *,
    options: RefineOptions = DEFAULT_REFINE,
) -> Competitor | None:
    """The distinct competing minimum with the smallest separation, or None when there is none.

    Parameters
    ----------
    smesh : SilhouetteMesh
    views : sequence of ViewData
    best : RegistrationResult
        The winner of the independent-error search (its ``residuals`` at its pose).
    minima : sequence of RegistrationResult
        Every refinement of the search (``info["minima"]`` of
        :func:`kneepipe.registration.auto_register`).
    options : RefineOptions
        The search's options: its Huber scale (mm) scores the minima, and the competitors are
        refined with its iteration limits and tolerance under the independent-error cost (the
        fixed error model and ``ftol`` are replaced by none and ``FTOL``: the full stopping rule).

    Returns
    -------
    Competitor or None
        The competing minimum with the smallest separation ``z``, poses ``T_world_bone``
        (bone-mesh frame -> world, mm); None when the winner has no residuals or no distinct
        minimum survives its refinement.
    """
    if best.residuals is None:
        return None
    robust_scale_mm = options.robust_scale_mm
    competing = replace(
        options,
        ftol=FTOL,
        error_correlation_mm=ERROR_CORRELATION_MM,
        error_correlated_fraction=ERROR_CORRELATED_FRACTION,
    )
    error_model = estimate_error_model(best.residuals, views, robust_scale_mm)
    cands = [
        (separation(best, c, views, robust_scale_mm, error_model), c)
        for c in distinct_minima(best, minima, smesh.vertices)[:N_COMPETITORS]
        if c.residuals is not None
    ]
    cands.sort(key=lambda zc: zc[0])
    out: Competitor | None = None
    for k, (z_coarse, cand) in enumerate(cands):
        if k > 0 and z_coarse >= REFINE_BELOW_Z:
            break
        alt = refine_pose(smesh, views, cand.T_world_bone, options=competing, pre_align=False)
        rot, mtre = pose_distance(smesh.vertices, best.T_world_bone, alt.T_world_bone)
        if rot < DISTINCT_DEG and mtre < DISTINCT_MM:  # refined into the winner's basin
            continue
        z = separation(best, alt, views, robust_scale_mm, error_model)
        if out is None or z < out.z:
            out = Competitor(alt.T_world_bone, alt.cost, best.cost, z, rot, mtre, alt.rms_mm)
    return out
