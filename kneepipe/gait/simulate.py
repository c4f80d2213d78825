"""Inverse kinematics and muscle-tendon lengths by OpenSim, velocities by a smoothing derivative.

- IK: OpenSim's ``InverseKinematicsTool`` with the trial's IK set-up (marker and coordinate
  task weights, e.g. ``subject01_Setup_IK.xml``), the model's own virtual markers and the trial's
  .trc; OpenSim's per-frame marker error report (``marker_error_RMS``, ``marker_error_max``).
- MT lengths: ``Muscle.getLength`` after setting each IK frame's coordinates (``realizePosition``).
- MT velocities: the first derivative of a Savitzky-Golay filter (cubic, 9 frames = 0.15 s at
  60 Hz; Savitzky & Golay 1964): a local least-squares polynomial fit, so the derivative is
  smoothed without phase lag. The study took "the numerical derivative of MT length with
  respect to time" (Pietersma 2014, section 2.5) without naming a filter.
- Normalisation: lengths and velocities divided by the MT length in the anatomical position
  (every coordinate at zero), the "rest length" of Delp et al. (1996) and Arnold et al. (2006).
"""

from __future__ import annotations

import contextlib
import os
import sys
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
from scipy.signal import savgol_filter

from kneepipe.errors import InputError
from kneepipe.io.trc import read_opensim_table

from .osim_models import require_opensim

#: the study's four muscles, gait2392 names without the side suffix
MUSCLES = ("psoas", "semimem", "rect_fem", "med_gas")


def run_inverse_kinematics(
    model: Any,
    trc_path: Path,
    setup_xml: Path,
    out_dir: Path,
    time_range_s: tuple[float, float] | None = None,
) -> tuple[pd.DataFrame, pd.DataFrame]:
    """Run OpenSim's IK tool; return (coordinates, marker errors) tables.

    Parameters
    ----------
    model : opensim.Model
    trc_path : Path
        The marker trial.
    setup_xml : Path
        An ``InverseKinematicsTool`` set-up whose task set (markers, weights) is used; its model
        file, marker file, time range and output names are replaced.
    out_dir : Path
        A scratch folder for OpenSim's own files (not atomic; the caller moves the results).
    time_range_s : (float, float), optional
        Default: the whole trial.

    Returns
    -------
    coordinates : DataFrame
        ``time`` and every coordinate (deg for rotations, m for translations), one row per frame.
    errors : DataFrame
        ``time``, ``total_squared_error`` (m^2), ``marker_error_RMS`` and ``marker_error_max`` (m).
    """
    osim = require_opensim()
    out_dir.mkdir(parents=True, exist_ok=True)
    try:
        tool = osim.InverseKinematicsTool(str(setup_xml))
    except Exception as exc:
        raise InputError(setup_xml, f"OpenSim cannot read the IK set-up ({exc})", "") from None
    tool.setName("ik")
    tool.setModel(model)
    tool.setMarkerDataFileName(str(trc_path))
    if time_range_s is None:
        data = osim.TimeSeriesTableVec3(str(trc_path))
        times = data.getIndependentColumn()
        time_range_s = (float(times[0]), float(times[len(times) - 1]))
    tool.setStartTime(time_range_s[0])
    tool.setEndTime(time_range_s[1])
    tool.setResultsDir(str(out_dir))
    mot = out_dir / "ik.mot"
    tool.setOutputMotionFileName(str(mot))
    tool.set_report_errors(True)
    tool.set_report_marker_locations(True)
    with _native_stdout_silenced():  # OpenSim prints a model summary on stdout at every run
        ok = tool.run()
    if not ok or not mot.is_file():
        raise InputError(trc_path, "OpenSim inverse kinematics failed", "see the OpenSim log")
    coords = read_opensim_table(mot)
    errors = read_opensim_table(out_dir / "ik_ik_marker_errors.sto")
    errors.attrs["marker_locations"] = read_opensim_table(
        out_dir / "ik_ik_model_marker_locations.sto"
    )
    return coords, errors


