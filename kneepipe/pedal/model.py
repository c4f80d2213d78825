"""The recumbent pedaling model, built from the user's gait2392 (OpenSim imported lazily).

Companion paper 001 (Mathers' knee-model study; docs/pedal.md) adapted an upright pedaling
model to recumbent pedaling: pelvis fixed, hips and ankles revolute, each foot fixed to a pedal
that turns on the crank, 78 muscles (39 per leg) of a walking model, a crank load. What
:func:`build_pedal_model` does to a copy of gait2392 (every body keeps its mass properties and
every muscle its path points, wrapping and parameters):

- ``ground_pelvis`` becomes a weld: the pelvis reclined by ``seat.pelvis_recline_deg`` about the
  ground z axis (the rider faces +x, y up, z to the right), with the right hip centre at
  ``-seat.crank_from_hip_m`` from the crank centre (the ground origin); ``back`` (torso),
  ``subtalar`` and ``mtp`` become welds at zero.
- ``hip_<s>`` becomes a one-coordinate CustomJoint (``hip_flexion_<s>`` about the same axis and
  frames; adduction and rotation removed): the paper's revolute hip.
- ``ankle_<s>`` is kept (gait2392's is a revolute about an oblique talocrural axis).
- ``knee_<s>`` gets the chosen tibiofemoral model (:data:`KNEE_MODELS`) through its offset frames
  and translation functions only (:func:`set_knee`); the coordinate ``knee_angle_<s>`` (negative
  in flexion) and every muscle are untouched.
- a ``pedal_<s>`` body (``pedal_mass_kg``) is welded to ``calcn_<s>`` at the spindle
  (``seat.spindle_in_calcn_m``, default gait2392's metatarsophalangeal joint centre);
- a ``crank`` body on a PinJoint ``crank`` at the ground origin: coordinate ``crank_angle``
  (rad, 0 = right crank arm vertical up, positive in the pedaling direction: the right pedal
  moves forward (+x) over the top); its inertia is the crank load's equivalent inertia;
- the closed chains: a PointOnLineConstraint per side keeps the pedal's spindle point on the
  crank's spindle axis (a line along z through the crank pin at ``crank_length_m``, the left
  one opposite): the pedal turns freely on the crank and may slide along the spindle axis
  (2 constraint equations per side; the leg's sagittal chain has no redundant constraint).
- the crank load (:class:`CrankLoad`): a SpringGeneralizedForce on ``crank_angle`` with zero
  stiffness and viscosity ``c = P / omega^2``, so that at the cadence the resistive torque is
  ``P / omega`` and the mean dissipated power over a steady cycle is the work rate ``P``.
- muscles: the 39 per leg of :data:`LEG_MUSCLES` (gait2392's 43 leg muscles minus the four long
  toe muscles, as the toes are welded); the trunk muscles are removed.
"""

from __future__ import annotations

import tempfile
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..gait.osim_models import require_opensim
from ..models.coupled import sd_variant
from ..models.fourbar import DEFAULT_FOURBAR, FourBarGeometry, fourbar_translation_curves

SIDES = ("r", "l")
#: gait2392 leg muscles kept per side (names without ``_<side>``): 39 of its 43, without the
#: long toe flexors and extensors (flex_dig, flex_hal, ext_dig, ext_hal).
LEG_MUSCLES = (
    "glut_med1", "glut_med2", "glut_med3", "glut_min1", "glut_min2", "glut_min3", "semimem",
    "semiten", "bifemlh", "bifemsh", "sar", "add_long", "add_brev", "add_mag1", "add_mag2",
    "add_mag3", "tfl", "pect", "grac", "glut_max1", "glut_max2", "glut_max3", "iliacus",
    "psoas", "quad_fem", "gem", "peri", "rect_fem", "vas_med", "vas_int", "vas_lat", "med_gas",
    "lat_gas", "soleus", "tib_post", "tib_ant", "per_brev", "per_long", "per_tert",
)  # fmt: skip
#: The tibiofemoral models of the study.
KNEE_MODELS = ("contact", "fourbar", "pin")
#: The generic gait2392 femoral epicondyle midpoint in femur_<s> (m): the mean of R.Knee.Lat
#: (0, -0.404, 0.05) and R.Knee.Med (0, -0.404, -0.05) of gait2392_Scale_MarkerSet.xml.
EPICONDYLE_MIDPOINT_M = (0.0, -0.404, 0.0)
CRANK = "crank"
CRANK_COORDINATE = "crank_angle"
WELDED = ("ground_pelvis", "back", "subtalar_r", "subtalar_l", "mtp_r", "mtp_l")


