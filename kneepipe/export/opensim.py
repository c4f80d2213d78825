"""An OpenSim model of one subject's knee from :class:`~kneepipe.export.tables.KneeTables`
(OpenSim imported lazily; docs/export.md).

The model (metres, radians):

- bodies ``femur_r``, ``tibia_r``, ``patella_r``: body frame = the bone's canonical mesh frame
  (kneepipe's right-knee MRI frame) in metres; display mesh = the subject's mesh, a file beside
  the ``.osim`` referenced by its bare name. Mass properties are placeholders (the model is
  kinematic: mass at the mesh centroid, nominal masses, isotropic inertia).
- ``ground_femur_r``: a WeldJoint, ground = the femur mesh frame.
- ``knee_r``: a CustomJoint femur -> tibia, parent offset frame the femur ACS, child offset frame
  the tibia ACS, one coordinate ``knee_flexion_r`` (rad) = kneepipe's driving TF flexion
  (positive in flexion); rotations about -z, x, y (body-fixed; the first one is the JCS
  flexion, identical to the coordinate for the hinge and moving-axis TF models) and
  translations along x, y, z are functions of it (:data:`~kneepipe.export.tables.ROTATION_AXES`).
- ``patellofemoral_r``: a CustomJoint femur -> patella (femur ACS -> patella ACS) with its own
  coordinate ``knee_flexion_r_beta``, held equal to ``knee_flexion_r`` by a
  CoordinateCouplerConstraint (OpenSim's joints cannot share a coordinate; Rajagopal 2016 does
  the same).

Each function is a ``Constant`` or ``LinearFunction`` where the table is one to 1e-12 (OpenSim
then evaluates it exactly), else a ``SimmSpline`` through the knots.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from scipy.spatial.transform import Rotation

from ..gait.osim_models import require_opensim
from ..geometry.transforms import make_transform
from .tables import MM_TO_M, ROTATION_AXES, TRANSLATION_AXES, JointTable, KneeTables

COORDINATE = "knee_flexion_r"
PF_COORDINATE = "knee_flexion_r_beta"
TF_JOINT = "knee_r"
PF_JOINT = "patellofemoral_r"
BODY_NAMES = {"femur": "femur_r", "tibia": "tibia_r", "patella": "patella_r"}
#: Placeholder masses (kg): gait2392's femur and tibia, Rajagopal 2016's patella.
NOMINAL_MASS_KG = {"femur": 9.3014, "tibia": 3.7075, "patella": 0.0975}
#: Radius of gyration (m) of the placeholder isotropic inertia.
GYRATION_M = {"femur": 0.1, "tibia": 0.1, "patella": 0.01}
EXACT_TOL = 1e-12


@dataclass(frozen=True)
class BoneGeometry:
    """One bone's display mesh and its frames.

    Attributes
    ----------
    mesh_file : str
        File name of the mesh beside the ``.osim`` (e.g. ``femur_r.stl``).
    centroid_mm : (3,) float
        Mesh centroid, bone mesh frame, mm (the placeholder mass centre).
    T_bone_acs : (4, 4) float
        The bone's ACS in its mesh frame, mm.
    """

    mesh_file: str
    centroid_mm: np.ndarray
    T_bone_acs: np.ndarray


def _vec3(osim: Any, v: Any) -> Any:
    v = np.asarray(v, dtype=float).ravel()
    return osim.Vec3(float(v[0]), float(v[1]), float(v[2]))


def _offset(T_bone_acs_mm: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(translation m, body-fixed XYZ orientation rad) of an offset frame at the ACS."""
    T = np.asarray(T_bone_acs_mm, dtype=float)
    return T[:3, 3] * MM_TO_M, Rotation.from_matrix(T[:3, :3]).as_euler("XYZ")


