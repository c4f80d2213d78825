"""One steady crank cycle solved with OpenSim Moco's MocoInverse, and its independent check.

The problem (docs/pedal.md, "Simulation"): every coordinate is prescribed from the closed-chain
kinematics of :func:`kneepipe.pedal.kinematics.assemble_cycle` (constant cadence, the pedal
profile), so MocoInverse solves the muscle redundancy problem over one revolution: it minimises
the sum of squared muscle activations (the paper's static-optimisation criterion; Moco adds its
default effort term on the excitations) subject to the multibody equations of motion of the
closed-chain model (implicit dynamics, with the pedal-on-crank constraint forces as Lagrange
multipliers) and the muscles' activation dynamics (De Groote et al. 2016 muscles converted from
gait2392's Thelen muscles, rigid tendons, passive fibre forces kept). The crank is driven only
by the pedal forces: no actuator acts on ``crank_angle`` and its load (:class:`CrankLoad`)
takes 250 W. Reserve actuators (``reserve_<coordinate>``, 1 N m per unit control, in the same
effort term) on the hip, knee and ankle absorb what the muscles cannot produce; their peak
torque is reported.

The check (:func:`dynamic_residuals`) is independent of Moco: at every mesh time the solution's
activations and controls are put in a state of the model without any prescribed motion, OpenSim
computes the forward-dynamics accelerations and constraint forces (Simbody), and the residual is
``M (udot_prescribed - udot_forward)`` per coordinate (N m): the generalized forces that the
solution fails to supply.
"""

from __future__ import annotations

import contextlib
import os
import tempfile
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pandas as pd

from ..gait.osim_models import require_opensim
from ..gait.simulate import _native_stdout_silenced
from .model import CRANK_COORDINATE, SIDES, CrankLoad

#: Coordinates with a reserve actuator (per side).
RESERVED = ("hip_flexion", "knee_angle", "ankle_angle")


@dataclass(frozen=True)
class SolverSettings:
    """MocoInverse settings.

    Attributes
    ----------
    mesh_interval_s : float
        Collocation mesh interval (s); 0.02 s = 34 intervals over a 90-rpm cycle.
    convergence_tolerance, constraint_tolerance : float
        IPOPT tolerances passed to MocoInverse.
    reserve_optimal_force : float
        N m per unit control of each reserve actuator.
    margin_deg : float
        Crank angle added before and after the cycle in the kinematics table, so that the
        splines MocoInverse fits are not evaluated near their ends.
    step_deg : float
        Crank-angle spacing of the kinematics table (deg).
    max_iterations : int
    transcription : str
        Moco's transcription scheme: ``trapezoidal`` (default; with every coordinate
        prescribed, the collocation only integrates the activation dynamics) or
        ``hermite-simpson`` (MocoInverse's own default; twice the points).
    threads : int
        CasADi threads (Moco's ``parallel``: 0 = one thread, the default on a shared machine).
    """

    mesh_interval_s: float = 0.02
    convergence_tolerance: float = 1e-3
    constraint_tolerance: float = 1e-4
    reserve_optimal_force: float = 1.0
    margin_deg: float = 40.0
    step_deg: float = 2.0
    max_iterations: int = 3000
    transcription: str = "trapezoidal"
    threads: int = 0


@dataclass
class PedalSolution:
    """A solved cycle.

    Attributes
    ----------
    table : DataFrame
        One row per mesh time: ``time`` (s), ``crank_deg``; per muscle ``<m>/activation``,
        ``<m>/excitation`` and ``<m>/force`` (tendon force, N); per reserve
        ``<reserve>/torque`` (N m); per side ``pedal_<s>_radial`` and ``pedal_<s>_tangential``
        (N: the force of the foot on the pedal spindle, radial positive towards the crank axis,
        tangential positive in the pedaling direction, as the paper's Fig. 3);
        ``residual_<coordinate>`` (N m).
    success : bool
    status : str
    objective : float
    seconds : float
        Wall time of the Moco solve.
    iterations : int
    moco : Any
        The MocoSolution (for further analyses).
    model : Any
        The processed model the solution belongs to (De Groote muscles, reserves).
    """

    table: pd.DataFrame
    success: bool
    status: str
    objective: float
    seconds: float
    iterations: int
    moco: Any = field(repr=False)
    model: Any = field(repr=False)

    def max_residual(self) -> float:
        """Largest |equation-of-motion residual| over the cycle and coordinates (N m)."""
        cols = [c for c in self.table.columns if c.startswith("residual_")]
        return float(self.table[cols].abs().to_numpy().max())

    def max_reserve(self) -> float:
        """Largest |reserve torque| (N m)."""
        cols = [c for c in self.table.columns if c.endswith("/torque")]
        return float(self.table[cols].abs().to_numpy().max()) if cols else 0.0