@dataclass(frozen=True)
class SeatGeometry:
    """Where the rider sits relative to the crank (ground frame: x forward, y up, z right).

    The companion paper gives none of these numbers (its recumbent geometry is that of its ref.
    [30]); the defaults are documented choices (docs/pedal.md): the crank centre level with
    the hip, 0.72 m in front of it, the pelvis reclined 35 deg, a standard 170 mm crank; with
    gait2392's segments and the default pedal profile the knee then flexes 28-122 deg, the hip
    62-119 deg and the ankle stays within -3..14 deg over the cycle.

    Attributes
    ----------
    crank_from_hip_m : (2,) float
        Crank centre minus right hip centre (m, ground x, y).
    pelvis_recline_deg : float
        Pelvis rotation about ground z from gait2392's upright pose (deg, positive = reclined,
        the anterior axis turned upwards).
    crank_length_m : float
        Crank arm length (m).
    spindle_in_calcn_m : (3,) float or None
        The pedal spindle in calcn_<s> (m); None = gait2392's mtp joint centre.
    pedal_mass_kg : float
        Mass of each pedal body (at the spindle).
    """

    crank_from_hip_m: tuple[float, float] = (0.72, 0.0)
    pelvis_recline_deg: float = 35.0
    crank_length_m: float = 0.170
    spindle_in_calcn_m: tuple[float, float, float] | None = None
    pedal_mass_kg: float = 0.1


@dataclass(frozen=True)
class CrankLoad:
    """The crank load: an equivalent inertia and a resistive (viscous) torque about the crank axis.

    Attributes
    ----------
    power_w : float
        Work rate at the cadence (W); the paper's data: 250 W.
    cadence_rpm : float
        Crank cadence (rev/min); the paper's data: 90 rpm.
    inertia_kg_m2 : float
        Equivalent inertia of the load about the crank axis (kg m^2). Not given by the paper;
        with a prescribed constant cadence it does no work (zero crank acceleration).
    """

    power_w: float = 250.0
    cadence_rpm: float = 90.0
    inertia_kg_m2: float = 1.0

    @property
    def omega_rad_s(self) -> float:
        """Crank angular velocity at the cadence (rad/s)."""
        return self.cadence_rpm * 2.0 * np.pi / 60.0

    @property
    def viscosity(self) -> float:
        """Resistive torque per crank angular velocity (N m s/rad): ``P / omega^2``."""
        return self.power_w / self.omega_rad_s**2

    @property
    def period_s(self) -> float:
        """Duration of one crank revolution (s)."""
        return 60.0 / self.cadence_rpm


