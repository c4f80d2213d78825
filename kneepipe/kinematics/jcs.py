"""Joint coordinate systems: patellofemoral (PF) and tibiofemoral (TF) six-measure kinematics.

Both joints use the Grood & Suntay (1983) joint coordinate system (JCS) built on the femoral
anatomical frame (ACS) and the distal bone's ACS (patella or tibia), as DESIGN.md "Conventions" and
the paper (Dzialo et al. 2019, "Joint coordinate system" and Fig. 1) define it:

* ``e1`` = femoral fixed axis = femur ACS z (medial-to-lateral for a right knee);
* ``e3`` = distal bone's fixed axis = its ACS y (inferior-to-superior, the long axis);
* ``e2`` = floating axis = ``(e3 x e1) / |e3 x e1|`` (approximately anterior).

With ``R`` the rotation of the distal ACS expressed in femur ACS axes this is exactly the mobile
Cardan sequence ``R = Rz(a) @ Rx(b) @ Ry(g)`` (:func:`cardan_zxy_from_matrix`): ``a`` about e1,
``b`` about e2, ``g`` about e3, each right-handed about its positive axis. Translations are those of
the distal ACS origin relative to the femoral ACS origin, ``d`` (in femur ACS axes), decomposed in
the non-orthogonal JCS basis ``d = q1 e1 + q2 e2 + q3 e3`` with the dual basis (mixed products,
:func:`jcs_translations`; Cheze 2000, Desroches 2010). See research/joint-models.md section 3.
The PF functions can instead report ``d`` itself (``translations="femur"``, below).

PF translations: two readings (keyword ``translations`` of the PF functions)
    ``"jcs"`` (default, DESIGN.md "Conventions"): ``ml, ap, si = q1, q2, q3``, the components of
    ``d`` along the JCS axes e1 (femur z), e2 (floating axis), e3 (patellar long axis). This is
    what the paper's Fig. 1 caption describes: AP along the floating axis, SI along the patellar
    axis.
    ``"femur"``: ``ml, ap, si = d.z_F, d.x_F, d.y_F``, the patella ACS origin relative to the femur
    ACS origin in femur ACS coordinates (z lateral, x anterior, y superior), as the paper's table
    captions read ("with respect to femur reference frame"). The paper's published numbers fit this
    reading: in Supplementary Table 2 at 90 deg TF flexion (AP 18.7 mm, SI -35.6 mm, PF flexion
    -46.6 deg), read as JCS components they would put the patella origin about 13 mm BEHIND the
    epicondylar midpoint, which is anatomically impossible; read in femur axes they put it 18.7 mm
    in front of and 35.6 mm below it. The same femur-axes pose has the JCS reading AP = +38.7 mm,
    SI = -10.9 mm (checked by the tests).
    The angles are the same in both readings. At ``a = b = 0`` (e2 = x_F, e3 = y_F) the two
    readings coincide; in general ``d = ap_jcs e2 + si_jcs e3 + ml_jcs e1`` and
    ``(ap, si, ml)_femur = (d.x_F, d.y_F, d.z_F)``. The TF functions always use the Grood & Suntay
    JCS components.

PF measures (:data:`PF_MEASURES`, paper Fig. 1; right knee; mm and deg)
    ``ml`` = q1 (femur reading: d.z_F): shift of the patella origin along the femoral z axis;
    positive = LATERAL.
    ``ap`` = q2 (femur reading: d.x_F): translation along the floating axis (femur reading: along
    femur x); positive = ANTERIOR (about +50 mm at full extension: the patella origin lies in front
    of the epicondylar midpoint).
    ``si`` = q3 (femur reading: d.y_F): translation along the patellar long axis (femur reading:
    along femur y); positive = SUPERIOR (about -36 mm at 90 deg knee flexion in the paper: the
    patella slides distally).
    ``flexion`` = a: rotation about the femoral z axis, right-handed about +z (lateral); positive
    turns the patella's superior pole POSTERIORLY and its inferior pole anteriorly. The paper's PF
    flexion is therefore NEGATIVE when the knee flexes (about +10 deg at 0 deg TF flexion, about
    -47 deg at 90 deg; Supplementary Table 2), unlike the clinical sign some authors use.
    ``rotation`` = b: about the floating (approximately anterior) axis, right-handed; positive
    turns the superior pole LATERALLY (inferior pole, the apex, medially).
    ``tilt`` = g: about the patellar long axis (superior), right-handed; positive turns the
    patella's lateral border ANTERIORLY (its anterior surface turns to face MEDIALLY).

TF measures (:data:`TF_MEASURES`, standard Grood & Suntay, tibia in place of the patella)
    ``tf_flexion`` = -a: POSITIVE IN KNEE FLEXION (the tibia's distal end moving posteriorly).
    ``tf_adduction`` = b: positive = ADDUCTION (varus): the distal tibia moves medially.
    ``tf_internal_rotation`` = g: positive = INTERNAL rotation of the tibia (its anterior surface
    turns medially).
    ``tf_medial`` = -q1: tibial origin MEDIAL of the femoral origin along femur z is positive.
    ``tf_anterior`` = q2: tibial origin ANTERIOR (anterior drawer) is positive.
    ``tf_proximal`` = q3: displacement along the tibial long axis; PROXIMAL is positive. The
    tibial origin (plateau) lies distal of the femoral origin (epicondyles), so this is about
    -20 to -30 mm in a normal knee and increases with joint compression.

Gimbal edge
    When ``cos(b) < GIMBAL_COS_TOL`` (the distal long axis parallel to the femoral z axis, b within
    about 6e-5 deg of +-90 deg; never physiological) the floating axis is undefined. The forward
    functions then return ``b = +-90 deg``, put the whole rotation about z into ``a`` (so ``g = 0``)
    and return NaN for all three translations of the JCS reading (the JCS basis is singular; the
    PF femur reading needs no floating axis and stays finite). The inverse functions reject
    ``|b| > 90 deg``.

All functions are pure and vectorised over a leading pose axis, with no per-pose Python loop and no
scipy Rotation in the hot path.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from kneepipe.geometry.transforms import check_transform, invert_transform

FloatArray = NDArray[np.float64]

PF_MEASURES: tuple[str, ...] = ("ml", "ap", "si", "flexion", "rotation", "tilt")
"""Column order of the PF measures: ml, ap, si (mm), flexion, rotation, tilt (deg)."""

TF_MEASURES: tuple[str, ...] = (
    "tf_flexion",
    "tf_adduction",
    "tf_internal_rotation",
    "tf_medial",
    "tf_anterior",
    "tf_proximal",
)
"""Column order of the TF measures: flexion, adduction, internal rotation (deg); medial, anterior,
proximal translations (mm)."""

PF_TRANSLATIONS: tuple[str, ...] = ("jcs", "femur")
"""Accepted readings of the PF translations (keyword ``translations``; module docstring)."""

_DEG = 180.0 / np.pi
CHUNK = 32768  # poses per block in the forward hot path

GIMBAL_COS_TOL: float = 1e-6
"""``cos(b)`` below which the floating axis counts as undefined (gimbal lock)."""

__all__ = [
    "GIMBAL_COS_TOL",
    "PF_MEASURES",
    "PF_TRANSLATIONS",
    "TF_MEASURES",
    "cardan_zxy_from_matrix",
    "jcs_from_relative_acs",
    "jcs_translations",
    "matrix_from_cardan_zxy",
    "measures_from_relative_poses",
    "pf_measures_from_poses",
    "pose_from_pf_measures",
    "pose_from_tf_measures",
    "relative_acs_from_jcs",
    "tf_flexion_deg",
    "tf_measures_from_poses",
]


# ---------------------------------------------------------------------------------------------
# Low level: Cardan Z-X'-Y'' and the non-orthogonal translation decomposition
# ---------------------------------------------------------------------------------------------
def cardan_zxy_from_matrix(R: ArrayLike) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Mobile Cardan angles of ``R = Rz(a) @ Rx(b) @ Ry(g)``.

    Parameters
    ----------
    R : (..., 3, 3) float
        Proper rotation matrices (distal ACS axes as columns, in proximal ACS axes).

    Returns
    -------
    a, b, g : (...,) float
        Radians. ``a`` in (-pi, pi] about z, ``b`` in [-pi/2, pi/2] about the rotated x (the
        floating axis), ``g`` in (-pi, pi] about the twice-rotated y. Each right-handed.

    Notes
    -----
    ``a = atan2(-R01, R11)``, ``b = atan2(R21, hypot(R01, R11))``, ``g = atan2(-R20, R22)``.
    At the gimbal edge (``hypot(R01, R11) < GIMBAL_COS_TOL``) only ``a + g`` (b = +90 deg) or
    ``a - g`` (b = -90 deg) is defined: this function returns ``g = 0`` and
    ``a = atan2(R10, R00)``, which reproduces ``R`` exactly.

    Examples
    --------
    >>> import numpy as np
    >>> R = matrix_from_cardan_zxy(np.radians(-40.0), np.radians(5.0), np.radians(-3.0))
    >>> [round(float(np.degrees(v)), 6) for v in cardan_zxy_from_matrix(R)]
    [-40.0, 5.0, -3.0]
    """
    R = np.asarray(R, dtype=float)
    r01 = R[..., 0, 1]
    r11 = R[..., 1, 1]
    cb = np.hypot(r01, r11)
    a = np.arctan2(-r01, r11)
    b = np.arctan2(R[..., 2, 1], cb)
    g = np.arctan2(-R[..., 2, 0], R[..., 2, 2])
    gimbal = cb < GIMBAL_COS_TOL
    if np.any(gimbal):
        a = np.where(gimbal, np.arctan2(R[..., 1, 0], R[..., 0, 0]), a)
        g = np.where(gimbal, 0.0, g)
    return a, b, g


