"""The study's six OpenSim models, derived from one scaled model (OpenSim imported lazily).

How a model is derived (documented in docs/gait.md): only joint frames move; every body keeps
its mass properties, display geometry, virtual markers, muscle path points and wrapping
surfaces where they are in that body's frame.

- hip_<s> (a CustomJoint, three rotations): the parent offset frame (in the pelvis) is moved to
  the hip centre in pelvis coordinates and the child offset frame (in the femur) to the same
  centre in femur coordinates; orientations are kept, so the hip angles keep their meaning.
- knee_<s> (a CustomJoint): the parent offset frame (in the femur) is moved to the knee centre,
  keeping the femur's orientation; the flexion rotation (``rotation1``) turns about the
  calibrated axis (femur coordinates, pointing to the subject's right, so that a negative
  knee angle is flexion as in gait2392); the child offset frame (in the tibia) is placed so that
  at zero knee angle the tibia sits in the femur as in the static trial. The hinge models (MB,
  HF, KF, HKF) have no translation; the sliding-knee models add the scaled model's own
  Yamaguchi-Zajac / Delp (1990) tibial translations (``translation1``, ``translation2``,
  femur axes) minus their value at zero, over the whole range (KF-D) or held constant beyond
  40 deg of flexion (KF-S, stance only; Pietersma 2014, section 2.4.2).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from scipy.spatial.transform import Rotation

from kneepipe.errors import KneepipeError

from .calibration import ModelMarkers, SideCalibration

SIDES = ("r", "l")


class OpenSimMissing(KneepipeError):
    """OpenSim is not installed (the gait command needs it)."""


def require_opensim() -> Any:
    """Import and return the ``opensim`` module, or raise :class:`OpenSimMissing` with the fix.

    Returns
    -------
    module
        ``opensim``, its logger set to warnings and no log file.

    Raises
    ------
    OpenSimMissing
        The opensim package is not installed (with the install command).
    """
    try:
        import opensim
    except ImportError as exc:  # pragma: no cover - depends on the environment
        raise OpenSimMissing(
            f"OpenSim is not installed ({exc}) -> pip install 'kneepipe[opensim]' "
            "(OpenSim 4.6, Python 3.11-3.13)"
        ) from None
    opensim.Logger.setLevelString("warn")  # not OpenSim's model summary at every IK run
    opensim.Logger.removeFileSink()  # no opensim.log in the current folder
    return opensim


@dataclass(frozen=True)
class ModelSpec:
    """One of the study's models.

    Attributes
    ----------
    name : str
        MB, HF, KF, HKF, KF-D or KF-S.
    hip : str
        ``mb`` or a functional hip method (``sphere``, ``score``).
    knee : str
        ``mb`` or a functional knee method (``helical``, ``sara``).
    translation : str
        ``none`` (hinge), ``delp`` (whole range) or ``stance`` (constant beyond
        ``stance_limit_deg``).
    reference : str or None
        The model it is compared with in the tables (MB for HF, KF, HKF; KF for KF-D, KF-S).
    """

    name: str
    hip: str
    knee: str
    translation: str = "none"
    reference: str | None = None
    stance_limit_deg: float = 40.0


def study_models(hip_fc: str = "sphere", knee_fc: str = "helical") -> list[ModelSpec]:
    """The six models of Pietersma (2014), Table 1 and section 2.4.2.

    Parameters
    ----------
    hip_fc : str
        Functional hip-centre method of the HF and HKF models.
    knee_fc : str
        Functional knee-axis method of the KF, HKF, KF-D and KF-S models.

    Returns
    -------
    list of ModelSpec
        MB, HF, KF, HKF, KF-D, KF-S (hip and knee sources, knee translation, reference model).
    """
    return [
        ModelSpec("MB", "mb", "mb"),
        ModelSpec("HF", hip_fc, "mb", reference="MB"),
        ModelSpec("KF", "mb", knee_fc, reference="MB"),
        ModelSpec("HKF", hip_fc, knee_fc, reference="MB"),
        ModelSpec("KF-D", "mb", knee_fc, "delp", reference="KF"),
        ModelSpec("KF-S", "mb", knee_fc, "stance", reference="KF"),
    ]


def load_model(path: str | Path) -> Any:
    """Load an .osim model (OpenSim's own warnings about missing display meshes are harmless).

    Parameters
    ----------
    path : str or Path
        An ``.osim`` file.

    Returns
    -------
    opensim.Model
        The loaded model after ``initSystem``.

    Raises
    ------
    InputError
        The file is missing or OpenSim cannot load it.
    OpenSimMissing
        The opensim package is not installed.
    """
    osim = require_opensim()
    from kneepipe.errors import InputError

    path = Path(path)
    if not path.is_file():
        raise InputError(path, "model file not found", "check gait.model in the config")
    try:
        osim.Logger.setLevelString("error")  # not a warning per missing display mesh (.vtp)
        try:
            model = osim.Model(str(path))
        finally:
            osim.Logger.setLevelString("warn")
        model.initSystem()
    except Exception as exc:  # OpenSim raises RuntimeError subclasses
        raise InputError(path, f"OpenSim cannot load it ({exc})", "check the .osim file") from None
    return model


def model_markers(model: Any) -> ModelMarkers:
    """The model's virtual markers: name -> (body name, location in the body, m).

    Parameters
    ----------
    model : opensim.Model
        A loaded model.

    Returns
    -------
    ModelMarkers
        Marker name -> (parent body name, (3,) location in that body, m), and the model's file.
    """
    ms = model.getMarkerSet()
    out = {}
    for i in range(ms.getSize()):
        mk = ms.get(i)
        body = mk.getParentFrameName().rsplit("/", 1)[-1]
        loc = mk.get_location()
        out[mk.getName()] = (body, np.array([loc.get(0), loc.get(1), loc.get(2)]))
    source = model.getInputFileName()
    return ModelMarkers(out, Path(source) if source else None)


def _vec3(osim: Any, v: np.ndarray) -> Any:
    return osim.Vec3(float(v[0]), float(v[1]), float(v[2]))


def _xyz_body_fixed(R: np.ndarray) -> np.ndarray:
    """OpenSim offset-frame orientation: body-fixed X-Y-Z Euler angles (rad) of R."""
    return Rotation.from_matrix(R).as_euler("XYZ")


def knee_translation_curves(
    model: Any, side: str, angles_rad: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """The scaled model's own knee translations (m, femur axes) at the given knee angles.

    Returns the x (anterior) and y (superior) translations of the tibia origin in the femur
    frame, as gait2392's ``knee_<s>`` ``translation1`` and ``translation2`` functions give them
    (SimmSpline x scale factor), evaluated by OpenSim.

    Parameters
    ----------
    model : opensim.Model
        A gait2392-type model (scaled).
    side : str
        ``r`` or ``l``.
    angles_rad : (n,) float
        Values of ``knee_angle_<s>`` (rad; negative in flexion).

    Returns
    -------
    tx_m, ty_m : (n,) float
        Anterior and superior translation of the tibia origin in the femur frame (m).
    """
    osim = require_opensim()
    st = osim.CustomJoint.safeDownCast(
        model.getJointSet().get(f"knee_{side}")
    ).getSpatialTransform()
    out = []
    for axis in (3, 4):
        f = st.getTransformAxis(axis).get_function()
        out.append(np.array([f.calcValue(osim.Vector(1, float(a))) for a in angles_rad]))
    return out[0], out[1]


def _simm_spline(osim: Any, x: np.ndarray, y: np.ndarray) -> Any:
    f = osim.SimmSpline()
    for xi, yi in zip(x, y, strict=True):
        f.addPoint(float(xi), float(yi))
    return f


@dataclass(frozen=True)
class KneeCoupling:
    """Coupled knee motions as functions of flexion, added to the hinge about the calibrated axis.

    The interface through which any knee model (the Delp curves of gait2392, or a subject's own
    calibrated kneepipe TF model once it is exported as curves) enters the gait study.

    Attributes
    ----------
    flexion_deg : (k,) float
        Increasing knee flexion (deg, positive = flexion; OpenSim's knee angle is its negative).
    translation_m : (k, 3) float
        Translation of the tibia's joint frame in the femur's joint frame (femur axes: x
        anterior, y superior, z right; m), relative to zero flexion (0 there).
    rotation_deg : (k, 2) float or None
        Extra rotations about the femur-frame y (first) and x axes (deg, right-handed), applied
        after the flexion rotation as OpenSim's CustomJoint ``rotation2`` and ``rotation3``;
        None for none (gait2392's knee has none).
    source : str
        Where the curves come from (written into the derived model's name and the docs).
    """

    flexion_deg: np.ndarray
    translation_m: np.ndarray
    rotation_deg: np.ndarray | None = None
    source: str = ""

    def __post_init__(self) -> None:
        f = np.asarray(self.flexion_deg, dtype=float)
        t = np.asarray(self.translation_m, dtype=float)
        if f.ndim != 1 or len(f) < 3 or np.any(np.diff(f) <= 0):
            raise ValueError("flexion_deg must be increasing with at least 3 values")
        if t.shape != (len(f), 3):
            raise ValueError(f"translation_m must have shape ({len(f)}, 3), got {t.shape}")
        if self.rotation_deg is not None and np.shape(self.rotation_deg) != (len(f), 2):
            raise ValueError(f"rotation_deg must have shape ({len(f)}, 2)")


def delp_coupling(base: Any, side: str, held_beyond_deg: float | None = None) -> KneeCoupling:
    """The scaled model's own Yamaguchi-Zajac / Delp (1990) knee translations as a coupling,
    minus their value at zero flexion; ``held_beyond_deg`` holds them constant beyond that
    flexion (KF-S: translation in stance only, Pietersma 2014 section 2.4.2).

    Parameters
    ----------
    base : opensim.Model
        The scaled gait2392-type model.
    side : str
        ``r`` or ``l``.
    held_beyond_deg : float, optional
        Flexion (deg) beyond which the translations are held.

    Returns
    -------
    KneeCoupling
        Flexion -10 to 120 deg in 2.5 deg steps; translations (m) with ``t_z = 0``; no extra
        rotations.
    """
    flexion = np.arange(-10.0, 120.0 + 1e-9, 2.5)
    tx, ty = knee_translation_curves(base, side, np.radians(-flexion))
    tx0, ty0 = knee_translation_curves(base, side, np.zeros(1))
    if held_beyond_deg is not None:
        hx, hy = knee_translation_curves(base, side, np.radians([-held_beyond_deg]))
        beyond = flexion > held_beyond_deg
        tx = np.where(beyond, hx[0], tx)
        ty = np.where(beyond, hy[0], ty)
    trans = np.column_stack([tx - tx0[0], ty - ty0[0], np.zeros_like(tx)])
    what = "Delp 1990 (gait2392 scaled)" + (
        f", held beyond {held_beyond_deg:g} deg" if held_beyond_deg is not None else ""
    )
    return KneeCoupling(flexion, trans, None, what)


def _apply_coupling(osim: Any, st: Any, coordinate: str, coupling: KneeCoupling | None) -> None:
    names = osim.ArrayStr()
    names.append(coordinate)
    if coupling is None:
        for i in (1, 2, 3, 4, 5):
            st.updTransformAxis(i).set_function(osim.Constant(0.0))
        return
    angle = np.radians(-np.asarray(coupling.flexion_deg, dtype=float))[::-1]  # increasing
    trans = np.asarray(coupling.translation_m, dtype=float)[::-1]
    for i in range(3):
        ax = st.updTransformAxis(3 + i)
        ax.setCoordinateNames(names)
        ax.set_function(_simm_spline(osim, angle, trans[:, i]))
    for i in range(2):
        ax = st.updTransformAxis(1 + i)
        if coupling.rotation_deg is None:
            ax.set_function(osim.Constant(0.0))
        else:
            rot = np.radians(np.asarray(coupling.rotation_deg, dtype=float))[::-1]
            ax.setCoordinateNames(names)
            ax.set_function(_simm_spline(osim, angle, rot[:, i]))


def derive_model(
    base: Any,
    spec: ModelSpec,
    cals: dict[str, SideCalibration],
    couplings: dict[str, KneeCoupling] | None = None,
) -> Any:
    """A copy of ``base`` with the hip and knee joints of each calibrated side moved (see the
    module docstring).

    Parameters
    ----------
    base : opensim.Model
    spec : ModelSpec
        ``translation``: ``none`` (hinge), ``delp``, ``stance`` (built from ``base``'s own knee
        curves) or ``coupling`` (``couplings[side]``, e.g. a subject's own knee model).
    cals : dict
        side (``r``, ``l``) -> its calibration.
    couplings : dict, optional
        side -> :class:`KneeCoupling`, for ``translation="coupling"``.

    Returns
    -------
    opensim.Model
        The derived model, named ``<base name>_<spec.name>``, after ``initSystem``.

    Raises
    ------
    ValueError
        An unknown ``spec.translation``, or ``coupling`` without a coupling for a side.
    """
    osim = require_opensim()
    model = osim.Model(base)  # deep copy
    model.setName(f"{base.getName()}_{spec.name}")
    for side, cal in cals.items():
        # hip: move the joint frames to the centre, keep their orientation
        hip = model.updJointSet().get(f"hip_{side}")
        hip.upd_frames(0).set_translation(_vec3(osim, cal.hip_in_pelvis_m(spec.hip)))
        hip.upd_frames(1).set_translation(_vec3(osim, cal.hip_in_femur_m(spec.hip)))
        # knee: parent frame at the centre (femur orientation), rotation about the axis
        knee = osim.CustomJoint.safeDownCast(model.updJointSet().get(f"knee_{side}"))
        c_f = cal.knee_centre_in_femur_m(spec.knee)
        a_f = cal.knee_axis_in_femur(spec.knee)
        a_f = a_f / np.linalg.norm(a_f)
        T_femur_P = np.eye(4)
        T_femur_P[:3, 3] = c_f
        T_tibia_C = np.linalg.inv(cal.T_femur_tibia_static()) @ T_femur_P
        knee.upd_frames(0).set_translation(_vec3(osim, c_f))
        knee.upd_frames(0).set_orientation(osim.Vec3(0.0, 0.0, 0.0))
        knee.upd_frames(1).set_translation(_vec3(osim, T_tibia_C[:3, 3]))
        knee.upd_frames(1).set_orientation(_vec3(osim, _xyz_body_fixed(T_tibia_C[:3, :3])))
        st = knee.updSpatialTransform()
        st.updTransformAxis(0).setAxis(_vec3(osim, a_f))
        if spec.translation == "none":
            coupling = None
        elif spec.translation == "delp":
            coupling = delp_coupling(base, side)
        elif spec.translation == "stance":
            coupling = delp_coupling(base, side, spec.stance_limit_deg)
        elif spec.translation == "coupling":
            if not couplings or side not in couplings:
                raise ValueError(f"model {spec.name} needs a KneeCoupling for side {side}")
            coupling = couplings[side]
        else:
            raise ValueError(f"unknown translation {spec.translation!r}")
        _apply_coupling(osim, st, f"knee_angle_{side}", coupling)
    model.finalizeConnections()
    model.initSystem()
    return model