@dataclass(frozen=True)
class KneeSpec:
    """One tibiofemoral model for :func:`set_knee`.

    Attributes
    ----------
    kind : str
        ``contact`` (gait2392's Yamaguchi-Zajac / Delp translations, as in the file), ``pin``
        (a revolute about the epicondylar axis, no translation) or ``fourbar``
        (:mod:`kneepipe.models.fourbar`), or ``coupling`` (``translation_m`` given).
    centre_in_femur_m : (3,) float
        Pin axis / four-bar knee-frame origin in femur_<s> (m); default the gait2392
        epicondyle midpoint.
    fourbar : FourBarGeometry
    coupling_sd : float
        For ``contact``: ``k`` of the +/-k SD variant of its translation curves
        (:func:`kneepipe.models.coupled.sd_variant`, the 001 paper's sensitivity study); 0 =
        the curves as in the file.
    flexion_deg : (k,) float, optional
        For ``coupling``: increasing knee flexion (deg).
    translation_m : (k, 2) float, optional
        For ``coupling``: tibial translation of the knee frame (m, femur axes), 0 at 0 deg.
    """

    kind: str = "contact"
    centre_in_femur_m: tuple[float, float, float] = EPICONDYLE_MIDPOINT_M
    fourbar: FourBarGeometry = DEFAULT_FOURBAR
    coupling_sd: float = 0.0
    flexion_deg: tuple[float, ...] | None = None
    translation_m: tuple[tuple[float, float], ...] | None = field(default=None, repr=False)

    def __post_init__(self) -> None:
        if self.kind not in (*KNEE_MODELS, "coupling"):
            raise ValueError(f"unknown knee model {self.kind!r}; use one of {KNEE_MODELS}")
        if self.kind == "coupling" and (self.flexion_deg is None or self.translation_m is None):
            raise ValueError("a coupling knee needs flexion_deg and translation_m")
        if self.coupling_sd and self.kind != "contact":
            raise ValueError("coupling_sd varies the contact knee's curves only")


def _vec3(osim: Any, v: Any) -> Any:
    v = np.asarray(v, dtype=float).ravel()
    return osim.Vec3(float(v[0]), float(v[1]), float(v[2]))


def _np3(v: Any) -> np.ndarray:
    return np.array([v.get(0), v.get(1), v.get(2)])


def _pelvis_pose(model: Any, seat: SeatGeometry) -> tuple[np.ndarray, float]:
    """(pelvis origin in ground (3,) m, recline rad): right hip centre at -crank_from_hip_m."""
    hip = model.getJointSet().get("hip_r")
    hip_in_pelvis = _np3(hip.get_frames(0).get_translation())
    a = np.radians(seat.pelvis_recline_deg)
    Rz = np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]])
    hip_g = np.array([-seat.crank_from_hip_m[0], -seat.crank_from_hip_m[1], hip_in_pelvis[2]])
    origin = hip_g - Rz @ hip_in_pelvis
    origin[2] = 0.0
    return origin, float(a)


def _to_weld(joint: ET.Element) -> None:
    """Turn a CustomJoint element into a WeldJoint at its offset frames (coordinates at 0)."""
    joint.tag = "WeldJoint"
    for child in list(joint):
        if child.tag in ("coordinates", "SpatialTransform"):
            joint.remove(child)


def _set_offset(
    joint: ET.Element, frame: str, translation: np.ndarray, orientation: np.ndarray
) -> None:
    for f in joint.iter("PhysicalOffsetFrame"):
        if f.get("name") == frame:
            f.find("translation").text = " ".join(repr(float(v)) for v in translation)
            f.find("orientation").text = " ".join(repr(float(v)) for v in orientation)
            return
    raise ValueError(f"no offset frame {frame} in joint {joint.get('name')}")


def _revolute_hip(joint: ET.Element, side: str) -> None:
    """Keep hip_flexion_<side> only: the adduction and rotation axes become constant 0."""
    gone = {f"hip_adduction_{side}", f"hip_rotation_{side}"}
    coords = joint.find("coordinates")
    for c in list(coords):
        if c.get("name") in gone:
            coords.remove(c)
    for ax in joint.iter("TransformAxis"):
        names = ax.find("coordinates")
        if names is not None and (names.text or "").strip() in gone:
            names.text = ""
            for child in list(ax):
                if child.get("name") == "function":
                    ax.remove(child)
            const = ET.SubElement(ax, "Constant", name="function")
            ET.SubElement(const, "value").text = "0"


