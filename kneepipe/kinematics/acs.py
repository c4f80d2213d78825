"""Anatomical coordinate systems (ACS) of femur, patella and tibia, and left-knee mirroring.

Every frame is returned as a 4x4 ``T_<bone>_acs`` in the MESH frame of its bone (mm): columns 0-2
are the unit x, y, z axes, column 3 the origin, so ``p_bone = T_bone_acs @ p_acs``. All knees are
RIGHT knees here (left knees are mirrored at import, :func:`mirror_points`, :func:`mirror_pose`):
x anterior, y superior (proximal), z lateral (= to the subject's right), right-handed.

Definitions (DESIGN.md "Conventions"; Dzialo et al. 2019 "Joint coordinate system")

* femur: origin = midpoint of the epicondyles; y = from that midpoint to the hip centre; z = the
  medial-to-lateral epicondyle direction made orthogonal to y (towards the lateral epicondyle);
  x = y cross z (anterior).
* patella: origin = centre (mean) of the superior, inferior, medial and lateral points; temporary
  ML axis from the medial to the lateral point; y = inferior to superior point; x = y cross ML
  (anterior); z = x cross y.
* tibia (ISB, Wu et al. 2002, in the Grood & Suntay knee form): origin = midpoint of the medial and
  lateral condyle points; y = from the ankle centre (inter-malleolar midpoint, or a distal
  shaft-axis point for a proximal-only mesh) to that origin (superior); z = medial-to-lateral
  condyle direction made orthogonal to y (lateral, to the right for a right knee); x = y cross z
  (anterior).

What can and cannot be checked
    Coincident points, collinear (or nearly: the ML line within ``MAX_ML_TILT_DEG`` of the long
    axis) configurations and non-finite values raise ValueError. Whether "lateral" really is
    lateral cannot be decided from the femur's three points (a swapped pair gives a right-handed
    frame with x posterior that looks valid). Checks that ARE possible: the tibial tuberosity must
    lie anterior of the tibial origin (``tibia_acs(..., tuberosity=...)``), the lateral malleolus
    must lie on the lateral side of the condyle axis (:func:`acs_from_landmarks` when malleoli are
    given), and the patella's lateral point must be lateral in the FEMUR frame once a relative pose
    is known (:func:`check_patella_side`).
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np
from numpy.typing import ArrayLike, NDArray

from kneepipe.geometry.transforms import check_transform, make_transform, mirror_matrix
from kneepipe.kinematics.landmark_names import LANDMARKS, landmark_point

FloatArray = NDArray[np.float64]

MIN_SEPARATION_MM: float = 1.0
"""Landmarks closer than this (mm) count as coincident."""

MAX_ML_TILT_DEG: float = 45.0
"""The ML line may deviate at most this much from the plane perpendicular to the long axis."""

MIRROR_AXIS: int = 2
"""Coordinate negated when a left knee is mirrored into a right knee (z, as at import)."""

__all__ = [
    "MAX_ML_TILT_DEG",
    "MIN_SEPARATION_MM",
    "MIRROR_AXIS",
    "acs_from_landmarks",
    "check_patella_side",
    "femur_acs",
    "is_patella_side_consistent",
    "mirror_landmarks",
    "mirror_points",
    "mirror_pose",
    "patella_acs",
    "tibia_acs",
]


def _p(value: ArrayLike, name: str) -> FloatArray:
    try:
        return landmark_point(value)
    except ValueError as exc:
        raise ValueError(f"{name}: {exc}") from None


def _unit(v: FloatArray, what: str) -> FloatArray:
    norm = float(np.linalg.norm(v))
    if not norm >= MIN_SEPARATION_MM:
        raise ValueError(f"{what} coincide (distance {norm:.3g} mm < {MIN_SEPARATION_MM} mm)")
    return v / norm


def _frame(
    origin: FloatArray, long_vec: FloatArray, ml_vec: FloatArray, long_name: str, ml_name: str
) -> FloatArray:
    """Right-handed frame: y along ``long_vec``, z = ``ml_vec`` made orthogonal to y, x = y x z."""
    y = _unit(long_vec, long_name)
    ml = _unit(ml_vec, ml_name)
    tilt_deg = float(np.degrees(np.arcsin(min(1.0, abs(float(ml @ y))))))
    if tilt_deg > MAX_ML_TILT_DEG:
        raise ValueError(
            f"{ml_name} and {long_name} are (nearly) collinear: the ML line is {tilt_deg:.1f} deg "
            f"from perpendicular to the long axis (limit {MAX_ML_TILT_DEG} deg); check the "
            "landmark names and positions"
        )
    z = ml - (ml @ y) * y
    z /= np.linalg.norm(z)
    x = np.cross(y, z)
    return make_transform(np.stack([x, y, z], axis=1), origin)


def femur_acs(
    medial_epicondyle: ArrayLike, lateral_epicondyle: ArrayLike, hip_centre: ArrayLike
) -> FloatArray:
    """Femoral anatomical frame ``T_femur_acs`` (paper and DESIGN.md definition).

    Parameters
    ----------
    medial_epicondyle, lateral_epicondyle, hip_centre : (3,) or (k, 3) float
        Landmarks in the femur mesh frame (mm); a (k, 3) patch is replaced by its mean.

    Returns
    -------
    (4, 4) float
        Origin = epicondyle midpoint; y = towards the hip centre; z = towards the lateral
        epicondyle, orthogonal to y; x = y cross z = anterior for a right knee.

    Raises
    ------
    ValueError
        Non-finite or badly shaped points, coincident points, or an epicondylar line within
        ``MAX_ML_TILT_DEG`` of collinear with the long axis. A medial/lateral swap cannot be
        detected here (module docstring).

    Examples
    --------
    >>> T = femur_acs([-40, 0, 0], [40, 0, 0], [0, 400, 0])
    >>> (T[:3, :].round(6) + 0.0).tolist()
    [[0.0, 0.0, 1.0, 0.0], [0.0, 1.0, 0.0, 0.0], [-1.0, 0.0, 0.0, 0.0]]
    """
    m = _p(medial_epicondyle, "medial_epicondyle")
    lat = _p(lateral_epicondyle, "lateral_epicondyle")
    h = _p(hip_centre, "hip_centre")
    o = 0.5 * (m + lat)
    return _frame(o, h - o, lat - m, "hip_centre and epicondyle midpoint", "epicondyles")


def patella_acs(
    superior: ArrayLike, inferior: ArrayLike, medial: ArrayLike, lateral: ArrayLike
) -> FloatArray:
    """Patellar anatomical frame ``T_patella_acs`` (paper and DESIGN.md definition).

    Parameters
    ----------
    superior, inferior, medial, lateral : (3,) or (k, 3) float
        Outermost points (or patches) in the patella mesh frame (mm).

    Returns
    -------
    (4, 4) float
        Origin = mean of the four points; y = inferior to superior; x = y cross (medial to lateral)
        = anterior; z = x cross y (lateral).

    Raises
    ------
    ValueError
        Coincident or (nearly) collinear points (see :func:`femur_acs`).
    """
    s = _p(superior, "superior")
    i = _p(inferior, "inferior")
    m = _p(medial, "medial")
    lat = _p(lateral, "lateral")
    o = 0.25 * (s + i + m + lat)
    return _frame(o, s - i, lat - m, "superior and inferior points", "medial and lateral points")


def tibia_acs(
    medial_condyle: ArrayLike,
    lateral_condyle: ArrayLike,
    ankle_centre: ArrayLike,
    tuberosity: ArrayLike | None = None,
) -> FloatArray:
    """Tibial anatomical frame ``T_tibia_acs`` (ISB / Grood & Suntay).

    Parameters
    ----------
    medial_condyle, lateral_condyle : (3,) or (k, 3) float
        Most medial / most lateral points of the tibial condyles (tibia mesh frame, mm).
    ankle_centre : (3,) or (k, 3) float
        Inter-malleolar midpoint, or a distal point on the tibial shaft axis for a proximal-only
        mesh.
    tuberosity : (3,) or (k, 3) float, optional
        Tibial tuberosity; when given it must lie anterior (x > 0) of the origin, which catches a
        medial/lateral swap or an unmirrored left knee.

    Returns
    -------
    (4, 4) float
        Origin = condyle midpoint; y = from the ankle centre to the origin (superior); z = medial to
        lateral condyle, orthogonal to y (lateral, the subject's right for a right knee); x = y
        cross z (anterior).

    Raises
    ------
    ValueError
        Coincident / collinear landmarks, or a tuberosity posterior of the origin.
    """
    m = _p(medial_condyle, "medial_condyle")
    lat = _p(lateral_condyle, "lateral_condyle")
    a = _p(ankle_centre, "ankle_centre")
    o = 0.5 * (m + lat)
    T = _frame(o, o - a, lat - m, "ankle centre and condyle midpoint", "condyles")
    if tuberosity is not None:
        t = _p(tuberosity, "tuberosity")
        ant = float((t - o) @ T[:3, 0])
        if not ant > 0.0:
            raise ValueError(
                f"tuberosity lies {-ant:.1f} mm POSTERIOR of the tibial origin: the medial and "
                "lateral condyles are probably swapped, or a left knee was not mirrored"
            )
    return T


def _get(bone: str, landmarks: Mapping[str, ArrayLike], name: str) -> FloatArray:
    if name not in landmarks:
        raise ValueError(
            f"{bone} landmark {name!r} is missing (given: {sorted(landmarks)}; "
            f"needed: {list(LANDMARKS[bone])})"
        )
    return _p(landmarks[name], name)


def acs_from_landmarks(bone: str, landmarks: Mapping[str, ArrayLike]) -> FloatArray:
    """Anatomical frame of ``bone`` from a landmark dict (names of :data:`LANDMARKS`).

    Parameters
    ----------
    bone : {"femur", "patella", "tibia"}
    landmarks : mapping of str to (3,) or (k, 3) float
        Landmarks of that bone in its mesh frame (mm). Extra names are ignored. For the tibia the
        ankle centre is the midpoint of ``medial_malleolus`` and ``lateral_malleolus`` when both
        are given (ISB), else ``ankle_centre``; with malleoli, the lateral malleolus must lie on
        the lateral side of the condylar frame. ``tuberosity`` is used as a side check when given.

    Returns
    -------
    (4, 4) float
        ``T_<bone>_acs``.

    Raises
    ------
    ValueError
        Unknown bone, missing or degenerate landmarks, or a side inconsistency.
    """
    if bone == "femur":
        return femur_acs(
            _get(bone, landmarks, "medial_epicondyle"),
            _get(bone, landmarks, "lateral_epicondyle"),
            _get(bone, landmarks, "hip_centre"),
        )
    if bone == "patella":
        return patella_acs(*(_get(bone, landmarks, n) for n in LANDMARKS["patella"][:4]))
    if bone == "tibia":
        mc = _get(bone, landmarks, "medial_condyle")
        lc = _get(bone, landmarks, "lateral_condyle")
        malleoli = "medial_malleolus" in landmarks and "lateral_malleolus" in landmarks
        if malleoli:
            mm = _get(bone, landmarks, "medial_malleolus")
            lm = _get(bone, landmarks, "lateral_malleolus")
            ankle = 0.5 * (mm + lm)
        elif "ankle_centre" in landmarks:
            ankle = _get(bone, landmarks, "ankle_centre")
        else:
            raise ValueError(
                "tibia needs both 'medial_malleolus' and 'lateral_malleolus', or 'ankle_centre' "
                f"(given: {sorted(landmarks)})"
            )
        tub = _get(bone, landmarks, "tuberosity") if "tuberosity" in landmarks else None
        T = tibia_acs(mc, lc, ankle, tub)
        if malleoli and not float((lm - mm) @ T[:3, 2]) > 0.0:
            raise ValueError(
                "the lateral malleolus lies MEDIAL of the medial malleolus in the condylar frame: "
                "one pair of tibia landmarks has medial and lateral swapped"
            )
        return T
    raise ValueError(f"bone must be one of {sorted(LANDMARKS)}, got {bone!r}")


def is_patella_side_consistent(
    T_femur_acs: ArrayLike, T_patella_acs: ArrayLike, T_femur_patella: ArrayLike
) -> NDArray[np.bool_]:
    """Whether the patella's lateral (z) axis points laterally in the femur frame, per pose.

    Parameters
    ----------
    T_femur_acs, T_patella_acs : (4, 4) float
        Anatomical frames in their mesh frames.
    T_femur_patella : (4, 4) or (n, 4, 4) float
        Patella mesh pose in the femur mesh frame (``inv(T_world_femur) @ T_world_patella``).

    Returns
    -------
    (n,) bool
        True where ``z_patella . z_femur > 0`` (the patella's medial and lateral points agree with
        the femur's epicondyles). In any physiological pose the two ML axes are within a few tens
        of degrees of each other, so False means swapped patella (or femur) landmarks.
    """
    T_femur_acs = check_transform(T_femur_acs, "T_femur_acs")
    T_patella_acs = check_transform(T_patella_acs, "T_patella_acs")
    T_femur_patella = check_transform(np.asarray(T_femur_patella, dtype=float).reshape(-1, 4, 4))
    R = np.swapaxes(T_femur_acs[:3, :3], 0, 1) @ T_femur_patella[:, :3, :3] @ T_patella_acs[:3, :3]
    return R[:, 2, 2] > 0.0


def check_patella_side(
    T_femur_acs: ArrayLike, T_patella_acs: ArrayLike, T_femur_patella: ArrayLike
) -> None:
    """Raise ValueError unless :func:`is_patella_side_consistent` holds for every pose.

    Parameters
    ----------
    T_femur_acs, T_patella_acs : (4, 4) float
        Anatomical frames in their mesh frames.
    T_femur_patella : (4, 4) or (n, 4, 4) float
        Patella mesh pose(s) in the femur mesh frame.
    """
    ok = is_patella_side_consistent(T_femur_acs, T_patella_acs, T_femur_patella)
    if not ok.all():
        bad = np.flatnonzero(~ok).tolist()
        raise ValueError(
            f"the patella's lateral axis points MEDIALLY in the femur frame (pose index {bad}): "
            "the patella's medial/lateral points (or the femoral epicondyles) are swapped"
        )


# ---------------------------------------------------------------------------------------------
# Left knees
# ---------------------------------------------------------------------------------------------
def mirror_points(points: ArrayLike, axis: int = MIRROR_AXIS) -> FloatArray:
    """Mirror points of a left knee into a right knee (negate one mesh coordinate, default z).

    Parameters
    ----------
    points : (..., 3) float
        Vertices or landmarks in a bone's MRI (mesh) frame, mm.
    axis : int
        Coordinate to negate; kneepipe's import uses z (``geometry.transforms.mirror_matrix``).

    Returns
    -------
    (..., 3) float
        Mirrored copy. The mirror is its own inverse, so applying it twice restores the input.

    Notes
    -----
    A reflection turns a left knee into a geometrically valid right knee, whatever the axis; with
    a patient-aligned MRI frame (RAS/LPS) the z mirror also turns the knee upside down, which does
    not matter for the anatomical frames (they follow the landmarks). Mirror the mesh faces too:
    a reflection flips triangle winding (normals), so swap two vertex indices per face.
    """
    p = np.array(points, dtype=float)
    if p.shape[-1:] != (3,):
        raise ValueError(f"points must have shape (..., 3), got {p.shape}")
    p[..., axis] *= -1.0
    return p


def mirror_pose(T_world_bone: ArrayLike, axis: int = MIRROR_AXIS) -> FloatArray:
    """Pose of a mirrored mesh in a mirrored world: ``M @ T_world_bone @ M``.

    Parameters
    ----------
    T_world_bone : (..., 4, 4) float
        Pose(s) of a left-knee bone mesh in the EOS world.
    axis : int
        Mirrored coordinate, the same for the mesh and the world frame (default z).

    Returns
    -------
    (..., 4, 4) float
        Proper rigid pose mapping the mirrored mesh (:func:`mirror_points`) into the mirrored world,
        so that the left knee moves as the right knee it has become: ``mirror_points(T @ p) ==
        mirror_pose(T) @ mirror_points(p)``. Relative poses transform the same way,
        ``inv(M T_a M) M T_b M = M inv(T_a) T_b M``, so any world mirror gives the same kinematics.
        Its own inverse.
    """
    M = mirror_matrix(axis)
    return M @ np.asarray(T_world_bone, dtype=float) @ M


def mirror_landmarks(
    landmarks: Mapping[str, Mapping[str, ArrayLike]], axis: int = MIRROR_AXIS
) -> dict[str, dict[str, FloatArray]]:
    """Mirror every landmark (point or patch) of a ``{bone: {name: point}}`` dict.

    Parameters
    ----------
    landmarks : mapping of str to mapping of str to (3,) or (k, 3) float
        Landmarks per bone, each in its bone's mesh frame (mm).
    axis : int
        Coordinate to negate (default :data:`MIRROR_AXIS`, z, as at import).

    Returns
    -------
    dict of str to dict of str to float array
        Same keys and shapes, the ``axis`` coordinate negated (:func:`mirror_points`); names are
        unchanged (a left knee's lateral point stays ``lateral``).
    """
    return {
        bone: {name: mirror_points(v, axis) for name, v in pts.items()}
        for bone, pts in landmarks.items()
    }