def kinematics_table(
    cycle: pd.DataFrame, coordinates: list[tuple[str, str]], period_s: float
) -> Any:
    """An OpenSim TimeSeriesTable of the coordinates (rad) against time (s).

    Parameters
    ----------
    cycle : DataFrame
        From :func:`~kneepipe.pedal.kinematics.assemble_cycle` (``crank_deg`` and one column
        per coordinate name, rad).
    coordinates : list of (name, absolute path)
    period_s : float
        Duration of one revolution; time = crank_deg / 360 * period.

    Returns
    -------
    opensim.TimeSeriesTable
        One row per crank angle, columns ``<path>/value``, ``inDegrees = no``.
    """
    osim = require_opensim()
    table = osim.TimeSeriesTable()
    labels = osim.StdVectorString()
    for _, path in coordinates:
        labels.append(f"{path}/value")
    table.setColumnLabels(labels)
    table.addTableMetaDataString("inDegrees", "no")
    times = cycle["crank_deg"].to_numpy() / 360.0 * period_s
    values = cycle[[name for name, _ in coordinates]].to_numpy()
    for t, row in zip(times, values, strict=True):
        table.appendRow(float(t), osim.RowVector.createFromMat(np.asarray(row, dtype=float)))
    return table


def add_reserves(model: Any, optimal_force: float) -> list[str]:
    """Add a CoordinateActuator ``reserve_<coordinate>`` on the hip, knee and ankle of each side;
    return their names. The model is finalised again.

    Parameters
    ----------
    model : opensim.Model
        The model, changed in place.
    optimal_force : float
        Optimal force of each reserve (N m per unit control).

    Returns
    -------
    list of str
        The reserves' names, ``reserve_<joint>_<side>`` for :data:`RESERVED` and both sides.
    """
    osim = require_opensim()
    names = []
    for joint in RESERVED:
        for side in SIDES:
            act = osim.CoordinateActuator(f"{joint}_{side}")
            act.setName(f"reserve_{joint}_{side}")
            act.setOptimalForce(optimal_force)
            act.setMinControl(-np.inf)
            act.setMaxControl(np.inf)
            model.addForce(act)
            names.append(act.getName())
    model.finalizeConnections()
    return names


def processed_model(model: Any, settings: SolverSettings) -> Any:
    """A copy of ``model`` with De Groote muscles (rigid tendons) and reserves.

    Parameters
    ----------
    model : opensim.Model
        The model with its knee set (not changed).
    settings : SolverSettings
        Its ``reserve_optimal_force`` (N m).

    Returns
    -------
    opensim.Model
        The processed copy, initialised.
    """
    osim = require_opensim()
    copy = model.clone()
    add_reserves(copy, settings.reserve_optimal_force)
    copy.initSystem()
    proc = osim.ModelProcessor(copy)
    proc.append(osim.ModOpReplaceMusclesWithDeGrooteFregly2016())
    proc.append(osim.ModOpIgnoreTendonCompliance())
    out = proc.process()
    out.initSystem()
    return out