def matrix_from_cardan_zxy(a: ArrayLike, b: ArrayLike, g: ArrayLike) -> FloatArray:
    """Rotation matrices ``Rz(a) @ Rx(b) @ Ry(g)`` (inverse of :func:`cardan_zxy_from_matrix`).

    Parameters
    ----------
    a, b, g : (...,) float
        Radians, broadcast together; right-handed about z, then the new x, then the new y.

    Returns
    -------
    (..., 3, 3) float
    """
    a, b, g = np.broadcast_arrays(*(np.asarray(v, dtype=float) for v in (a, b, g)))
    ca, sa = np.cos(a), np.sin(a)
    cb, sb = np.cos(b), np.sin(b)
    cg, sg = np.cos(g), np.sin(g)
    R = np.empty((*a.shape, 3, 3))
    R[..., 0, 0] = ca * cg - sa * sb * sg
    R[..., 0, 1] = -sa * cb
    R[..., 0, 2] = ca * sg + sa * sb * cg
    R[..., 1, 0] = sa * cg + ca * sb * sg
    R[..., 1, 1] = ca * cb
    R[..., 1, 2] = sa * sg - ca * sb * cg
    R[..., 2, 0] = -cb * sg
    R[..., 2, 1] = sb
    R[..., 2, 2] = cb * cg
    return R


def _cross(u: FloatArray, v: FloatArray) -> FloatArray:
    # Explicit components: np.cross is several times slower on large stacks.
    return np.stack(
        [
            u[..., 1] * v[..., 2] - u[..., 2] * v[..., 1],
            u[..., 2] * v[..., 0] - u[..., 0] * v[..., 2],
            u[..., 0] * v[..., 1] - u[..., 1] * v[..., 0],
        ],
        axis=-1,
    )


