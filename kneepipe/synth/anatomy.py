"""Synthetic bones: implicit (signed-distance-like) surfaces meshed with marching cubes.

Every bone is built in its own *canonical* frame (mm, right knee): x anterior, y superior
(proximal), z lateral, right-handed. The canonical frames are only used inside the generator;
the written meshes are moved into a subject-specific MRI frame (:mod:`kneepipe.synth`).

Construction (values at scale 1; a subject multiplies every length by ``scale``)
---------------------------------------------------------------------------------
Femur (distal ~150 mm, cut flat at ``y = FEMUR_CUT_Y``):
    * The articular surface is one swept surface in polar coordinates ``(rho, phi)`` of the
      sagittal (x, y) plane about the epicondylar midpoint: ``rho < r_g(phi) + h(phi, z)``.
      ``r_g`` is the sagittal profile of the trochlear sulcus (a PCHIP spiral, 16 mm posteriorly,
      ~25 mm distally, ~36 mm at the proximal trochlea: the radius decreases from the trochlea to
      the posterior condyles as in real femora); ``h`` is the transverse profile: in the trochlea
      two convex facets (a rounded V whose lateral facet is longer and higher: crest heights
      ``troch_lat_h``/``troch_med_h``, crest distances ``troch_lat_w``/``troch_med_w``), in the
      condylar region two rounded condyles; the two profiles blend over phi in [-125, -40] deg.
      The sulcus depth is ``groove_depth_scale`` x the facet heights.
    * The intercondylar notch removes the central slab ``|z - z_g| < notch_half_width``
      posterior-distal of Blumensaat's line.
    * Epicondyles: two ellipsoidal bumps on the outer faces of the condyles (the most medial and
      most lateral points of the distal femur: the landmarks ``medial_epicondyle``,
      ``lateral_epicondyle``).
    * Metaphyseal flare (ellipsoid) and shaft (elliptic cylinder whose axis leans 6 deg lateral,
      the anatomical-to-mechanical angle), smoothly united.
    * The hip centre is NOT meshed: it is an analytic landmark on the canonical +y axis
      (mechanical axis) at ``hip_distance`` from the epicondylar midpoint.
Tibia (proximal ~150 mm, cut at ``y = -TIBIA_CUT_DEPTH``):
    rounded super-elliptic plateau block with a concave medial plateau, a flat lateral plateau,
    a 6 deg posterior slope and an intercondylar eminence; an ellipsoidal metaphysis; a shaft with
    an anterior crest; an ellipsoidal tuberosity bump whose apex is the ``tuberosity`` landmark.
    The ankle centre is an analytic landmark on the shaft axis ``ankle_distance`` below.
Patella:
    an egg-shaped body (narrower towards the inferior pole) whose posterior side is cut by the
    articular surface: a median ridge at ``z = ridge_z`` with a medial and a lateral facet at slope
    angles ``pat_med_deg``/``pat_lat_deg`` from the coronal plane (facet angle = 180 - sum), convex
    sagittally, receding anteriorly over the non-articular inferior pole.

Meshes are closed 2-manifolds from :func:`skimage.measure.marching_cubes` on a padded grid; the
voxel size is chosen per bone to land near a face budget (:func:`mesh_from_sdf`).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, fields

import numpy as np
import trimesh
from numpy.typing import NDArray
from scipy.interpolate import PchipInterpolator

FloatArray = NDArray[np.float64]
SDF = Callable[[FloatArray], FloatArray]

FEMUR_CUT_Y = 128.0  # mm above the epicondylar midpoint (distal end ~ -27 mm): ~155 mm segment
TIBIA_CUT_DEPTH = 150.0  # mm below the plateau
CUT_MARGIN_MM = 5.0  # outline points whose 3D source is this close to a cut plane are dropped

# Sagittal sulcus profile r_g(phi) of the mean femur, (phi deg, r mm) about the epicondylar
# midpoint. The five trochlear knots were placed where the patellar articular surface of the mean
# patella lies (minus a 5.5 mm cartilage gap) when the patella is posed with the Supplementary
# Table 2 means; the posterior knots give ~22 mm posterior condylar radii with h added.
_GROOVE_PHI_DEG = np.array(
    [-250.0, -165.0, -115.0, -72.0, -50.0, -35.0, -12.5, 8.0, 35.0, 60.0, 80.0]
)
_GROOVE_R_MM = np.array([16.5, 16.5, 19.0, 23.2, 25.3, 27.0, 29.8, 32.0, 34.0, 31.0, 25.0])


# --------------------------------------------------------------------------------------------
# Shape parameters
# --------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class BoneShape:
    """Shape parameters of one subject's three bones (lengths in mm at scale 1, angles in deg).

    ``scale`` multiplies every length; the other lengths are the unit-scale values.
    """

    scale: float = 1.0
    # femur: trochlea
    groove_offset: float = 0.0  # mm added to r_g (whole trochlea more anterior)
    groove_slope: float = 0.0  # mm per 60 deg of phi (spiral tightness change)
    groove_z: float = 2.0  # sulcus position (mm lateral of the epicondylar midpoint)
    troch_lat_h: float = 7.0  # lateral crest height above the sulcus (mm)
    troch_med_h: float = 6.0  # medial crest height
    troch_lat_w: float = 22.0  # lateral crest distance from the sulcus
    troch_med_w: float = 19.0  # medial crest distance
    groove_depth_scale: float = 1.0  # multiplies facet heights (sulcus depth)
    troch_tilt_deg: float = 0.0  # rotation of the trochlear profile about the AP axis
    # femur: condyles, notch, epicondyles, shaft
    condyle_med_h: float = 6.0  # condylar height above r_g (medial)
    condyle_lat_h: float = 5.5
    condyle_z: float = 21.0  # condyle centres at -/+ this z
    condyle_half_width: float = 15.5
    notch_half_width: float = 9.5
    epicondyle_half_width: float = 42.0
    hip_distance: float = 420.0
    shaft_lean_deg: float = 6.0
    # tibia
    plateau_half_width: float = 39.0
    plateau_half_depth: float = 24.0
    medial_dish_mm: float = 2.5
    posterior_slope_deg: float = 6.0
    eminence_mm: float = 5.0
    ankle_distance: float = 370.0
    # patella
    pat_half_height: float = 23.0
    pat_half_width: float = 22.0
    pat_anterior: float = 11.5  # anterior surface x
    pat_ridge_depth: float = 9.5  # ridge at x = -depth
    pat_ridge_z: float = -3.0
    pat_lat_deg: float = 24.0
    pat_med_deg: float = 27.0
    pat_sagittal_radius: float = 70.0

    def to_dict(self) -> dict[str, float]:
        """Parameters as an ordered plain dict (for truth files)."""
        return {f.name: float(getattr(self, f.name)) for f in fields(self)}


def sample_shape(rng: np.random.Generator) -> BoneShape:
    """Draw one subject's bone shape.

    Size: ``scale ~ N(1, 0.05)`` clipped to [0.85, 1.15] (an adult male cohort: the paper's ten
    subjects were men of 1.82 +/- 0.07 m). Shape: facet slopes and crest widths, sulcus depth
    (x0.75-1.25) and position, trochlear profile offset/slope and tilt, condylar heights, patellar
    facet angles and ridge position, plateau dimensions.

    Parameters
    ----------
    rng : numpy.random.Generator
        The subject's random stream.

    Returns
    -------
    BoneShape
        Scale and shape parameters (lengths in mm at unit scale, angles in deg), each drawn
        from a clipped normal.
    """

    def n(mean: float, sd: float, lo: float, hi: float) -> float:
        return float(np.clip(rng.normal(mean, sd), lo, hi))

    return BoneShape(
        scale=n(1.0, 0.05, 0.85, 1.15),
        groove_offset=n(0.0, 0.8, -2.0, 2.0),
        groove_slope=n(0.0, 0.8, -2.0, 2.0),
        groove_z=n(2.0, 1.5, -2.0, 6.0),
        troch_lat_h=n(7.0, 0.8, 5.5, 8.5),
        troch_med_h=n(6.0, 0.8, 4.5, 7.5),
        troch_lat_w=n(22.0, 1.5, 19.0, 25.0),
        troch_med_w=n(19.0, 1.5, 16.0, 22.0),
        groove_depth_scale=n(1.0, 0.12, 0.75, 1.25),
        troch_tilt_deg=n(0.0, 2.0, -5.0, 5.0),
        condyle_med_h=n(6.0, 0.5, 5.0, 7.0),
        condyle_lat_h=n(5.5, 0.5, 4.5, 6.5),
        condyle_z=n(21.0, 1.0, 19.0, 23.0),
        condyle_half_width=n(15.5, 0.8, 14.0, 17.0),
        notch_half_width=n(9.5, 0.8, 8.0, 11.0),
        epicondyle_half_width=n(42.0, 1.2, 39.5, 44.5),
        hip_distance=n(420.0, 20.0, 380.0, 460.0),
        shaft_lean_deg=n(6.0, 1.0, 4.0, 8.0),
        plateau_half_width=n(39.0, 1.2, 36.5, 41.5),
        plateau_half_depth=n(24.0, 1.0, 22.0, 26.0),
        medial_dish_mm=n(2.5, 0.4, 1.5, 3.5),
        posterior_slope_deg=n(6.0, 2.0, 2.0, 10.0),
        eminence_mm=n(5.0, 0.6, 4.0, 6.0),
        ankle_distance=n(370.0, 18.0, 330.0, 410.0),
        pat_half_height=n(23.0, 1.2, 20.5, 25.5),
        pat_half_width=n(22.0, 1.2, 19.5, 24.5),
        pat_anterior=n(11.5, 0.7, 10.0, 13.0),
        pat_ridge_depth=n(9.5, 0.7, 8.0, 11.0),
        pat_ridge_z=n(-3.0, 1.2, -6.0, 0.0),
        pat_lat_deg=n(24.0, 2.5, 18.0, 30.0),
        pat_med_deg=n(27.0, 3.0, 20.0, 34.0),
        pat_sagittal_radius=n(70.0, 8.0, 55.0, 85.0),
    )


# --------------------------------------------------------------------------------------------
# SDF primitives (approximate distances: only the zero level set is used)
# --------------------------------------------------------------------------------------------
def _smin(a: FloatArray, b: FloatArray, k: float) -> FloatArray:
    """Polynomial smooth minimum (smooth union) with blend width ``k`` (mm)."""
    h = np.clip(0.5 + 0.5 * (b - a) / k, 0.0, 1.0)
    return b * (1 - h) + a * h - k * h * (1 - h)


def _smax(a: FloatArray, b: FloatArray, k: float) -> FloatArray:
    """Smooth maximum (smooth intersection)."""
    return -_smin(-a, -b, k)


def _ellipsoid(P: FloatArray, c: ArrayLike3, r: ArrayLike3) -> FloatArray:
    q = (P - np.asarray(c, dtype=float)) / np.asarray(r, dtype=float)
    k0 = np.linalg.norm(q, axis=-1)
    k1 = np.linalg.norm(q / np.asarray(r, dtype=float), axis=-1)
    return k0 * (k0 - 1.0) / np.maximum(k1, 1e-9)


ArrayLike3 = tuple[float, float, float] | FloatArray


def _soft_abs(u: FloatArray, e: float) -> FloatArray:
    return np.sqrt(u * u + e * e) - e


def _smoothstep(x: FloatArray, a: float, b: float) -> FloatArray:
    t = np.clip((x - a) / (b - a), 0.0, 1.0)
    return t * t * (3 - 2 * t)


# --------------------------------------------------------------------------------------------
# Femur
# --------------------------------------------------------------------------------------------
def groove_radius(phi_deg: FloatArray, shape: BoneShape) -> FloatArray:
    """Sagittal sulcus radius ``r_g(phi)`` (mm, unit scale) about the epicondylar midpoint.

    Parameters
    ----------
    phi_deg : (n,) float
        Polar angle in the sagittal (x, y) plane (deg; -260 to 100, 0 = anterior, -90 = distal).
    shape : BoneShape
        The subject's bone shape (:func:`sample_shape`).

    Returns
    -------
    (n,) float
        Radius (mm, unit scale).
    """
    base = PchipInterpolator(_GROOVE_PHI_DEG, _GROOVE_R_MM, extrapolate=True)(phi_deg)
    w = _smoothstep(phi_deg, -110.0, -80.0)  # subject variation acts on the trochlea only
    return base + w * (shape.groove_offset + shape.groove_slope * (phi_deg + 30.0) / 60.0)


def _trochlear_profile(z: FloatArray, phi_deg: FloatArray, s: BoneShape) -> FloatArray:
    """Height (mm) of the articular surface above r_g across z: trochlea and condyles."""
    u = z - s.groove_z
    a = _soft_abs(u, 3.0)

    def facet(height: float, width: float) -> FloatArray:
        # convex facet rising from the sulcus to a crest (height, width), then rolling off
        t = np.clip(a / width, 0.0, 1.0)
        return height * (1.0 - (1.0 - t) ** 1.5) - 0.02 * np.clip(a - width, 0.0, None) ** 2

    h_t = np.where(u >= 0, facet(s.troch_lat_h, s.troch_lat_w), facet(s.troch_med_h, s.troch_med_w))
    h_t = h_t * s.groove_depth_scale
    # condylar humps (smooth max of two parabolas and a low valley)
    hm = s.condyle_med_h * (1 - ((z + s.condyle_z) / (s.condyle_half_width + 2)) ** 2)
    hl = s.condyle_lat_h * (1 - ((z - s.condyle_z) / (s.condyle_half_width + 2)) ** 2)
    h_c = _smin(-hm, -hl, 4.0) * -1.0
    h_c = np.maximum(h_c, 0.5 * np.minimum(hm, hl))  # keep finite between the humps
    # The blend and the distal flattening are long and shallow on purpose: a height change
    # Delta over a smoothstep of length L adds up to 6 Delta / L^2 (mm/rad^2) to r'' and so
    # flattens the sagittal profile where it lands. Over 30-55 deg they made the distal
    # trochlea (where the patella sits at 90 deg) flat or concave, R > 100 mm.
    m = _smoothstep(phi_deg, -125.0, -40.0)
    # the groove fades proximally into the anterior cortex, and the facets flatten distally
    # where the trochlea widens towards the notch
    fade = 1.0 - 0.6 * _smoothstep(phi_deg, 40.0, 75.0)
    fade = fade * (1.0 - 0.3 * _smoothstep(-phi_deg, 0.0, 110.0))
    return (1 - m) * h_c + m * h_t * fade


def articular_radius(phi_deg: FloatArray, z: FloatArray, shape: BoneShape) -> FloatArray:
    """Radius of the swept articular surface, ``r_g(phi) + h(phi, z)`` (mm, unit scale).

    Parameters
    ----------
    phi_deg : (n,) float
        Sagittal polar angle about the epicondylar midpoint (deg; 0 = anterior, -90 = distal),
        femur canonical frame.
    z : (n,) float
        Mediolateral coordinate after the trochlear tilt (mm, unit scale; + lateral).
    shape : BoneShape

    Returns
    -------
    (n,) float
        The surface's distance from the canonical z axis (the ML line through the
        epicondylar midpoint) at that angle, mm at unit scale.
    """
    return groove_radius(phi_deg, shape) + _trochlear_profile(z, phi_deg, shape)


def femur_sdf(P: FloatArray, s: BoneShape) -> FloatArray:
    """Signed-distance-like field of the femur (negative inside), canonical frame, unit scale.

    Parameters
    ----------
    P : (n, 3) float
        Points, femur canonical frame, mm at unit scale.
    s : BoneShape
        The subject's bone shape (:func:`sample_shape`).

    Returns
    -------
    (n,) float
        Field value (about mm at unit scale; negative inside).
    """
    x, y, z = P[:, 0], P[:, 1], P[:, 2]
    # trochlear profile may be tilted about the AP axis (facet orientation)
    tilt = np.radians(s.troch_tilt_deg)
    zt = z * np.cos(tilt) + y * np.sin(tilt) * 0.3
    rho = np.hypot(x, y)
    phi = np.degrees(np.arctan2(y, x))
    phi = np.where(phi > 100.0, phi - 360.0, phi)  # continuous from -260 to 100 deg
    r_surf = articular_radius(phi, zt, s)
    d_art = rho - r_surf
    # angular wedge: the swept surface exists for phi in [-255, 80] deg (the proximal gap is
    # filled by the metaphysis)
    ang = np.radians(phi)
    d_wedge = np.maximum(np.radians(-255.0) - ang, ang - np.radians(80.0)) * np.maximum(rho, 5.0)
    # round the outer sides of the condyles: a quarter circle of radius r_edge in (rho, z)
    half = s.condyle_z + s.condyle_half_width
    r_edge = 16.0
    e = np.clip(np.abs(z) - (half - r_edge), 0.0, r_edge)
    d_art = d_art + (r_edge - np.sqrt(r_edge**2 - e**2))
    d_slab = np.abs(z) - half
    d_art = _smax(_smax(d_art, d_slab, 4.0), d_wedge, 8.0)
    # notch: posterior-distal of Blumensaat's line, central slab
    p0 = np.array([10.0, -26.0])
    dline = np.array([-25.0, 39.0]) / np.hypot(25.0, 39.0)
    nrm = np.array([-dline[1], dline[0]])  # points posterior-distal
    s_line = (x - p0[0]) * nrm[0] + (y - p0[1]) * nrm[1]
    w_arch = s.notch_half_width * np.sqrt(np.clip(s_line / 9.0, 0.05, 1.0))  # arched roof
    d_notch = _smax(-s_line, np.abs(z - s.groove_z * 0.5) - w_arch, 2.0)
    d = d_art
    # epicondyles
    ew = s.epicondyle_half_width
    d_epi = np.minimum(
        _ellipsoid(P, (-1.0, 2.0, -(ew - 7.0)), (15.0, 16.0, 7.0)),
        _ellipsoid(P, (-2.0, 3.0, ew - 7.0), (14.0, 15.0, 7.0)),
    )
    d = _smin(d, d_epi, 6.0)
    # metaphyseal flare and shaft
    d_flare = _ellipsoid(P, (3.0, 42.0, 1.0), (23.0, 56.0, 33.0))
    d = _smin(d, d_flare, 10.0)
    lean = np.tan(np.radians(s.shaft_lean_deg))
    xs, zs = 3.0 + 0.03 * y, 1.0 + lean * (y - 20.0)
    q = np.stack([(x - xs) / 13.0, (z - zs) / 14.5], axis=-1)
    d_shaft = (np.linalg.norm(q, axis=-1) - 1.0) * 13.5
    d_shaft = np.maximum(d_shaft, 25.0 - y)
    d = _smin(d, d_shaft, 18.0)
    d = _smax(d, -d_notch, 2.5)
    return np.maximum(d, y - FEMUR_CUT_Y)


FEMUR_BOUNDS = ((-34.0, 52.0), (-40.0, FEMUR_CUT_Y + 2.0), (-52.0, 52.0 + 12.0))


# --------------------------------------------------------------------------------------------
# Tibia
# --------------------------------------------------------------------------------------------
def _tibia_base_sdf(P: FloatArray, s: BoneShape) -> FloatArray:
    x, y, z = P[:, 0], P[:, 1], P[:, 2]
    ax, az = s.plateau_half_depth, s.plateau_half_width
    # super-elliptic footprint (slightly wider AP medially)
    # the condyles overhang the metaphysis: the footprint narrows with depth below the rim
    narrow = 1.0 - 0.22 * _smoothstep(-y, 3.0, 26.0)
    axz = ax * (1.0 + 0.08 * _smoothstep(-z, 0.0, az)) * narrow
    foot = ((np.abs(x + 2.0) / axz) ** 4 + (np.abs(z) / (az * narrow)) ** 4) ** 0.25
    d_foot = (foot - 1.0) * min(ax, az)
    # plateau top surface
    top = np.tan(np.radians(s.posterior_slope_deg)) * x
    qm = ((x + 1.0) / 18.0) ** 2 + ((z + 20.0) / 15.0) ** 2
    top = top - s.medial_dish_mm * np.clip(1.0 - qm, 0.0, None)
    ql = ((x + 1.0) / 16.0) ** 2 + ((z - 20.0) / 14.0) ** 2
    top = top - 0.6 * np.clip(1.0 - ql, 0.0, None)
    emin = s.eminence_mm * np.exp(-(((z - 1.0) / 4.5) ** 2) - ((x + 1.0) / 11.0) ** 2)
    top = top + emin
    d_top = y - top
    d_block = _smax(_smax(d_foot, d_top, 3.0), -y - 24.0, 6.0)
    # posterior intercondylar (PCL) notch: kidney-shaped plateau
    d_pcl = np.hypot(x + ax + 4.0, (z - 1.0) * 1.3) - 9.0
    d_block = _smax(d_block, -d_pcl, 3.0)
    # metaphysis
    d_meta = _ellipsoid(P, (-2.0, -40.0, 0.0), (21.0, 38.0, 28.0))
    d = _smin(d_block, d_meta, 10.0)
    # shaft with an anterior crest
    xs, zs = 1.0, 1.0
    rx = np.where(x > xs, 15.0, 12.5)
    q = np.stack([(x - xs) / rx, (z - zs) / 12.5], axis=-1)
    d_shaft = (np.linalg.norm(q, axis=-1) - 1.0) * 12.5
    d_shaft = np.maximum(d_shaft, y + 40.0)
    return _smin(d, d_shaft, 14.0)


def tibia_anterior_x(y: float, z: float, s: BoneShape) -> float:
    """x (mm, unit scale) of the anterior tibial surface without the tuberosity at (y, z).

    Parameters
    ----------
    y, z : float
        Height and mediolateral position, tibia canonical frame, mm at unit scale.
    s : BoneShape
        The subject's bone shape (:func:`sample_shape`).

    Returns
    -------
    float
        The surface's x (bisection, 50 steps between -5 and 60 mm).
    """
    lo, hi = -5.0, 60.0
    for _ in range(50):
        mid = 0.5 * (lo + hi)
        if _tibia_base_sdf(np.array([[mid, y, z]]), s)[0] < 0:
            lo = mid
        else:
            hi = mid
    return 0.5 * (lo + hi)


def tibia_sdf(P: FloatArray, s: BoneShape, tuberosity: FloatArray) -> FloatArray:
    """Field of the tibia (negative inside), canonical frame, unit scale.

    Parameters
    ----------
    P : (n, 3) float
        Points, tibia canonical frame (x anterior, y superior, z lateral), mm at unit scale.
    s : BoneShape
        The subject's bone shape (:func:`sample_shape`).
    tuberosity : (3,) float
        Apex of the tuberosity bump (tendon insertion), unit-scale canonical mm.

    Returns
    -------
    (n,) float
        Field value (about mm at unit scale; negative inside).
    """
    d = _tibia_base_sdf(P, s)
    x_surf = tibia_anterior_x(float(tuberosity[1]), float(tuberosity[2]), s)
    height = max(float(tuberosity[0]) - x_surf, 1.0)
    rx = height + 4.0
    c = (float(tuberosity[0]) - rx, float(tuberosity[1]) - 3.0, float(tuberosity[2]))
    d_tub = _ellipsoid(P, c, (rx, 14.0, 10.0))
    d = _smin(d, d_tub, 3.0)
    return np.maximum(d, -P[:, 1] - TIBIA_CUT_DEPTH)


TUBEROSITY_BOX = ((-30.0, -14.0), (-4.0, 12.0), (2.0, 8.0))  # y, z, height (unit mm)


def sample_tuberosity(rng: np.random.Generator, shape: BoneShape) -> FloatArray:
    """Draw the tibial tuberosity apex (patellar-tendon insertion), unit-scale canonical mm.

    ``y ~ N(-22, 3)`` mm below the plateau rim level (clipped to [-30, -14]), ``z ~ N(4, 3)`` mm
    lateral of the shaft axis (clipped to [-4, 12]: the tuberosity sits lateral of the
    trochlear groove, the TT-TG offset), standing ``N(5, 1)`` mm proud of the anterior cortex
    (clipped to [2, 8]). Drawn independently of the kinematics: the tendon length then follows
    from the EOS_0 pose (:mod:`kneepipe.synth.kinematics`).

    Parameters
    ----------
    rng : numpy.random.Generator
        The subject's random stream (three normal draws).
    shape : BoneShape
        The subject's shape (the anterior tibial cortex the apex stands on).

    Returns
    -------
    (3,) float
        Apex ``(x, y, z)`` in the unit-scale tibia canonical frame (mm).
    """
    (ylo, yhi), (zlo, zhi), (hlo, hhi) = TUBEROSITY_BOX
    y = float(np.clip(rng.normal(-22.0, 3.0), ylo, yhi))
    z = float(np.clip(rng.normal(4.0, 3.0), zlo, zhi))
    h = float(np.clip(rng.normal(5.0, 1.0), hlo, hhi))
    return np.array([tibia_anterior_x(y, z, shape) + h, y, z])


TIBIA_BOUNDS = ((-36.0, 50.0), (-TIBIA_CUT_DEPTH - 2.0, 12.0), (-46.0, 46.0))


# --------------------------------------------------------------------------------------------
# Patella
# --------------------------------------------------------------------------------------------
def patella_articular_x(y: FloatArray, z: FloatArray, s: BoneShape) -> FloatArray:
    """x (mm, unit scale) of the patellar articular (posterior) surface at (y, z).

    Parameters
    ----------
    y, z : (n,) float
        Patella canonical frame, mm at unit scale.
    s : BoneShape
        The subject's bone shape (:func:`sample_shape`).

    Returns
    -------
    (n,) float
        x of the articular surface (mm, unit scale).
    """
    u = z - s.pat_ridge_z
    a = _soft_abs(u, 2.5)
    facet = (
        np.where(u >= 0, np.tan(np.radians(s.pat_lat_deg)), np.tan(np.radians(s.pat_med_deg))) * a
    )
    sag = (y - 2.0) ** 2 / (2.0 * s.pat_sagittal_radius)
    apex = 0.5 * np.clip(-0.35 * s.pat_half_height - y, 0.0, None) ** 1.5
    return -s.pat_ridge_depth + facet + sag + apex


def patella_sdf(P: FloatArray, s: BoneShape) -> FloatArray:
    """Field of the patella (negative inside), canonical frame, unit scale.

    Parameters
    ----------
    P : (n, 3) float
        Points, patella canonical frame (x anterior, y superior, z lateral), mm at unit scale.
    s : BoneShape
        The subject's bone shape (:func:`sample_shape`).

    Returns
    -------
    (n,) float
        Field value (about mm at unit scale; negative inside).
    """
    x, y, z = P[:, 0], P[:, 1], P[:, 2]
    # egg: narrower and thinner towards the inferior pole (apex)
    taper = 1.0 - 0.3 * _smoothstep(-y, 0.0, s.pat_half_height)
    ry = np.where(y < 0, s.pat_half_height * 1.05, s.pat_half_height)
    rx = np.where(x > 0, s.pat_anterior, s.pat_ridge_depth + 6.0)
    q = np.stack([x / rx, y / ry, z / (s.pat_half_width * taper)], axis=-1)
    k0 = np.linalg.norm(q, axis=-1)
    d_body = (k0 - 1.0) * np.minimum(rx, s.pat_half_width * taper)
    d_art = patella_articular_x(y, z, s) - x
    return _smax(d_body, d_art, 2.0)


PATELLA_BOUNDS = ((-20.0, 16.0), (-30.0, 28.0), (-28.0, 28.0))


# --------------------------------------------------------------------------------------------
# Meshing
# --------------------------------------------------------------------------------------------
def sdf_on_grid(
    sdf: SDF, bounds_mm: tuple[tuple[float, float], ...], scale: float, h: float
) -> tuple[FloatArray, FloatArray]:
    """``sdf`` in mm on a regular grid of spacing ``h`` covering ``bounds_mm * scale``.

    The grid is padded by two voxels and its faces are set to ``h`` ("outside"), so that every
    level set below ``h`` closes at the boundary.

    Parameters
    ----------
    sdf : callable
        ``sdf(points_unit_mm (n, 3)) -> (n,)``, negative inside, unit-scale canonical frame.
    bounds_mm : ((xmin, xmax), (ymin, ymax), (zmin, zmax))
        Unit-scale box containing the bone.
    scale : float
        Subject scale.
    h : float
        Voxel size (mm, scaled frame).

    Returns
    -------
    volume : (nx, ny, nz) float
        Field values (mm), scaled canonical frame.
    origin : (3,) float
        Position (mm) of voxel (0, 0, 0).
    """
    axes = [np.arange(lo * scale - 2 * h, hi * scale + 2.5 * h, h) for lo, hi in bounds_mm]
    X, Y, Z = np.meshgrid(*axes, indexing="ij")
    pts = np.stack([X.ravel(), Y.ravel(), Z.ravel()], axis=-1) / scale
    vol = (sdf(pts) * scale).reshape(X.shape)
    # pad with "outside" so the iso-surface closes at the grid boundary
    vol[0, :, :] = vol[-1, :, :] = h
    vol[:, 0, :] = vol[:, -1, :] = h
    vol[:, :, 0] = vol[:, :, -1] = h
    return vol, np.array([a[0] for a in axes])


def level_set_mesh(
    volume: FloatArray, origin: FloatArray, h: float, level: float
) -> trimesh.Trimesh:
    """The largest component of the ``level`` set of a gridded field, outward normals.

    Parameters
    ----------
    volume : (nx, ny, nz) float
        Field values (mm) on a grid of spacing ``h`` (mm) whose voxel (0, 0, 0) is at ``origin``
        (3,) mm, e.g. from :func:`sdf_on_grid`.
    level : float
        Iso-value (mm; 0 the surface, negative inside it).

    Returns
    -------
    trimesh.Trimesh
        Marching-cubes mesh in the grid's frame (mm), specks dropped.
    """
    from skimage.measure import marching_cubes

    verts, faces, _, _ = marching_cubes(volume, level, spacing=(h, h, h))
    mesh = trimesh.Trimesh(verts + origin, faces, process=True)
    parts = mesh.split(only_watertight=False)
    if len(parts) > 1:  # keep the bone, drop specks
        mesh = max(parts, key=lambda m: len(m.faces))
    if mesh.volume < 0:
        mesh.invert()
    return mesh


def mesh_from_sdf(
    sdf: SDF,
    bounds_mm: tuple[tuple[float, float], ...],
    scale: float,
    target_faces: int,
    *,
    min_faces: int = 5000,
    max_faces: int = 30000,
    voxel_mm: float | None = None,
) -> tuple[trimesh.Trimesh, float]:
    """Closed triangle mesh of the zero level set of ``sdf`` scaled by ``scale``.

    The field is evaluated on a regular grid covering ``bounds_mm * scale`` padded by two voxels
    (so the level set is closed). The voxel size is first estimated from a 3 mm pass, then set to
    ``h = 3 sqrt(F_3mm / target_faces)`` so the face count lands near ``target_faces``.

    Parameters
    ----------
    sdf : callable
        ``sdf(points_unit_mm (n, 3)) -> (n,)``, negative inside, unit-scale canonical frame.
    bounds_mm : ((xmin, xmax), (ymin, ymax), (zmin, zmax))
        Unit-scale box containing the bone.
    scale : float
        Subject scale; the mesh is in canonical mm at this scale.
    target_faces : int
        Face budget aimed at.
    min_faces, max_faces : int
        Accepted face counts (a mesh outside them raises).
    voxel_mm : float, optional
        Use this voxel size instead of the estimate (same grid as an earlier call).

    Returns
    -------
    mesh : trimesh.Trimesh
        Watertight, outward-oriented, in the scaled canonical frame (mm).
    voxel_mm : float
        The voxel size used.

    Raises
    ------
    RuntimeError
        If the mesh is not watertight or its face count is outside [min_faces, max_faces].
    """

    def run(h: float) -> trimesh.Trimesh:
        volume, origin = sdf_on_grid(sdf, bounds_mm, scale, h)
        return level_set_mesh(volume, origin, h, 0.0)

    if voxel_mm is None:
        coarse = run(3.0)
        h = 3.0 * float(np.sqrt(len(coarse.faces) / target_faces))
    else:
        h = float(voxel_mm)
    mesh = run(h)
    if not (mesh.is_watertight and mesh.is_winding_consistent):
        raise RuntimeError("synthetic bone mesh is not watertight; change the voxel size")
    if not min_faces <= len(mesh.faces) <= max_faces:
        raise RuntimeError(
            f"synthetic bone mesh has {len(mesh.faces)} faces, outside "
            f"[{min_faces}, {max_faces}]; change target_faces"
        )
    return mesh, h


def build_femur(shape: BoneShape, target_faces: int) -> trimesh.Trimesh:
    """Femur mesh, canonical frame scaled by ``shape.scale`` (mm).

    Parameters
    ----------
    shape : BoneShape
        The subject's bone shape (:func:`sample_shape`).
    target_faces : int
        Face budget aimed at (:func:`mesh_from_sdf`).

    Returns
    -------
    trimesh.Trimesh
        Closed mesh, femur canonical frame, mm.
    """
    return mesh_from_sdf(lambda p: femur_sdf(p, shape), FEMUR_BOUNDS, shape.scale, target_faces)[0]


def build_patella(shape: BoneShape, target_faces: int) -> trimesh.Trimesh:
    """Patella mesh, canonical frame scaled by ``shape.scale`` (mm).

    Parameters
    ----------
    shape : BoneShape
        The subject's bone shape (:func:`sample_shape`).
    target_faces : int
        Face budget aimed at (:func:`mesh_from_sdf`).

    Returns
    -------
    trimesh.Trimesh
        Closed mesh, patella canonical frame, mm.
    """
    return mesh_from_sdf(
        lambda p: patella_sdf(p, shape), PATELLA_BOUNDS, shape.scale, target_faces
    )[0]


def build_tibia(
    shape: BoneShape,
    tuberosity_unit: FloatArray,
    target_faces: int,
    *,
    voxel_mm: float | None = None,
) -> tuple[trimesh.Trimesh, float]:
    """Tibia mesh, canonical frame scaled by ``shape.scale`` (mm), and the voxel size used.

    Parameters
    ----------
    shape : BoneShape
        The subject's bone shape (:func:`sample_shape`).
    tuberosity_unit : (3,) float
        Tuberosity apex, unit-scale canonical mm.
    target_faces : int
        Face budget aimed at (:func:`mesh_from_sdf`).
    voxel_mm : float, optional
        Reuse a voxel size (the generator meshes the tibia twice on the same grid).

    Returns
    -------
    mesh : trimesh.Trimesh
        Closed mesh, tibia canonical frame, mm.
    voxel_mm : float
        The marching-cubes voxel size (mm).
    """
    return mesh_from_sdf(
        lambda p: tibia_sdf(p, shape, tuberosity_unit),
        TIBIA_BOUNDS,
        shape.scale,
        target_faces,
        voxel_mm=voxel_mm,
    )


# --------------------------------------------------------------------------------------------
# Landmarks (canonical frame, scaled mm)
# --------------------------------------------------------------------------------------------
def femur_landmarks(mesh: trimesh.Trimesh, shape: BoneShape) -> dict[str, FloatArray]:
    """Epicondyles = most medial / most lateral vertex of the distal femur (y < 30 mm, scaled);
    hip centre = analytic point on the mechanical (+y) axis.

    Parameters
    ----------
    mesh : trimesh.Trimesh
        The femur (:func:`build_femur`), canonical frame, mm.
    shape : BoneShape
        The subject's bone shape (:func:`sample_shape`).

    Returns
    -------
    dict of str to (3,) float
        ``medial_epicondyle``, ``lateral_epicondyle``, ``hip_centre``; canonical frame, mm.
    """
    v = mesh.vertices
    distal = v[v[:, 1] < 30.0 * shape.scale]
    med = distal[np.argmin(distal[:, 2])]
    lat = distal[np.argmax(distal[:, 2])]
    mid = 0.5 * (med + lat)
    hip = mid + np.array([0.0, shape.hip_distance * shape.scale, 0.0])
    return {"medial_epicondyle": med, "lateral_epicondyle": lat, "hip_centre": hip}


def patella_landmarks(mesh: trimesh.Trimesh, shape: BoneShape) -> dict[str, FloatArray]:
    """Outermost superior, inferior, medial, lateral vertices; ``tendon_origin`` = the inferior
    pole (apex) vertex.

    Parameters
    ----------
    mesh : trimesh.Trimesh
        The patella (:func:`build_patella`), canonical frame, mm.
    shape : BoneShape
        The subject's bone shape (:func:`sample_shape`).

    Returns
    -------
    dict of str to (3,) float
        ``superior``, ``inferior``, ``medial``, ``lateral``, ``tendon_origin``; canonical frame,
        mm.
    """
    v = mesh.vertices
    sup = v[np.argmax(v[:, 1])]
    inf = v[np.argmin(v[:, 1])]
    med = v[np.argmin(v[:, 2])]
    lat = v[np.argmax(v[:, 2])]
    return {
        "superior": sup,
        "inferior": inf,
        "medial": med,
        "lateral": lat,
        "tendon_origin": inf.copy(),
    }


def tibia_landmarks(
    mesh: trimesh.Trimesh, shape: BoneShape, tuberosity_unit: FloatArray
) -> dict[str, FloatArray]:
    """Condyle points = most medial / lateral vertex of the plateau rim (top 8 mm, scaled);
    ankle centre analytic on the shaft axis; tuberosity = the mesh vertex nearest the bump apex.

    Parameters
    ----------
    mesh : trimesh.Trimesh
        The tibia (:func:`build_tibia`), canonical frame, mm.
    shape : BoneShape
        The subject's bone shape (:func:`sample_shape`).
    tuberosity_unit : (3,) float
        Tuberosity apex, unit-scale canonical mm.

    Returns
    -------
    dict of str to (3,) float
        ``medial_condyle``, ``lateral_condyle``, ``ankle_centre``, ``tuberosity``; canonical
        frame, mm.
    """
    v = mesh.vertices
    top = v[v[:, 1] > -8.0 * shape.scale]  # the plateau rim
    med = top[np.argmin(top[:, 2])]
    lat = top[np.argmax(top[:, 2])]
    tub_target = np.asarray(tuberosity_unit, dtype=float) * shape.scale
    tub = v[np.argmin(np.linalg.norm(v - tub_target, axis=1))]
    ankle = np.array([1.0, -shape.ankle_distance, 1.0]) * shape.scale
    return {"medial_condyle": med, "lateral_condyle": lat, "ankle_centre": ankle, "tuberosity": tub}