def solve_cycle(
    model: Any,
    cycle: pd.DataFrame,
    load: CrankLoad,
    settings: SolverSettings | None = None,
    guess: Any | None = None,
) -> PedalSolution:
    """Solve one crank revolution with MocoInverse (see the module docstring).

    Parameters
    ----------
    model : opensim.Model
        A pedaling model (:func:`kneepipe.pedal.model.build_pedal_model`); not changed.
    cycle : DataFrame
        Its closed-chain kinematics over at least ``[-margin, 360 + margin]`` deg of crank angle
        (:func:`~kneepipe.pedal.kinematics.assemble_cycle`).
    load : CrankLoad
        Gives the cadence (the period).
    settings : SolverSettings, optional
    guess : MocoTrajectory, optional
        Initial guess (default: Moco's), e.g. the solution of another knee model with the same
        muscles, cadence and mesh. Whether it saves iterations depends on the problem
        (docs/pedal.md: it did not for the four-bar knee).

    Returns
    -------
    PedalSolution
    """
    osim = require_opensim()
    settings = settings or SolverSettings()
    proc_model = processed_model(model, settings)
    coords = [(c.getName(), c.getAbsolutePathString()) for c in proc_model.getCoordinateSet()]
    table = kinematics_table(cycle, coords, load.period_s)
    inverse = osim.MocoInverse()
    inverse.setName("pedal")
    inverse.setModel(osim.ModelProcessor(proc_model))
    inverse.setKinematics(osim.TableProcessor(table))
    inverse.set_initial_time(0.0)
    inverse.set_final_time(load.period_s)
    inverse.set_mesh_interval(settings.mesh_interval_s)
    inverse.set_kinematics_allow_extra_columns(True)
    inverse.set_minimize_sum_squared_activations(True)
    inverse.set_convergence_tolerance(settings.convergence_tolerance)
    inverse.set_constraint_tolerance(settings.constraint_tolerance)
    inverse.set_max_iterations(settings.max_iterations)
    osim.Logger.setLevelString("error")
    t0 = time.perf_counter()
    try:
        with _native_stdout_silenced(), _scratch_cwd():  # IPOPT's log; Moco's stop file
            study = inverse.initialize()
            solver = osim.MocoCasADiSolver.safeDownCast(study.updSolver())
            solver.set_transcription_scheme(settings.transcription)
            if settings.transcription != "hermite-simpson":
                # Moco's default (Posa 2016) constraint method needs Hermite-Simpson; the
                # kinematics are prescribed, so the method only decides the multipliers' mesh
                solver.set_kinematic_constraint_method("Bordalba2023")
            solver.set_parallel(settings.threads)
            if guess is not None:  # as a file: setGuess checks it before the problem exists
                guess.write("guess.sto")
                solver.setGuessFile(os.path.abspath("guess.sto"))
            moco = study.solve()
    finally:
        osim.Logger.setLevelString("warn")
    seconds = time.perf_counter() - t0
    moco.unseal()
    frame = _solution_frame(osim, proc_model, moco, table, load)
    return PedalSolution(
        table=frame,
        success=bool(moco.success()),
        status=str(moco.getStatus()),
        objective=float(moco.getObjective()),
        seconds=seconds,
        iterations=int(moco.getNumIterations()),
        moco=moco,
        model=proc_model,
    )


@contextlib.contextmanager
def _scratch_cwd() -> Iterator[None]:
    """Run a block in a temporary working folder: Moco puts its
    ``delete_this_to_stop_optimization_*.txt`` file in the current folder during a solve."""
    here = os.getcwd()
    with tempfile.TemporaryDirectory(prefix="kneepipe-moco-") as tmp:
        os.chdir(tmp)
        try:
            yield
        finally:
            os.chdir(here)


def _column(moco: Any, kind: str, name: str) -> np.ndarray:
    if kind == "state":
        v = moco.getStateMat(name)
    else:
        v = moco.getControlMat(name)
    return np.asarray(v, dtype=float).ravel()


def _solution_frame(osim: Any, model: Any, moco: Any, table: Any, load: CrankLoad) -> pd.DataFrame:
    """Per mesh time: activations, excitations, forces, reserve torques, pedal forces and the
    forward-dynamics residuals (see :func:`dynamic_residuals`)."""
    times = np.asarray(moco.getTimeMat(), dtype=float).ravel()
    out: dict[str, np.ndarray] = {"time": times, "crank_deg": times / load.period_s * 360.0}
    muscles = model.getMuscles()
    mnames = [muscles.get(i).getName() for i in range(muscles.getSize())]
    for m in mnames:
        path = muscles.get(m).getAbsolutePathString()
        out[f"{m}/activation"] = _column(moco, "state", f"{path}/activation")
        out[f"{m}/excitation"] = _column(moco, "control", path)
    dyn = dynamic_residuals(osim, model, moco, table)
    out.update(dyn)
    return pd.DataFrame(out)


def _splines(osim: Any, table: Any) -> tuple[list[str], Any]:
    labels = list(table.getColumnLabels())
    return labels, osim.GCVSplineSet(table, osim.StdVectorString(labels), 5, 0.0)