def jcs_translations(d: ArrayLike, e1: ArrayLike, e2: ArrayLike, e3: ArrayLike) -> FloatArray:
    """Components of ``d`` along a non-orthogonal basis: ``d = q1 e1 + q2 e2 + q3 e3``.

    Parameters
    ----------
    d : (..., 3) float
        Displacement (mm), e.g. distal ACS origin minus femoral ACS origin, in femur ACS axes.
    e1, e2, e3 : (..., 3) float
        JCS unit axes in the same axes (broadcast with ``d``).

    Returns
    -------
    (..., 3) float
        ``(q1, q2, q3)`` in the unit of ``d``: ``q1 = (e2 x e3).d / D``, ``q2 = (e3 x e1).d / D``,
        ``q3 = (e1 x e2).d / D`` with ``D = e1.(e2 x e3)`` (the dual basis). NaN where
        ``|D| < GIMBAL_COS_TOL`` (coplanar axes, no unique decomposition).

    Examples
    --------
    >>> import numpy as np
    >>> e1, e2, e3 = np.eye(3)
    >>> jcs_translations([1.0, 2.0, 3.0], e1, e2, e3).tolist()
    [1.0, 2.0, 3.0]
    """
    d = np.asarray(d, dtype=float)
    e1 = np.asarray(e1, dtype=float)
    e2 = np.asarray(e2, dtype=float)
    e3 = np.asarray(e3, dtype=float)
    c23 = _cross(e2, e3)
    D = np.sum(e1 * c23, axis=-1)
    singular = np.abs(D) < GIMBAL_COS_TOL
    D = np.where(singular, np.nan, D)
    q = np.stack(
        [
            np.sum(c23 * d, axis=-1),
            np.sum(_cross(e3, e1) * d, axis=-1),
            np.sum(_cross(e1, e2) * d, axis=-1),
        ],
        axis=-1,
    )
    return q / D[..., None]


# ---------------------------------------------------------------------------------------------
# JCS core. The hot path works on "component-major" arrays C of shape (12, n): C[4 i + j] is entry
# (i, j) of every 4x4 in the stack (top three rows), each a contiguous (n,) row. One BLAS GEMM
# composes a pose stack with a constant ACS and transposes it at the same time; every later step is
# a contiguous, mostly in-place elementwise operation on blocks of CHUNK poses (no per-pose loop,
# no small batched matmuls, no scipy Rotation).
# ---------------------------------------------------------------------------------------------
def _raw_from_rel(
    r00: FloatArray,
    r10: FloatArray,
    r20: FloatArray,
    r01: FloatArray,
    r11: FloatArray,
    r21: FloatArray,
    r22: FloatArray,
    dx: FloatArray,
    dy: FloatArray,
    dz: FloatArray,
    out: FloatArray,
    femur_axes: bool = False,
) -> FloatArray:
    """Write ``[q1, q2, q3, a, b, g]`` (mm, rad) into ``out`` (6, n) from entries of T_facs_dacs.

    The inputs may be scratch rows: ``r00, r10, r20, r22`` and ``dx, dy`` are overwritten.
    In-place arithmetic keeps the number of fresh 8 MB temporaries per million poses small.
    With ``femur_axes`` the translations are ``(dz, dx, dy)`` (the PF femur reading) instead of
    the JCS components; the angles are the same.
    """
    q1, q2, q3, a, b, g = out
    cb = np.multiply(r01, r01)
    cb += r11 * r11
    np.sqrt(cb, out=cb)  # cos(b) >= 0; entries are bounded by 1, no overflow
    gimbal = cb < GIMBAL_COS_TOL
    has_gimbal = bool(gimbal.any())
    # atan2(-y, x) == -atan2(y, x) in IEEE arithmetic, signed zeros included.
    np.arctan2(r01, r11, out=a)
    np.negative(a, out=a)
    np.arctan2(r21, cb, out=b)
    np.arctan2(r20, r22, out=g)
    np.negative(g, out=g)
    if has_gimbal:
        a[gimbal] = np.arctan2(r10[gimbal], r00[gimbal])
        g[gimbal] = 0.0
    if femur_axes:
        np.copyto(q1, dz)
        np.copyto(q2, dx)
        np.copyto(q3, dy)
        return out
    # e1 = (0, 0, 1); e3 = R[:, 1] = (r01, r11, r21); e2 = e3 x e1 / cb = (r11, -r01, 0) / cb.
    # Solving d = q1 e1 + q2 e2 + q3 e3 in closed form (identical to the mixed products of
    # jcs_translations): q2 = e2.d, q3 = (e2 x d).z / cb, q1 = dz - q3 r21.
    with np.errstate(divide="ignore", invalid="ignore"):
        inv_cb = np.divide(1.0, cb, out=cb)
        if has_gimbal:
            inv_cb[gimbal] = np.nan
        c2 = np.multiply(r11, inv_cb, out=r00)  # cos(a)
        s2 = np.multiply(r01, inv_cb, out=r10)  # -sin(a)
        np.multiply(c2, dx, out=q2)
        np.multiply(s2, dy, out=r20)
        q2 -= r20
        np.multiply(c2, dy, out=q3)
        np.multiply(s2, dx, out=r22)
        q3 += r22
        q3 *= inv_cb
        np.multiply(q3, r21, out=q1)
        np.subtract(dz, q1, out=q1)
    return out


