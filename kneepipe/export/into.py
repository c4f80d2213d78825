"""The subject's knee in a generic full-body OpenSim model (``kneepipe export --into``;
OpenSim imported lazily; docs/export.md, "Into a full-body model").

Only gait2392-type models are supported: a CustomJoint ``knee_r`` femur_r -> tibia_r on the
coordinate ``knee_angle_r`` (negative in flexion) and no patella body (gait2392, gait2354 and
their scaled versions; Rajagopal 2016's ``walker_knee_r`` with its own patella is refused).

What is done (every approximation is listed in docs/export.md):

- ``knee_r`` keeps its name, bodies and coordinate ``knee_angle_r`` (= minus kneepipe's TF
  flexion, rad), so every muscle path point, coupler and IK set-up that refers to it still
  works; its six functions become the subject model's (:mod:`kneepipe.export.tables`).
- The femur ACS is placed in ``femur_r`` at the generic knee's tibia origin at
  ``knee_angle_r = 0``, with the femur's axes (gait2392: x anterior, y superior, z right = the
  femur ACS axes of a right knee). The tibia ACS is placed in ``tibia_r`` so that at 0 deg of
  flexion ``tibia_r`` sits in ``femur_r`` exactly where the generic model puts it. The bodies
  are not scaled (scale the generic model first, e.g. with OpenSim's Scale tool).
- A ``patella_r`` body (the subject's mesh) on a CustomJoint ``patellofemoral_r`` from the femur
  ACS, coupled to ``knee_angle_r`` by a CoordinateCouplerConstraint (``beta = -knee_angle_r``).
- The quadriceps (rect_fem_r, vas_med_r, vas_int_r, vas_lat_r) lose their moving insertion on
  ``tibia_r`` (gait2392's stand-in for the missing patella) and their conditional via points
  near the knee (its stand-in for wrapping over the femur, placed for the old insertion: kept,
  they make the path length jump where they switch on) and insert on the patella's superior
  pole (the subject's ``patella.superior`` landmark): from their last femoral point straight to
  the patella, no wrapping surface. The patellar tendon is the PF
  model's own: the tendon-closed PF kinematics carry the patella (no force element is added).
- The subject's femur and tibia meshes are attached to ``femur_r`` / ``tibia_r`` beside the
  generic display meshes.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
from scipy.spatial.transform import Rotation

from ..errors import InputError
from ..gait.osim_models import require_opensim
from ..geometry.transforms import invert_transform
from .opensim import (
    PF_COORDINATE,
    PF_JOINT,
    BoneGeometry,
    _body,
    _couple_patella,
    _custom_joint,
    _function,
    _set_range,
    _transform_to_numpy,
    _vec3,
    spline_columns,
)
from .tables import (
    MM_TO_M,
    ROTATION_AXES,
    TRANSLATION_AXES,
    JointTable,
    KneeTables,
    joint_transform,
)

KNEE_JOINT = "knee_r"
KNEE_COORDINATE = "knee_angle_r"
QUADRICEPS = ("rect_fem_r", "vas_med_r", "vas_int_r", "vas_lat_r")


def load_generic(path: Path) -> Any:
    """The generic model at ``path`` (checked: gait2392-type, no patella).

    Parameters
    ----------
    path : Path
        The generic ``.osim`` model (gait2392 / gait2354 or a scaled copy).

    Returns
    -------
    opensim.Model
        The loaded, initialised model.

    Raises
    ------
    InputError
        The file is missing or OpenSim cannot load it, it has no CustomJoint ``knee_r``
        (femur_r -> tibia_r on ``knee_angle_r``), or it has a ``patella_r`` body already.
    OpenSimMissing
        The opensim package is not installed.
    """
    osim = require_opensim()
    path = Path(path)
    if not path.is_file():
        raise InputError(path, "the generic model is missing", "give the .osim file (--into)")
    osim.Logger.setLevelString("error")
    try:
        model = osim.Model(str(path))
        model.initSystem()
    except RuntimeError as exc:
        raise InputError(path, f"OpenSim cannot load it ({exc})", "check the .osim file") from None
    finally:
        osim.Logger.setLevelString("warn")
    joints = model.getJointSet()
    knee = osim.CustomJoint.safeDownCast(joints.get(KNEE_JOINT)) if joints.contains(
        KNEE_JOINT) else None
    bodies = model.getBodySet()
    if (knee is None or not model.getCoordinateSet().contains(KNEE_COORDINATE)
            or not bodies.contains("femur_r") or not bodies.contains("tibia_r")):
        raise InputError(path, "not a gait2392-type model (no CustomJoint knee_r femur_r -> "
                         "tibia_r on knee_angle_r)", "use gait2392 / gait2354 or a scaled copy",
                         "jointset/knee_r")
    if bodies.contains("patella_r"):
        raise InputError(path, "the model has a patella_r body already (e.g. Rajagopal 2016): "
                         "replacing its knee is not supported", "use gait2392 / gait2354",
                         "bodyset/patella_r")
    return model


def _generic_knee_at_zero(model: Any) -> np.ndarray:
    """X_femur_tibia (4, 4, m) of the generic model at knee_angle_r = 0."""
    state = model.initSystem()
    model.getCoordinateSet().get(KNEE_COORDINATE).setValue(state, 0.0, False)
    model.realizePosition(state)
    bodies = model.getBodySet()
    X_ground_femur = _transform_to_numpy(bodies.get("femur_r").getTransformInGround(state))
    X_ground_tibia = _transform_to_numpy(bodies.get("tibia_r").getTransformInGround(state))
    return invert_transform(X_ground_femur) @ X_ground_tibia


def _offset_frame(osim: Any, name: str, body: Any, T_body_frame_m: np.ndarray) -> Any:
    frame = osim.PhysicalOffsetFrame(name, body, osim.Transform(
        osim.Rotation(_rotation(osim, T_body_frame_m[:3, :3])), _vec3(osim, T_body_frame_m[:3, 3])))
    return frame


def _rotation(osim: Any, R: np.ndarray) -> Any:
    rot = osim.Rotation()
    e = Rotation.from_matrix(R).as_euler("XYZ")
    rot.setRotationToBodyFixedXYZ(_vec3(osim, e))
    return rot


def _set_frame(osim: Any, frame: Any, T_body_frame_m: np.ndarray) -> None:
    frame.set_translation(_vec3(osim, T_body_frame_m[:3, 3]))
    frame.set_orientation(_vec3(osim, Rotation.from_matrix(T_body_frame_m[:3, :3]).as_euler("XYZ")))


def _knee_functions(osim: Any, knee: Any, table: JointTable) -> None:
    """The knee's six functions of knee_angle_r = -TF flexion (rad)."""
    st = knee.updSpatialTransform()
    names = osim.ArrayStr()
    names.append(KNEE_COORDINATE)
    q, columns = spline_columns(table, negate_coordinate=True)
    for i, (axis, y) in enumerate(zip((*ROTATION_AXES, *TRANSLATION_AXES), columns, strict=True)):
        ta = st.updTransformAxis(i)
        ta.setCoordinateNames(names)
        ta.setAxis(_vec3(osim, axis))
        ta.set_function(_function(osim, q, y))
    coord = knee.upd_coordinates(0)
    coord.setRangeMin(float(q[0]))
    coord.setRangeMax(float(q[-1]))
    coord.setDefaultValue(float(np.clip(0.0, q[0], q[-1])))