def _remove_muscles(root: ET.Element, keep: set[str]) -> None:
    for objects in root.iter("objects"):
        for el in list(objects):
            if el.tag.endswith("Muscle") and el.get("name") not in keep:
                objects.remove(el)


def _restructured(osim: Any, base: Any, seat: SeatGeometry, keep: set[str]) -> Any:
    """A copy of ``base`` with the welds, revolute hips and muscle subset, edited as XML (OpenSim
    offers no safe in-place removal of joints from Python)."""
    origin, recline = _pelvis_pose(base, seat)
    with tempfile.TemporaryDirectory() as tmp:
        src = Path(tmp) / "base.osim"
        if not base.printToXML(str(src)):
            raise OSError("OpenSim could not write the base model")
        tree = ET.parse(src)
        root = tree.getroot()
        for joint in list(root.iter("CustomJoint")):
            name = joint.get("name", "")
            if name == "ground_pelvis":
                _set_offset(joint, "ground_offset", origin, np.array([0.0, 0.0, recline]))
                _set_offset(joint, "pelvis_offset", np.zeros(3), np.zeros(3))
            if name in WELDED:
                _to_weld(joint)
            elif name in ("hip_r", "hip_l"):
                _revolute_hip(joint, name[-1])
        _remove_muscles(root, keep)
        tree.write(src, encoding="UTF-8", xml_declaration=True)
        model = osim.Model(str(src))
    model.initSystem()
    return model


def _simm_spline(osim: Any, x: np.ndarray, y: np.ndarray) -> Any:
    f = osim.SimmSpline()
    for xi, yi in zip(x, y, strict=True):
        f.addPoint(float(xi), float(yi))
    return f


def contact_translation_at_zero(model: Any, side: str) -> np.ndarray:
    """(3,) m: the contact (gait2392) knee's tibia origin in femur_<side> at knee_angle 0.

    Parameters
    ----------
    model : opensim.Model
        A gait2392-type model whose ``knee_<side>`` is still the contact knee.
    side : str
        ``r`` or ``l``.

    Returns
    -------
    (3,) float
        Translation functions 1-3 of the knee at ``knee_angle_<side> = 0`` (m, femur axes).
    """
    osim = require_opensim()
    st = osim.CustomJoint.safeDownCast(
        model.getJointSet().get(f"knee_{side}")
    ).getSpatialTransform()
    zero = osim.Vector(1, 0.0)
    return np.array([st.getTransformAxis(3 + i).get_function().calcValue(zero) for i in range(3)])


#: Knee flexion (deg) of the spline knots of every knee model's translation functions.
KNOT_FLEXION_DEG = np.arange(-10.0, 150.0 + 1e-9, 2.5)


def knee_translations(knee: KneeSpec, flexion_deg: np.ndarray) -> np.ndarray:
    """(n, 2) m: the pin / four-bar / coupling knee-frame translation (femur axes).

    Parameters
    ----------
    knee : KneeSpec
        A ``pin``, ``fourbar`` or ``coupling`` knee.
    flexion_deg : (n,) float
        Knee flexion (deg, positive = flexion).

    Returns
    -------
    (n, 2) float
        Anterior and superior translations (m): zeros for the pin, the four-bar curves, or the
        coupling table interpolated linearly (held at its ends).
    """
    if knee.kind == "pin":
        return np.zeros((len(flexion_deg), 2))
    if knee.kind == "fourbar":
        return fourbar_translation_curves(knee.fourbar, flexion_deg)
    f = np.asarray(knee.flexion_deg, dtype=float)
    t = np.asarray(knee.translation_m, dtype=float)
    return np.column_stack([np.interp(flexion_deg, f, t[:, i]) for i in range(2)])