def _components(T_bone: FloatArray, T_acs: FloatArray, rows: int = 12) -> FloatArray:
    """Component-major (rows, n) array of ``T_bone @ T_acs`` (each (4, 4) or (n, 4, 4)).

    Row ``4 i + j`` holds entry (i, j); the default 12 rows skip the constant last row.
    """
    if T_acs.ndim == 2:
        # (T A)[i, j] = sum_k T[i, k] A[k, j]: flat (T A) = flat(T) @ kron(I4, A), so the
        # component-major product is kron(I4, A)^T @ flat(T)^T, one GEMM (BLAS reads T transposed).
        K = np.kron(np.eye(4), T_acs).T[:rows]
        return K @ T_bone.reshape(-1, 16).T
    prod = T_bone @ T_acs
    return np.ascontiguousarray(prod.reshape(-1, 16)[:, :rows].T)


def _raw_from_components(
    A: FloatArray, B: FloatArray, out: FloatArray, femur_axes: bool = False
) -> FloatArray:
    """Write (6, n) JCS coordinates into ``out`` from component-major world ACS poses.

    ``A`` (femoral ACS) and ``B`` (distal ACS) are (12, n) or (12, 1) component rows;
    ``femur_axes`` as in :func:`_raw_from_rel`.
    """
    # R = Rf^T Rd: R_ij = sum_k Rf_ki Rd_kj = sum_k A[4k+i] B[4k+j]; d = Rf^T (od - of).
    n = out.shape[1]
    work = np.empty((14, n))  # one allocation for every temporary
    tmp = work[13]
    o = (
        np.subtract(B[3], A[3], out=work[10]),
        np.subtract(B[7], A[7], out=work[11]),
        np.subtract(B[11], A[11], out=work[12]),
    )

    def dot3(k: int, i: int, v: tuple[FloatArray, ...]) -> FloatArray:
        acc = np.multiply(A[i], v[0], out=work[k])
        acc += np.multiply(A[4 + i], v[1], out=tmp)
        acc += np.multiply(A[8 + i], v[2], out=tmp)
        return acc

    def dcol(j: int) -> tuple[FloatArray, ...]:
        return (B[j], B[4 + j], B[8 + j])

    args = [
        dot3(0, 0, dcol(0)), dot3(1, 1, dcol(0)), dot3(2, 2, dcol(0)),
        dot3(3, 0, dcol(1)), dot3(4, 1, dcol(1)), dot3(5, 2, dcol(1)),
        dot3(6, 2, dcol(2)),
    ]  # fmt: skip
    # d overwrites rows 7..9 (o stays in rows 10..12 until all three are done).
    args += [dot3(7, 0, o), dot3(8, 1, o), dot3(9, 2, o)]
    return _raw_from_rel(*args, out=out, femur_axes=femur_axes)


def jcs_from_relative_acs(T_facs_dacs: ArrayLike) -> FloatArray:
    """Raw JCS coordinates ``(q1, q2, q3, a, b, g)`` of a distal ACS in the femoral ACS.

    Parameters
    ----------
    T_facs_dacs : (n, 4, 4) float
        Pose of the distal bone's ACS (patella or tibia) in the femoral ACS (not validated).

    Returns
    -------
    (n, 6) float
        ``q1, q2, q3`` (mm, along e1, e2, e3) and ``a, b, g`` (rad, about e1, e2, e3); see the
        module docstring. At the gimbal edge q is NaN.
    """
    T = np.asarray(T_facs_dacs, dtype=float).reshape(-1, 4, 4)
    C = np.ascontiguousarray(T.reshape(-1, 16).T)
    out = np.empty((6, C.shape[1]))
    _raw_from_rel(C[0], C[4], C[8], C[1], C[5], C[9], C[10], C[3], C[7], C[11], out)
    return out.T


def relative_acs_from_jcs(q: ArrayLike, angles_rad: ArrayLike) -> FloatArray:
    """Inverse of :func:`jcs_from_relative_acs`: ``T_facs_dacs`` from JCS coordinates.

    Parameters
    ----------
    q : (n, 3) float
        ``q1, q2, q3`` (mm) along e1, e2, e3.
    angles_rad : (n, 3) float
        ``a, b, g`` (rad) about e1, e2, e3; ``|b| <= pi/2``.

    Returns
    -------
    (n, 4, 4) float
        ``[[R, d], [0, 1]]`` with ``R = Rz(a) Rx(b) Ry(g)`` and ``d = q1 e1 + q2 e2 + q3 e3``,
        ``e1 = z``, ``e2 = Rz(a) x``, ``e3 = R[:, 1]``.
    """
    q = np.asarray(q, dtype=float)
    ang = np.asarray(angles_rad, dtype=float)
    a, b, g = ang[..., 0], ang[..., 1], ang[..., 2]
    R = matrix_from_cardan_zxy(a, b, g)
    T = np.zeros((*R.shape[:-2], 4, 4))
    T[..., :3, :3] = R
    ca, sa = np.cos(a), np.sin(a)
    q1, q2, q3 = q[..., 0], q[..., 1], q[..., 2]
    T[..., 0, 3] = q2 * ca + q3 * R[..., 0, 1]
    T[..., 1, 3] = q2 * sa + q3 * R[..., 1, 1]
    T[..., 2, 3] = q1 + q3 * R[..., 2, 1]
    T[..., 3, 3] = 1.0
    return T


# ---------------------------------------------------------------------------------------------
# Input handling
# ---------------------------------------------------------------------------------------------
def _stack(T: ArrayLike, name: str) -> FloatArray:
    T = np.asarray(T, dtype=float)
    if T.ndim not in (2, 3) or T.shape[-2:] != (4, 4):
        raise ValueError(f"{name} must have shape (4, 4) or (n, 4, 4), got {T.shape}")
    return T


