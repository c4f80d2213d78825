"""Input sanity: can these landmarks and outlines be this subject's bones? (pure; no file I/O).

The import stage (:mod:`kneepipe.stages.import_`) turns each problem found here into an
:class:`~kneepipe.errors.InputError` naming the file, the field and the likely fix, or into a
note of the import report. Frames and units: landmarks and mesh vertices in the bone-mesh (MRI)
frame, mm; outlines in detector mm at the isocentre plane, ``u`` horizontal, ``v`` up (world
``z``; both EOS views share it).

Checks
------
Surface landmarks (:func:`landmark_distance_problems`)
    Every landmark except the two joint centres lies on its bone's surface (a picked point or
    the mean of a picked patch): farther than :data:`SURFACE_LANDMARK_MAX_MM` from the surface is
    refused. The likely cause is named when a simple change brings the point onto the surface:
    x and y negated (3D Slicer's LPS against an RAS mesh, or the reverse), metres or centimetres
    instead of mm, or another bone's surface (the landmark filed under the wrong bone).
Joint centres (:func:`joint_centre_problems`)
    The hip centre's largest distance to the femur mesh is the femur's length from the hip to
    the distal condyles, the ankle centre's to the tibia mesh the tibia's length: outside
    :data:`FEMUR_LENGTH_MM` / :data:`TIBIA_LENGTH_MM` (adult ranges widened by a third) the
    point cannot be that joint's centre.
Outline extent (:func:`outline_extent_problem`)
    A projected bone is at least about as wide as the bone's smallest width and at most as long
    as its largest dimension (EOS magnification at the isocentre plane is within about 10 % of
    1 across the knee). An outline whose largest chord is outside
    ``[MIN_EXTENT_OF_WIDTH x width, MAX_EXTENT_OF_LENGTH x length]`` is refused: pixel
    coordinates given as mm are 1/pixel_mm = 5.6 times too large, mm given as pixels 0.18 times.
Views of one pose (:func:`view_consistency_problem`)
    Both EOS views image the same world height ``z`` at the same ``v``, so a bone's two
    outlines cover about the same height range (the shorter within the longer: at least
    :data:`VIEW_MIN_OVERLAP` of it shared), and a closed outline (the patella, traced whole)
    has its lowest and highest points at the same ``v`` in both views: a disagreement larger
    than :data:`VIEW_V_TOLERANCE_MM` means the outline of another bone (or of another pose) was
    filed under this one. The ends of an open outline (a long bone traced near the knee) are
    not compared: where the tracing stopped differs between the views, and at deep flexion the
    femur's highest traced point lies on its shaft (measured: 8 mm apart on one subject of a
    100-subject cohort at EOS_90).
Cut-end jump (:func:`cut_end_jump`)
    A long bone traced round its whole projection, the straight stretch across the shaft at the
    end of the MRI field of view included, has a straight run of 10-60 mm between two sides that
    run back the way they came (a U-turn); a traced knee never has one. The run is cut out and
    the outline made open there (the registration's open-end logic then sees the shaft).
"""

from __future__ import annotations

import itertools
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

FloatArray = NDArray[np.float64]

#: Landmarks that are not on their bone's surface.
JOINT_CENTRES = {"femur": ("hip_centre",), "tibia": ("ankle_centre",)}
#: Largest distance (mm) of a surface landmark from its bone's surface.
SURFACE_LANDMARK_MAX_MM = 5.0
#: Plausible femur (hip centre to distal condyles) and tibia (ankle centre to plateau) lengths
#: (mm): adult ranges (about 380-520 and 300-450 mm) widened by a third.
FEMUR_LENGTH_MM = (250.0, 650.0)
TIBIA_LENGTH_MM = (200.0, 600.0)
#: An outline's largest chord relative to the bone's smallest width / largest dimension.
MIN_EXTENT_OF_WIDTH = 0.6
MAX_EXTENT_OF_LENGTH = 1.3
#: Largest disagreement (mm) of a bone's joint-end height between the two views of one pose.
VIEW_V_TOLERANCE_MM = 6.0
#: Smallest shared height range of a bone's two views, as a fraction of the shorter one's.
VIEW_MIN_OVERLAP = 0.7
#: Cut-end jump: straight run length (mm), straightness (largest distance from the chord, mm),
#: and the angle (deg) within which the sides before and after it run anti-parallel.
JUMP_LENGTH_MM = (10.0, 60.0)
JUMP_STRAIGHT_MM = 0.5
JUMP_UTURN_DEG = 35.0