def _pose_at_zero(table: JointTable) -> np.ndarray:
    """Table pose (4, 4, m) at 0 deg flexion (the nearest knot if 0 is outside the range)."""
    i = int(np.argmin(np.abs(table.knots_deg)))
    if table.knots_deg[0] <= 0.0 <= table.knots_deg[-1]:
        rot = np.array([np.interp(0.0, table.knots_deg, c) for c in table.rotations_rad.T])
        tr = np.array([np.interp(0.0, table.knots_deg, c) for c in table.translations_m.T])
    else:
        rot, tr = table.rotations_rad[i], table.translations_m[i]
    return joint_transform(rot, tr)[0]


def knee_frames_in_bodies(X_gen0: np.ndarray, tables: KneeTables) -> tuple[np.ndarray,
                                                                            np.ndarray]:
    """(P, C): the femur ACS in femur_r and the tibia ACS in tibia_r (4, 4, m).

    P: at the generic tibia origin at zero knee angle, femur axes. C: such that
    ``P @ T_tf(0) @ inv(C) = X_gen0`` (the tibia where the generic model has it at 0 deg).

    Parameters
    ----------
    X_gen0 : (4, 4) float
        The generic model's tibia_r frame in femur_r at ``knee_angle_r = 0`` (m).
    tables : KneeTables
        The model's export tables (:func:`kneepipe.export.tables.knee_tables`).

    Returns
    -------
    P, C : (4, 4) float
        ``P``: femur ACS in femur_r; ``C``: tibia ACS in tibia_r (m).
    """
    P = np.eye(4)
    P[:3, 3] = X_gen0[:3, 3]
    C = invert_transform(X_gen0) @ P @ _pose_at_zero(tables.tf)
    return P, C


