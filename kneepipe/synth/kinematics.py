"""True lunge kinematics of a synthetic subject: TF pattern, PF population, cartilage-gap seating.

Poses are EOS_0, EOS_20, EOS_45, EOS_60, EOS_90 (nominal TF flexion 0..90 deg) plus ``MRI`` (the
supine, nearly extended, unloaded pose in which the meshes are written).

TF (Grood & Suntay measures, :data:`kneepipe.kinematics.jcs.TF_MEASURES`)
    actual flexion = nominal + N(0, 2.5 deg) (EOS_0: +3 deg mean, EOS_90: SD 4 deg); a loaded
    lunge pattern that is smooth and nonlinear in flexion: screw-home internal rotation
    ``r0 + A (1 - exp(-theta / tau))`` (A ~ N(12, 4) deg), femoral roll-back seen as a tibial
    anterior translation ``t0 + B (1 - exp(-theta / 30))`` (B ~ N(6, 2) mm), a small adduction
    ``a0 + a2 (theta / 90)^2``, a small medial offset. ``tf_proximal`` is NOT sampled: it is solved
    so that the femur-tibia bone-to-bone minimum distance equals a sampled gap (N(4.0, 0.3) mm,
    clipped to [3.2, 4.8]), i.e. the tibia is slid along its long axis until the bones sit on
    their cartilage.
PF (paper measures, :data:`kneepipe.kinematics.jcs.PF_MEASURES`)
    for each measure m, ``m(theta) = mean_m(theta) + sd_m(theta) z_m(theta)`` where mean_m and
    sd_m are PCHIP curves through the Supplementary Table 2 EOS means and SDs at the nominal poses
    (evaluated at the ACTUAL flexion), and ``z_m(theta) = sqrt(rho) z0 + sqrt(1 - rho) g(theta)``
    with a subject offset ``z0 ~ N(0, 1)`` and ``g`` a unit-variance Gaussian process in flexion
    (squared-exponential, length scale 35 deg), rho = 0.6. The means are themselves nonlinear in
    flexion (e.g. AP, flexion) and ``g`` adds a per-subject smooth nonlinear deviation, so none of
    the six paper models (hinge or linearly moving axes with a rigid tendon) reproduces the truth
    by construction; their residuals at 20/45/60 deg are what the pipeline should measure.

Which translations the Table 2 numbers are (a finding, documented for the lead)
    Read as kneepipe's JCS translations (DESIGN.md: AP along the floating axis, SI along the
    patellar long axis), the Table 2 means at 90 deg (AP 18.7, SI -35.6, flexion -46.6) put the
    patella origin 13 mm POSTERIOR of the epicondylar midpoint and its articular surface behind
    the posterior condyles: no real femur allows that. Read as translations of the patella origin
    along the FEMORAL ACS axes (OpenSim-style: ml = d.z_F, ap = d.x_F, si = d.y_F), the same
    means put the patellar articular surface on the trochlea / notch front at every pose (contact
    radius 34 -> 24 mm about the epicondylar midpoint, the femur's real spiral). The generator
    therefore samples the population in that femoral-axis reading
    (:func:`patella_pose_from_femoral_axes`), angles as in the JCS (identical in both readings),
    and writes truth/kinematics.csv with kneepipe's JCS (:mod:`kneepipe.kinematics.jcs`): the
    truth AP/SI there differ from Table 2 at large flexion by exactly this change of basis.

Seating: the cartilage gap and the patellar tendon
    The sampled ``ap`` and ``si`` are start values. The tibia pose is fixed first (TF seating
    above). At EOS_0 the generator keeps ``ml, si, flexion, rotation, tilt`` as sampled and solves
    ``ap`` (the translation along the femoral ACS x axis, anterior; bisection to 0.005 mm) so that
    the minimum bone-to-bone distance between the patella and femur meshes equals a sampled
    cartilage gap (subject mean N(5.6, 0.4) mm, per pose +N(0, 0.2) mm, clipped to [4.3, 6.8];
    bones never penetrate). That pose fixes the subject's patellar-tendon length ``L0`` (patellar
    ``tendon_origin`` to tibial ``tuberosity``; the tuberosity is drawn in an anatomical box,
    :func:`kneepipe.synth.anatomy.sample_tuberosity`). At every other pose ``ml, flexion,
    rotation, tilt`` stay as sampled and ``si`` is solved (secant, to 0.01 mm) so that the tendon
    length is ``L0 (1 + strain)``, with ``ap`` re-seated on the gap at every trial
    (:func:`seat_patella_on_tendon`); the strain is small and smooth
    (:func:`sample_tendon_strain`: 1-4 mm within a subject). The patella is thus held by its
    tendon and its cartilage, as in vivo, and the truth's AP and SI are the ANATOMY's answer,
    not the table's: the sampled SI at EOS_20..EOS_90 only starts the iteration. The slow test
    checks the seated cohort against Table 2: for N = 200 (seed 2026) every mean lies within
    1 SD of the paper's (AP 52.2, 51.6, 45.0, 39.4, 22.4 mm against 50.5, 48.2, 40.6, 32.1,
    18.7; SI 10.3, -3.0, -20.4, -26.8, -38.1 against 7.8, -7.8, -21.6, -29.5, -35.6) and every
    SD within a factor 2.

Rejections
    A draw is infeasible, and redrawn from the same stream, when the patella cannot reach its
    cartilage gap at some pose (e.g. the tendon pulls it below the distal femur at the sampled
    PF flexion) or comes within 2 mm of the tibia: about 40 % of draws. This trims the
    combinations of low patellar height and large PF flexion; the N = 200 cohort is checked
    against Table 2 after it.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import NDArray
from scipy.interpolate import PchipInterpolator

if TYPE_CHECKING:
    import trimesh

FloatArray = NDArray[np.float64]

POSES: tuple[str, ...] = ("EOS_0", "EOS_20", "EOS_45", "EOS_60", "EOS_90")
NOMINAL_FLEXION_DEG: tuple[float, ...] = (0.0, 20.0, 45.0, 60.0, 90.0)
MRI_POSE = "MRI"

# Dzialo et al. 2019, Supplementary Table 2 (EOS in-vivo, n = 10): mean and SD at each pose of
# ml, ap, si (mm), flexion, rotation, tilt (deg).
PAPER_PF_MEAN = np.array(
    [
        [4.37, 50.45, 7.77, 10.61, -0.85, -2.00],
        [2.12, 48.19, -7.76, -1.86, 3.31, 0.08],
        [2.63, 40.64, -21.58, -14.23, 0.69, 1.31],
        [3.97, 32.13, -29.48, -27.61, 1.57, 1.31],
        [5.40, 18.66, -35.58, -46.59, 1.29, -1.11],
    ]
)
PAPER_PF_SD = np.array(
    [
        [6.25, 2.53, 11.34, 6.70, 5.24, 10.14],
        [3.57, 4.79, 10.34, 10.85, 4.77, 7.58],
        [2.53, 8.19, 10.56, 9.69, 5.80, 6.79],
        [2.47, 9.65, 7.22, 9.43, 6.79, 5.65],
        [2.37, 8.16, 5.06, 8.15, 5.74, 5.52],
    ]
)

PF_RHO = 0.6  # share of between-subject variance that is a constant subject offset
PF_GP_LENGTH_DEG = 35.0
PF_GAP_MM = (5.6, 0.4, 0.2, 4.3, 6.8)  # subject mean, its SD, per-pose SD, clip low, clip high
TF_GAP_MM = (4.0, 0.3, 3.2, 4.8)  # mean, SD, clip low, clip high
PF_GAP_LIMITS_MM = (4.0, 7.0)
TF_GAP_MIN_MM = 2.0
# patellar-tendon length change relative to EOS_0: mean trend, its SD (per 90 deg of flexion),
# clip, and the SD of a smooth per-subject deviation (fractions of the EOS_0 length)
TENDON_STRAIN = (0.02, 0.015, (-0.02, 0.06), 0.01)
TENDON_TOL_MM = 0.01


@dataclass(frozen=True)
class SubjectKinematics:
    """Sampled (pre-seating) kinematics of one subject.

    Attributes
    ----------
    poses : tuple of str
        Pose names, EOS poses in flexion order then ``MRI``.
    tf : (n_poses, 6) float
        TF measures (:data:`TF_MEASURES` order); column 5 (tf_proximal) is a start value.
    pf : (n_poses, 6) float
        PF targets (:data:`PF_MEASURES` order); column 1 (ap) is a start value.
    pf_gap_mm, tf_gap_mm : (n_poses,) float
        Bone-to-bone distances the seating must reach.
    tendon_strain : (n_poses,) float
        Patellar-tendon length relative to its EOS_0 length, minus 1 (0 at EOS_0).
    """

    poses: tuple[str, ...]
    tf: FloatArray
    pf: FloatArray
    pf_gap_mm: FloatArray
    tf_gap_mm: FloatArray
    tendon_strain: FloatArray


def _pchip(values: FloatArray) -> PchipInterpolator:
    return PchipInterpolator(np.array(NOMINAL_FLEXION_DEG), values, axis=0, extrapolate=True)


def paper_mean_curve(tf_flexion_deg: FloatArray) -> FloatArray:
    """Table 2 mean PF measures (n, 6) at TF flexion (deg), PCHIP through the five poses.

    Parameters
    ----------
    tf_flexion_deg : (n,) float
        TF flexion (deg).

    Returns
    -------
    (n, 6) float
        ``ml, ap, si`` (mm), ``flexion, rotation, tilt`` (deg) (:data:`PF_MEASURES` order).
    """
    return _pchip(PAPER_PF_MEAN)(np.asarray(tf_flexion_deg, dtype=float))


def paper_sd_curve(tf_flexion_deg: FloatArray) -> FloatArray:
    """Table 2 PF SDs (n, 6) at TF flexion (deg), PCHIP through the five poses (kept >= 0.5).

    Parameters
    ----------
    tf_flexion_deg : (n,) float
        TF flexion (deg).

    Returns
    -------
    (n, 6) float
        SDs of ``ml, ap, si`` (mm), ``flexion, rotation, tilt`` (deg), each at least 0.5.
    """
    return np.maximum(_pchip(PAPER_PF_SD)(np.asarray(tf_flexion_deg, dtype=float)), 0.5)


def _gp(rng: np.random.Generator, x_deg: FloatArray, n: int, length_deg: float) -> FloatArray:
    """n independent unit-variance squared-exponential GP draws at x (len(x), n)."""
    d = x_deg[:, None] - x_deg[None, :]
    K = np.exp(-0.5 * (d / length_deg) ** 2) + 1e-9 * np.eye(len(x_deg))
    L = np.linalg.cholesky(K)
    return L @ rng.standard_normal((len(x_deg), n))


def sample_tf_flexion(rng: np.random.Generator) -> FloatArray:
    """Actual TF flexion (deg) at EOS_0..EOS_90 and MRI: nominal + jitter, strictly increasing.

    Parameters
    ----------
    rng : numpy.random.Generator
        The subject's random stream.

    Returns
    -------
    (6,) float
        TF flexion (deg) at EOS_0, EOS_20, EOS_45, EOS_60, EOS_90 (each at least 8 deg above the
        previous) and MRI (uniform 0-6 deg).
    """
    nominal = np.array(NOMINAL_FLEXION_DEG)
    sd = np.array([2.5, 2.5, 2.5, 2.5, 4.0])
    shift = np.array([3.0, 0.0, 0.0, 0.0, 0.0])
    theta = nominal + shift + sd * rng.standard_normal(5)
    theta[0] = np.clip(theta[0], -3.0, 9.0)
    for i in range(1, 5):
        theta[i] = max(theta[i], theta[i - 1] + 8.0)
    theta_mri = rng.uniform(0.0, 6.0)
    return np.append(theta, theta_mri)


def sample_tf_measures(rng: np.random.Generator, theta_deg: FloatArray) -> FloatArray:
    """Loaded-lunge TF measures (n, 6) at the given flexion (deg); tf_proximal is a placeholder.

    Parameters
    ----------
    rng : numpy.random.Generator
        The subject's random stream.
    theta_deg : (n,) float
        TF flexion of each pose (deg).

    Returns
    -------
    (n, 6) float
        :data:`TF_MEASURES` order: flexion (= ``theta_deg``), adduction, internal rotation (deg),
        medial, anterior (mm), proximal (mm; -30, replaced by the seating).
    """
    th = np.asarray(theta_deg, dtype=float)
    a0, a2 = rng.normal(1.0, 1.2), rng.normal(1.0, 1.0)
    r0 = rng.normal(-2.0, 2.5)
    amp = float(np.clip(rng.normal(12.0, 4.0), 4.0, 20.0))
    tau = rng.uniform(20.0, 40.0)
    m0, m1 = rng.normal(0.0, 1.2), rng.normal(0.0, 1.0)
    t0, amp_t = rng.normal(0.0, 1.5), float(np.clip(rng.normal(6.0, 2.0), 2.0, 10.0))
    out = np.empty((len(th), 6))
    out[:, 0] = th
    out[:, 1] = a0 + a2 * (th / 90.0) ** 2
    out[:, 2] = r0 + amp * (1.0 - np.exp(-np.clip(th, 0.0, None) / tau))
    out[:, 3] = m0 + m1 * th / 90.0
    out[:, 4] = t0 + amp_t * (1.0 - np.exp(-np.clip(th, 0.0, None) / 30.0))
    out[:, 5] = -30.0
    return out


def sample_pf_targets(rng: np.random.Generator, theta_deg: FloatArray) -> FloatArray:
    """PF targets (n, 6) at TF flexion (deg): Table 2 mean + SD x smooth subject deviation.

    Parameters
    ----------
    rng : numpy.random.Generator
        The subject's random stream.
    theta_deg : (n,) float
        TF flexion of each pose (deg).

    Returns
    -------
    (n, 6) float
        ``ml, ap, si`` (mm), ``flexion, rotation, tilt`` (deg) (:data:`PF_MEASURES` order).
    """
    th = np.asarray(theta_deg, dtype=float)
    z0 = rng.standard_normal(6)
    g = _gp(rng, th, 6, PF_GP_LENGTH_DEG)
    z = np.sqrt(PF_RHO) * z0[None, :] + np.sqrt(1.0 - PF_RHO) * g
    return paper_mean_curve(th) + paper_sd_curve(th) * z


def sample_kinematics(rng: np.random.Generator) -> SubjectKinematics:
    """Draw one subject's (pre-seating) kinematics at the five EOS poses and the MRI pose.

    Parameters
    ----------
    rng : numpy.random.Generator
        The subject's random stream.

    Returns
    -------
    SubjectKinematics
        TF measures and PF targets (n_poses, 6), bone gaps (mm) and tendon strain at EOS_0..EOS_90
        and MRI.
    """
    theta = sample_tf_flexion(rng)
    tf = sample_tf_measures(rng, theta)
    pf = sample_pf_targets(rng, theta)
    gm, gsd, gps, glo, ghi = PF_GAP_MM
    base = np.clip(rng.normal(gm, gsd), glo + 0.2, ghi - 0.2)
    pf_gap = np.clip(base + gps * rng.standard_normal(len(theta)), glo, ghi)
    tm, tsd, tlo, thi = TF_GAP_MM
    tf_gap = np.clip(rng.normal(tm, tsd, len(theta)), tlo, thi)
    strain = sample_tendon_strain(rng, theta)
    return SubjectKinematics((*POSES, MRI_POSE), tf, pf, pf_gap, tf_gap, strain)


def sample_tendon_strain(rng: np.random.Generator, theta_deg: FloatArray) -> FloatArray:
    """Patellar-tendon length change relative to EOS_0 (fraction) at TF flexion (deg).

    ``e (theta - theta_0) / 90 + sd (g(theta) - g(theta_0))``: a loaded-lunge elongation trend
    ``e ~ N(2 %, 1.5 %)`` per 90 deg (clipped to [-2 %, 6 %]) and a smooth per-subject deviation
    ``g`` (unit squared-exponential GP, length scale 35 deg) of SD 1 %. For a 50 mm tendon that
    is a 1-4 mm within-subject range over 0-90 deg; the real Lenhart 2015 knee's apex-to-
    tuberosity distance spans 3.6 mm (SD 1.0 mm) over its passive dynamic-MRI trial (2-52 deg,
    ``tests/benchmarks/bench_models.py``).

    Parameters
    ----------
    rng : numpy.random.Generator
        The subject's random stream (one normal draw and one GP draw).
    theta_deg : (n,) float
        TF flexion at each pose (deg); element 0 is EOS_0.

    Returns
    -------
    (n,) float
        Strain at each pose, exactly 0 at element 0.
    """
    th = np.asarray(theta_deg, dtype=float)
    mean, sd, (lo, hi), dev_sd = TENDON_STRAIN
    trend = float(np.clip(rng.normal(mean, sd), lo, hi))
    g = _gp(rng, th, 1, PF_GP_LENGTH_DEG)[:, 0]
    return trend * (th - th[0]) / 90.0 + dev_sd * (g - g[0])


# --------------------------------------------------------------------------------------------
# Seating by 1-D search
# --------------------------------------------------------------------------------------------
def solve_gap(
    distance_at: Callable[[float], float],
    target_mm: float,
    start: float,
    *,
    increasing: bool,
    span: float = 40.0,
    tol: float = 0.005,
) -> float:
    """Find the parameter value at which ``distance_at`` equals ``target_mm`` (bisection).

    Parameters
    ----------
    distance_at : callable
        Bone-to-bone minimum distance (mm, 0 when penetrating) as a function of one translation.
    target_mm : float
        Distance to reach.
    start : float
        Start value of the translation (mm).
    increasing : bool
        True if the distance grows with the parameter (PF: ap), False if it shrinks (TF: proximal).
    span, tol : float
        Search half-width and tolerance (mm).

    Returns
    -------
    float
        The translation (mm) on the separated side of the bracket, within ``tol`` of the
        crossing (distance at least ``target_mm``).

    Raises
    ------
    RuntimeError
        If no bracket is found within ``start +/- 3 span``.
    """
    sign = 1.0 if increasing else -1.0
    lo, hi = start - sign * span, start + sign * span  # lo: close (small), hi: far (large)
    for _ in range(3):
        if distance_at(hi) > target_mm:
            break
        hi += sign * span
    else:
        raise RuntimeError("gap search found no separated position")
    for _ in range(3):
        if distance_at(lo) < target_mm:
            break
        lo -= sign * span
    else:
        raise RuntimeError("gap search found no touching position")
    while abs(hi - lo) > tol:
        mid = 0.5 * (lo + hi)
        if distance_at(mid) < target_mm:
            lo = mid
        else:
            hi = mid
    return hi  # the separated side: distance >= target, never penetrating


def patella_pose_from_femoral_axes(
    measures: FloatArray, T_femur_acs: FloatArray, T_patella_acs: FloatArray
) -> FloatArray:
    """Patella pose in the femur mesh frame from femoral-axis PF measures.

    Parameters
    ----------
    measures : (6,) float
        ``ml, ap, si`` = the patella ACS origin relative to the femur ACS origin along the femur
        ACS z, x, y axes (mm); ``flexion, rotation, tilt`` = the JCS Cardan angles
        ``R = Rz(a) Rx(b) Ry(g)`` (deg; DESIGN.md).
    T_femur_acs, T_patella_acs : (4, 4) float
        Anatomical frames in their mesh frames.

    Returns
    -------
    (4, 4) float
        ``T_femur_patella`` (patella mesh frame -> femur mesh frame).
    """
    from kneepipe.geometry.transforms import invert_transform, make_transform
    from kneepipe.kinematics.jcs import matrix_from_cardan_zxy

    m = np.asarray(measures, dtype=float)
    a, b, g = np.radians(m[3:6])
    R = matrix_from_cardan_zxy(a, b, g)
    T_facs_pacs = make_transform(R, np.array([m[1], m[2], m[0]]))
    return T_femur_acs @ T_facs_pacs @ invert_transform(T_patella_acs)


def femoral_axes_from_pose(
    T_femur_patella: FloatArray, T_femur_acs: FloatArray, T_patella_acs: FloatArray
) -> FloatArray:
    """Inverse of :func:`patella_pose_from_femoral_axes`: (4, 4) -> (6,) measures.

    Parameters
    ----------
    T_femur_patella : (4, 4) float
        Patella mesh frame -> femur mesh frame (mm).
    T_femur_acs, T_patella_acs : (4, 4) float
        Anatomical frames in their mesh frames (mm).

    Returns
    -------
    (6,) float
        ``ml, ap, si`` (mm), ``flexion, rotation, tilt`` (deg): the patella ACS origin along the
        femur ACS z, x, y axes and the Cardan ``Rz Rx Ry`` angles.
    """
    from kneepipe.geometry.transforms import invert_transform
    from kneepipe.kinematics.jcs import cardan_zxy_from_matrix

    T = invert_transform(T_femur_acs) @ T_femur_patella @ T_patella_acs
    a, b, g = cardan_zxy_from_matrix(T[:3, :3])
    d = T[:3, 3]
    return np.array([d[2], d[0], d[1], *np.degrees([float(a), float(b), float(g)])])


# --------------------------------------------------------------------------------------------
# Bone-to-bone distance and seating
# --------------------------------------------------------------------------------------------
@dataclass
class BonePair:
    """Minimum bone-to-bone distance of two meshes at a relative pose (python-fcl BVH).

    Parameters
    ----------
    a, b : trimesh.Trimesh
        Meshes in their own frames (mm).
    """

    a: trimesh.Trimesh
    b: trimesh.Trimesh
    _objects: tuple = field(init=False, repr=False)

    def __post_init__(self) -> None:
        import fcl

        def bvh(mesh: trimesh.Trimesh) -> fcl.BVHModel:
            m = fcl.BVHModel()
            m.beginModel(len(mesh.vertices), len(mesh.faces))
            m.addSubModel(
                np.asarray(mesh.vertices, dtype=float), np.asarray(mesh.faces, dtype=np.int32)
            )
            m.endModel()
            return m

        self._objects = (
            fcl.CollisionObject(bvh(self.a), fcl.Transform()),
            fcl.CollisionObject(bvh(self.b), fcl.Transform()),
        )

    def distance(self, T_a_b: FloatArray) -> float:
        """Minimum distance (mm) with ``b`` posed in ``a``'s frame by ``T_a_b`` (4, 4); 0 when
        the meshes intersect (penetration)."""
        import fcl

        oa, ob = self._objects
        ob.setTransform(fcl.Transform(np.asarray(T_a_b[:3, :3]), np.asarray(T_a_b[:3, 3])))
        if fcl.collide(oa, ob, fcl.CollisionRequest(), fcl.CollisionResult()) > 0:
            return 0.0
        return float(fcl.distance(oa, ob, fcl.DistanceRequest(), fcl.DistanceResult()))

    def nearest_points(self, T_a_b: FloatArray) -> tuple[FloatArray, FloatArray]:
        """Closest points (in ``a``'s frame) of the two meshes at ``T_a_b``."""
        import fcl

        oa, ob = self._objects
        ob.setTransform(fcl.Transform(np.asarray(T_a_b[:3, :3]), np.asarray(T_a_b[:3, 3])))
        res = fcl.DistanceResult()
        fcl.distance(oa, ob, fcl.DistanceRequest(enable_nearest_points=True), res)
        return np.asarray(res.nearest_points[0]), np.asarray(res.nearest_points[1])


def seat_patella(
    pair: BonePair,
    pf_target: FloatArray,
    gap_mm: float,
    T_femur_acs: FloatArray,
    T_patella_acs: FloatArray,
) -> tuple[float, FloatArray]:
    """Slide the patella along the femoral AP axis until it sits ``gap_mm`` off the femur.

    Parameters
    ----------
    pair : BonePair
        (femur, patella) meshes.
    pf_target : (6,) float
        Femoral-axis PF measures (:func:`patella_pose_from_femoral_axes`); ``ap`` is the start.
    gap_mm : float
        Bone-to-bone distance to reach.
    T_femur_acs, T_patella_acs : (4, 4) float
        Anatomical frames in their mesh frames (mm).

    Returns
    -------
    ap_mm : float
        The seated AP translation; the other five measures are unchanged.
    T_femur_patella : (4, 4) float
    """

    def pose(ap: float) -> FloatArray:
        m = np.array(pf_target, dtype=float)
        m[1] = ap
        return patella_pose_from_femoral_axes(m, T_femur_acs, T_patella_acs)

    ap = solve_gap(lambda v: pair.distance(pose(v)), gap_mm, float(pf_target[1]), increasing=True)
    return ap, pose(ap)


def seat_patella_on_tendon(
    pair: BonePair,
    pf_target: FloatArray,
    gap_mm: float,
    T_femur_acs: FloatArray,
    T_patella_acs: FloatArray,
    tendon_length_at: Callable[[FloatArray], float],
    tendon_mm: float,
    *,
    start_si: float | None = None,
    max_iter: int = 25,
) -> tuple[float, float, FloatArray]:
    """Seat the patella on the femur AND on its patellar tendon.

    Keeps ``ml, flexion, rotation, tilt`` as sampled; solves ``si`` (secant iteration) so that
    the tendon length equals ``tendon_mm``, with ``ap`` at each trial solved by
    :func:`seat_patella` for the cartilage gap.

    Parameters
    ----------
    pair, pf_target, gap_mm, T_femur_acs, T_patella_acs
        As :func:`seat_patella`; ``pf_target[2]`` (si) is the start value.
    tendon_length_at : callable
        ``T_femur_patella (4, 4) -> tendon length (mm)`` (the tibia pose is fixed).
    tendon_mm : float
        Tendon length to reach (mm).
    start_si : float, optional
        First start height (mm; e.g. the solution at the neighbouring pose); the sampled
        ``pf_target[2]`` is tried when the patella cannot be seated there. A trial step that
        leaves the femur is halved back towards the last seated height.
    max_iter : int
        Secant iterations.

    Returns
    -------
    si_mm, ap_mm : float
    T_femur_patella : (4, 4) float

    Raises
    ------
    RuntimeError
        If the gap search fails at a trial position or the iteration does not reach
        :data:`TENDON_TOL_MM` (the draw is then infeasible).
    """

    def trial(si: float) -> tuple[float, float, FloatArray]:
        m = np.array(pf_target, dtype=float)
        m[2] = si
        ap, T = seat_patella(pair, m, gap_mm, T_femur_acs, T_patella_acs)
        return tendon_length_at(T) - tendon_mm, ap, T

    starts = [float(pf_target[2])] if start_si is None else [float(start_si), float(pf_target[2])]
    for x0 in starts:
        try:
            f0, ap, T = trial(x0)
            break
        except RuntimeError:
            continue
    else:
        raise RuntimeError(f"no seated patella at the start heights {np.round(starts, 1)} mm")
    x1 = x0 - f0  # the tendon runs roughly along the femoral SI axis near extension
    for _ in range(max_iter):
        if abs(f0) < TENDON_TOL_MM:
            return x0, ap, T
        for _halving in range(6):  # an overshoot off the femur: step back towards x0
            try:
                f1, ap1, T1 = trial(x1)
                break
            except RuntimeError:
                x1 = 0.5 * (x0 + x1)
        else:
            raise RuntimeError(f"no seated patella between si {x0:.1f} and {x1:.1f} mm")
        slope = (f1 - f0) / (x1 - x0) if x1 != x0 else 1.0
        if not 0.2 <= slope <= 2.0:  # bisection noise in ap, or a kink: keep a sane slope
            slope = float(np.clip(slope, 0.2, 2.0))
        step = float(np.clip(-f1 / slope, -15.0, 15.0))
        x0, f0, ap, T = x1, f1, ap1, T1
        x1 = x0 + step
    raise RuntimeError(f"tendon length {tendon_mm:.2f} mm not reached (residual {f0:.3f} mm)")


def seat_tibia(
    pair: BonePair,
    tf_target: FloatArray,
    gap_mm: float,
    T_femur_acs: FloatArray,
    T_tibia_acs: FloatArray,
    *,
    start: float,
) -> tuple[float, FloatArray]:
    """Slide the tibia along its long axis (``tf_proximal``) to ``gap_mm`` off the femur.

    Parameters
    ----------
    pair : BonePair
        Femur (a) and tibia (b) meshes.
    tf_target : (6,) float
        TF measures (:data:`TF_MEASURES` order; deg, mm); ``tf_proximal`` is replaced.
    gap_mm : float
        Bone-to-bone distance to reach (mm).
    T_femur_acs, T_tibia_acs : (4, 4) float
        Anatomical frames in their mesh frames (mm).
    start : float
        Start value of ``tf_proximal`` (mm).

    Returns
    -------
    tf_proximal_mm : float
    T_femur_tibia : (4, 4) float

    Raises
    ------
    RuntimeError
        No touching or separated position within the search (:func:`solve_gap`).
    """
    from kneepipe.kinematics.jcs import pose_from_tf_measures

    eye = np.eye(4)

    def pose(q3: float) -> FloatArray:
        m = np.array(tf_target, dtype=float)
        m[5] = q3
        return pose_from_tf_measures(m, eye, T_femur_acs, T_tibia_acs, check=False)[0]

    q3 = solve_gap(lambda v: pair.distance(pose(v)), gap_mm, start, increasing=False)
    return q3, pose(q3)
