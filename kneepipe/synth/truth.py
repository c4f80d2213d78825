"""Ground truth of a synthetic subject: poses, landmarks, kinematics, trochlear axes, noise.

Everything here is written under ``<subject>/truth/`` only; no pipeline stage reads it
(:class:`kneepipe.paths.SubjectInputs.all_files` excludes it from input hashing too).

Trochlear and condylar axes (``truth/trochlea.json``)
    "The axes a perfect selection and fit would give on the noise-free geometry". The paper
    (Dzialo et al. 2019, Fig. 2) defines every surface by contact: EFC = the trochlear facets the
    patella articulates with at EOS_0, FFC = at EOS_90, hinge = the trochlear facet surface the
    patella visits, and the condylar TF extension / flexion axes from where the tibia
    articulates at EOS_0 / EOS_90. The generator knows the exact surfaces (the implicit fields of
    :mod:`kneepipe.synth.anatomy`) and the exact poses, so each truth axis is defined on them by
    these steps (:func:`trochlea_truth`), in the femur CANONICAL frame and then mapped rigidly to
    the femur mesh (MRI) frame:

    1. Dense exact samples of the femoral surface (:func:`dense_surface`): the femur-mesh faces
       within ``REGION_PAD_MM`` of the patella (any EOS pose) or of the tibia (EOS_0, EOS_90) are
       covered with barycentric grids (points <= 0.35 mm apart), thinned to one point per
       ``DENSE_SPACING_MM`` (0.5 mm) cube, and every point is moved onto the zero level set of
       the noise-free implicit femur by Newton steps along the field gradient, whose direction
       is its normal. This is an even, area-uniform sampling (as mesh vertices are) with
       1,000-6,000 points per facet against 30-300 vertices of the written mesh. The facing
       bone is sampled the same way (``OTHER_SPACING_MM`` = 0.35 mm), so a nearest-sample
       distance is the surface distance to within ~0.01 mm at cartilage-gap range.
    2. Contact region at a pose (:func:`contact_region`), the trochlea stage's rule
       (:mod:`kneepipe.trochlea.selection`, rule 1) applied to the exact geometry: a femoral
       point belongs to it when its distance to the facing bone (patella or tibia at the TRUE
       relative pose) is at most that pose's smallest distance (over the dense points) + margin,
       and it faces the bone: the angle between its normal and the direction to its closest
       point, and between the facing bone's normal there and the reverse direction, are both
       below ``FACING_ANGLE_DEG`` (60 deg).
    3. Per side, margin and window (:func:`select_patch`): the stage's rules 1b, 1c and 5, in
       the stage's order (:mod:`kneepipe.trochlea.selection`, rule 1c). Each side (step 4) is
       selected within ITS OWN smallest facing distance + margin (a side farther than
       ``SIDE_GAP_SEARCH_MM`` + 10 mm above the pose's gap faces nothing); for the hinge a side
       is the union over the poses of its per-pose regions. The margin starts at
       ``GAP_MARGINS_MM`` = 2.5 mm (the stage default ``trochlea.gap_margin_mm``) and at each
       margin the condylar surfaces keep only the points within ``TF_WINDOW_DEG`` (30 deg) of
       sagittal angle about the epicondylar axis (through ``ml_midpoint``) of the direction
       the plateau faces (minus the mean outward tibial normal at the side's selected points);
       only then is the area tested, and the margin is widened for that side alone through 4,
       6, 8, 10 mm (the stage's ``MARGIN_STEPS_MM``) until it covers ``MIN_PATCH_AREA_MM2``
       (150 mm^2), then cut back to the margin at which it just covers it (the stage's
       :func:`kneepipe.trochlea.selection.area_margin`). A side still below
       ``MIN_DENSE_POINTS`` (200) points at the widest margin takes its 200 facing points
       closest to the bone instead (``"fallback": true`` in ``selection``; the truth's own
       safeguard, so that generation never fails for lack of truth points; the stage reports
       too few points instead).
    4. Medial/lateral split by construction, not estimated: trochlear surfaces at the sulcus of
       the trochlear profile (medial when ``z cos(tilt) + 0.3 y sin(tilt) < groove_z``, unit
       canonical mm, :func:`kneepipe.synth.anatomy.femur_sdf`), condyles at the notch centre
       plane ``z < 0.5 groove_z``. The condyles also exclude the notch band, the stage's rule
       2b (:func:`notch_band`): the ML gap between the medial and lateral tf_flexion patches at
       the first margin (each side within its own gap, windowed); at extension the femoral
       surface over the notch's anterior end faces the tibial eminence and would otherwise join
       whichever condyle the split gives it.
    5. Surfaces: ``efc`` = PF contact at EOS_0, ``ffc`` = PF contact at EOS_90, ``hinge`` = the
       union of the PF contact regions of all five EOS poses (one margin for all, widened
       together; the stage default ``trochlea.hinge_poses: all``), ``tf_extension`` /
       ``tf_flexion`` = TF contact at EOS_0 / EOS_90.
    6. Fit: the stage's own procedure, :func:`kneepipe.trochlea.axes.fit_facet` with the stage
       defaults and policy (:func:`kneepipe.trochlea.axes.fit_policy`: Huber-robust multi-start
       :func:`kneepipe.geometry.fits.cylinder_from_points` from the normals and from the ML
       direction rotated by -30/0/+30 deg, no ML prior, for hinge / efc; the
       ML-constrained circle fit for ffc, tf_extension and tf_flexion), ML
       direction = lateral minus medial epicondyle (exact landmarks). Facet centre =
       :func:`kneepipe.geometry.fits.facet_centre` (point of the cylinder axis nearest the
       patch centroid); each axis runs from the medial to the lateral facet centre.

    Truth and pipeline therefore share the contact criterion (per side, area-widened, windowed)
    and the fitting code and policy; what differs is what the pipeline cannot know: the
    registration error of the poses, the surface it samples (dense Phong-tessellated samples of
    the marching-cubes mesh, selection rule 6, instead of exact samples of the implicit surface:
    the sample meshes lie 0.11 +- 0.10 mm inside it) and an estimated instead of the constructed
    groove / notch split. The truth is insensitive to its own sampling (fitting the even or the
    odd half of the dense points moves the PF axes by < 0.5 deg and < 0.7 mm). The condyles
    are nearly spherical (sagittal radius r_g + h ~ 22-29 mm, coronal radius of the condylar
    hump (half_width + 2)^2 / (2 h) ~ 25 mm), so a free per-condyle cylinder axis is ill-posed
    (50-90 deg from ML): both condylar axes use the ML-constrained fit (and so does ffc:
    :mod:`kneepipe.trochlea.axes`, "Flexion facets"). Its centre still trades
    against its radius on the +-27 deg arc of the EOS_90 posterior-condyle contact, where the
    exact surface is not a surface of revolution (0.4 mm RMS misfit): tf_flexion is the least
    well-conditioned axis. Every surface entry carries ``radius``, ``rms_mm``, ``axis_sd_deg``,
    ``angle_to_ml_deg`` and, for comparison, a least-squares ``sphere`` (centre, radius, rms)
    of the same dense patch.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import trimesh
from numpy.typing import NDArray
from scipy.spatial import cKDTree

FloatArray = NDArray[np.float64]

GAP_MARGINS_MM = (2.5, 4.0, 6.0, 8.0, 10.0)
FACING_ANGLE_DEG = 60.0
#: ``fit_facet(min_points=...)`` of the truth fits (the stage default ``trochlea.min_points``).
MIN_PATCH_VERTICES = 30
MIN_DENSE_POINTS = 200
#: ``fit_facet(max_angle_to_ml_deg=...)`` of the truth fits: None, as the trochlea stage (an
#: ML prior helps some facets and hurts others on this anatomy; the truth follows the stage).
MAX_ANGLE_TO_ML_DEG: float | None = None
DENSE_SPACING_MM = 0.5
#: Spacing of the dense samples of the facing bone (patella, tibia) used for distances (mm).
OTHER_SPACING_MM = 0.35
#: Femoral points farther than this from the facing bone are never in a contact region (mm).
SEARCH_RADIUS_MM = 25.0
#: Femur mesh vertices within (gap + this) of a facing bone seed the dense sampling (mm).
REGION_PAD_MM = 14.0


def project_to_surface(
    field: Callable[[FloatArray], FloatArray], points: FloatArray, iterations: int = 3
) -> tuple[FloatArray, FloatArray]:
    """Move points onto the zero level set of ``field`` by Newton steps along its gradient.

    Parameters
    ----------
    field : callable
        ``field(points (n, 3)) -> (n,)``, negative inside, in the frame and units of ``points``.
    points : (n, 3) float
        Points near the surface (mm).
    iterations : int
        Newton steps ``p <- p - f grad / |grad|^2`` (central differences, step 0.02 mm).

    Returns
    -------
    points : (n, 3) float
        Projected points.
    normals : (n, 3) float
        Unit outward normals (normalised field gradient) at the projected points.
    """
    p = np.asarray(points, dtype=float).copy()
    h = 0.02
    eye = np.eye(3) * h

    def grad(q: FloatArray) -> FloatArray:
        return np.stack(
            [(field(q + eye[k]) - field(q - eye[k])) / (2 * h) for k in range(3)], axis=-1
        )

    for _ in range(iterations):
        f = field(p)
        g = grad(p)
        g2 = np.maximum(np.einsum("ij,ij->i", g, g), 1e-12)
        step = (f / g2)[:, None] * g
        # never move more than 1 mm per step (the points start within a fraction of a mm)
        ln = np.linalg.norm(step, axis=1, keepdims=True)
        p -= step * np.minimum(1.0, 1.0 / np.maximum(ln, 1e-12))
    g = grad(p)
    return p, g / np.maximum(np.linalg.norm(g, axis=1, keepdims=True), 1e-12)


def dense_surface(
    mesh: trimesh.Trimesh,
    vertex_mask: NDArray[np.bool_],
    field: Callable[[FloatArray], FloatArray],
    spacing_mm: float = DENSE_SPACING_MM,
) -> tuple[FloatArray, FloatArray, float]:
    """Dense, even samples of the exact surface over the faces touching ``vertex_mask``.

    Parameters
    ----------
    mesh : trimesh.Trimesh
        The bone mesh (marching cubes of ``field``), same frame as ``field``.
    vertex_mask : (n_vertices,) bool
        Region of interest (faces with at least one such vertex are sampled).
    field : callable
        Implicit surface, negative inside (mm).
    spacing_mm : float
        Sample spacing: each face gets a barycentric grid of points at most 0.7 spacing apart;
        they are thinned to one point per cube of this size, then projected onto the zero level
        set.

    Returns
    -------
    points : (k, 3) float
    normals : (k, 3) float
        Outward unit normals (field gradient).
    area_per_point_mm2 : float
        Area of the sampled faces over the number of points.
    """
    faces = mesh.faces[np.any(vertex_mask[mesh.faces], axis=1)]
    if len(faces) == 0:
        return np.zeros((0, 3)), np.zeros((0, 3)), 0.0
    tri = mesh.vertices[faces]  # (f, 3, 3)
    area = float(trimesh.triangles.area(tri).sum())
    longest = np.linalg.norm(tri - np.roll(tri, 1, axis=1), axis=2).max(axis=1)
    n_sub = np.maximum(np.ceil(longest / (0.7 * spacing_mm)).astype(int), 1)
    chunks = []
    for n in np.unique(n_sub):  # barycentric grid with n intervals per edge
        i, j = np.meshgrid(np.arange(n + 1), np.arange(n + 1), indexing="ij")
        ok = i + j <= n
        w = np.stack([i[ok], j[ok], n - i[ok] - j[ok]], axis=-1) / n  # (m, 3)
        chunks.append(np.einsum("mk,fkd->fmd", w, tri[n_sub == n]).reshape(-1, 3))
    v = np.concatenate(chunks)
    # thin first (the projection moves points by well under a tenth of the spacing)
    key = np.floor(v / spacing_mm).astype(np.int64)
    _, first = np.unique(key, axis=0, return_index=True)
    p, n = project_to_surface(field, v[np.sort(first)])
    return p, n, area / max(len(p), 1)


def contact_region(
    points: FloatArray,
    normals: FloatArray,
    other_points: FloatArray,
    other_normals: FloatArray,
    T_femur_other: FloatArray,
    facing_angle_deg: float = FACING_ANGLE_DEG,
    tree: cKDTree | None = None,
    return_normals: bool = False,
) -> tuple[FloatArray, float] | tuple[FloatArray, float, FloatArray]:
    """Distance of dense femoral points above the smallest distance to a facing bone.

    Parameters
    ----------
    points, normals : (k, 3) float
        Dense femoral samples and outward normals (femur frame, mm).
    other_points, other_normals : (m, 3) float
        Dense samples and outward normals of the facing bone in its own frame (spacing
        ``OTHER_SPACING_MM``: the nearest sample is the closest surface point to within
        ~0.01 mm at cartilage-gap distances).
    T_femur_other : (4, 4) float
        Pose of the facing bone in the femur frame.
    facing_angle_deg : float
        Facing tolerance (deg), both normals.
    tree : scipy.spatial.cKDTree, optional
        k-d tree of ``other_points`` (built when not given).
    return_normals : bool
        Also return the facing bone's outward normal at each point's closest sample, in the
        femur frame (``(k, 3)``; meaningful where ``excess_mm`` is finite).

    Returns
    -------
    excess_mm : (k,) float
        Distance minus the smallest distance over the points; inf for points that do not face
        the bone. A contact region at margin ``m`` is ``excess_mm <= m``.
    gap_mm : float
        Smallest distance over the dense points (mm).
    """
    from kneepipe.trochlea.selection import facing_mask

    if tree is None:
        tree = cKDTree(other_points)
    inv = np.linalg.inv(T_femur_other)
    q = points @ inv[:3, :3].T + inv[:3, 3]  # femoral points in the other bone's frame
    qn = normals @ inv[:3, :3].T
    d, j = tree.query(q, distance_upper_bound=SEARCH_RADIUS_MM)
    near = np.isfinite(d)
    gap = float(d[near].min()) if near.any() else float("inf")
    jn = np.where(near, j, 0)
    facing = near & facing_mask(q, qn, other_points[jn], other_normals[jn], facing_angle_deg)
    excess = np.where(facing, d - gap, np.inf)
    if return_normals:
        return excess, gap, other_normals[jn] @ T_femur_other[:3, :3].T
    return excess, gap


def trochlea_truth(
    femur: trimesh.Trimesh,
    patella: trimesh.Trimesh,
    tibia: trimesh.Trimesh,
    femur_field: Callable[[FloatArray], FloatArray],
    patella_field: Callable[[FloatArray], FloatArray],
    tibia_field: Callable[[FloatArray], FloatArray],
    T_femur_patella: dict[str, FloatArray],
    T_femur_tibia: dict[str, FloatArray],
    ml_dir: FloatArray,
    medial_trochlea: Callable[[FloatArray], NDArray[np.bool_]],
    medial_condyle: Callable[[FloatArray], NDArray[np.bool_]],
    *,
    extension_pose: str = "EOS_0",
    flexion_pose: str = "EOS_90",
    spacing_mm: float = DENSE_SPACING_MM,
    ml_midpoint: FloatArray | None = None,
    facet_rule: str = "free",
) -> tuple[dict, dict, dict]:
    """Truth hinge, EFC, FFC and condylar axes (module docstring, steps 1-5), femur frame.

    Parameters
    ----------
    femur, patella, tibia : trimesh.Trimesh
        Noise-free meshes in their own (canonical) frames, mm.
    femur_field, patella_field, tibia_field : callable
        The exact implicit bones, each in its mesh frame (mm, negative inside).
    T_femur_patella : dict of str to (4, 4) float
        True patella pose in the femur frame at every EOS pose (the hinge uses all of them).
    T_femur_tibia : dict of str to (4, 4) float
        True tibia pose in the femur frame, at least at the extension and flexion poses.
    ml_dir : (3,) float
        Medial-to-lateral direction (epicondyles).
    medial_trochlea, medial_condyle : callable
        ``f(points (k, 3)) -> (k,) bool``: the constructed medial/lateral splits.
    extension_pose, flexion_pose : str
    spacing_mm : float
        Dense sample spacing (mm).
    ml_midpoint : (3,) float, optional
        Epicondyle midpoint (mm): the point of the epicondylar axis of the condylar arc window
        (step 3); without it no window is applied.
    facet_rule : str
        The fit rule of the facets (:data:`kneepipe.trochlea.axes.FACET_RULES`; the stage's
        ``trochlea.facet_rule``): a truth is comparable only with a stage run under the same rule.

    Returns
    -------
    axes : dict
        ``{name: {"medial_centre": (3,), "lateral_centre": (3,)}}``.
    surfaces : dict
        ``"<name>_<side>" -> fits.json-style dict`` (point, direction, radius, rms_mm, n_points,
        axis_sd_deg, centre, angle_to_ml_deg, area_mm2).
    selection : dict
        Per axis: margin, gaps, fall-back flag, side areas.
    """
    import warnings

    from kneepipe.geometry.fits import FitWarning, sphere_from_points
    from kneepipe.trochlea.axes import fit_facet, fit_policy

    ml = np.asarray(ml_dir, dtype=float)
    ml = ml / np.linalg.norm(ml)
    roi = np.zeros(len(femur.vertices), dtype=bool)
    roi_o = {
        "patella": np.zeros(len(patella.vertices), bool),
        "tibia": np.zeros(len(tibia.vertices), bool),
    }
    pairs = [("patella", patella, T) for T in T_femur_patella.values()] + [
        ("tibia", tibia, T_femur_tibia[p]) for p in (extension_pose, flexion_pose)
    ]
    f_tree = cKDTree(femur.vertices)
    for key, other, T in pairs:
        d, _ = cKDTree(trimesh.transform_points(other.vertices, T)).query(femur.vertices)
        roi |= d < d.min() + REGION_PAD_MM
        d_o, _ = f_tree.query(trimesh.transform_points(other.vertices, T))
        roi_o[key] |= d_o < d_o.min() + REGION_PAD_MM
    pts, nrm, area_pp = dense_surface(femur, roi, femur_field, spacing_mm)
    dense_p = dense_surface(patella, roi_o["patella"], patella_field, OTHER_SPACING_MM)[:2]
    dense_p = (*dense_p, cKDTree(dense_p[0]))
    dense_t = dense_surface(tibia, roi_o["tibia"], tibia_field, OTHER_SPACING_MM)[:2]
    dense_t = (*dense_t, cKDTree(dense_t[0]))
    from kneepipe.trochlea.selection import MIN_PATCH_AREA_MM2, TF_WINDOW_DEG

    window = None if ml_midpoint is None else (ml, np.asarray(ml_midpoint, float), TF_WINDOW_DEG)
    med_t, med_c = medial_trochlea(pts), medial_condyle(pts)
    # step 4: the condyles lie outside the notch band seen at the flexion pose (with the
    # epicondylar midpoint, as the stage)
    cond = (med_c, ~med_c)
    if window is not None:
        band = notch_band(pts, nrm, med_c, dense_t, T_femur_tibia[flexion_pose], ml, window)
        s_ml = pts @ ml
        cond = (med_c & (s_ml < band[0]), ~med_c & (s_ml >= band[1]))
    specs = {
        "hinge": (dense_p, list(T_femur_patella.values()), (med_t, ~med_t)),
        "efc": (dense_p, [T_femur_patella[extension_pose]], (med_t, ~med_t)),
        "ffc": (dense_p, [T_femur_patella[flexion_pose]], (med_t, ~med_t)),
        "tf_extension": (dense_t, [T_femur_tibia[extension_pose]], cond),
        "tf_flexion": (dense_t, [T_femur_tibia[flexion_pose]], cond),
    }
    axes, surfaces, selection = {}, {}, {}
    for name, (other, T_list, (medial, lateral)) in specs.items():
        mask, info = select_patch(
            pts,
            nrm,
            medial,
            other,
            T_list,
            MIN_PATCH_AREA_MM2,
            area_pp,
            window=window if name.startswith("tf_") else None,
            lateral=lateral,
        )
        if name.startswith("tf_") and window is not None:
            info["notch_band_mm"] = [float(band[0]), float(band[1])]
        centres = {}
        for side, sm in (("medial", medial), ("lateral", lateral)):
            sel = mask & sm
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", FitWarning)
                fit = fit_facet(
                    pts[sel],
                    nrm[sel],
                    ml,
                    robust=True,
                    min_points=MIN_PATCH_VERTICES,
                    max_angle_to_ml_deg=MAX_ANGLE_TO_ML_DEG,
                    **fit_policy(name, facet_rule),
                )
            c = fit.cylinder
            sph = sphere_from_points(pts[sel])
            surfaces[f"{name}_{side}"] = {
                "point": c.point,
                "direction": c.direction,
                "radius": c.radius,
                "rms_mm": c.rms_mm,
                "n_points": c.n_points,
                "axis_sd_deg": c.axis_sd_deg,
                "centre": fit.centre,
                "angle_to_ml_deg": fit.angle_to_ml_deg,
                "area_mm2": info["area_mm2"][side],
                "warnings": list(c.warnings),
                "sphere": {"centre": sph.centre, "radius": sph.radius, "rms_mm": sph.rms_mm},
            }
            centres[f"{side}_centre"] = fit.centre
        axes[name] = centres
        selection[name] = info
    return axes, surfaces, selection


def select_patch(
    points: FloatArray,
    normals: FloatArray,
    medial: NDArray[np.bool_],
    other: tuple[FloatArray, FloatArray, cKDTree],
    T_list: list[FloatArray],
    min_area_mm2: float,
    area_per_point_mm2: float,
    *,
    window: tuple[FloatArray, FloatArray, float] | None = None,
    lateral: NDArray[np.bool_] | None = None,
) -> tuple[NDArray[np.bool_], dict]:
    """Per-side union of the contact regions at the given poses (module notes, steps 2-3).

    Parameters
    ----------
    points, normals : (k, 3) float
        Dense femoral samples (femur frame, mm).
    medial : (k,) bool
        Constructed medial side.
    other : (points, normals, tree)
        Dense samples of the facing bone in its own frame and their k-d tree.
    T_list : list of (4, 4) float
        Poses of the facing bone in the femur frame whose regions are united.
    min_area_mm2 : float
        Area each side must cover before its margin stops widening.
    area_per_point_mm2 : float
        Area represented by one dense femoral point.
    window : (ml_dir, axis_point, half_width_deg), optional
        Condylar arc window (the stage's rule 5): each side keeps the points whose sagittal
        angle about the epicondylar axis is within ``half_width_deg`` of the direction the
        plateau faces (minus the mean facing normal of the side's points), applied at each
        margin before its area is tested.
    lateral : (k,) bool, optional
        Lateral side (default ``~medial``; the condyles exclude the notch band, step 4).

    Returns
    -------
    mask : (k,) bool
        Selected dense points (both sides).
    info : dict
        ``gap_margin_mm`` (widest of the sides), per side ``margin_mm`` and ``side_gap_mm``,
        ``gap_mm`` per pose, ``fallback`` (bool), ``area_mm2`` per side.
    """
    from kneepipe.trochlea.selection import SIDE_GAP_SEARCH_MM, area_margin, sagittal_window

    dist, gaps, facing_normals = [], [], []
    for T in T_list:
        e, g, fn = contact_region(
            points, normals, other[0], other[1], T, tree=other[2], return_normals=True
        )
        facing_normals.append(fn)
        # facing points within the side search of the pose's smallest distance (rule 1b)
        dist.append(np.where(e <= SIDE_GAP_SEARCH_MM + GAP_MARGINS_MM[-1], e + g, np.inf))
        gaps.append(g)
    lateral = ~medial if lateral is None else lateral
    mask = np.zeros(len(points), dtype=bool)
    margins, side_gaps = {}, {}
    fallback = False
    for side, sm in (("medial", medial), ("lateral", lateral)):
        # distance above that side's smallest gap at each pose; the closest pose decides
        excess = []
        sg = []
        for d in dist:
            ds = np.where(sm, d, np.inf)
            g = float(ds.min())
            sg.append(g)
            excess.append(ds - g if np.isfinite(g) else ds)
        best = np.min(excess, axis=0)
        # the stage's rule 1c: at each margin select, window (rule 5), THEN test the area; a
        # widened patch is cut back to the margin at which it covers the area
        previous = GAP_MARGINS_MM[0]
        for margin in GAP_MARGINS_MM:
            sel = best <= margin
            if window is not None and sel.any():
                ml, centre, half = window
                idx = np.flatnonzero(sel)
                k = np.argmin(np.stack(excess)[:, idx], axis=0)  # closest pose of each point
                fn = np.stack(facing_normals)[k, idx]
                ok = sagittal_window(points[idx], best[idx], ml, centre, half, facing_normals=fn)
                sel[idx[~ok]] = False
            if sel.sum() * area_per_point_mm2 >= min_area_mm2:
                if margin > GAP_MARGINS_MM[0]:
                    cut = area_margin(best[sel], area_per_point_mm2, min_area_mm2, previous)
                    if cut < margin:
                        sel &= best <= cut
                        margin = cut
                break
            previous = margin
        if sel.sum() < MIN_DENSE_POINTS:
            fallback = True
            idx = np.flatnonzero(sm & np.isfinite(best))
            if len(idx) < MIN_DENSE_POINTS:  # not even facing points: nearest of the side
                idx = np.flatnonzero(sm)
                score = np.min([np.linalg.norm(points - T[:3, 3], axis=1) for T in T_list], axis=0)[
                    idx
                ]
            else:
                score = best[idx]
            sel[idx[np.argsort(score, kind="stable")[:MIN_DENSE_POINTS]]] = True
        mask |= sel
        margins[side] = float(margin)
        side_gaps[side] = sg
    info = {
        "gap_margin_mm": max(margins.values()),
        "margin_mm": margins,
        "gap_mm": [float(g) for g in gaps],
        "side_gap_mm": side_gaps,
        "fallback": fallback,
        "area_mm2": {
            "medial": float((mask & medial).sum() * area_per_point_mm2),
            "lateral": float((mask & lateral).sum() * area_per_point_mm2),
        },
    }
    return mask, info


def notch_band(
    points: FloatArray,
    normals: FloatArray,
    medial: NDArray[np.bool_],
    other: tuple[FloatArray, FloatArray, cKDTree],
    T_flexion: FloatArray,
    ml_dir: FloatArray,
    window: tuple[FloatArray, FloatArray, float] | None = None,
) -> tuple[float, float]:
    """The notch band of step 4 (the stage's rule 2b: ``kneepipe.trochlea.selection._notch_band``).

    Each side of the flexion-pose tibial contact within its own smallest distance +
    ``GAP_MARGINS_MM[0]`` and the condylar arc window (step 3; ``window`` as in
    :func:`select_patch`), i.e. the tf_flexion patches at the first margin; returns (largest
    ``ml_dir . p`` of the medial side, smallest of the lateral side), mm, or both at the
    constructed split when a side is empty.
    """
    from kneepipe.trochlea.selection import sagittal_window

    e, g, fn = contact_region(
        points, normals, other[0], other[1], T_flexion, tree=other[2], return_normals=True
    )
    d = e + g
    s = points @ ml_dir
    ends = []
    for sm in (medial, ~medial):
        ds = np.where(sm, d, np.inf)
        if not np.isfinite(ds).any():
            ends = []
            break
        sel = ds <= ds.min() + GAP_MARGINS_MM[0]
        if window is not None:
            idx = np.flatnonzero(sel)
            ok = sagittal_window(points[idx], ds[idx], window[0], window[1], window[2], fn[idx])
            sel[idx[~ok]] = False
        if not sel.any():
            ends = []
            break
        ends.append(s[sel].max() if sm is medial else s[sel].min())
    split = 0.5 * (s[medial].max() + s[~medial].min())
    if len(ends) < 2 or ends[0] >= ends[1]:
        return (float(split), float(split))
    return (float(ends[0]), float(ends[1]))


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
