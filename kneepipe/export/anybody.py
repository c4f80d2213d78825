"""A calibrated knee model's TF and PF joints as AnyScript text (pure text, no file I/O).

The text is generated from the export tables (:mod:`kneepipe.export.tables`, the same numbers
the OpenSim writer uses; nothing is computed a second time) and follows the way the AnyBody
Managed Model Repository (AMMR) formulates its knee and patella (research note
``joint-models.md`` section 2.1): the joints are kinematic measures between segment-fixed
reference frames, constrained by drivers, and every patellar and tibial degree of freedom is a
function of ONE knee flexion angle (AMMR: the knee's revolute angle, with the patella closed by a
rigid-tendon driver; here: the model's tendon-closed kinematics, tabulated).

Per joint (TF: the tibia ACS in the femur ACS; PF: the patella ACS in the femur ACS) the file
declares

- an ``AnyKinLinear`` (``Ref = 0``): the child ACS origin in femur ACS axes (m);
- an ``AnyKinRotational`` (``Type = RotAxesAngles``, axes z, x, y): the child ACS orientation
  as body-fixed angles (rad). AnyBody turns right-handed about +z; kneepipe's first angle
  turns about -z (positive in flexion), so the first angle is ``-a1`` of the table;
- an ``AnyFunInterpol`` (cubic B-spline, ``T`` = the knee flexion knots in rad, ``Data`` six
  rows in the order of the measures: x, y, z (m), then the z, x, y angles (rad));
- an ``AnyKinEqInterPolDriver`` on the two measures, reading ``T`` and ``Data`` of that
  function. An AnyBody driver's independent variable is the study's time: in this file the
  time IS the knee flexion angle (rad), so ``tStart = FlexionMin_rad`` and ``tEnd =
  FlexionMax_rad`` sweep the knee through its range.

Frames (names assumed, to be mapped by the user to their AMMR model; see :data:`FRAMES`):
``FemurACS`` fixed in ``Seg.Thigh``, ``TibiaACS`` in ``Seg.Shank``, ``PatellaACS`` in
``Seg.Patella`` (kneepipe's ACS: x anterior, y proximal, z right, origin as
docs/conventions.md; right knee).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from ..models.base import FloatArray
from .tables import JointTable, KneeTables

#: AnyScript classes the file declares. From the research note's section 2.1 (AMMR's
#: ``LegTLEM/Jnt.any``): AnyKinLinear, AnyKinEqSimpleDriver (named there; the classes the note
#: also names, AnyRevoluteJoint and AnyKinPLine, are what the file REPLACES, so it does not
#: declare them). Standard AnyScript classes the note does not name (their member names are
#: from memory of the AnyBody reference manual, unconfirmed here): AnyFolder, AnyVar, AnyRefFrame
#: (references only), AnyKinRotational, AnyFunInterpol (the interpolation function class) and
#: AnyKinEqInterPolDriver.
CLASSES: tuple[str, ...] = ("AnyFolder", "AnyVar", "AnyRefFrame", "AnyKinLinear",
                            "AnyKinRotational", "AnyFunInterpol", "AnyKinEqInterPolDriver")

#: ``name -> (AMMR segment, assumed full name)``: the reference frames the file refers to. A user
#: adds these frames (``AnyRefNode``) to their segments and changes the references.
FRAMES: dict[str, tuple[str, str]] = {
    "FemurACS": ("Seg.Thigh", "Main.HumanModel.BodyModel.Right.Leg.Seg.Thigh.FemurACS"),
    "TibiaACS": ("Seg.Shank", "Main.HumanModel.BodyModel.Right.Leg.Seg.Shank.TibiaACS"),
    "PatellaACS": ("Seg.Patella", "Main.HumanModel.BodyModel.Right.Leg.Seg.Patella.PatellaACS"),
}

#: Order of the six rows of each joint's ``Data`` (and of the driven measures).
DATA_ROWS: tuple[str, ...] = ("x_m", "y_m", "z_m", "rot_z_rad", "rot_x_rad", "rot_y_rad")

_JOINTS = (("TF", "TibiaACS", "tibia ACS"), ("PF", "PatellaACS", "patella ACS"))


def number(value: float) -> str:
    """A float as AnyScript text with every digit (``repr``: round-trips exactly).

    Parameters
    ----------
    value : float
        The number.

    Returns
    -------
    str
        Its shortest round-trip ``repr`` (``-0.0`` written as ``0.0``).

    Raises
    ------
    ValueError
        ``value`` is NaN or infinite.
    """
    v = float(value)
    if not np.isfinite(v):
        raise ValueError(f"not a finite number: {v}")
    return repr(v + 0.0)  # + 0.0: no "-0.0"


def _array(values: Sequence[float] | FloatArray, per_line: int = 4, indent: str = "") -> str:
    items = [number(v) for v in np.asarray(values, dtype=float).ravel()]
    lines = [", ".join(items[i : i + per_line]) for i in range(0, len(items), per_line)]
    return "{" + (",\n" + indent + " ").join(lines) + "}"


def joint_data(table: JointTable) -> tuple[FloatArray, FloatArray]:
    """``(T_rad, Data)`` of one joint as written: the knots (rad) and the (6, n) rows of
    :data:`DATA_ROWS` (m, rad; the z angle is minus the table's first rotation).

    Parameters
    ----------
    table : JointTable
        One joint's export table (knots in deg, rotations in rad, translations in m).

    Returns
    -------
    T_rad : (n,) float
        The knots (rad).
    Data : (6, n) float
        Rows :data:`DATA_ROWS`: translations (m), then the three angles (rad).
    """
    data = np.vstack([table.translations_m.T, -table.rotations_rad[:, 0],
                      table.rotations_rad[:, 1], table.rotations_rad[:, 2]])
    return np.radians(table.knots_deg), data


def _joint_folder(name: str, child: str, what: str, table: JointTable) -> list[str]:
    t_rad, data = joint_data(table)
    ind = "    "
    rows = (",\n" + ind * 4).join(_array(r, indent=ind * 4) for r in data)
    return [
        f"{ind}// {name}: the {what} in the femur ACS as functions of the knee flexion angle.",
        f"{ind}AnyFolder {name} = {{",
        f"{ind * 2}// Child origin in femur ACS axes (m).",
        f"{ind * 2}AnyKinLinear Lin = {{",
        f"{ind * 3}AnyRefFrame &ref0 = ..FemurACS;",
        f"{ind * 3}AnyRefFrame &ref1 = ..{child};",
        f"{ind * 3}Ref = 0;",
        f"{ind * 2}}};",
        f"{ind * 2}// Child orientation: body-fixed angles about z, x, y of the femur ACS (rad).",
        f"{ind * 2}AnyKinRotational Rot = {{",
        f"{ind * 3}AnyRefFrame &ref0 = ..FemurACS;",
        f"{ind * 3}AnyRefFrame &ref1 = ..{child};",
        f"{ind * 3}Type = RotAxesAngles;",
        f"{ind * 3}Axis1 = z;",
        f"{ind * 3}Axis2 = x;",
        f"{ind * 3}Axis3 = y;",
        f"{ind * 2}}};",
        f"{ind * 2}// Rows: {', '.join(DATA_ROWS)};",
        f"{ind * 2}// columns: the knots T (knee flexion, rad).",
        f"{ind * 2}AnyFunInterpol Functions = {{",
        f"{ind * 3}Type = Bspline;",
        f"{ind * 3}BsplineOrder = 4;",
        f"{ind * 3}T = {_array(t_rad, indent=ind * 3)};",
        f"{ind * 3}Data = {{{rows}}};",
        f"{ind * 2}}};",
        f"{ind * 2}// The six measures equal the functions at the knee angle (the study time).",
        f"{ind * 2}AnyKinEqInterPolDriver Driver = {{",
        f"{ind * 3}AnyKinLinear &lin = .Lin;",
        f"{ind * 3}AnyKinRotational &rot = .Rot;",
        f"{ind * 3}Type = Bspline;",
        f"{ind * 3}BsplineOrder = 4;",
        f"{ind * 3}T = .Functions.T;",
        f"{ind * 3}Data = .Functions.Data;",
        f"{ind * 3}Reaction.Type = {{On, On, On, On, On, On}};",
        f"{ind * 2}}};",
        f"{ind}}};",
    ]


def anyscript_text(
    tables: KneeTables, subject: str, model_id: str, side: str = "right", source: str = "",
) -> str:
    """The AnyScript file of one subject's knee model (module docstring).

    Parameters
    ----------
    tables : KneeTables
        From :func:`kneepipe.export.tables.knee_tables` (knots deg, rotations rad, translations
        m; child ACS in the femur ACS).
    subject, model_id : str
        Named in the folder's name and the header.
    side : {"right", "left"}
        The knee's side at import; a left knee is exported as kneepipe analyses it, mirrored
        to a right knee, and the header says so.
    source : str
        Written into the header (e.g. the kneepipe version).

    Returns
    -------
    str
        AnyScript text: one ``AnyFolder`` with the frame references, the flexion range
        (``AnyVar``, rad) and the TF and PF folders.
    """
    lo, hi = tables.range_deg
    folder = "Knee_" + "".join(c if c.isalnum() else "_" for c in f"{subject}_{model_id}")
    mirrored = (["// LEFT knee, exported mirrored to a right knee (as kneepipe analyses it)."]
                if side == "left" else [])
    head = [
        f"// kneepipe knee model {model_id} of subject {subject}: the tibiofemoral (TF) and",
        "// patellofemoral (PF) joints as functions of one knee flexion angle.",
        *([f"// {source}"] if source else []),
        *mirrored,
        "// Units: metres and radians. Knee angle = kneepipe's TF flexion (Grood & Suntay JCS",
        "// flexion, positive in flexion), here the study time t: set tStart = FlexionMin_rad",
        "// and tEnd = FlexionMax_rad to sweep the knee.",
        "// Not run in AnyBody by kneepipe: its structure is tested only (docs/export.md).",
        "// Replaces AMMR's AnyRevoluteJoint Knee and PatellaFemur and the PatellaMovement",
        "// tendon driver (TLEM_JOINT_TYPE_KNEE, _PATELLOFEMORAL, _PATELLATENDON =",
        "// _JOINT_TYPE_USERDEFINED_). Frames assumed (map them to your model's):",
        *(f"//   {n}: kneepipe's {n[:-3].lower()} ACS, a node of {seg}"
          for n, (seg, _) in FRAMES.items()),
        f"AnyFolder {folder} = {{",
        *(f"    AnyRefFrame &{n} = {full};" for n, (_, full) in FRAMES.items()),
        f"    AnyVar FlexionMin_rad = {number(np.radians(lo))};",
        f"    AnyVar FlexionMax_rad = {number(np.radians(hi))};",
    ]
    body: list[str] = []
    for (name, child, what), table in zip(_JOINTS, (tables.tf, tables.pf), strict=True):
        body += _joint_folder(name, child, what, table)
    return "\n".join([*head, *body, "};", ""])
