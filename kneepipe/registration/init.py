"""Initial poses without a human: candidate orientations, translation from the outlines, refine.

Frames and units as in :mod:`kneepipe.registration.cost` (world and bone-mesh mm, detector mm).

Automatic initialisation (:func:`auto_register`)
------------------------------------------------
1. World long-axis direction from the traced outlines: the major principal axis of the traced
   points in each view, back-projected to the plane holding that view's beam; the two planes meet
   in a 3-D direction ``w`` (one view only: its in-plane direction). For an OPEN outline (a long
   bone traced near the knee, whose traced part may be wider than tall) also the direction from
   the traced centroid towards the open ends, which runs along the shaft
   (:func:`open_end_direction_world`, signed).
2. Candidate orientations: the mesh's longest principal axis ``a1`` (and, for a bone that is not
   elongated such as the patella, also ``a2``) is mapped onto ``+w`` and ``-w``, and spun about it
   in ``n_starts / 2`` equal steps. For a tapered long bone with an open outline only the
   candidates whose shaft (the mesh axis signed towards its narrow end,
   :func:`shaft_direction_mesh`) points towards the open ends are kept: measured on the sample
   cohort, a femur at EOS_90 (shaft nearly along the frontal beam) was otherwise registered
   flipped by 160 deg, its condyles on the traced condyles and its shaft where nothing was
   traced. Extra rotations (a neighbouring pose's result) are added.
3. Translation per candidate, no optimiser: the height comes from the traced outline's extent,
   shared by both views (EOS: the same row in both views; a traced outline OPEN at one end, a long
   bone traced near the knee only, is anchored at its closed end); the frontal ``u`` gives world
   ``y`` and the lateral ``u`` world ``x`` (centres of the traced extent against the projected
   outline within the same rows). Then a few translation-only ICP steps in 2-D (the outline of a
   shifted bone is the shifted outline to within the 1-2 % change of magnification).
4. Score: mean over traced points of ``min(d, 5 mm)^2`` with ``d`` the distance to the candidate's
   projected outer outline (one direction only, like the cost).
5. The best ``n_refine`` distinct candidates (>= 20 deg apart; twice as many for a bone that is
   not elongated, whose outlines have more near-equal minima) are refined by Levenberg-Marquardt
   (:func:`kneepipe.registration.optimise.refine_pose`); the lowest final cost wins.
6. Polish: restarts from the winner turned by +-20 deg about each of its principal axes (six
   refinements; a bone that is not elongated also +-40 deg, twelve), kept when the cost drops,
   repeated while it does: a candidate grid of 30 deg
   steps leaves starts up to about 25 deg off, at the edge of the refinement's capture range
   (measured: the patella's search failures came from there).
7. Fallback when the winner is not converged or its RMS exceeds ``flag_rms_mm``: the same search
   with ``a1`` mapped onto each world axis (+-x, +-y, +-z), 12 spins each, refining twice as many.
"""

from __future__ import annotations

import dataclasses
import itertools
import time
from collections.abc import Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.spatial.transform import Rotation

from ..geometry.silhouette import SilhouetteMesh
from ..geometry.transforms import rotation_angle_rad
from .cost import ViewData
from .optimise import DEFAULT_REFINE, RefineOptions, RegistrationResult, refine_pose
from .placement import open_end_gap_uv, translate_to_outlines

FloatArray = NDArray[np.float64]
#: Flat-cost test (``RefineOptions.ftol``) of the search's candidate refinements and restarts:
#: a coarse stop, the winner is then refined with the caller's ``options.ftol``.
SEARCH_FTOL = 1e-3


def outline_direction_world(views: Sequence[ViewData]) -> FloatArray:
    """Unit world direction whose projections best match a 2-D direction in every view.

    The 2-D direction is the major principal axis of the traced points (the shaft direction
    towards the open ends is :func:`open_end_direction_world`). With two views the planes that
    hold each view's direction and beam meet in the result; with one, it is that view's in-plane
    direction.

    Parameters
    ----------
    views : sequence of ViewData
        One or two views with traced points (detector mm).

    Returns
    -------
    (3,) float
        Unit vector, world frame, pointing up (``z >= 0``).
    """
    planes, dirs = [], []
    for v in views:
        q = v.points_uv_mm - v.points_uv_mm.mean(axis=0)
        evals, evecs = np.linalg.eigh(q.T @ q)
        du, dv = evecs[:, np.argmax(evals)]
        d3 = np.zeros(3)
        d3[v.projection.horizontal_axis] = du
        d3[2] = dv
        dirs.append(d3)
        planes.append(np.cross(v.projection.beam_direction, d3))
    if len(planes) >= 2:
        w = np.cross(planes[0], planes[1])
        if np.linalg.norm(w) > 1e-6:
            w /= np.linalg.norm(w)
            return w if w[2] >= 0 else -w
    w = dirs[0] / np.linalg.norm(dirs[0])
    return w if w[2] >= 0 else -w