@dataclass(frozen=True)
class LandmarkProblem:
    """A landmark that cannot be where the file puts it.

    Attributes
    ----------
    bone, name : str
        The landmark (as filed).
    distance_mm : float
        Distance from the filed bone's surface (surface landmarks) or the length the point
        implies (joint centres), mm.
    problem : str
        What is wrong, in words.
    cause : str
        The likely cause and fix.
    """

    bone: str
    name: str
    distance_mm: float
    problem: str
    cause: str


def _distance_to_surface(points: FloatArray, mesh: object) -> FloatArray:
    import trimesh

    _, d, _ = trimesh.proximity.closest_point(mesh, np.atleast_2d(points))
    return np.asarray(d, dtype=float)


def _likely_cause(p: FloatArray, bone: str, meshes: Mapping[str, object]) -> str:
    """The simplest change that brings ``p`` onto a bone's surface, in words."""
    flip = np.array([-1.0, -1.0, 1.0])
    trials = [
        (
            p * flip,
            bone,
            "its x and y look negated (3D Slicer LPS against an RAS mesh, or the "
            "reverse): export the landmarks in the mesh's frame, or negate x and y",
        ),
        (p * 1000.0, bone, "it looks like metres: give the landmarks in mm"),
        (p * 10.0, bone, "it looks like centimetres: give the landmarks in mm"),
    ]
    trials += [
        (p, other, f"it lies on the {other}'s surface: is it filed under the wrong bone?")
        for other in meshes
        if other != bone
    ]
    for q, target, cause in trials:
        if float(_distance_to_surface(q, meshes[target])[0]) <= SURFACE_LANDMARK_MAX_MM:
            return cause
    return (
        "check that the landmark file uses the mesh's own (MRI) coordinate frame, in mm, and "
        "that the point was picked on this bone"
    )


def landmark_distance_problems(
    landmarks: Mapping[str, Mapping[str, ArrayLike]], meshes: Mapping[str, object]
) -> list[LandmarkProblem]:
    """Surface landmarks farther than :data:`SURFACE_LANDMARK_MAX_MM` from their bone.

    Parameters
    ----------
    landmarks : mapping bone -> name -> (3,) float
        Landmarks read from file (patches already averaged), bone-mesh frame, mm.
    meshes : mapping bone -> trimesh.Trimesh
        The bones' meshes in the same frame.

    Returns
    -------
    list of LandmarkProblem
        Empty when every surface landmark lies on its bone. The malleoli count as surface
        landmarks only on a tibia mesh that reaches the ankle (longer than 250 mm).
    """
    problems = []
    for bone, entries in landmarks.items():
        if bone not in meshes:
            continue
        mesh = meshes[bone]
        skip = set(JOINT_CENTRES.get(bone, ()))
        if bone == "tibia" and float(np.ptp(np.asarray(mesh.vertices), axis=0).max()) < 250.0:
            skip |= {"medial_malleolus", "lateral_malleolus"}
        for name, point in entries.items():
            if name in skip:
                continue
            p = np.asarray(point, dtype=float).reshape(3)
            d = float(_distance_to_surface(p, mesh)[0])
            if d > SURFACE_LANDMARK_MAX_MM:
                problems.append(
                    LandmarkProblem(
                        bone,
                        name,
                        d,
                        f"landmark {bone}.{name} lies {d:.0f} mm from the {bone} surface "
                        f"(at most {SURFACE_LANDMARK_MAX_MM:g} mm expected)",
                        _likely_cause(p, bone, meshes),
                    )
                )
    return problems


