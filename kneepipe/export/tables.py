"""The joint functions of one knee model as tables on knots (pure numerics, no OpenSim).

An exported joint places a child frame in a parent frame as a function of ONE coordinate:
the model's driving TF flexion (kneepipe's Grood & Suntay JCS flexion, deg, positive in knee
flexion; in the exported file, radians).

Frames (docs/conventions.md): the parent frame of both joints is the femur ACS, the child frame
the tibia ACS (TF) or the patella ACS (PF), each fixed in its bone's canonical mesh frame. The
relative pose ``T_facs_cacs = inv(T_femur_acs) @ T_femur_child @ T_child_acs`` is split into

- three rotations, body-fixed (intrinsic) about -Z, X, Y: ``R = Rz(-a1) Rx(a2) Ry(a3)``, the
  femur ACS z (the JCS flexion axis e1) first, turned so that ``a1`` is positive in flexion
  (a right-handed turn about the lateral +z extends the knee). For the tibia these are the
  Grood & Suntay JCS angles (``a1`` the JCS flexion), for the patella the PF JCS angles of the
  paper's Fig. 1 (``a1`` minus the paper's PF flexion, which is negative in knee flexion);
- three translations: the child ACS origin in femur-ACS axes (m).

This is the decomposition of OpenSim's CustomJoint with rotation axes z, x, y and translation
axes x, y, z (the translations expressed in the parent frame), so that a spline through each
column reproduces the model's poses at the knots exactly.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike
from scipy.spatial.transform import Rotation

from ..geometry.transforms import invert_transform
from ..models.base import FloatArray, KneeModel, TFFlexionUnreachable

#: Rotation axes of the exported joints, in order (body-fixed sequence), in the parent frame.
ROTATION_AXES: tuple[tuple[float, float, float], ...] = ((0, 0, -1), (1, 0, 0), (0, 1, 0))
#: Sign of each rotation value relative to the scipy ``ZXY`` Euler angle (the first axis is -z).
_ROTATION_SIGNS = np.array([-1.0, 1.0, 1.0])
#: Translation axes of the exported joints (parent-frame x, y, z).
TRANSLATION_AXES: tuple[tuple[float, float, float], ...] = ((1, 0, 0), (0, 1, 0), (0, 0, 1))
EULER_SEQUENCE = "ZXY"  # scipy: upper case = intrinsic (body-fixed)
MM_TO_M = 1e-3


@dataclass(frozen=True)
class JointTable:
    """One joint's six functions of the coordinate, on knots.

    Attributes
    ----------
    knots_deg : (n,) float
        Strictly increasing coordinate values (driving TF flexion, deg).
    rotations_rad : (n, 3) float
        Body-fixed angles about -Z, X, Y (:data:`ROTATION_AXES`) of the child frame in the
        parent frame (rad), continuous along the knots (unwrapped).
    translations_m : (n, 3) float
        Child frame origin in parent-frame axes (m).
    """

    knots_deg: FloatArray
    rotations_rad: FloatArray
    translations_m: FloatArray


@dataclass(frozen=True)
class KneeTables:
    """Both joints of one knee model, sharing the coordinate and the knots.

    Attributes
    ----------
    tf, pf : JointTable
        Tibia ACS and patella ACS in the femur ACS.
    gaps_deg : list of float
        Requested knots where the model has no pose (its PF tendon cannot close or its TF axis
        cannot reach the flexion); left out, so the splines bridge interior gaps.
    """

    tf: JointTable
    pf: JointTable
    gaps_deg: list[float] = field(default_factory=list)

    @property
    def range_deg(self) -> tuple[float, float]:
        """Coordinate range (deg): the first and last knot."""
        return float(self.tf.knots_deg[0]), float(self.tf.knots_deg[-1])


#: Extra knots either side of a breakpoint (deg): they confine a cubic spline's rounding of
#: the kink to a fraction of a degree.
REFINE_DEG: tuple[float, ...] = (0.05, 0.15, 0.35)


def model_breakpoints_deg(model: KneeModel) -> FloatArray:
    """Flexions (deg) where a model's functions have kinks (found by duck typing, so new model
    types need no change here): the knots of piecewise models (``knots_deg``: the INT TF
    model's measured poses) and the ends of an axis schedule (``joint.theta0_deg`` /
    ``theta1_deg``: the moving axis is clamped outside its calibration poses). Empty for
    smooth models.

    Parameters
    ----------
    model : KneeModel
        A calibrated TF + PF model.

    Returns
    -------
    (b,) float
        Sorted unique breakpoints (deg).
    """
    pts: list[float] = []
    for part in (model.tf, model.pf):
        pts.extend(np.asarray(getattr(part, "knots_deg", []), dtype=float).ravel().tolist())
        joint = getattr(part, "joint", None)
        for name in ("theta0_deg", "theta1_deg"):
            value = getattr(joint, name, None)
            if isinstance(value, int | float) and np.isfinite(value):
                pts.append(float(value))
    return np.unique(np.asarray(pts, dtype=float))


def export_knots_deg(grid_deg: ArrayLike, breakpoints_deg: ArrayLike = ()) -> FloatArray:
    """Knots: the curve grid plus, inside it, the model's breakpoints and
    :data:`REFINE_DEG` either side of each (points closer than 1e-6 deg to a grid angle are
    not added), sorted.

    Parameters
    ----------
    grid_deg : (g,) float
        The curve grid (deg), e.g. -10 ... 120 step 1 (``models.curve_range_deg``).
    breakpoints_deg : (b,) float
        From :func:`model_breakpoints_deg`.

    Returns
    -------
    (n,) float
        Sorted unique knots (deg).

    Raises
    ------
    ValueError
        The grid has fewer than two distinct angles.
    """
    grid = np.unique(np.asarray(grid_deg, dtype=float))
    if grid.size < 2:
        raise ValueError("the export needs at least two knots")
    bp = np.asarray(breakpoints_deg, dtype=float).ravel()
    bp = np.concatenate([bp, *(bp + d for d in REFINE_DEG), *(bp - d for d in REFINE_DEG)])
    bp = bp[(bp > grid[0]) & (bp < grid[-1])]
    bp = bp[np.min(np.abs(bp[:, None] - grid[None, :]), axis=1, initial=np.inf) > 1e-6]
    return np.unique(np.concatenate([grid, bp]))


def model_poses(model: KneeModel, th_deg: ArrayLike) -> tuple[FloatArray, FloatArray]:
    """``(T_femur_tibia, T_femur_patella)`` (n, 4, 4), femur mesh frame, mm; NaN where the model
    has no pose (as :mod:`kneepipe.models.predict` leaves those angles out of the curves).

    Parameters
    ----------
    model : KneeModel
        A calibrated TF + PF model.
    th_deg : (n,) float
        TF flexion (deg).

    Returns
    -------
    T_femur_tibia, T_femur_patella : (n, 4, 4) float
        Bone mesh frame -> femur mesh frame (mm); all NaN at an angle with no pose.
    """
    th = np.asarray(th_deg, dtype=float).ravel()
    try:
        T_femur_tibia = model.tf.pose(th)
    except TFFlexionUnreachable:
        T_femur_tibia = np.full((len(th), 4, 4), np.nan)
        for i, t in enumerate(th):
            try:
                T_femur_tibia[i] = model.tf.pose(np.array([t]))[0]
            except TFFlexionUnreachable:
                continue
    T_femur_patella = np.full_like(T_femur_tibia, np.nan)
    ok = np.all(np.isfinite(T_femur_tibia), axis=(1, 2))
    if np.any(ok):
        T_femur_patella[ok] = model.pf.pose(th[ok], T_femur_tibia[ok], on_no_root="nan")
    return T_femur_tibia, T_femur_patella


def joint_table(
    knots_deg: ArrayLike, T_parent_child: ArrayLike, T_parent_acs: ArrayLike,
    T_child_acs: ArrayLike,
) -> JointTable:
    """Table of one joint from the child's poses at the knots.

    Parameters
    ----------
    knots_deg : (n,) float
    T_parent_child : (n, 4, 4) float
        Child mesh frame -> parent (femur) mesh frame, mm.
    T_parent_acs, T_child_acs : (4, 4) float
        Each bone's ACS in its mesh frame, mm.

    Returns
    -------
    JointTable
        The knots (deg), the child ACS's angles in the parent ACS (:data:`ROTATION_AXES`, rad,
        unwrapped) and its origin in parent ACS axes (m).
    """
    T = invert_transform(np.asarray(T_parent_acs, dtype=float)) @ np.asarray(
        T_parent_child, dtype=float) @ np.asarray(T_child_acs, dtype=float)
    angles = Rotation.from_matrix(T[:, :3, :3]).as_euler(EULER_SEQUENCE)
    return JointTable(
        np.asarray(knots_deg, dtype=float).copy(),
        np.unwrap(angles, axis=0) * _ROTATION_SIGNS,
        T[:, :3, 3] * MM_TO_M,
    )


def knee_tables(
    model: KneeModel,
    T_femur_acs: ArrayLike,
    T_tibia_acs: ArrayLike,
    T_patella_acs: ArrayLike,
    grid_deg: ArrayLike,
) -> KneeTables:
    """The TF and PF tables of one model on the curve grid (plus its breakpoints).

    Parameters
    ----------
    model : KneeModel
    T_femur_acs, T_tibia_acs, T_patella_acs : (4, 4) float
        ACS in each bone's mesh frame (mm).
    grid_deg : (g,) float
        Curve grid (deg, increasing).

    Returns
    -------
    KneeTables
        Knots where the model is defined; ``gaps_deg`` the others.

    Raises
    ------
    ValueError
        The model is defined at fewer than two knots.
    """
    knots = export_knots_deg(grid_deg, model_breakpoints_deg(model))
    T_femur_tibia, T_femur_patella = model_poses(model, knots)
    ok = np.all(np.isfinite(T_femur_tibia), axis=(1, 2)) & np.all(
        np.isfinite(T_femur_patella), axis=(1, 2)
    )
    if ok.sum() < 2:
        raise ValueError("the model is defined at fewer than two angles of the curve grid")
    kept = knots[ok]
    return KneeTables(
        joint_table(kept, T_femur_tibia[ok], T_femur_acs, T_tibia_acs),
        joint_table(kept, T_femur_patella[ok], T_femur_acs, T_patella_acs),
        knots[~ok].tolist(),
    )


def joint_transform(rotations_rad: ArrayLike, translations_m: ArrayLike) -> FloatArray:
    """Child frame -> parent frame (n, 4, 4), in METRES, of rotation and translation values
    (the forward map of :func:`joint_table`, as OpenSim's CustomJoint composes them).

    Parameters
    ----------
    rotations_rad : (n, 3) or (3,) float
        Angles about :data:`ROTATION_AXES` (rad).
    translations_m : (n, 3) or (3,) float
        Child origin in parent axes (m).

    Returns
    -------
    (n, 4, 4) float
        Child ACS -> parent ACS, translation in m.
    """
    rot = np.atleast_2d(np.asarray(rotations_rad, dtype=float))
    out = np.tile(np.eye(4), (len(rot), 1, 1))
    out[:, :3, :3] = Rotation.from_euler(EULER_SEQUENCE, rot * _ROTATION_SIGNS).as_matrix()
    out[:, :3, 3] = np.atleast_2d(np.asarray(translations_m, dtype=float))
    return out


def bone_poses_from_table(
    table: JointTable, T_parent_acs: ArrayLike, T_child_acs: ArrayLike,
    rows: Sequence[int] | slice = slice(None),
) -> FloatArray:
    """``T_parent_child`` (n, 4, 4), mesh frames, mm, rebuilt from a table (its knots).

    Parameters
    ----------
    table : JointTable
        One joint's table (deg, rad, m).
    T_parent_acs, T_child_acs : (4, 4) float
        Each bone's ACS in its mesh frame, mm.
    rows : sequence of int or slice
        Knots to rebuild (default all).

    Returns
    -------
    (n, 4, 4) float
        Child mesh frame -> parent mesh frame (mm), one per selected knot.
    """
    T = joint_transform(table.rotations_rad[rows], table.translations_m[rows])
    T[:, :3, 3] /= MM_TO_M
    return np.asarray(T_parent_acs, dtype=float) @ T @ invert_transform(
        np.asarray(T_child_acs, dtype=float))