def open_end_direction_world(views: Sequence[ViewData]) -> FloatArray | None:
    """Signed unit world direction from the traced points towards the open (cut) end.

    A long bone traced near the knee only: its shaft runs towards the open end, the widest gap
    of the traced outline (:func:`open_end_gap_uv`). Per view the 2-D vector from the traced
    centroid to the middle of that gap (detector mm) gives the world component along the view's
    ``u`` axis and, averaged over the views, the vertical one. The vectors are combined
    UNnormalised, so a view that sees the shaft foreshortened (a femur pointing at the frontal
    source in deep flexion) adds a short component instead of a noisy unit direction.

    Parameters
    ----------
    views : sequence of ViewData
        One or two views with traced points and polyline end points (detector mm).

    Returns
    -------
    (3,) float or None
        Unit vector, world frame; None when no view has open polylines (or the vectors cancel).
    """
    acc = np.zeros(3)
    n_v = 0
    for v in views:
        gap = open_end_gap_uv(v)
        if gap is None:
            continue
        d2 = gap.mean(axis=0) - v.points_uv_mm.mean(axis=0)
        acc[v.projection.horizontal_axis] += d2[0]
        acc[2] += d2[1]
        n_v += 1
    if n_v == 0:
        return None
    acc[2] /= n_v
    n = float(np.linalg.norm(acc))
    return acc / n if n > 1e-6 else None


#: Smallest ratio of the wide end's to the narrow end's radial spread for a bone to count as
#: tapered (:func:`shaft_direction_mesh`).
MIN_TAPER_RATIO = 1.3


def shaft_direction_mesh(smesh: SilhouetteMesh) -> FloatArray | None:
    """The mesh's longest principal axis signed towards its narrow end.

    A distal femur or proximal tibia cut at the MRI field of view is wide at the joint (condyles,
    plateau) and narrow at the shaft: the median distance of the vertices from the axis in the
    outer 30 % of its length at either end tells which end is the shaft.

    Parameters
    ----------
    smesh : SilhouetteMesh
        The bone (bone-mesh frame, mm) with its principal ``axes`` and ``centre``.

    Returns
    -------
    (3,) float or None
        Unit vector, bone-mesh frame; None when neither end is at least
        :data:`MIN_TAPER_RATIO` times wider than the other (no shaft to tell).
    """
    a1 = smesh.axes[:, 0]
    d = smesh.vertices - smesh.centre
    t = d @ a1
    r = np.linalg.norm(d - np.outer(t, a1), axis=1)
    lo, hi = float(t.min()), float(t.max())
    r_pos = np.median(r[t > hi - 0.3 * (hi - lo)])
    r_neg = np.median(r[t < lo + 0.3 * (hi - lo)])
    if r_neg >= MIN_TAPER_RATIO * r_pos:
        return a1.copy()
    if r_pos >= MIN_TAPER_RATIO * r_neg:
        return -a1
    return None


