"""Ground truth of a synthetic subject: poses, landmarks, kinematics, trochlear axes, noise.

Everything here is written under ``<subject>/truth/`` only; no pipeline stage reads it
(:class:`kneepipe.paths.SubjectInputs.all_files` excludes it from input hashing too).

Trochlear and condylar axes (``truth/trochlea.json``)
    "What a perfect selection and fit would give on the noise-free geometry", defined as follows
    (the paper's definitions, Dzialo et al. 2019 Fig. 2, with the contact-based selection the
    trochlea stage uses, gap margin 2.5 mm):

    * contact patch at a pose = the femur-mesh vertices whose distance to the patella mesh (PF)
      or tibia mesh (TF), at the TRUE pose, is below that pose's true minimum gap + a margin:
      2.5 mm (the trochlea stage's default), widened in steps (4, 6, 8, 10 mm; the margin used is
      recorded per axis) until the medial and the lateral part each have >= 30 vertices (a
      laterally shifted or tilted patella at EOS_0 may touch only the lateral facet);
    * medial / lateral split: trochlea at the sulcus (canonical z < groove_z * scale is medial),
      condyles at the notch centre line (z < 0.5 groove_z * scale);
    * ``efc`` = PF contact at EOS_0, ``ffc`` = PF contact at EOS_90, ``hinge`` = union of the PF
      contact patches of all five EOS poses (the whole articulating trochlear facet surface);
      ``tf_extension`` = TF contact at EOS_0, ``tf_flexion`` = TF contact at EOS_90;
    * each medial or lateral patch is fitted with a least-squares cylinder (free axis, started
      from the ML axis through the sagittal circle fit); the facet CENTRE is the patch centroid
      projected onto the cylinder axis (as msk-STAPLE's CS_femur_CylinderOnCondyles); the axis
      joins the medial and lateral centres.

    The fits are by this module's own cylinder routine (not :mod:`kneepipe.geometry.fits`), so
    the truth does not share code with the stage it checks.
"""

from __future__ import annotations

import numpy as np
import trimesh
from numpy.typing import NDArray
from scipy.optimize import least_squares
from scipy.spatial import cKDTree

FloatArray = NDArray[np.float64]

GAP_MARGINS_MM = (2.5, 4.0, 6.0, 8.0, 10.0)
MIN_PATCH_POINTS = 30