def marker_errors_mm(
    locations: pd.DataFrame,
    trial_names: tuple[str, ...],
    trial_points_mm: np.ndarray,
    trial_time_s: np.ndarray,
    markers: list[str],
) -> pd.DataFrame:
    """Distance (mm) between each model marker after IK and its measured position, per frame.

    Parameters
    ----------
    locations : DataFrame
        OpenSim's ``*_ik_model_marker_locations.sto`` (``<name>_tx/_ty/_tz`` in m, ground).
    trial_names, trial_points_mm, trial_time_s
        The .trc trial (names, (n, m, 3) mm, (n,) s).
    markers : list of str
        The markers to report (those present in both).

    Returns
    -------
    pandas.DataFrame
        ``time`` (s) and one column per reported marker: distance (mm) to the measured marker
        at the nearest trial frame.
    """
    rows = {}
    idx = [int(np.argmin(np.abs(trial_time_s - t))) for t in locations["time"].to_numpy()]
    for name in markers:
        cols = [f"{name}_tx", f"{name}_ty", f"{name}_tz"]
        if name not in trial_names or not all(c in locations.columns for c in cols):
            continue
        model_mm = locations[cols].to_numpy() * 1000.0
        meas = trial_points_mm[idx, trial_names.index(name)]
        rows[name] = np.linalg.norm(model_mm - meas, axis=1)
    out = pd.DataFrame(rows)
    out.insert(0, "time", locations["time"].to_numpy())
    return out


@contextlib.contextmanager
def _native_stdout_silenced() -> Iterator[None]:
    """Send the process's C-level stdout (file descriptor 1) to /dev/null for a block."""
    sys.stdout.flush()
    try:
        saved = os.dup(1)
    except OSError:  # no real stdout (some embedded interpreters)
        yield
        return
    try:
        with open(os.devnull, "w") as devnull:
            os.dup2(devnull.fileno(), 1)
            yield
    finally:
        os.dup2(saved, 1)
        os.close(saved)


def _set_coordinates(model: Any, state: Any, row: pd.Series) -> None:
    cs = model.getCoordinateSet()
    for j in range(cs.getSize()):
        c = cs.get(j)
        name = c.getName()
        if name not in row.index:
            continue
        v = float(row[name])
        c.setValue(state, np.radians(v) if c.getMotionType() == 1 else v, False)
    model.realizePosition(state)


def muscle_names(sides: tuple[str, ...]) -> list[str]:
    """gait2392 names of the study's muscles for the given sides (``r``, ``l``).

    Parameters
    ----------
    sides : tuple of str
        ``r`` and/or ``l``.

    Returns
    -------
    list of str
        ``<muscle>_<side>`` for each side in order, muscles in :data:`MUSCLES` order.
    """
    return [f"{m}_{s}" for s in sides for m in MUSCLES]


def muscle_tendon_lengths(model: Any, coords: pd.DataFrame, names: list[str]) -> pd.DataFrame:
    """MT length (m) of each muscle at each IK frame, and at rest (all coordinates zero).

    Parameters
    ----------
    model : opensim.Model
        The model IK was run with.
    coords : pandas.DataFrame
        IK coordinates: ``time`` (s) and one column per coordinate (rotations in deg,
        translations in m).
    names : list of str
        Muscle names in the model.

    Returns
    -------
    DataFrame
        ``time`` and one column per muscle (m); ``attrs['rest_length_m']`` maps muscle -> MT
        length in the anatomical position (m).

    Raises
    ------
    InputError
        The model lacks one of the muscles.
    """
    state = model.initSystem()
    muscles = model.getMuscles()
    missing = [n for n in names if muscles.getIndex(n) < 0]
    if missing:
        raise InputError(None, f"the model has no muscle(s) {missing}", "use a gait2392 model")
    handles = [muscles.get(n) for n in names]
    cs = model.getCoordinateSet()
    for j in range(cs.getSize()):
        cs.get(j).setValue(state, 0.0, False)
    model.realizePosition(state)
    rest = {n: float(h.getLength(state)) for n, h in zip(names, handles, strict=True)}
    rows = []
    for _, row in coords.iterrows():
        _set_coordinates(model, state, row)
        rows.append([float(h.getLength(state)) for h in handles])
    out = pd.DataFrame(np.asarray(rows), columns=names)
    out.insert(0, "time", coords["time"].to_numpy())
    out.attrs["rest_length_m"] = rest
    return out


def smoothed_velocity(
    values: np.ndarray, dt_s: float, window_frames: int = 9, polyorder: int = 3
) -> np.ndarray:
    """d(values)/dt along axis 0 by a Savitzky-Golay derivative (units per second).

    Parameters
    ----------
    values : (n, ...) float
        Equally spaced samples.
    dt_s : float
        Sampling interval (s).
    window_frames : int
        Odd window length (frames); 9 frames = 0.15 s at 60 Hz.
    polyorder : int
        Local polynomial order.

    Returns
    -------
    (n, ...) float
        The derivative (units of ``values`` per second), same shape.

    Raises
    ------
    ValueError
        ``window_frames`` is even or not larger than ``polyorder``.
    """
    if window_frames % 2 == 0 or window_frames <= polyorder:
        raise ValueError("window_frames must be odd and larger than polyorder")
    return savgol_filter(
        values, window_frames, polyorder, deriv=1, delta=dt_s, axis=0, mode="interp"
    )