def exact_function(x: np.ndarray, y: np.ndarray) -> tuple[str, tuple[float, ...]]:
    """How OpenSim can represent y(x): ``("constant", (c,))``, ``("linear", (slope, offset))``
    within :data:`EXACT_TOL`, else ``("spline", ())``.

    Parameters
    ----------
    x, y : (n,) float
        The coordinate's knots and one column's values.

    Returns
    -------
    kind : str
        ``"constant"``, ``"linear"`` or ``"spline"``.
    coefficients : tuple of float
        ``(c,)``, ``(slope, offset)`` or ``()``.
    """
    x = np.asarray(x, dtype=float)
    y = np.asarray(y, dtype=float)
    if np.ptp(y) <= EXACT_TOL:
        return "constant", (float(y.mean()),)
    slope, offset = np.polyfit(x, y, 1)
    if np.max(np.abs(slope * x + offset - y)) <= EXACT_TOL:
        return "linear", (float(slope), float(offset))
    return "spline", ()


def _function(osim: Any, x_rad: np.ndarray, y: np.ndarray) -> Any:
    kind, p = exact_function(x_rad, y)
    if kind == "constant":
        return osim.Constant(p[0])
    if kind == "linear":
        return osim.LinearFunction(p[0], p[1])
    f = osim.SimmSpline()
    for xi, yi in zip(x_rad, y, strict=True):
        f.addPoint(float(xi), float(yi))
    return f


def _spatial_transform(osim: Any, table: JointTable, coordinate: str) -> Any:
    st = osim.SpatialTransform()
    names = osim.ArrayStr()
    names.append(coordinate)
    x, columns = spline_columns(table)
    for i, (axis, y) in enumerate(zip((*ROTATION_AXES, *TRANSLATION_AXES), columns, strict=True)):
        ta = st.updTransformAxis(i)
        ta.setCoordinateNames(names)
        ta.setAxis(_vec3(osim, axis))
        ta.set_function(_function(osim, x, y))
    return st


def _body(osim: Any, bone: str, geom: BoneGeometry) -> Any:
    m = NOMINAL_MASS_KG[bone]
    i = m * GYRATION_M[bone] ** 2
    body = osim.Body(BODY_NAMES[bone], m, _vec3(osim, geom.centroid_mm * MM_TO_M),
                     osim.Inertia(i, i, i, 0.0, 0.0, 0.0))
    return body


def _couple_patella(osim: Any, model: Any, knee_coordinate: str, slope: float) -> None:
    """Hold the PF joint's coordinate at ``slope`` times ``knee_coordinate`` (OpenSim joints
    cannot share a coordinate: a CoordinateCouplerConstraint ties them)."""
    cc = osim.CoordinateCouplerConstraint()
    cc.setName(f"{PF_JOINT}_{knee_coordinate}_con")
    independent = osim.ArrayStr()
    independent.append(knee_coordinate)
    cc.setIndependentCoordinateNames(independent)
    cc.setDependentCoordinateName(PF_COORDINATE)
    cc.setFunction(osim.LinearFunction(slope, 0.0))
    model.addConstraint(cc)


def _custom_joint(osim: Any, name: str, parent: Any, T_parent_acs: np.ndarray, child: Any,
                  T_child_acs: np.ndarray, table: JointTable, coordinate: str) -> Any:
    p_loc, p_ori = _offset(T_parent_acs)
    c_loc, c_ori = _offset(T_child_acs)
    joint = osim.CustomJoint(name, parent, _vec3(osim, p_loc), _vec3(osim, p_ori), child,
                             _vec3(osim, c_loc), _vec3(osim, c_ori),
                             _spatial_transform(osim, table, coordinate))
    return joint


def _set_range(model: Any, coordinate: str, table: JointTable) -> None:
    coord = model.updCoordinateSet().get(coordinate)
    lo, hi = np.radians([table.knots_deg[0], table.knots_deg[-1]])
    coord.setRangeMin(float(lo))
    coord.setRangeMax(float(hi))
    coord.setDefaultValue(float(np.clip(0.0, lo, hi)))