def _is_rigid(last_rows: FloatArray, C: FloatArray) -> bool:
    """The tests of ``check_transform`` (same tolerances), on contiguous component rows.

    ``last_rows`` is the (4, n) component-major last row of the input stack, ``C`` the (12, n) top
    rows of the input composed with a rigid ACS (orthonormality and det are invariant under that
    product). Comparisons are written ``not (x <= tol)`` so that NaN and inf fail.
    """
    n = C.shape[1]
    work = np.empty((2, n))
    acc, tmp = work
    for k, target in enumerate((0.0, 0.0, 0.0, 1.0)):
        np.subtract(last_rows[k], target, out=acc)
        if not (np.abs(acc, out=acc).max() <= 1e-9):
            return False
    tol_diag = 1e-6 + 1e-5  # np.allclose(RtR, I, atol=1e-6) with its default rtol on the 1s
    for i in range(3):
        for j in range(i, 3):
            np.multiply(C[i], C[j], out=acc)
            acc += np.multiply(C[4 + i], C[4 + j], out=tmp)
            acc += np.multiply(C[8 + i], C[8 + j], out=tmp)
            if i == j:
                acc -= 1.0
            if not (np.abs(acc, out=acc).max() <= (tol_diag if i == j else 1e-6)):
                return False
    # det = c0 . (c1 x c2) with c_j = (C[j], C[4 + j], C[8 + j]) the columns.
    np.multiply(C[5], C[10], out=acc)
    acc -= np.multiply(C[9], C[6], out=tmp)
    acc *= C[0]
    det = acc.copy()
    np.multiply(C[9], C[2], out=acc)
    acc -= np.multiply(C[1], C[10], out=tmp)
    acc *= C[4]
    det += acc
    np.multiply(C[1], C[6], out=acc)
    acc -= np.multiply(C[5], C[2], out=tmp)
    acc *= C[8]
    det += acc
    return bool(det.min() > 0)


def _last_rows(T: FloatArray) -> FloatArray:
    """(4, n) component-major last row of a (4, 4) or (n, 4, 4) stack, via one small GEMM."""
    E = np.zeros((4, 16))
    E[np.arange(4), np.arange(12, 16)] = 1.0
    return E @ T.reshape(-1, 16).T


def _n_of(*stacks: FloatArray) -> int:
    ns = {s.shape[0] for s in stacks if s.ndim == 3} - {1}
    if len(ns) > 1:
        raise ValueError(f"pose stacks have different lengths {sorted(ns)}; they must broadcast")
    return ns.pop() if ns else 1  # a stack of one broadcasts like a single (4, 4)


def _raw_from_poses(
    T_world_femur: ArrayLike,
    T_world_distal: ArrayLike,
    T_femur_acs: ArrayLike,
    T_distal_acs: ArrayLike,
    distal: str,
    check: bool,
    femur_axes: bool = False,
) -> tuple[FloatArray, int]:
    names = ("T_world_femur", f"T_world_{distal}", "T_femur_acs", f"T_{distal}_acs")
    T_world_femur, T_world_distal, T_femur_acs, T_distal_acs = (
        _stack(T, nm)
        for T, nm in zip(
            (T_world_femur, T_world_distal, T_femur_acs, T_distal_acs), names, strict=True
        )
    )
    n = _n_of(T_world_femur, T_world_distal, T_femur_acs, T_distal_acs)
    if check:
        # ACS frames are few (usually one per subject): the full check is cheap.
        check_transform(T_femur_acs, names[2])
        check_transform(T_distal_acs, names[3])
    out = np.empty((6, n))
    # Blocks of CHUNK poses keep every temporary in cache and bound the memory (about 1 kB per
    # pose pair at most), which also avoids first-touch page faults on huge temporaries.
    for start in range(0, n, CHUNK):
        sl = slice(start, min(start + CHUNK, n))
        blocks = [
            T[sl] if T.ndim == 3 and T.shape[0] == n else T
            for T in (T_world_femur, T_world_distal, T_femur_acs, T_distal_acs)
        ]
        A = _components(blocks[0], blocks[2])
        B = _components(blocks[1], blocks[3])
        if check:
            # With a rigid ACS, T_world_bone is rigid iff T_world_bone @ T_bone_acs is: checking
            # the composed rows is equivalent and saves a pass. On failure check_transform
            # re-checks the raw input and raises the project's standard message.
            for C, T, nm in ((A, blocks[0], names[0]), (B, blocks[1], names[1])):
                if not _is_rigid(_last_rows(T), C):
                    # Slow path, also the arbiter near the tolerance (the product's error can
                    # exceed each factor's): raises unless the raw input passes check_transform.
                    check_transform(T, nm)
        _raw_from_components(A, B, out[:, sl], femur_axes)
    return out, n


def _measures(measures: ArrayLike, name: str) -> FloatArray:
    m = np.asarray(measures, dtype=float)
    if m.ndim == 1:
        m = m[None, :]
    if m.ndim != 2 or m.shape[1] != 6:
        raise ValueError(f"{name} must have shape (6,) or (n, 6), got {np.shape(measures)}")
    if not np.all(np.isfinite(m)):
        raise ValueError(f"{name} contains NaN or inf")
    return m


def _check_b(b_deg: FloatArray, name: str) -> None:
    if np.any(np.abs(b_deg) > 90.0):
        raise ValueError(f"{name} must lie in [-90, 90] deg (the floating-axis angle)")


def _compose(T_a: FloatArray, T_b: FloatArray) -> FloatArray:
    # (n,4,4) @ (4,4) as one GEMM on a (4n, 4) view: faster than a batched matmul.
    if T_a.ndim == 3 and T_b.ndim == 2:
        return (T_a.reshape(-1, 4) @ T_b).reshape(T_a.shape)
    return T_a @ T_b