def set_knee(model: Any, side: str, knee: KneeSpec) -> None:
    """Give ``knee_<side>`` (a gait2392 knee, still the contact model) the model ``knee``.

    Only the joint's offset frames and translation functions change. For ``pin``,
    ``fourbar`` and ``coupling`` the parent offset frame moves to ``knee.centre_in_femur_m``
    and the child offset frame to the tibia point that the contact model puts there at 0 deg,
    so at full extension the tibia sits where the contact model has it; ``translation1`` and
    ``translation2`` become the model's translation (a constant 0 for the pin, so the tibia
    turns about the epicondylar axis).

    Parameters
    ----------
    model : opensim.Model
        The model, changed in place.
    side : str
        ``r`` or ``l`` (the left knee's centre is mirrored, z -> -z).
    knee : KneeSpec
        The knee model.
    """
    if knee.kind == "contact":
        if knee.coupling_sd:
            _vary_contact_curves(model, side, knee.coupling_sd)
        return
    osim = require_opensim()
    joint = osim.CustomJoint.safeDownCast(model.updJointSet().get(f"knee_{side}"))
    centre = np.asarray(knee.centre_in_femur_m, dtype=float)
    if side == "l":
        centre = centre * np.array([1.0, 1.0, -1.0])
    t0 = contact_translation_at_zero(model, side)
    joint.upd_frames(0).set_translation(_vec3(osim, centre))
    joint.upd_frames(1).set_translation(_vec3(osim, centre - t0))
    st = joint.updSpatialTransform()
    flexion = KNOT_FLEXION_DEG
    trans = knee_translations(knee, flexion)
    q = np.radians(-flexion)[::-1]  # knee_angle, increasing
    names = osim.ArrayStr()
    names.append(f"knee_angle_{side}")
    for i in range(2):
        ax = st.updTransformAxis(3 + i)
        if knee.kind == "pin":
            ax.set_function(osim.Constant(0.0))
        else:
            ax.setCoordinateNames(names)
            ax.set_function(_simm_spline(osim, q, trans[::-1, i]))
    st.updTransformAxis(5).set_function(osim.Constant(0.0))


def _vary_contact_curves(model: Any, side: str, k: float) -> None:
    """Replace the contact knee's translation1/2 functions by their +/-k SD variants, sampled
    from the file's own functions at :data:`KNOT_FLEXION_DEG`."""
    osim = require_opensim()
    joint = osim.CustomJoint.safeDownCast(model.updJointSet().get(f"knee_{side}"))
    st = joint.updSpatialTransform()
    q = np.radians(-KNOT_FLEXION_DEG)[::-1]  # knee_angle, increasing
    for i in range(2):
        ax = st.updTransformAxis(3 + i)
        f = ax.get_function()
        c = np.array([f.calcValue(osim.Vector(1, float(x))) for x in q])
        c0 = f.calcValue(osim.Vector(1, 0.0))
        ax.set_function(_simm_spline(osim, q, sd_variant(c, c0, k)))


def spindle_in_calcn(model: Any, seat: SeatGeometry, side: str) -> np.ndarray:
    """(3,) m: the pedal spindle in calcn_<side>.

    Parameters
    ----------
    model : opensim.Model
        A gait2392-type model.
    seat : SeatGeometry
        Its ``spindle_in_calcn_m`` (right side) when given.
    side : str
        ``r`` or ``l`` (the left point mirrored, z -> -z).

    Returns
    -------
    (3,) float
        The spindle in calcn_<side> (m): ``seat.spindle_in_calcn_m``, else the translation of
        the ``mtp_<side>`` joint's parent offset frame (the MTP joint centre).
    """
    if seat.spindle_in_calcn_m is not None:
        p = np.asarray(seat.spindle_in_calcn_m, dtype=float)
        return p * np.array([1.0, 1.0, -1.0]) if side == "l" else p
    return _np3(model.getJointSet().get(f"mtp_{side}").get_frames(0).get_translation())