def build_into_model(
    generic: Any, name: str, tables: KneeTables, bones: dict[str, BoneGeometry],
    superior_pole_mm: np.ndarray,
) -> tuple[Any, dict[str, np.ndarray]]:
    """A copy of ``generic`` with the subject's knee (see the module docstring).

    Parameters
    ----------
    generic : opensim.Model
        From :func:`load_generic` (not changed).
    name : str
    tables : KneeTables
    bones : dict
        ``femur``, ``tibia``, ``patella`` -> BoneGeometry (mesh file names beside the output).
    superior_pole_mm : (3,) float
        The patella's superior pole (quadriceps insertion), patella mesh frame, mm.

    Returns
    -------
    model : opensim.Model
        Finalised and ``initSystem``-ed.
    frames : dict
        ``P`` (femur ACS in femur_r), ``C`` (tibia ACS in tibia_r), 4x4, m.
    """
    osim = require_opensim()
    osim.Logger.setLevelString("critical")  # not an error per generic display mesh (.vtp)
    try:
        model = osim.Model(generic)
        model.setName(name)
        X_gen0 = _generic_knee_at_zero(generic)
        P, C = knee_frames_in_bodies(X_gen0, tables)
        knee = osim.CustomJoint.safeDownCast(model.updJointSet().get(KNEE_JOINT))
        _set_frame(osim, knee.upd_frames(0), P)
        _set_frame(osim, knee.upd_frames(1), C)
        _knee_functions(osim, knee, tables.tf)
        femur = model.updBodySet().get("femur_r")
        tibia = model.updBodySet().get("tibia_r")
        for bone, body, T_body_acs in (("femur", femur, P), ("tibia", tibia, C)):
            T_mesh = T_body_acs @ _mm_to_m(invert_transform(bones[bone].T_bone_acs))
            frame = _offset_frame(osim, f"{bone}_r_subject_mesh", body, T_mesh)
            body.addComponent(frame)
            frame.attachGeometry(osim.Mesh(bones[bone].mesh_file))
        patella = _body(osim, "patella", bones["patella"])
        model.addBody(patella)
        patella.attachGeometry(osim.Mesh(bones["patella"].mesh_file))
        T_facs = _m_to_mm(P)  # the femur ACS in femur_r, as _custom_joint takes it (mm)
        model.addJoint(_custom_joint(osim, PF_JOINT, femur, T_facs, patella,
                                     bones["patella"].T_bone_acs, tables.pf, PF_COORDINATE))
        _couple_patella(osim, model, KNEE_COORDINATE, -1.0)
        _reroute_quadriceps(osim, model, patella, np.asarray(superior_pole_mm) * MM_TO_M)
        model.finalizeConnections()
        _set_range(model, PF_COORDINATE, tables.pf)
        model.initSystem()
    finally:
        osim.Logger.setLevelString("warn")
    return model, {"P": P, "C": C}


def _mm_to_m(T: np.ndarray) -> np.ndarray:
    out = np.array(T, dtype=float)
    out[:3, 3] *= MM_TO_M
    return out


def _m_to_mm(T: np.ndarray) -> np.ndarray:
    out = np.array(T, dtype=float)
    out[:3, 3] /= MM_TO_M
    return out


def _reroute_quadriceps(osim: Any, model: Any, patella: Any, pole_m: np.ndarray) -> None:
    muscles = model.updMuscles()
    for name in QUADRICEPS:
        if not muscles.contains(name):
            continue
        path = muscles.get(name).updGeometryPath()
        pps = path.updPathPointSet()
        for i in reversed(range(pps.getSize())):
            pp = pps.get(i)
            if pp.getParentFrame().getName() == "tibia_r" or (
                    pp.getConcreteClassName() == "ConditionalPathPoint"):
                pps.remove(i)
        path.appendNewPathPoint(f"{name}-patella", patella, _vec3(osim, pole_m))