def _relative_acs_femur_axes(q: FloatArray, angles_rad: FloatArray) -> FloatArray:
    """``T_facs_dacs`` (n, 4, 4) from the femur reading: ``R = Rz(a) Rx(b) Ry(g)``, ``d`` given.

    ``q`` holds ``(ml, ap, si) = (d.z, d.x, d.y)`` (mm), ``angles_rad`` holds ``(a, b, g)``.
    """
    R = matrix_from_cardan_zxy(angles_rad[..., 0], angles_rad[..., 1], angles_rad[..., 2])
    T = np.zeros((*R.shape[:-2], 4, 4))
    T[..., :3, :3] = R
    T[..., 0, 3] = q[..., 1]
    T[..., 1, 3] = q[..., 2]
    T[..., 2, 3] = q[..., 0]
    T[..., 3, 3] = 1.0
    return T


def _world_from_jcs(
    q: FloatArray,
    angles_rad: FloatArray,
    T_world_femur: ArrayLike,
    T_femur_acs: ArrayLike,
    T_distal_acs: ArrayLike,
    distal: str,
    check: bool,
    femur_axes: bool = False,
) -> FloatArray:
    """``T_world_femur @ T_femur_acs @ T_facs_dacs(q, angles) @ inv(T_distal_acs)``, (n, 4, 4).

    ``q`` are JCS components, or with ``femur_axes`` ``(d.z, d.x, d.y)`` in femur ACS axes.
    """
    T_world_femur = _stack(T_world_femur, "T_world_femur")
    T_femur_acs = _stack(T_femur_acs, "T_femur_acs")
    T_distal_acs = _stack(T_distal_acs, f"T_{distal}_acs")
    if check:
        for T, nm in (
            (T_world_femur, "T_world_femur"),
            (T_femur_acs, "T_femur_acs"),
            (T_distal_acs, f"T_{distal}_acs"),
        ):
            check_transform(T, nm)
    # q counts as a stack of len(q)
    n = _n_of(T_world_femur, T_femur_acs, T_distal_acs, q[:, :, None])
    q = np.broadcast_to(q, (n, 3))
    angles_rad = np.broadcast_to(angles_rad, (n, 3))
    T_acs_distal = invert_transform(T_distal_acs)
    out = np.empty((n, 4, 4))
    for start in range(0, n, CHUNK):  # blocks: cache-sized temporaries (see _raw_from_poses)
        sl = slice(start, min(start + CHUNK, n))
        T_world_femur_chunk, T_femur_acs_chunk, T_acs_distal_chunk = (
            T[sl] if T.ndim == 3 and T.shape[0] == n else T
            for T in (T_world_femur, T_femur_acs, T_acs_distal)
        )
        if femur_axes:
            T_facs_dacs = _relative_acs_femur_axes(q[sl], angles_rad[sl])
        else:
            T_facs_dacs = relative_acs_from_jcs(q[sl], angles_rad[sl])
        T_world_facs = _compose(T_world_femur_chunk, T_femur_acs_chunk)
        out[sl] = _compose(T_world_facs @ T_facs_dacs, T_acs_distal_chunk)
    return out


def _femur_axes(translations: str) -> bool:
    """True for the PF femur reading, False for the JCS one; ValueError for anything else."""
    if translations == "jcs":
        return False
    if translations == "femur":
        return True
    raise ValueError(
        f"translations must be one of {', '.join(map(repr, PF_TRANSLATIONS))}, got {translations!r}"
    )


# ---------------------------------------------------------------------------------------------
# PF
# ---------------------------------------------------------------------------------------------
def pf_measures_from_poses(
    T_world_femur: ArrayLike,
    T_world_patella: ArrayLike,
    T_femur_acs: ArrayLike,
    T_patella_acs: ArrayLike,
    *,
    check: bool = True,
    translations: str = "jcs",
) -> FloatArray:
    """Six patellofemoral measures (paper Fig. 1) from bone poses and anatomical frames.

    Parameters
    ----------
    T_world_femur, T_world_patella : (4, 4) or (n, 4, 4) float
        Poses mapping each bone's mesh frame (mm) into the EOS world of a pose.
    T_femur_acs, T_patella_acs : (4, 4) or (n, 4, 4) float
        Anatomical frames in their bone's mesh frame (:mod:`kneepipe.kinematics.acs`).
    check : bool, keyword-only
        Validate every input as a rigid transform with the tolerances of
        :func:`kneepipe.geometry.transforms.check_transform` (default; about +70 % time). Pass
        False in a hot loop whose inputs were validated at the boundary.
    translations : {"jcs", "femur"}, keyword-only
        Reading of ``ml, ap, si`` (:data:`PF_TRANSLATIONS`). ``"jcs"`` (default, DESIGN.md and the
        paper's Fig. 1 caption): components of the patella origin's displacement along the JCS
        axes, ml along the femoral z axis, ap along the floating axis, si along the patellar long
        axis. ``"femur"`` (the paper's table captions, "with respect to femur reference frame",
        and the reading its published AP/SI numbers fit): the patella ACS origin relative to the
        femur ACS origin in femur ACS coordinates, ``ml = d.z_F`` (lateral), ``ap = d.x_F``
        (anterior), ``si = d.y_F`` (superior). The angles do not depend on it.

    Returns
    -------
    (n, 6) float
        Columns :data:`PF_MEASURES` = ``ml, ap, si`` (mm), ``flexion, rotation, tilt`` (deg); always
        2-D (n = 1 when every input is a single (4, 4)), Fortran-ordered (each column contiguous).
        Right knee (mirror left knees first):
        ml positive = patella origin LATERAL; ap positive = ANTERIOR; si positive = SUPERIOR along
        the patellar long axis; flexion positive = right-handed about the femoral lateral axis
        (superior pole posterior; the paper's PF flexion DECREASES as the knee flexes, about +10 deg
        at 0 deg and -47 deg at 90 deg TF flexion); rotation positive = superior pole turned
        laterally, about the floating axis; tilt positive = lateral border turned anteriorly
        (anterior surface faces medially), about the patellar long axis. JCS translations are NaN
        at the gimbal edge (module docstring); femur-reading translations stay finite.

    Raises
    ------
    ValueError
        Bad shapes, non-rigid inputs (with ``check``), or an unknown ``translations``.

    Notes
    -----
    ``R = Rfa^T Rpa`` and ``d = Rfa^T (o_patella - o_femur)`` with ``Rfa``, ``Rpa`` and the origins
    of the femur and patella ACS in the world; ``(flexion, rotation, tilt) = (a, b, g)`` of
    ``R = Rz(a) Rx(b) Ry(g)`` and ``(ml, ap, si) = (q1, q2, q3)`` of ``d = q1 e1 + q2 e2 + q3 e3``
    (``translations="jcs"``) or ``(d_z, d_x, d_y)`` (``translations="femur"``; no extra cost).
    Invariant to one rigid motion of the world and to re-expressing a mesh in another frame when its
    pose and ACS move with it.

    Examples
    --------
    Worked example (checked by the tests): femur ACS at the world origin, patella ACS origin at
    (x, y, z) = (50, 8, 4) mm in femur axes (50 mm anterior, 8 mm superior, 4 mm lateral), patella
    turned +10 deg about the femoral z axis. The floating axis is then (cos 10, sin 10, 0) and the
    patellar long axis (-sin 10, cos 10, 0), so ``ml = 4``, ``ap = 50 cos 10 + 8 sin 10`` and
    ``si = 8 cos 10 - 50 sin 10``:

    >>> import numpy as np
    >>> from kneepipe.geometry.transforms import make_transform, rot_z
    >>> T_world_patella = make_transform(rot_z(np.radians(10.0)), [50.0, 8.0, 4.0])
    >>> eye = np.eye(4)
    >>> (np.round(pf_measures_from_poses(eye, T_world_patella, eye, eye), 4) + 0.0).tolist()
    [[4.0, 50.6296, -0.8039, 10.0, 0.0, 0.0]]

    In the femur reading the translations are the femur-axes coordinates themselves:

    >>> m = pf_measures_from_poses(eye, T_world_patella, eye, eye, translations="femur")
    >>> (np.round(m, 4) + 0.0).tolist()
    [[4.0, 50.0, 8.0, 10.0, 0.0, 0.0]]
    """
    femur_axes = _femur_axes(translations)
    raw, _n = _raw_from_poses(
        T_world_femur, T_world_patella, T_femur_acs, T_patella_acs, "patella", check, femur_axes
    )
    raw[3:] *= _DEG
    return raw.T  # (n, 6), Fortran-ordered: each measure stays contiguous