def build_knee_model(
    name: str, tables: KneeTables, bones: dict[str, BoneGeometry], description: str = ""
) -> Any:
    """The OpenSim model of one subject and knee model (see the module docstring).

    Parameters
    ----------
    name : str
        Model name (e.g. ``S01_ma-ma``).
    tables : KneeTables
        TF and PF tables (:func:`kneepipe.export.tables.knee_tables`).
    bones : dict
        ``femur``, ``tibia``, ``patella`` -> :class:`BoneGeometry`.
    description : str
        Written into the model's credits / publication fields.

    Returns
    -------
    opensim.Model
        Finalised (``finalizeConnections``), not yet ``initSystem``-ed.
    """
    osim = require_opensim()
    osim.Logger.setLevelString("error")  # the meshes are found once the file is beside them
    try:
        return _build(osim, name, tables, bones, description)
    finally:
        osim.Logger.setLevelString("warn")


def _build(osim: Any, name: str, tables: KneeTables, bones: dict[str, BoneGeometry],
           description: str) -> Any:
    model = osim.Model()
    model.setName(name)
    model.set_length_units("meters")
    model.set_force_units("N")
    if description:
        model.set_credits(description)
    bodies = {b: _body(osim, b, bones[b]) for b in ("femur", "tibia", "patella")}
    for bone, body in bodies.items():
        model.addBody(body)
        body.attachGeometry(osim.Mesh(bones[bone].mesh_file))
    zero = osim.Vec3(0.0, 0.0, 0.0)
    model.addJoint(osim.WeldJoint("ground_femur_r", model.getGround(), zero, zero,
                                  bodies["femur"], zero, zero))
    T_facs = bones["femur"].T_bone_acs
    model.addJoint(_custom_joint(osim, TF_JOINT, bodies["femur"], T_facs, bodies["tibia"],
                                 bones["tibia"].T_bone_acs, tables.tf, COORDINATE))
    model.addJoint(_custom_joint(osim, PF_JOINT, bodies["femur"], T_facs, bodies["patella"],
                                 bones["patella"].T_bone_acs, tables.pf, PF_COORDINATE))
    _couple_patella(osim, model, COORDINATE, 1.0)
    model.finalizeConnections()
    _set_range(model, COORDINATE, tables.tf)
    _set_range(model, PF_COORDINATE, tables.pf)
    return model


def spline_columns(table: JointTable, negate_coordinate: bool = False) -> tuple[np.ndarray,
                                                                             list[np.ndarray]]:
    """(x (n,) rad increasing, six y columns) of a joint's splines, as they are written: x is
    the knots in radians, or minus them reversed when the coordinate is minus the TF flexion
    (gait2392's ``knee_angle_r``).

    Parameters
    ----------
    table : JointTable
        One joint's export table (knots in deg, rotations in rad, translations in m).
    negate_coordinate : bool
        The joint's coordinate is minus the TF flexion.

    Returns
    -------
    x : (n,) float
        Increasing coordinate values (rad).
    columns : list of (n,) float
        Three rotations (rad) then three translations (m), in the order of ``x``.
    """
    x = np.radians(table.knots_deg)
    columns = [*table.rotations_rad.T, *table.translations_m.T]
    if negate_coordinate:
        return -x[::-1], [c[::-1] for c in columns]
    return x, columns


def print_model(model: Any, path: Path, splines: dict[str, tuple[np.ndarray, list]]) -> None:
    """Write the model's XML to ``path`` (OpenSim's printer; the caller makes it atomic), then
    restore the splines' full precision: OpenSim prints a SimmSpline's ``x`` and ``y`` with 6
    significant digits (1e-4 mm, 5e-4 deg at the knots), single numbers with 17.

    Parameters
    ----------
    model : opensim.Model
        The model to write.
    path : Path
        The ``.osim`` file.
    splines : dict of str to (ndarray, list of ndarray)
        CustomJoint name -> :func:`spline_columns` of the table it was built from.

    Raises
    ------
    OSError
        OpenSim could not write the file.
    """
    if not model.printToXML(str(path)):
        raise OSError(f"OpenSim could not write {path}")
    full_precision_splines(path, splines)