def joint_centre_problems(
    landmarks: Mapping[str, Mapping[str, ArrayLike]], meshes: Mapping[str, object]
) -> list[LandmarkProblem]:
    """Hip and ankle centres that imply an implausible femur or tibia length.

    The implied length is the largest distance from the centre to the bone's mesh (the distal
    condyles for the hip, the plateau for the ankle); see :data:`FEMUR_LENGTH_MM` and
    :data:`TIBIA_LENGTH_MM`.

    Parameters
    ----------
    landmarks : mapping of str to mapping of str to (3,) float
        bone -> landmark name -> point, bone mesh frame, mm.
    meshes : mapping of str to mesh
        bone -> mesh with ``vertices`` (n, 3) float, same frame, mm.

    Returns
    -------
    list of LandmarkProblem
        ``distance_mm`` is the implied length.
    """
    checks = (("femur", "hip_centre", FEMUR_LENGTH_MM), ("tibia", "ankle_centre", TIBIA_LENGTH_MM))
    problems = []
    for bone, name, (lo, hi) in checks:
        if bone not in meshes or name not in landmarks.get(bone, {}):
            continue
        p = np.asarray(landmarks[bone][name], dtype=float).reshape(3)
        length = float(np.linalg.norm(np.asarray(meshes[bone].vertices) - p, axis=1).max())
        if not lo <= length <= hi:
            problems.append(
                LandmarkProblem(
                    bone,
                    name,
                    length,
                    f"landmark {bone}.{name} makes the {bone} {length:.0f} mm long "
                    f"(plausible: {lo:.0f}-{hi:.0f} mm)",
                    "check its frame and units (the mesh's MRI frame, mm; a full-length scan "
                    "or a long-leg EOS image gives the joint centre)",
                )
            )
    return problems


def bone_dimensions_mm(vertices: ArrayLike) -> tuple[float, float]:
    """(smallest width, largest dimension) of a bone, mm: the extents along its principal axes.

    Parameters
    ----------
    vertices : (n, 3) float
        The bone's mesh vertices, mm.

    Returns
    -------
    width_mm, length_mm : float
        Smallest and largest extent along the principal axes (mm).
    """
    V = np.asarray(vertices, dtype=float)
    d = V - V.mean(axis=0)
    _, vecs = np.linalg.eigh(d.T @ d)
    ext = np.ptp(d @ vecs, axis=0)
    return float(ext.min()), float(ext.max())


def largest_chord_mm(points_uv: ArrayLike) -> float:
    """Largest distance between two points of a 2-D point set (mm), from its convex hull.

    Parameters
    ----------
    points_uv : (n, 2) float
        Points, detector mm.

    Returns
    -------
    float
        The largest pairwise distance (mm); 0 for no point.
    """
    from scipy.spatial import ConvexHull, QhullError

    P = np.asarray(points_uv, dtype=float)
    if len(P) < 3:
        return float(np.ptp(P, axis=0).max()) if len(P) else 0.0
    try:
        P = P[ConvexHull(P).vertices]
    except QhullError:  # collinear points
        pass
    D = np.linalg.norm(P[:, None] - P[None], axis=-1)
    return float(D.max())


def outline_extent_problem(
    polylines_uv: Sequence[ArrayLike], vertices: ArrayLike, bone: str
) -> str | None:
    """Why an outline cannot be the projection of this bone (its size), or None.

    Parameters
    ----------
    polylines_uv : sequence of (n, 2) float
        The traced polylines, detector mm.
    vertices : (V, 3) float
        The bone's mesh vertices, mm.
    bone : str
        For the message.

    Returns
    -------
    str or None
        The message when the outline's largest chord is outside
        ``MIN_EXTENT_OF_WIDTH * width`` .. ``MAX_EXTENT_OF_LENGTH * length``; else None.
    """
    pts = np.vstack([np.asarray(p, dtype=float).reshape(-1, 2) for p in polylines_uv])
    chord = largest_chord_mm(pts)
    width, length = bone_dimensions_mm(vertices)
    lo, hi = MIN_EXTENT_OF_WIDTH * width, MAX_EXTENT_OF_LENGTH * length
    if lo <= chord <= hi:
        return None
    size = "larger" if chord > hi else "smaller"
    return (
        f"the outline spans {chord:.0f} mm, {size} than any projection of this {bone} "
        f"(mesh {width:.0f} mm wide, {length:.0f} mm long: expected {lo:.0f}-{hi:.0f} mm)"
    )