def pose_from_pf_measures(
    measures: ArrayLike,
    T_world_femur: ArrayLike,
    T_femur_acs: ArrayLike,
    T_patella_acs: ArrayLike,
    *,
    check: bool = True,
    translations: str = "jcs",
) -> FloatArray:
    """Patella pose from the six PF measures (inverse of :func:`pf_measures_from_poses`).

    Parameters
    ----------
    measures : (6,) or (n, 6) float
        Columns :data:`PF_MEASURES` (mm, deg), signs as in :func:`pf_measures_from_poses`;
        ``|rotation| <= 90`` deg.
    T_world_femur : (4, 4) or (n, 4, 4) float
        Femur pose(s).
    T_femur_acs, T_patella_acs : (4, 4) or (n, 4, 4) float
        Anatomical frames in their mesh frames.
    check : bool, keyword-only
        Validate the transforms (default True).
    translations : {"jcs", "femur"}, keyword-only
        Reading of ``ml, ap, si`` as in :func:`pf_measures_from_poses`. ``"jcs"``:
        ``d = ml e1 + ap e2 + si e3`` with the JCS axes of the given angles; ``"femur"``:
        ``d = (ap, si, ml)`` in femur ACS axes directly. ``R = Rz(a) Rx(b) Ry(g)`` in both.

    Returns
    -------
    T_world_patella : (n, 4, 4) float
        ``T_world_femur @ T_femur_acs @ T_facs_pacs @ inv(T_patella_acs)``; forward of it (same
        ``translations``) returns ``measures`` (to rounding; flexion and tilt wrapped to
        (-180, 180]).

    Raises
    ------
    ValueError
        Bad shapes, non-finite values, ``|rotation| > 90`` deg, or an unknown ``translations``.
    """
    femur_axes = _femur_axes(translations)
    m = _measures(measures, "measures")
    _check_b(m[:, 4], "rotation")
    return _world_from_jcs(
        m[:, :3],
        np.radians(m[:, 3:]),
        T_world_femur,
        T_femur_acs,
        T_patella_acs,
        "patella",
        check,
        femur_axes,
    )