def _add_crank(osim: Any, model: Any, seat: SeatGeometry, load: CrankLoad) -> None:
    inertia = osim.Inertia(0.01, 0.01, load.inertia_kg_m2, 0.0, 0.0, 0.0)
    crank = osim.Body(CRANK, 1.0, osim.Vec3(0.0, 0.0, 0.0), inertia)
    model.addBody(crank)
    flip = osim.Vec3(np.pi, 0.0, 0.0)  # pin about -z: positive = pedaling direction
    pin = osim.PinJoint(
        CRANK,
        model.getGround(),
        osim.Vec3(0.0, 0.0, 0.0),
        flip,
        crank,
        osim.Vec3(0.0, 0.0, 0.0),
        flip,
    )
    coord = pin.upd_coordinates(0)
    coord.setName(CRANK_COORDINATE)
    coord.setRangeMin(-100.0)
    coord.setRangeMax(100.0)
    model.addJoint(pin)
    load_force = osim.SpringGeneralizedForce(CRANK_COORDINATE)
    load_force.setName("crank_load")
    load_force.setStiffness(0.0)
    load_force.setRestLength(0.0)
    load_force.setViscosity(load.viscosity)
    model.addForce(load_force)


def _add_pedal(osim: Any, model: Any, seat: SeatGeometry, side: str) -> None:
    calcn = model.getBodySet().get(f"calcn_{side}")
    spindle = spindle_in_calcn(model, seat, side)
    m = seat.pedal_mass_kg
    pedal = osim.Body(
        f"pedal_{side}",
        m,
        osim.Vec3(0.0, 0.0, 0.0),
        osim.Inertia(m * 1e-3, m * 1e-3, m * 1e-3, 0.0, 0.0, 0.0),
    )
    model.addBody(pedal)
    zero = osim.Vec3(0.0, 0.0, 0.0)
    model.addJoint(
        osim.WeldJoint(f"foot_pedal_{side}", calcn, _vec3(osim, spindle), zero, pedal, zero, zero)
    )
    crank = model.getBodySet().get(CRANK)
    arm = seat.crank_length_m * (1.0 if side == "r" else -1.0)
    con = osim.PointOnLineConstraint(
        crank, osim.Vec3(0.0, 0.0, 1.0), osim.Vec3(0.0, arm, 0.0), pedal, zero
    )
    con.setName(f"pedal_on_crank_{side}")
    model.addConstraint(con)


def build_pedal_model(
    base: Any,
    knee: KneeSpec | None = None,
    seat: SeatGeometry | None = None,
    load: CrankLoad | None = None,
    muscles: tuple[str, ...] = LEG_MUSCLES,
) -> Any:
    """The pedaling model (see the module docstring) from a gait2392-type ``base``.

    Parameters
    ----------
    base : opensim.Model
        gait2392 or a scaled copy (not changed).
    knee : KneeSpec, optional
        The tibiofemoral model, both sides (default ``contact``).
    seat : SeatGeometry, optional
    load : CrankLoad, optional
    muscles : tuple of str
        Muscle names without the side suffix, kept on both sides.

    Returns
    -------
    opensim.Model
        Finalised and ``initSystem``-ed; its default state is NOT assembled on the crank (use
        :func:`kneepipe.pedal.kinematics.assemble_cycle`).
    """
    osim = require_opensim()
    knee = knee or KneeSpec()
    seat = seat or SeatGeometry()
    load = load or CrankLoad()
    osim.Logger.setLevelString("error")
    try:
        keep = {f"{m}_{s}" for m in muscles for s in SIDES}
        model = _restructured(osim, base, seat, keep)
        model.setName(f"{base.getName()}_pedal_{knee.kind}")
        _add_crank(osim, model, seat, load)
        for side in SIDES:
            set_knee(model, side, knee)
            _add_pedal(osim, model, seat, side)
        model.finalizeConnections()
        model.initSystem()
    finally:
        osim.Logger.setLevelString("warn")
    return model