def dynamic_residuals(osim: Any, model: Any, moco: Any, table: Any) -> dict[str, np.ndarray]:
    """The solution's forces put through OpenSim's forward dynamics, at every mesh time.

    The coordinates, speeds and prescribed accelerations come from the same quintic GCV splines
    of the kinematics table that MocoInverse prescribes (:class:`PositionMotion`); the muscle
    activations and all controls from the solution.

    Parameters
    ----------
    osim : module
        ``opensim``.
    model : opensim.Model
        The processed model (:func:`processed_model`).
    moco : opensim.MocoTrajectory
        The MocoInverse solution.
    table : opensim.TimeSeriesTable
        The prescribed kinematics (:func:`kinematics_table`).

    Returns
    -------
    dict
        ``<muscle>/force`` (tendon force, N), ``<reserve>/torque`` (N m), ``pedal_<s>_radial``
        and ``pedal_<s>_tangential`` (N), and ``residual_<coordinate>`` (N m):
        ``M (udot_prescribed - udot_forward)``.
    """
    labels, splines = _splines(osim, table)
    times = np.asarray(moco.getTimeMat(), dtype=float).ravel()
    state = model.initSystem()
    cs = model.getCoordinateSet()
    coords = [cs.get(lab.rsplit("/", 2)[-2]) for lab in labels]
    muscles = model.getMuscles()
    mpaths = [muscles.get(i).getAbsolutePathString() for i in range(muscles.getSize())]
    act = {p: _column(moco, "state", f"{p}/activation") for p in mpaths}
    control_names = list(moco.getControlNames())
    controls = {n: _column(moco, "control", n) for n in control_names}
    actuators = model.getActuators()
    act_index = {actuators.get(i).getAbsolutePathString(): i for i in range(actuators.getSize())}
    matter = model.getMatterSubsystem()
    n_u = state.getNU()
    u_index = _speed_indices(model, state, coords)
    res: dict[str, list[float]] = {f"residual_{c.getName()}": [] for c in coords}
    forces: dict[str, list[float]] = {}
    d1, d2 = osim.StdVectorInt(), osim.StdVectorInt()
    d1.append(0)
    d2.append(0)
    d2.append(0)
    for k, t in enumerate(times):
        x = osim.Vector(1, float(t))
        udot_p = np.zeros(n_u)
        state.setTime(float(t))
        for lab, c in zip(labels, coords, strict=True):
            sp = splines.get(lab)
            c.setValue(state, sp.calcValue(x), False)
            c.setSpeedValue(state, sp.calcDerivative(d1, x))
        for p in mpaths:
            model.setStateVariableValue(state, f"{p}/activation", float(act[p][k]))
        model.realizeVelocity(state)
        ctrl = model.getControls(state)
        for n in control_names:
            ctrl.set(act_index[n], float(controls[n][k]))
        model.setControls(state, ctrl)
        model.markControlsAsValid(state)
        model.realizeAcceleration(state)
        udot_f = np.array([state.getUDot().get(i) for i in range(n_u)])
        for lab, c in zip(labels, coords, strict=True):
            udot_p[u_index[c.getName()]] = splines.get(lab).calcDerivative(d2, x)
        m_du = osim.Vector(n_u, 0.0)
        matter.multiplyByM(state, osim.Vector.createFromMat(udot_p - udot_f), m_du)
        for c in coords:
            res[f"residual_{c.getName()}"].append(m_du.get(u_index[c.getName()]))
        _record_forces(osim, model, state, forces)
    out = {k: np.asarray(v) for k, v in res.items()}
    out.update({k: np.asarray(v) for k, v in forces.items()})
    return out


def _speed_indices(model: Any, state: Any, coords: list[Any]) -> dict[str, int]:
    """Coordinate name -> its index in the system's generalized speeds ``u``."""
    out = {}
    for c in coords:
        for other in coords:
            other.setSpeedValue(state, 0.0)
        c.setSpeedValue(state, 1.0)
        u = np.array([state.getU().get(i) for i in range(state.getNU())])
        out[c.getName()] = int(np.argmax(np.abs(u)))
    return out


def _record_forces(osim: Any, model: Any, state: Any, forces: dict[str, list[float]]) -> None:
    """Append this state's muscle, reserve and pedal forces to ``forces``."""
    muscles = model.getMuscles()
    for i in range(muscles.getSize()):
        m = muscles.get(i)
        forces.setdefault(f"{m.getName()}/force", []).append(m.getTendonForce(state))
    for act_name in [f"reserve_{j}_{s}" for j in RESERVED for s in SIDES]:
        a = osim.ScalarActuator.safeDownCast(model.getForceSet().get(act_name))
        forces.setdefault(f"{act_name}/torque", []).append(a.getActuation(state))
    for side, (radial, tangential) in pedal_forces(osim, model, state).items():
        forces.setdefault(f"pedal_{side}_radial", []).append(radial)
        forces.setdefault(f"pedal_{side}_tangential", []).append(tangential)
    for key, value in joint_reactions(model, state).items():
        forces.setdefault(key, []).append(value)
    for key, value in quadriceps_geometry(model, state).items():
        forces.setdefault(key, []).append(value)