# ---------------------------------------------------------------------------------------------
# TF
# ---------------------------------------------------------------------------------------------
def tf_measures_from_poses(
    T_world_femur: ArrayLike,
    T_world_tibia: ArrayLike,
    T_femur_acs: ArrayLike,
    T_tibia_acs: ArrayLike,
    *,
    check: bool = True,
) -> FloatArray:
    """Six tibiofemoral measures (Grood & Suntay 1983) from bone poses and anatomical frames.

    Parameters
    ----------
    T_world_femur, T_world_tibia : (4, 4) or (n, 4, 4) float
        Bone poses (mesh frame to EOS world, mm).
    T_femur_acs, T_tibia_acs : (4, 4) or (n, 4, 4) float
        Anatomical frames in their mesh frames.
    check : bool, keyword-only
        Validate the transforms (default True).

    Returns
    -------
    (n, 6) float
        Columns :data:`TF_MEASURES`, right knee: ``tf_flexion`` (deg) POSITIVE IN KNEE FLEXION
        (= minus the right-handed angle about the femoral lateral axis); ``tf_adduction`` (deg)
        positive = varus (distal tibia moved medially), about the floating axis;
        ``tf_internal_rotation`` (deg) positive = tibia rotated internally (anterior surface turned
        medially), about the tibial long axis; ``tf_medial`` (mm) positive = tibial origin medial
        of the femoral origin along the femoral z axis; ``tf_anterior`` (mm) positive = anterior
        along the floating axis; ``tf_proximal`` (mm) positive = proximal along the tibial long
        axis (negative in a normal knee: the plateau lies below the epicondyles).

    Examples
    --------
    Worked example (checked by the tests): tibia flexed 90 deg (a = -90 deg about femur z), its
    ACS origin 25 mm below, 5 mm behind and 3 mm medial of the femoral origin. At 90 deg the
    floating axis (the tibia's anterior) is femur -y (down) and the tibial long axis is femur +x,
    so the 25 mm drop is an anterior drawer of 25 mm and the 5 mm is a distal (-5 mm proximal)
    displacement:

    >>> import numpy as np
    >>> from kneepipe.geometry.transforms import make_transform, rot_z
    >>> T_world_tibia = make_transform(rot_z(np.radians(-90.0)), [-5.0, -25.0, -3.0])
    >>> eye = np.eye(4)
    >>> (np.round(tf_measures_from_poses(eye, T_world_tibia, eye, eye), 4) + 0.0).tolist()
    [[90.0, 0.0, 0.0, 3.0, 25.0, -5.0]]
    """
    raw, n = _raw_from_poses(T_world_femur, T_world_tibia, T_femur_acs, T_tibia_acs, "tibia", check)
    out = np.empty((6, n))
    np.multiply(raw[3], -_DEG, out=out[0])
    np.multiply(raw[4], _DEG, out=out[1])
    np.multiply(raw[5], _DEG, out=out[2])
    np.negative(raw[0], out=out[3])
    out[4], out[5] = raw[1], raw[2]
    return out.T  # (n, 6), Fortran-ordered


def pose_from_tf_measures(
    measures: ArrayLike,
    T_world_femur: ArrayLike,
    T_femur_acs: ArrayLike,
    T_tibia_acs: ArrayLike,
    *,
    check: bool = True,
) -> FloatArray:
    """Tibia pose from the six TF measures (inverse of :func:`tf_measures_from_poses`).

    Parameters
    ----------
    measures : (6,) or (n, 6) float
        Columns :data:`TF_MEASURES` (deg, mm), signs as in :func:`tf_measures_from_poses`;
        ``|tf_adduction| <= 90`` deg.
    T_world_femur : (4, 4) or (n, 4, 4) float
        Femur pose(s).
    T_femur_acs, T_tibia_acs : (4, 4) or (n, 4, 4) float
        Anatomical frames in their mesh frames.
    check : bool, keyword-only
        Validate the transforms (default True).

    Returns
    -------
    T_world_tibia : (n, 4, 4) float
    """
    m = _measures(measures, "measures")
    _check_b(m[:, 1], "tf_adduction")
    q = np.stack([-m[:, 3], m[:, 4], m[:, 5]], axis=-1)
    ang = np.radians(np.stack([-m[:, 0], m[:, 1], m[:, 2]], axis=-1))
    return _world_from_jcs(q, ang, T_world_femur, T_femur_acs, T_tibia_acs, "tibia", check)


def measures_from_relative_poses(
    T_femur_tibia: ArrayLike,
    T_femur_patella: ArrayLike,
    T_femur_acs: ArrayLike,
    T_tibia_acs: ArrayLike,
    T_patella_acs: ArrayLike,
    *,
    pf_translations: str = "jcs",
) -> FloatArray:
    """PF and TF measures (n, 12) of relative poses (femur mesh frame, mm).

    Parameters
    ----------
    T_femur_tibia, T_femur_patella : (n, 4, 4) float
        Tibia and patella mesh frames -> femur mesh frame (mm).
    T_femur_acs, T_tibia_acs, T_patella_acs : (4, 4) float
        ACS in each bone's mesh frame.
    pf_translations : {"jcs", "femur"}, keyword-only
        Reading of the PF ml/ap/si (``translations`` of
        :func:`pf_measures_from_poses`); TF measures are unaffected.

    Returns
    -------
    (n, 12) float
        Columns :data:`PF_MEASURES` then :data:`TF_MEASURES` (mm, deg).

    Raises
    ------
    ValueError
        Unknown ``pf_translations``.
    """
    T_femur_tibia = np.asarray(T_femur_tibia, dtype=float).reshape(-1, 4, 4)
    T_femur_patella = np.asarray(T_femur_patella, dtype=float).reshape(-1, 4, 4)
    eye = np.broadcast_to(np.eye(4), T_femur_tibia.shape)
    pf = pf_measures_from_poses(
        eye, T_femur_patella, T_femur_acs, T_patella_acs, check=False, translations=pf_translations
    )
    tf = tf_measures_from_poses(eye, T_femur_tibia, T_femur_acs, T_tibia_acs, check=False)
    return np.concatenate([pf, tf], axis=1)


def tf_flexion_deg(
    T_femur_tibia: ArrayLike, T_femur_acs: ArrayLike, T_tibia_acs: ArrayLike
) -> FloatArray:
    """TF JCS flexion of relative tibia poses.

    Parameters
    ----------
    T_femur_tibia : (k, 4, 4) float
        Tibia mesh frame -> femur mesh frame (mm).
    T_femur_acs, T_tibia_acs : (4, 4) float
        ACS in each bone's mesh frame.

    Returns
    -------
    (k,) float
        Flexion, deg.
    """
    T_femur_tibia = np.asarray(T_femur_tibia, dtype=float).reshape(-1, 4, 4)
    eye = np.broadcast_to(np.eye(4), T_femur_tibia.shape)
    return tf_measures_from_poses(eye, T_femur_tibia, T_femur_acs, T_tibia_acs)[:, 0]