def joint_end_heights(
    polylines_uv: Sequence[ArrayLike], closed: bool
) -> tuple[float | None, float | None]:
    """(lowest, highest) ``v`` of the traced outline that are traced bone, not its open end.

    A closed outline gives both; an open one (a long bone traced near the knee) only the end
    away from its open ends (the polyline end points).

    Parameters
    ----------
    polylines_uv : sequence of (n, 2) float
        The traced polylines, detector mm.
    closed : bool
        Whether the outline is closed.

    Returns
    -------
    lowest_v, highest_v : float or None
        In mm; None for the end an open outline leaves open.
    """
    polys = [np.asarray(p, dtype=float).reshape(-1, 2) for p in polylines_uv]
    pts = np.vstack(polys)
    lo, hi = float(pts[:, 1].min()), float(pts[:, 1].max())
    if closed:
        return lo, hi
    ends = np.vstack([p[[0, -1]] for p in polys])
    return (lo, None) if ends[:, 1].mean() > pts[:, 1].mean() else (None, hi)


def height_overlap(a: Sequence[ArrayLike], b: Sequence[ArrayLike]) -> float:
    """Shared ``v`` range of two outlines as a fraction of the shorter one's (0-1).

    Parameters
    ----------
    a, b : sequence of (n, 2) float
        Each outline's polylines, detector mm.

    Returns
    -------
    float
        Shared ``v`` range over the shorter ``v`` range, clipped to 0-1; 0 when one range is
        empty.
    """
    va = np.concatenate([np.asarray(p, dtype=float).reshape(-1, 2)[:, 1] for p in a])
    vb = np.concatenate([np.asarray(p, dtype=float).reshape(-1, 2)[:, 1] for p in b])
    shared = min(va.max(), vb.max()) - max(va.min(), vb.min())
    shorter = min(np.ptp(va), np.ptp(vb))
    return float(np.clip(shared / shorter, 0.0, 1.0)) if shorter > 0 else 0.0


def view_consistency_problem(
    frontal: tuple[Sequence[ArrayLike], bool], lateral: tuple[Sequence[ArrayLike], bool]
) -> str | None:
    """Why two views' outlines cannot be one bone in one pose (their joint-end heights), or None.

    Parameters
    ----------
    frontal, lateral : (polylines, closed)
        The bone's traced polylines (detector mm) and whether they are closed, per view.

    Returns
    -------
    str or None
        The message when the views share less than ``VIEW_MIN_OVERLAP`` of the height range, or
        (both closed) a lowest or highest point differs by more than ``VIEW_V_TOLERANCE_MM``;
        else None.
    """
    a = joint_end_heights(*frontal)
    b = joint_end_heights(*lateral)
    share = height_overlap(frontal[0], lateral[0])
    if share < VIEW_MIN_OVERLAP:
        return (
            f"the two views share only {100 * share:.0f} % of the shorter one's height range "
            f"(at least {100 * VIEW_MIN_OVERLAP:.0f} % expected: both views image one height at "
            "one v)"
        )
    if not (frontal[1] and lateral[1]):
        # an open outline's traced extent depends on where the tracing stopped, and at deep
        # flexion its joint end is not its lowest or highest point: compare closed outlines only
        return None
    for k, end in enumerate(("lowest", "highest")):
        if a[k] is None or b[k] is None:
            continue
        gap = abs(a[k] - b[k])
        if gap > VIEW_V_TOLERANCE_MM:
            return (
                f"its {end} traced point is at v = {a[k]:.1f} mm in the frontal view but "
                f"{b[k]:.1f} mm in the lateral view ({gap:.0f} mm apart; both views image one "
                f"height at one v, tolerance {VIEW_V_TOLERANCE_MM:g} mm)"
            )
    return None