def _numbers(values: np.ndarray) -> str:
    return " ".join(repr(float(v)) for v in values)


def full_precision_splines(path: Path, splines: dict[str, tuple[np.ndarray, list]]) -> None:
    """Rewrite the ``x`` / ``y`` of every SimmSpline of the named CustomJoints in an .osim file
    with all digits (Python's shortest round-trip repr) from the values they were built from.

    Parameters
    ----------
    path : Path
        The ``.osim`` file, rewritten in place.
    splines : dict of str to (ndarray, list of ndarray)
        CustomJoint name -> ``(x, columns)`` of :func:`spline_columns` (rad, m).
    """
    import xml.etree.ElementTree as ET

    tree = ET.parse(path, ET.XMLParser(target=ET.TreeBuilder(insert_comments=True)))
    names = ("rotation1", "rotation2", "rotation3", "translation1", "translation2",
             "translation3")
    for joint in tree.getroot().iter("CustomJoint"):
        if joint.get("name", "") not in splines:
            continue
        x_values, columns = splines[joint.get("name", "")]
        for axis in joint.iter("TransformAxis"):
            spline = axis.find("SimmSpline")
            if spline is None:
                continue
            x, y = spline.find("x"), spline.find("y")
            if x is None or y is None:
                continue
            x.text = f" {_numbers(x_values)} "
            y.text = f" {_numbers(columns[names.index(axis.get('name', ''))])} "
    tree.write(path, encoding="UTF-8", xml_declaration=True)


# ------------------------------------------------------------------------------------------
# reading poses back (verification, benchmarks)
# ------------------------------------------------------------------------------------------
def _transform_to_numpy(X: Any) -> np.ndarray:
    R = X.R().asMat33()
    p = X.p()
    return make_transform(np.array([[R.get(i, j) for j in range(3)] for i in range(3)]),
                          np.array([p.get(0), p.get(1), p.get(2)]))


def poses_in_femur(model: Any, state: Any, flexion_deg: np.ndarray) -> tuple[np.ndarray,
                                                                             np.ndarray]:
    """Set ``knee_flexion_r`` to each angle (the coupler moves the patella) and read the tibia
    and patella body frames in the femur body frame.

    Parameters
    ----------
    model : opensim.Model
        An exported model after ``initSystem``.
    state : SimTK.State
        From ``initSystem``.
    flexion_deg : (n,) float
        Knee coordinate values (TF flexion, deg).

    Returns
    -------
    T_femur_tibia, T_femur_patella : (n, 4, 4) float
        Mesh frames, mm (as kneepipe's models give them).
    """
    coord = model.getCoordinateSet().get(COORDINATE)
    femur = model.getBodySet().get(BODY_NAMES["femur"])
    tibia = model.getBodySet().get(BODY_NAMES["tibia"])
    patella = model.getBodySet().get(BODY_NAMES["patella"])
    out_t, out_p = [], []
    for th in np.asarray(flexion_deg, dtype=float):
        coord.setValue(state, float(np.radians(th)), True)
        model.realizePosition(state)
        X_ground_femur = _transform_to_numpy(femur.getTransformInGround(state))
        inv_f = np.linalg.inv(X_ground_femur)
        out_t.append(inv_f @ _transform_to_numpy(tibia.getTransformInGround(state)))
        out_p.append(inv_f @ _transform_to_numpy(patella.getTransformInGround(state)))
    T_femur_tibia, T_femur_patella = np.stack(out_t), np.stack(out_p)
    T_femur_tibia[:, :3, 3] /= MM_TO_M
    T_femur_patella[:, :3, 3] /= MM_TO_M
    return T_femur_tibia, T_femur_patella