def fit_cylinder(points: FloatArray, direction0: FloatArray) -> dict:
    """Least-squares cylinder through points.

    Parameters
    ----------
    points : (n, 3) float
        Surface points (mm), n >= 10.
    direction0 : (3,) float
        Initial axis direction (unit or not); the returned direction has a positive dot product
        with it.

    Returns
    -------
    dict
        ``point`` (3,) a point on the axis (mm), ``direction`` (3,) unit, ``radius`` (mm),
        ``rms_mm`` (RMS radial residual), ``n_points``, ``centre`` (3,) = the points' centroid
        projected onto the axis.

    Raises
    ------
    ValueError
        With fewer than 10 points.
    """
    P = np.asarray(points, dtype=float)
    if P.ndim != 2 or P.shape[1] != 3 or len(P) < 10:
        raise ValueError("fit_cylinder needs an (n, 3) array with n >= 10")
    d0 = np.asarray(direction0, dtype=float)
    d0 = d0 / np.linalg.norm(d0)
    c = P.mean(axis=0)
    # local frame: w = d0, u, v orthonormal
    tmp = np.array([1.0, 0.0, 0.0]) if abs(d0[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    u = np.cross(d0, tmp)
    u /= np.linalg.norm(u)
    v = np.cross(d0, u)
    L = (P - c) @ np.stack([u, v, d0], axis=1)  # (n, 3) local coordinates
    # Kasa circle fit in the (u, v) plane for the start
    A = np.column_stack([2 * L[:, 0], 2 * L[:, 1], np.ones(len(L))])
    b = (L[:, :2] ** 2).sum(axis=1)
    sol = np.linalg.lstsq(A, b, rcond=None)[0]
    r0 = float(np.sqrt(max(sol[2] + sol[0] ** 2 + sol[1] ** 2, 1e-6)))

    def residual(p: FloatArray) -> FloatArray:
        d = np.array([p[0], p[1], 1.0])
        d /= np.linalg.norm(d)
        q = L - np.array([p[2], p[3], 0.0])
        return np.linalg.norm(np.cross(q, d), axis=1) - p[4]

    res = least_squares(residual, np.array([0.0, 0.0, sol[0], sol[1], r0]), method="lm")
    p = res.x
    d_loc = np.array([p[0], p[1], 1.0])
    d_loc /= np.linalg.norm(d_loc)
    M = np.stack([u, v, d0], axis=1)
    direction = M @ d_loc
    point = c + M @ np.array([p[2], p[3], 0.0])
    centre = point + ((c - point) @ direction) * direction
    return {
        "point": point,
        "direction": direction,
        "radius": float(abs(p[4])),
        "rms_mm": float(np.sqrt(np.mean(res.fun**2))),
        "n_points": len(P),
        "centre": centre,
    }


def contact_vertices(
    femur: trimesh.Trimesh,
    other: trimesh.Trimesh,
    T_femur_other: FloatArray,
    gap_mm: float,
    margin_mm: float,
) -> NDArray[np.bool_]:
    """Mask of femur vertices within ``gap_mm + margin_mm`` of ``other`` posed in the femur
    frame by ``T_femur_other`` (4, 4)."""
    verts_o = trimesh.transform_points(other.vertices, T_femur_other)
    posed = trimesh.Trimesh(verts_o, other.faces, process=False)
    limit = gap_mm + margin_mm
    d_vert, _ = cKDTree(verts_o).query(femur.vertices)
    cand = np.flatnonzero(d_vert < limit + 3.0)
    mask = np.zeros(len(femur.vertices), dtype=bool)
    if len(cand):
        _, dist, _ = trimesh.proximity.closest_point(posed, femur.vertices[cand])
        mask[cand[dist < limit]] = True
    return mask


def axes_from_patches(
    femur: trimesh.Trimesh, patches: dict[str, NDArray[np.bool_]], split_z: dict[str, float]
) -> tuple[dict, dict]:
    """Medial/lateral cylinder fits of each named patch (femur canonical frame).

    Returns
    -------
    axes : dict
        name -> {"medial_centre", "lateral_centre"} (3,) arrays.
    surfaces : dict
        "<name>_medial" / "<name>_lateral" -> fit dict (:func:`fit_cylinder`).
    """
    axes, surfaces = {}, {}
    for name, mask in patches.items():
        pts = femur.vertices[mask]
        med = pts[pts[:, 2] < split_z[name]]
        lat = pts[pts[:, 2] >= split_z[name]]
        if len(med) < 10 or len(lat) < 10:
            raise RuntimeError(
                f"truth patch {name!r} has too few points ({len(med)} medial, {len(lat)} lateral)"
            )
        fm = fit_cylinder(med, np.array([0.0, 0.0, 1.0]))
        fl = fit_cylinder(lat, np.array([0.0, 0.0, 1.0]))
        surfaces[f"{name}_medial"] = fm
        surfaces[f"{name}_lateral"] = fl
        axes[name] = {"medial_centre": fm["centre"], "lateral_centre": fl["centre"]}
    return axes, surfaces


def tidy_rows(
    subject: str,
    poses: list[str],
    tf_flexion_deg: FloatArray,
    pf: FloatArray,
    tf: FloatArray,
    pf_names: tuple[str, ...],
    tf_names: tuple[str, ...],
) -> str:
    """Tidy CSV text (header + rows): subject, source, pose, tf_flexion_deg, measure, value."""
    lines = ["subject,source,pose,tf_flexion_deg,measure,value"]
    for i, pose in enumerate(poses):
        for names, vals in ((pf_names, pf[i]), (tf_names, tf[i])):
            for name, val in zip(names, vals, strict=True):
                lines.append(f"{subject},truth,{pose},{tf_flexion_deg[i]:.6f},{name},{val:.6f}")
    return "\n".join(lines) + "\n"


def jsonable(obj: object, ndigits: int = 6) -> object:
    """Nested dict/list of numpy values -> plain Python with floats rounded (deterministic text)."""
    if isinstance(obj, dict):
        return {str(k): jsonable(v, ndigits) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [jsonable(v, ndigits) for v in obj]
    if isinstance(obj, np.ndarray):
        return jsonable(obj.tolist(), ndigits)
    if isinstance(obj, (float, np.floating)):
        v = round(float(obj), ndigits)
        return 0.0 if v == 0 else v
    if isinstance(obj, (np.integer,)):
        return int(obj)
    if isinstance(obj, (np.bool_,)):
        return bool(obj)
    return obj