def _basis_with(w: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Two unit vectors completing ``w`` to a right-handed orthonormal basis."""
    helper = np.array([1.0, 0.0, 0.0]) if abs(w[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    p = np.cross(w, helper)
    p /= np.linalg.norm(p)
    return p, np.cross(w, p)


def candidate_rotations(
    smesh: SilhouetteMesh, directions: Sequence[ArrayLike], n_spin: int, *, both_axes: bool
) -> list[FloatArray]:
    """Rotations mapping a mesh principal axis onto +-each direction, spun about it.

    Parameters
    ----------
    smesh : SilhouetteMesh
        The bone (bone-mesh frame, mm) with its principal ``axes`` (columns, a proper rotation).
    directions : sequence of (3,) float
        World directions for the mesh's longest axis (normalised here).
    n_spin : int
        Spins about each direction (equal steps over 360 deg).
    both_axes : bool
        Also map the second principal axis onto the directions.

    Returns
    -------
    list of (3, 3) float
        ``R_world_bone`` candidates: ``len(directions) * 2 * n_spin`` (twice that with
        ``both_axes``), in the order direction, sign, spin, axis.
    """
    B = smesh.axes  # columns a1, a2, a3 (bone frame), proper rotation
    perms = [B]
    if both_axes:
        perms.append(np.stack([B[:, 1], B[:, 2], B[:, 0]], axis=1))
    out = []
    for w in directions:
        w = np.asarray(w, dtype=float)
        w = w / np.linalg.norm(w)
        for sign in (1.0, -1.0):
            ws = sign * w
            p, q = _basis_with(ws)
            for psi in np.arange(n_spin) * (2 * np.pi / n_spin):
                p2 = np.cos(psi) * p + np.sin(psi) * q
                W = np.stack([ws, p2, np.cross(ws, p2)], axis=1)
                for Bp in perms:
                    out.append(W @ Bp.T)
    return out


def _elongated(smesh: SilhouetteMesh) -> bool:
    """A long bone (femur, tibia) rather than a compact one (patella): second principal SD
    below 0.75 of the first."""
    return bool(smesh.axis_sd_mm[1] < 0.75 * smesh.axis_sd_mm[0])


def _polish(
    smesh: SilhouetteMesh,
    views: Sequence[ViewData],
    best: RegistrationResult,
    options: RefineOptions,
    angle_deg: float,
    minima: list[RegistrationResult] | None = None,
) -> tuple[RegistrationResult, int]:
    """Restart from the winner turned by +-angle about each of its principal axes; keep the best.

    A bone that is not elongated (patella) is also turned by +-2 angle: its near-symmetric
    outlines have wrong minima whose basins reach to within 20 deg of the truth (measured on a
    synthetic patella 40 deg off about its second axis, cost 4x the truth's, RMS still 0.5 mm:
    restarts at 20 deg fell back into it, at 30 or 40 deg they reached the truth).
    Repeated while a restart lowers the cost (at most two rounds). Every restart's result is
    appended to ``minima`` when given (the competing minima of :mod:`.ambiguity`).
    """
    angles = (angle_deg,) if _elongated(smesh) else (angle_deg, 2.0 * angle_deg)
    n = 0
    for _ in range(2):
        T = best.T_world_bone
        c = T[:3, :3] @ smesh.centre + T[:3, 3]
        axes_world = T[:3, :3] @ smesh.axes
        improved = False
        for k, sign, ang in itertools.product(range(3), (1.0, -1.0), angles):
            R = Rotation.from_rotvec(sign * np.deg2rad(ang) * axes_world[:, k]).as_matrix()
            D = np.eye(4)
            D[:3, :3] = R
            D[:3, 3] = c - R @ c
            res = refine_pose(smesh, views, D @ T, options=options)
            n += 1
            if minima is not None:
                minima.append(res)
            if res.cost < best.cost * (1.0 - 1e-3):
                best, improved = res, True
        if not improved:
            break
    return best, n


def _finish(
    smesh: SilhouetteMesh,
    views: Sequence[ViewData],
    best: RegistrationResult,
    options: RefineOptions,
) -> RegistrationResult:
    """Refine the winner with the full stopping rule; iterations add up over its chain."""
    final = refine_pose(smesh, views, best.T_world_bone, options=options, pre_align=False)
    if final.cost > best.cost:  # cannot happen by construction (accepted steps only lower it)
        final = dataclasses.replace(best, iterations=0, evaluations=0)
    final.iterations += best.iterations
    final.evaluations += best.evaluations
    return final


def _distinct_best(
    cands: list[tuple[float, FloatArray]], n: int, min_deg: float = 20.0
) -> list[FloatArray]:
    chosen: list[FloatArray] = []
    for _, T in sorted(cands, key=lambda c: c[0]):
        if all(np.rad2deg(rotation_angle_rad(T[:3, :3].T @ C[:3, :3])) >= min_deg for C in chosen):
            chosen.append(T)
        if len(chosen) == n:
            break
    return chosen


def auto_register(
    smesh: SilhouetteMesh,
    views: Sequence[ViewData],
    *,
    options: RefineOptions = DEFAULT_REFINE,
    n_starts: int = 24,
    n_refine: int = 3,
    extra_rotations: Sequence[ArrayLike] = (),
    flag_rms_mm: float = 1.0,
    polish_deg: float = 20.0,
) -> RegistrationResult:
    """Register a bone with no initial pose (see the module docstring).

    Parameters
    ----------
    smesh : SilhouetteMesh
        The bone (bone-mesh frame, mm).
    views : sequence of ViewData
        One or two views with traced points (detector mm).
    options : RefineOptions
        Options of every refinement (:func:`refine_pose`); the candidates and restarts stop
        at ``SEARCH_FTOL``, the winner's final refinement at ``options.ftol``.
    n_starts : int
        Orientations per long-axis direction (half per sign of the axis).
    n_refine : int
        Candidates refined by Levenberg-Marquardt.
    extra_rotations : sequence of (3, 3) float
        More candidate orientations (e.g. the neighbouring pose's result), always refined first.
    flag_rms_mm : float
        RMS (mm) above which the fallback search runs.
    polish_deg : float
        Rotation of the restarts around the winner (deg; step 6 of the module docstring).

    Returns
    -------
    RegistrationResult
        ``init`` is ``"auto"``; ``info`` holds the number of candidates scored and refined, the
        search time (s) and ``minima``, every refinement's result (the competing minima, for
        :func:`kneepipe.registration.ambiguity.closest_competitor`).
    """
    if not views or any(len(v.points_uv_mm) == 0 for v in views):
        raise ValueError("views must be non-empty and every view needs traced points")
    if n_starts < 1 or n_refine < 1:
        raise ValueError("need n_starts >= 1 and n_refine >= 1")
    t0 = time.perf_counter()
    n_spin = max(n_starts // 2, 2)
    elongated = _elongated(smesh)
    search = dataclasses.replace(options, ftol=SEARCH_FTOL)  # winner refined after
    best: RegistrationResult | None = None
    minima: list[RegistrationResult] = []
    n_scored = n_refined = 0
    dirs0 = [outline_direction_world(views)]
    w_open = open_end_direction_world(views)
    if w_open is not None and abs(w_open @ dirs0[0]) < np.cos(np.deg2rad(10.0)):
        dirs0.append(w_open)
    # the shaft must run towards the open ends: drop candidates pointing it the other way (a
    # flipped long bone fits the traced condyles and costs nothing where nothing was traced)
    shaft = shaft_direction_mesh(smesh) if elongated and w_open is not None else None
    tiers = [dirs0, [np.eye(3)[i] for i in range(3)]]
    for tier, dirs in enumerate(tiers):
        rots = candidate_rotations(
            smesh, dirs, n_spin if tier == 0 else 12, both_axes=not elongated
        )
        if shaft is not None:
            rots = [R for R in rots if (R @ shaft) @ w_open > 0.0]
        if tier == 0:
            rots = [np.asarray(R, dtype=float) for R in extra_rotations] + rots
        scored = [(s, T) for T, s in (translate_to_outlines(smesh, views, R) for R in rots)]
        n_scored += len(scored)
        starts = []
        if tier == 0 and extra_rotations:
            starts = [scored[i][1] for i in range(len(extra_rotations))]
        starts += _distinct_best(scored, n_refine if elongated and tier == 0 else 2 * n_refine)
        for T_start in starts:
            res = refine_pose(smesh, views, T_start, options=search)
            n_refined += 1
            minima.append(res)
            if best is None or res.cost < best.cost:
                best = res
        if best is not None:
            best, n_more = _polish(smesh, views, best, search, polish_deg, minima)
            n_refined += n_more
        if best is not None and best.converged and best.rms_mm <= flag_rms_mm:
            break
    if best is None:  # pragma: no cover - at least one candidate is always refined
        raise RuntimeError("no candidate pose was refined")
    best = _finish(smesh, views, best, options)
    n_refined += 1
    best.init = "auto"
    best.info = {
        "scored": n_scored,
        "refined": n_refined,
        "seconds_search": time.perf_counter() - t0,
        "minima": minima,
    }
    return best


def register_from(
    smesh: SilhouetteMesh,
    views: Sequence[ViewData],
    T_start: ArrayLike,
    *,
    options: RefineOptions = DEFAULT_REFINE,
    polish_deg: float = 20.0,
) -> RegistrationResult:
    """Register from a given start (init file, neighbouring pose): refine, polish, refine again.

    The polish (step 6 of the module docstring) guards against the near-equal minima of an
    almost symmetric bone (patella) that a start 10-20 deg off can fall into.

    Parameters
    ----------
    smesh : SilhouetteMesh
        The bone (bone-mesh frame, mm).
    views : sequence of ViewData
        One or two views with traced points (detector mm).
    T_start : (4, 4) float
        Starting pose ``T_world_bone``: bone-mesh frame -> world, mm.
    options : RefineOptions
        As for :func:`auto_register`: the first refinement and the restarts stop at
        ``SEARCH_FTOL``, the final one at ``options.ftol``.
    polish_deg : float
        Rotation of the polishing restarts (deg).

    Returns
    -------
    RegistrationResult
        ``info`` holds the number of refinements and ``minima`` (as for :func:`auto_register`).
    """
    search = dataclasses.replace(options, ftol=SEARCH_FTOL)
    best = refine_pose(smesh, views, T_start, options=search)
    minima = [best]
    best, n = _polish(smesh, views, best, search, polish_deg, minima)
    best = _finish(smesh, views, best, options)
    best.info = {"refined": n + 2, "minima": minima}
    return best