#: Joint reactions reported (right leg): joint -> the child body whose frame they are
#: expressed in (the paper's femur, tibia and talus frames; Table 1).
REACTIONS = {"hip_r": "femur_r", "knee_r": "tibia_r", "ankle_r": "talus_r"}
#: The quadriceps whose knee moment arm and MT length are reported (right leg).
QUADRICEPS = ("rect_fem_r", "vas_lat_r", "vas_int_r", "vas_med_r")


def joint_reactions(model: Any, state: Any) -> dict[str, float]:
    """Force (N) that each joint of :data:`REACTIONS` applies to its child body, in that body's
    frame (x anterior, y superior), as OpenSim's JointReaction analysis computes it
    (``Joint.calcReactionOnChildExpressedInGround``; the state realised to Acceleration).

    With gait2392's knee (no patella body) the quadriceps insert on the tibia through Delp's
    moving path point, so the knee reaction carries their pull on the tibia as a patellar
    tendon would; the patellofemoral force (their pull on the femur at their knee via points)
    is not a joint reaction here and is not reported.

    Parameters
    ----------
    model : opensim.Model
        The model.
    state : opensim.State
        Realised to Acceleration.

    Returns
    -------
    dict
        ``jrf_<joint>_x``, ``jrf_<joint>_y`` (N).
    """
    out = {}
    for joint_name, body_name in REACTIONS.items():
        joint = model.getJointSet().get(joint_name)
        f_g = joint.calcReactionOnChildExpressedInGround(state).get(1)
        R = model.getBodySet().get(body_name).getTransformInGround(state).R()
        f = np.array([f_g.get(i) for i in range(3)])
        Rm = np.array([[R.get(i, j) for j in range(3)] for i in range(3)])
        local = Rm.T @ f
        joint_key = joint_name[:-2]
        out[f"jrf_{joint_key}_x"] = float(local[0])
        out[f"jrf_{joint_key}_y"] = float(local[1])
    return out


def quadriceps_geometry(model: Any, state: Any) -> dict[str, float]:
    """Knee moment arm (m, about ``knee_angle_r``: positive extends) and MT length (m) of each
    muscle of :data:`QUADRICEPS` present.

    Parameters
    ----------
    model : opensim.Model
        The model.
    state : opensim.State
        Realised to Position or later.

    Returns
    -------
    dict of str to float
        ``quad_mt_<muscle>`` (m) and ``quad_ma_<muscle>`` (m) per muscle present.
    """
    knee = model.getCoordinateSet().get("knee_angle_r")
    out = {}
    muscles = model.getMuscles()
    for name in QUADRICEPS:
        if muscles.getIndex(name) < 0:
            continue
        m = muscles.get(name)
        out[f"quad_mt_{name}"] = float(m.getLength(state))
        out[f"quad_ma_{name}"] = float(m.computeMomentArm(state, knee))
    return out


def pedal_forces(osim: Any, model: Any, state: Any) -> dict[str, tuple[float, float]]:
    """Force of each foot on its pedal spindle (N), radial (towards the crank axis) and
    tangential (pedaling direction), from the pedal-on-crank constraint forces (the state must
    be realised to Acceleration).

    Parameters
    ----------
    osim : module
        ``opensim``.
    model : opensim.Model
        The pedaling model (crank and pedal-on-crank constraints).
    state : opensim.State
        Realised to Acceleration.

    Returns
    -------
    dict of str to (float, float)
        Side -> (radial, tangential) force (N).
    """
    theta = model.getCoordinateSet().get(CRANK_COORDINATE).getValue(state)
    out = {}
    for side in SIDES:
        con = model.getConstraintSet().get(f"pedal_on_crank_{side}")
        body_forces = osim.VectorOfSpatialVec()
        mobility = osim.Vector()
        con.calcConstraintForces(state, body_forces, mobility)
        # one entry per constrained body, in the constraint's order: the crank (line body) first
        # OpenSim returns the constraint's reaction on the body: the foot's push is its negative
        reaction = body_forces.get(0).get(1)  # force part (ground frame)
        f = -np.array([reaction.get(0), reaction.get(1)])
        sign = 1.0 if side == "r" else -1.0
        arm = sign * np.array([np.sin(theta), np.cos(theta)])  # crank arm direction
        tangent = sign * np.array([np.cos(theta), -np.sin(theta)])  # pedal velocity direction
        out[side] = (float(-f @ arm), float(f @ tangent))
    return out
