"""Bony landmarks estimated from a bone mesh; the canonical names and the patch rule re-exported.

A landmark is a point or a patch of points in its bone's mesh (MRI) frame, mm; a patch stands for
its mean (the paper averaged a selected STL patch). Canonical names (docs/formats.md) are in
:data:`LANDMARKS` and the patch rule is :func:`landmark_point`, both defined in
:mod:`kneepipe.kinematics.landmark_names` (which :mod:`.acs` uses too) and re-exported here.

Automatic estimation (:func:`estimate_landmarks`) is a fallback for landmarks missing from file.
Its rules are geometric and HONEST ABOUT WHAT THEY NEED: a bone mesh in an arbitrary MRI frame
does not say which way is anterior or lateral, so every rule except the femoral-head sphere fit
needs an orientation, taken (in this order) from ``hint_T_mesh_acs`` (an approximate ACS of the
already right-knee mesh, e.g. from the scanner axes) or from the known landmarks of that bone when
they define its ACS. Without one the function raises InputError asking for the landmarks or a
hint. Estimates are returned with source ``"auto"`` so that outputs record them as such.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np
from numpy.typing import ArrayLike, NDArray

from kneepipe.errors import InputError
from kneepipe.geometry.transforms import check_transform
from kneepipe.kinematics.acs import acs_from_landmarks
from kneepipe.kinematics.landmark_names import LANDMARKS, landmark_point

FloatArray = NDArray[np.float64]

FULL_LENGTH_MIN_MM: float = 250.0
"""A femur/tibia mesh at least this long along its long axis is treated as full length."""

PATCH_MM: float = 1.0
"""An extreme-point estimate is the mean of the vertices within this depth of the extreme."""

__all__ = [
    "FULL_LENGTH_MIN_MM",
    "LANDMARKS",
    "PATCH_MM",
    "estimate_landmarks",
    "landmark_point",
]


def _algebraic_sphere(points: ArrayLike) -> tuple[FloatArray, float, float]:
    """Algebraic least-squares sphere (Kasa / Jennings) through points (private helper).

    Kept local so this module does not depend on work in progress elsewhere; a candidate for
    replacement by ``kneepipe.geometry.fits.sphere_from_points``.

    Parameters
    ----------
    points : (n, 3) float
        n >= 4 points, mm.

    Returns
    -------
    centre : (3,) float
    radius : float
    rms_mm : float
        RMS of ``|p - centre| - radius``.

    Notes
    -----
    Solves ``[2 p, 1] [c; k] = |p|^2`` with ``k = r^2 - |c|^2`` (research/joint-models.md 5.5).
    """
    p = np.asarray(points, dtype=float)
    if p.ndim != 2 or p.shape[1] != 3 or p.shape[0] < 4:
        raise ValueError(f"points must have shape (n >= 4, 3), got {p.shape}")
    mu = p.mean(axis=0)
    q = p - mu  # centring improves conditioning
    A = np.column_stack([2.0 * q, np.ones(len(q))])
    sol, *_ = np.linalg.lstsq(A, np.einsum("ij,ij->i", q, q), rcond=None)
    c = sol[:3]
    r = float(np.sqrt(max(sol[3] + c @ c, 0.0)))
    rms = float(np.sqrt(np.mean((np.linalg.norm(q - c, axis=1) - r) ** 2)))
    return c + mu, r, rms


# ---------------------------------------------------------------------------------------------
# Estimation helpers
# ---------------------------------------------------------------------------------------------
def _extreme(v: FloatArray, direction: FloatArray, patch_mm: float = PATCH_MM) -> FloatArray:
    """Mean of the vertices within ``patch_mm`` of the maximum along ``direction``."""
    s = v @ direction
    return v[s >= s.max() - patch_mm].mean(axis=0)


def _orth(v: FloatArray, against: FloatArray) -> FloatArray:
    w = v - (v @ against) * against
    return w / np.linalg.norm(w)


#: The landmarks that define each bone's frame (for the messages of :func:`_need_orientation`).
_FRAME_LANDMARKS = {
    "femur": "(medial_epicondyle, lateral_epicondyle, hip_centre)",
    "tibia": "(medial_condyle, lateral_condyle, and ankle_centre or both malleoli)",
    "patella": "(superior, inferior, medial, lateral)",
}


def _need_orientation(bone: str, names: list[str]) -> InputError:
    return InputError(
        None,
        f"cannot estimate {bone} landmarks {names} automatically: a mesh in an arbitrary MRI frame "
        "does not define anterior/lateral/superior",
        f"add {', '.join(f'{bone}.{n}' for n in names)} to the subject's landmark file "
        "(landmarks.json, .csv or a 3D Slicer .fcsv / .mrk.json; picked on the mesh, in its "
        f"frame, mm), or give the landmarks that define the {bone} frame "
        + _FRAME_LANDMARKS.get(bone, "")
        + " so the others can be estimated",
        field=f"landmarks.{bone}",
    )


def _orientation(
    bone: str,
    known: dict[str, FloatArray],
    hint_T_mesh_acs: ArrayLike | None,
    missing: list[str],
) -> FloatArray:
    """(3, 3) rotation whose columns are approximate x (anterior), y (superior), z (lateral)."""
    if hint_T_mesh_acs is not None:
        return check_transform(hint_T_mesh_acs, "hint_T_mesh_acs")[:3, :3].copy()
    try:
        return acs_from_landmarks(bone, known)[:3, :3]
    except ValueError:
        raise _need_orientation(bone, missing) from None


def _long_axis(v: FloatArray, toward: FloatArray) -> FloatArray:
    """Unit first principal axis of ``v``, signed to point towards ``toward`` from the centroid."""
    c = v.mean(axis=0)
    _, _, vt = np.linalg.svd(v - c, full_matrices=False)
    ax = vt[0]
    return ax if (toward - c) @ ax >= 0 else -ax


def _fit_femoral_head(v: FloatArray, y: FloatArray) -> FloatArray:
    """Sphere fit to the proximal cap of a full-length femur; raises InputError if not head-like."""
    s = v @ y
    length = float(s.max() - s.min())
    if length < FULL_LENGTH_MIN_MM:
        raise InputError(
            None,
            f"hip_centre is required from file: the femur mesh spans {length:.0f} mm along its "
            f"long axis (< {FULL_LENGTH_MIN_MM:.0f} mm), so it has no femoral head to fit",
            "add femur.hip_centre to the landmark file (e.g. from a hip scan or EOS)",
            field="landmarks.femur.hip_centre",
        )
    pts = v[s >= s.max() - 25.0]  # proximal cap: above the greater trochanter in most femurs
    c, r, rms = _algebraic_sphere(pts)
    for _ in range(3):  # grow the selection to the whole spherical part of the head
        d = np.linalg.norm(v - c, axis=1)
        sel = np.abs(d - r) < max(2.0, 3.0 * rms)
        if sel.sum() < 10:
            break
        c, r, rms = _algebraic_sphere(v[sel])
    if not (15.0 <= r <= 35.0 and rms < 0.1 * r):
        raise InputError(
            None,
            f"no femoral head found (sphere radius {r:.1f} mm, rms {rms:.2f} mm)",
            "add femur.hip_centre to the landmark file",
            field="landmarks.femur.hip_centre",
        )
    return c


# ---------------------------------------------------------------------------------------------
# Per-bone rules
# ---------------------------------------------------------------------------------------------
def _femur(
    v: FloatArray, known: dict[str, FloatArray], hint: ArrayLike | None, missing: list[str]
) -> dict[str, FloatArray]:
    out: dict[str, FloatArray] = {}
    need_ml = [n for n in missing if n != "hip_centre"]
    if "hip_centre" in missing:
        if hint is not None:
            y = _orientation("femur", known, hint, missing)[:, 1]
        elif "medial_epicondyle" in known and "lateral_epicondyle" in known:
            mid = 0.5 * (known["medial_epicondyle"] + known["lateral_epicondyle"])
            y = -_long_axis(v, mid)  # proximal = away from the epicondyles
        else:
            raise _need_orientation("femur", missing)
        out["hip_centre"] = _fit_femoral_head(v, y)
    if need_ml:
        R = _orientation("femur", {**known, **out}, hint, missing)
        y, z = R[:, 1], R[:, 2]
        s = v @ y
        distal = v[s <= s.min() + 45.0]  # epicondyles lie ~25 mm above the distal condyles
        z = _orth(z, y)
        for _ in range(2):  # refine the trans-condylar direction from the estimates
            lat = _extreme(distal, z)
            med = _extreme(distal, -z)
            z = _orth(lat - med, y)
        if "medial_epicondyle" in missing:
            out["medial_epicondyle"] = med
        if "lateral_epicondyle" in missing:
            out["lateral_epicondyle"] = lat
    return out


def _patella(
    v: FloatArray, known: dict[str, FloatArray], hint: ArrayLike | None, missing: list[str]
) -> dict[str, FloatArray]:
    R = _orientation("patella", known, hint, missing)
    c = v.mean(axis=0)
    evals, evecs = np.linalg.eigh(np.cov((v - c).T))  # ascending
    ap = evecs[:, 0]  # thinnest direction: anterior-posterior, robust
    in_plane = evecs[:, 1:]
    y_h = _orth(R[:, 1], ap)
    if evals[2] > 1.1 * evals[1]:
        # distinct in-plane principal axes: the one closer to the hint's y is the long (SI) axis
        k = int(np.argmax(np.abs(in_plane.T @ y_h)))
        si = in_plane[:, k] * np.sign(in_plane[:, k] @ y_h)
    else:  # near-circular outline: principal axes undefined, use the hint's direction
        si = y_h
    ml = _orth(R[:, 2], si)
    ml = _orth(ml, ap)
    found = {
        "superior": _extreme(v, si),
        "inferior": _extreme(v, -si),
        "lateral": _extreme(v, ml),
        "medial": _extreme(v, -ml),
    }
    found["tendon_origin"] = found["inferior"]  # the apex (inferior pole)
    return {n: found[n] for n in missing}


def _tibia(
    v: FloatArray, known: dict[str, FloatArray], hint: ArrayLike | None, missing: list[str]
) -> dict[str, FloatArray]:
    R = _orientation("tibia", known, hint, missing)
    x, y, z = R[:, 0], R[:, 1], R[:, 2]
    s = v @ y
    top, bottom = float(s.max()), float(s.min())
    out: dict[str, FloatArray] = {}
    plateau = v[s >= top - 20.0]
    z = _orth(z, y)
    for _ in range(2):
        lat = _extreme(plateau, z)
        med = _extreme(plateau, -z)
        z = _orth(lat - med, y)
    if "medial_condyle" in missing:
        out["medial_condyle"] = med
    if "lateral_condyle" in missing:
        out["lateral_condyle"] = lat
    if "tuberosity" in missing:
        band = v[(s <= top - 15.0) & (s >= top - 50.0)]
        if len(band) == 0:
            raise InputError(
                None,
                "the tibia mesh ends less than 50 mm below the plateau: no tuberosity to estimate",
                "add tibia.tuberosity to the landmark file",
                field="landmarks.tibia.tuberosity",
            )
        out["tuberosity"] = _extreme(band, _orth(x, y))
    has_malleoli = "medial_malleolus" in known and "lateral_malleolus" in known
    if "ankle_centre" in missing and not has_malleoli:
        if top - bottom >= FULL_LENGTH_MIN_MM:
            out["ankle_centre"] = v[s <= bottom + 10.0].mean(axis=0)
        else:
            out["ankle_centre"] = _shaft_axis_point(v, s, top, bottom)
    return out


def _shaft_axis_point(v: FloatArray, s: FloatArray, top: float, bottom: float) -> FloatArray:
    """Point of the tibial shaft axis (line through slice centroids) at the distal mesh end."""
    start = top - 60.0  # below the tuberosity the shaft is a tube
    if start - bottom < 20.0:
        raise InputError(
            None,
            f"the tibia mesh has only {max(start - bottom, 0.0):.0f} mm of shaft below 60 mm under "
            "the plateau (need 20 mm) to estimate the shaft axis for ankle_centre",
            "add tibia.ankle_centre or the two malleoli to the landmark file",
            field="landmarks.tibia.ankle_centre",
        )
    shaft = s <= start
    bins = np.floor((s[shaft] - bottom) / 5.0).astype(int)
    counts = np.bincount(bins)
    sums = np.stack([np.bincount(bins, weights=v[shaft, k]) for k in range(3)], axis=1)
    keep = counts >= 3
    cen = sums[keep] / counts[keep, None]  # slice centroids, distal first
    if len(cen) < 2:
        raise InputError(
            None,
            "too few vertices on the tibial shaft to estimate its axis",
            "add tibia.ankle_centre to the landmark file",
            field="landmarks.tibia.ankle_centre",
        )
    mu = cen.mean(axis=0)
    _, _, vt = np.linalg.svd(cen - mu, full_matrices=False)
    ax = vt[0]
    # the axis point whose height equals the distal end of the mesh
    y_dir = (cen[-1] - cen[0]) / np.linalg.norm(cen[-1] - cen[0])
    ax = ax if ax @ y_dir >= 0 else -ax
    t = (cen[0] - mu) @ ax - 2.5  # first slice centroid sits 2.5 mm above the distal end
    return mu + t * ax


_RULES = {"femur": _femur, "patella": _patella, "tibia": _tibia}


def estimate_landmarks(
    bone: str,
    vertices_mm: ArrayLike,
    faces: ArrayLike,
    known: Mapping[str, ArrayLike] | None = None,
    *,
    hint_T_mesh_acs: ArrayLike | None = None,
) -> tuple[dict[str, FloatArray], dict[str, str]]:
    """Landmarks of one bone: the known ones plus automatic estimates of the missing ones.

    Parameters
    ----------
    bone : {"femur", "patella", "tibia"}
    vertices_mm : (n, 3) float
        Mesh vertices in the bone's mesh frame (already mirrored to a right knee), mm.
    faces : (m, 3) int
        Triangles (validated; the rules use the vertices only, so a dense, roughly uniform
        vertex sampling is assumed).
    known : mapping of str to (3,) or (k, 3) float, optional
        Landmarks from file; they are never changed.
    hint_T_mesh_acs : (4, 4) float, keyword-only, optional
        Approximate ACS of the mesh (only its rotation is used: x anterior, y superior, z lateral),
        e.g. from the scanner axes. Needed unless the known landmarks define the frame.

    Returns
    -------
    landmarks : dict of str to (3,) float
        Every name of ``LANDMARKS[bone]`` that is known or estimable (known values as given, mean
        of patches). The tibia's malleoli are never estimated (the lateral one is on the fibula);
        ``ankle_centre`` is estimated only when the malleoli are not both known.
    sources : dict of str to str
        ``"file"`` for known landmarks, ``"auto"`` for estimates.

    Raises
    ------
    InputError
        A landmark cannot be estimated (no femoral head, no orientation, mesh too short); the
        message says which landmark to add to the file. ``path`` is None: the caller adds it.
    ValueError
        Bad arguments (unknown bone or names, shapes, non-finite values).

    Notes
    -----
    Rules (y = superior, z = lateral, x = anterior of the orientation):

    * femur ``hip_centre``: least-squares sphere fitted to the proximal 25 mm cap of a full-length
      mesh (>= ``FULL_LENGTH_MIN_MM`` along its first principal axis), grown three times to the
      vertices on that sphere; accepted if 15 mm <= radius <= 35 mm. Needs only the superior
      direction, taken from the hint or as "away from the known epicondyles". A distal-only femur
      has no head: InputError, "required from file".
    * femur epicondyles: the most medial / lateral vertex patches (``PATCH_MM``) of the distal
      45 mm along the trans-condylar direction, refined twice to the direction between the two.
    * patella: the AP axis is the thinnest principal axis; the in-plane principal axis closer to
      the hint's y is the SI axis (the hint's y itself when the outline is near-circular), ML
      completes the frame along the hint's z; superior/inferior/medial/lateral are the extreme
      patches along +-SI and +-ML; ``tendon_origin`` = the inferior pole (apex).
    * tibia condyles: most medial / lateral patches of the proximal 20 mm (refined as the femur).
      ``tuberosity``: most anterior patch 15-50 mm below the plateau top. ``ankle_centre``: for a
      full-length tibia the centroid of the distal 10 mm; otherwise the point of the shaft axis
      (line through the centroids of 5 mm slices from 60 mm below the plateau to the distal end)
      at the distal end of the mesh.
    """
    if bone not in LANDMARKS:
        raise ValueError(f"bone must be one of {sorted(LANDMARKS)}, got {bone!r}")
    v = np.asarray(vertices_mm, dtype=float)
    if v.ndim != 2 or v.shape[1] != 3 or len(v) < 10 or not np.all(np.isfinite(v)):
        raise ValueError(f"vertices_mm must be finite with shape (n >= 10, 3), got {v.shape}")
    f = np.asarray(faces)
    if f.ndim != 2 or f.shape[1] != 3 or (f.size and (f.min() < 0 or f.max() >= len(v))):
        raise ValueError(f"faces must have shape (m, 3) with indices < {len(v)}")
    known_pts: dict[str, FloatArray] = {}
    for name, value in (known or {}).items():
        if name not in LANDMARKS[bone]:
            raise ValueError(f"unknown {bone} landmark {name!r}; valid: {list(LANDMARKS[bone])}")
        known_pts[name] = landmark_point(value)
    missing = [n for n in LANDMARKS[bone] if n not in known_pts]
    if bone == "tibia":
        missing = [n for n in missing if n not in ("medial_malleolus", "lateral_malleolus")]
        if "medial_malleolus" in known_pts and "lateral_malleolus" in known_pts:
            missing = [n for n in missing if n != "ankle_centre"]
    sources = {n: "file" for n in known_pts}
    if not missing:
        return known_pts, sources
    est = _RULES[bone](v, known_pts, hint_T_mesh_acs, missing)
    landmarks = dict(known_pts)
    for n in LANDMARKS[bone]:
        if n in est:
            landmarks[n] = np.asarray(est[n], dtype=float)
            sources[n] = "auto"
    return landmarks, sources