def _unit(v: FloatArray) -> FloatArray:
    n = np.linalg.norm(v)
    return v / n if n > 0 else v


def cut_end_jump(points_uv: ArrayLike, closed: bool, spacing_mm: float) -> tuple[int, int] | None:
    """A straight stretch across a long bone's cut end in a traced polyline, or None.

    Straight stretches are the segments of the polyline simplified to :data:`JUMP_STRAIGHT_MM`
    (Douglas-Peucker, shapely; its vertices are points of the polyline); one of
    :data:`JUMP_LENGTH_MM` whose neighbouring sides (the 10 mm of polyline before and after it)
    run anti-parallel to each other within :data:`JUMP_UTURN_DEG` is a jump: two corners of about
    90 deg. A rounded end (a condyle, R >= 15 mm) turns by far less than 180 deg within 30 mm.

    Parameters
    ----------
    points_uv : (n, 2) float
        One polyline resampled at an even arc spacing, detector mm.
    closed : bool
        The polyline is closed (the run may wrap round its first point).
    spacing_mm : float
        Its arc spacing (mm).

    Returns
    -------
    (start, stop) or None
        Point indices of the longest such run (``stop`` exclusive; on a closed polyline indices
        run past ``n`` and wrap modulo ``n``).
    """
    from shapely.geometry import LineString

    P = np.asarray(points_uv, dtype=float)
    n = len(P)
    side = max(round(10.0 / spacing_mm), 2)
    if n < 2 * side + 3:
        return None
    # a closed polyline is simplified twice round, so that a run across its first point is seen
    Q = np.vstack([P, P]) if closed else P
    simple = np.asarray(LineString(Q).simplify(JUMP_STRAIGHT_MM, preserve_topology=False).coords)
    first = {}
    for k, q in enumerate(Q):
        first.setdefault(tuple(q), k)
    ids, last = [], -1
    for q in simple:
        k = first[tuple(q)]
        while k <= last:  # a vertex of the second copy
            k += n
        ids.append(k)
        last = k
    m = len(Q)
    best: tuple[int, int] | None = None
    for a, b in itertools.pairwise(ids):
        length = float(np.linalg.norm(Q[b % m] - Q[a % m]))
        if not JUMP_LENGTH_MM[0] <= length <= JUMP_LENGTH_MM[1]:
            continue
        if closed and a >= n:
            continue
        if not closed and (a - side < 0 or b + side >= n):
            continue
        before = _unit(Q[a % m] - Q[(a - side) % m])
        after = _unit(Q[(b + side) % m] - Q[b % m])
        if float(before @ after) > -np.cos(np.deg2rad(JUMP_UTURN_DEG)):
            continue
        if best is None or b - a > best[1] - best[0]:
            best = (a, b + 1)
    return best


def split_at(points_uv: ArrayLike, run: tuple[int, int], closed: bool) -> list[FloatArray]:
    """The polyline with the run's inner points removed: the parts left, open (>= 2 points each).

    The run's end points stay (they are traced bone); a closed polyline becomes one open
    polyline from the run's end round to its start.

    Parameters
    ----------
    points_uv : (n, 2) float
        The polyline, detector mm.
    run : (int, int)
        ``(i, j)``: the run is points ``i`` to ``j - 1``.
    closed : bool
        Whether the polyline is closed.

    Returns
    -------
    list of (k, 2) float
        The parts left (one for a closed polyline; up to two for an open one).
    """
    P = np.asarray(points_uv, dtype=float)
    n = len(P)
    i, j = run  # j exclusive: the run's last point is j - 1
    if closed:
        idx = np.arange(j - 1, j - 1 + n - (j - 1 - i) + 1) % n
        return [P[idx]]
    parts = [P[: i + 1], P[j - 1 :]]
    return [p for p in parts if len(p) >= 2]
