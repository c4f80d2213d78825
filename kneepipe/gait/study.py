"""``kneepipe gait``: the calibration study of Pietersma (2014) on one subject's gait trial.

Steps: read and check every input; MB and FC calibration of each side
(:mod:`kneepipe.gait.calibration`); the six OpenSim models (:mod:`kneepipe.gait.osim_models`);
IK, MT lengths and velocities per model (:mod:`kneepipe.gait.simulate`); the tables
(:mod:`kneepipe.gait.tables`) and the figure. All files are first written into a scratch folder
beside the output folder and moved in (``os.replace``, atomic per file) only when every step
succeeded: a failed run leaves the output folder as it was.

Outputs (``<output>/``)
    ``calibration.json`` (every centre and axis by every method, in static-lab mm and model
    body m, with diagnostics); ``models/<MODEL>.osim``; ``ik/<MODEL>.mot``; ``ik_errors.csv``
    (per model and frame: OpenSim's RMS and max over all IK markers, RMS over pelvis and leg
    markers, mm); ``mt.csv`` (tidy: model, side, muscle, time_s, length_mm, velocity_mm_s,
    length_norm, velocity_norm_per_s, rest_length_mm); ``joint_centres.csv/.md``;
    ``ik_summary.csv/.md``; ``mt_peaks.csv``; ``mt_differences.csv``;
    ``mt_length_differences.md``; ``mt_velocity_differences.md``; ``clinical_decisions.csv/.md``;
    ``mt_curves_<side>.png``; ``summary.md``; ``summary.json`` (timings).
"""

from __future__ import annotations

import contextlib
import os
import shutil
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from kneepipe.errors import InputError, output_error
from kneepipe.io.atomic import dumps_json, make_output_folder, write_figure
from kneepipe.io.trc import read_trc, read_vertical_grf

from .calibration import SideCalibration, calibrate_side
from .config import GaitConfig
from .figure import mt_curves_figure
from .osim_models import (
    KneeCoupling,
    ModelSpec,
    derive_model,
    load_model,
    model_markers,
    require_opensim,
    study_models,
)
from .simulate import (
    MUSCLES,
    marker_errors_mm,
    muscle_names,
    muscle_tendon_lengths,
    run_inverse_kinematics,
    smoothed_velocity,
)
from .tables import (
    PAPER_JOINT_DIFFERENCES,
    clinical_decisions,
    differences_beside_paper,
    mean_sd,
    peak_differences,
    peak_table,
    to_markdown,
)

#: markers of the pelvis and legs (the calibrated segments and the feet)
LOWER_LIMB_PREFIXES = ("R.ASIS", "L.ASIS", "V.Sacral", "R.Thigh", "L.Thigh", "R.Shank", "L.Shank",
                       "R.Heel", "L.Heel", "R.Midfoot", "L.Midfoot", "R.Toe", "L.Toe")  # fmt: skip


@dataclass(frozen=True)
class GaitResult:
    """What a run produced: the output folder, the tables and the wall time per step (s)."""

    output: Path
    joint_centres: pd.DataFrame
    ik_summary: pd.DataFrame
    differences: pd.DataFrame
    decisions: pd.DataFrame
    seconds: dict[str, float]


def joint_centre_table(cals: dict[str, SideCalibration], hip_fc: str, knee_fc: str) -> pd.DataFrame:
    """FC vs MB per side: hip centre (pelvis frame), knee centre and axis (femur frame), mm/deg.

    Coordinates are in the model's body frames (x anterior, y superior, z right, mm), like the
    study's Tables 2 and 3 (whose pelvis and femur frames are anatomical, not the model's).

    Parameters
    ----------
    cals : dict
        side -> :class:`~kneepipe.gait.calibration.SideCalibration`.
    hip_fc, knee_fc : str
        The functional methods listed first (every method is listed).

    Returns
    -------
    DataFrame
        side, joint, fc_method, mb_x/y/z_mm, fc_x/y/z_mm, distance_mm, axis_angle_deg (knee).
    """
    rows = []
    for side, c in cals.items():
        for method in dict.fromkeys([hip_fc, "sphere", "score"]):
            mb, fc = c.hip_in_pelvis_m("mb") * 1000, c.hip_in_pelvis_m(method) * 1000
            rows.append(_centre_row(side, "hip centre (pelvis)", method, mb, fc, np.nan))
        for method in dict.fromkeys([knee_fc, "helical", "sara"]):
            mb = c.knee_centre_in_femur_m("mb") * 1000
            fc = c.knee_centre_in_femur_m(method) * 1000
            a = c.knee_axis_in_femur("mb")
            b = c.knee_axis_in_femur(method)
            ang = float(np.degrees(np.arccos(np.clip(abs(a @ b), -1, 1))))
            rows.append(_centre_row(side, "knee centre and axis (femur)", method, mb, fc, ang))
    return pd.DataFrame(rows)


def _centre_row(side, joint, method, mb, fc, angle) -> dict:
    return {
        "side": side,
        "joint": joint,
        "fc_method": method,
        **{f"mb_{k}_mm": v for k, v in zip("xyz", mb, strict=True)},
        **{f"fc_{k}_mm": v for k, v in zip("xyz", fc, strict=True)},
        "distance_mm": float(np.linalg.norm(fc - mb)),
        "axis_angle_deg": angle,
    }


def _summary_vs_paper(centres: pd.DataFrame, hip_fc: str, knee_fc: str) -> pd.DataFrame:
    hip = centres[(centres.joint.str.startswith("hip")) & (centres.fc_method == hip_fc)]
    knee = centres[(centres.joint.str.startswith("knee")) & (centres.fc_method == knee_fc)]
    rows = []
    for label, values, key in (
        ("hip centre FC vs MB (mm)", hip.distance_mm, "hip_centre_mm"),
        ("knee centre FC vs MB (mm)", knee.distance_mm, "knee_centre_mm"),
        ("knee axis FC vs MB (deg)", knee.axis_angle_deg, "knee_axis_deg"),
    ):
        mean, sd = PAPER_JOINT_DIFFERENCES[key]
        rows.append([label, mean_sd(values), f"{mean:.1f} ± {sd:.1f}"])
    this = f"this trial (mean ± SD over {len(hip)} side(s))"
    return pd.DataFrame(rows, columns=["quantity", this, "paper (3 subjects, both legs)"])


def analysis_windows(
    start_s: float,
    end_s: float,
    strikes: dict[str, np.ndarray],
    sides: tuple[str, ...],
    edge_s: float,
) -> dict[str, tuple[float, float, str]]:
    """Per side, the time window over which peaks are taken: the first complete gait cycle
    (foot strike to the next foot strike of that side, from the GRF), else the whole trial
    without the velocity filter's half window at each end (its edge estimates are poorer).

    Returns side -> (start_s, end_s, what).

    Parameters
    ----------
    start_s, end_s : float
        The trial's time range (s).
    strikes : dict of str to (k,) float
        Side -> foot-strike times (s).
    sides : tuple of str
        ``r`` and/or ``l``.
    edge_s : float
        Half the velocity filter's window (s).

    Returns
    -------
    dict of str to (float, float, str)
        Side -> (start_s, end_s, what the window is).
    """
    out = {}
    for side in sides:
        st = np.asarray(strikes.get(side, ()), dtype=float)
        if len(st) >= 2:
            out[side] = (float(st[0]), float(st[1]), "first complete gait cycle (GRF)")
        else:
            out[side] = (start_s + edge_s, end_s - edge_s, "whole trial less the filter edges")
    return out


def _in_window(mt: pd.DataFrame, windows: dict[str, tuple[float, float, str]]) -> np.ndarray:
    keep = np.zeros(len(mt), dtype=bool)
    for side, (a, b, _) in windows.items():
        keep |= (mt.side == side).to_numpy() & mt.time_s.between(a, b).to_numpy()
    return keep


def _tidy_mt(model: str, lengths: pd.DataFrame, dt_s: float, window: int) -> pd.DataFrame:
    rest = lengths.attrs["rest_length_m"]
    parts = []
    for col in lengths.columns[1:]:
        muscle, side = col.rsplit("_", 1)
        L = lengths[col].to_numpy()
        v = smoothed_velocity(L, dt_s, window)
        parts.append(
            pd.DataFrame(
                {
                    "model": model,
                    "side": side,
                    "muscle": muscle,
                    "time_s": lengths["time"].to_numpy(),
                    "length_mm": L * 1000,
                    "velocity_mm_s": v * 1000,
                    "length_norm": L / rest[col],
                    "velocity_norm_per_s": v / rest[col],
                    "rest_length_mm": rest[col] * 1000,
                }
            )
        )
    return pd.concat(parts, ignore_index=True)


def _clinical_reference(cfg: GaitConfig, peaks: pd.DataFrame) -> pd.DataFrame:
    if cfg.clinical_reference is not None:
        try:
            ref = pd.read_csv(cfg.clinical_reference)
        except Exception as exc:
            raise InputError(cfg.clinical_reference, f"cannot read the CSV ({exc})", "") from None
        need = {"muscle", "quantity", "mean", "sd", "source"}
        if not need <= set(ref.columns):
            raise InputError(
                cfg.clinical_reference,
                f"missing column(s) {sorted(need - set(ref.columns))}",
                "columns: muscle,quantity,mean,sd,source (quantity: length or velocity)",
            )
        bad = sorted(set(ref.muscle) - set(MUSCLES))
        if bad:
            raise InputError(
                cfg.clinical_reference, f"unknown muscle(s) {bad}", f"use {', '.join(MUSCLES)}",
                field="muscle",
            )  # fmt: skip
        return ref
    mb = (
        peaks[peaks.model == "MB"]
        .groupby("muscle")
        .agg(length=("peak_length_norm", "mean"), velocity=("peak_velocity_norm_per_s", "mean"))
    )
    rows = []
    for muscle, r in mb.iterrows():
        for q in ("length", "velocity"):
            mean = float(r[q])
            sd = mean * cfg.clinical_sd_percent / 100 if cfg.clinical_sd_percent else np.nan
            source = "this trial, MB model, mean of the sides (the subject walks unimpaired)"
            if cfg.clinical_sd_percent:
                source += f"; SD = gait.clinical_sd_percent = {cfg.clinical_sd_percent:g} %"
            rows.append({"muscle": muscle, "quantity": q, "mean": mean, "sd": sd, "source": source})
    return pd.DataFrame(rows)


#: vertical force above which a foot counts as loaded (N)
STANCE_THRESHOLD_N = 20.0


def read_knee_coupling(path: Path, sides: tuple[str, ...]) -> dict[str, KneeCoupling]:
    """A knee model's coupled motions from a CSV (docs/gait.md), per side.

    Columns: ``flexion_deg`` (increasing, positive = flexion), ``tx_mm``, ``ty_mm``, ``tz_mm``
    (tibia joint frame in the femur joint frame, femur axes of that side's OpenSim body,
    relative to zero flexion), optional ``rot_y_deg``, ``rot_x_deg`` and ``side`` (``r``/``l``;
    without it the rows serve every side; nothing is mirrored).

    Parameters
    ----------
    path : Path
        The CSV file.
    sides : tuple of str
        The sides to read (``r``, ``l``).

    Returns
    -------
    dict of str to KneeCoupling
        Side -> coupling (flexion and rotations in deg, translations converted to m).

    Raises
    ------
    InputError
        The CSV cannot be read, lacks a required column, or has no rows for a side, or a
        side's flexion is not increasing with at least 3 values.
    """
    try:
        frame = pd.read_csv(path)
    except Exception as exc:
        raise InputError(path, f"cannot read the CSV ({exc})", "") from None
    need = ["flexion_deg", "tx_mm", "ty_mm", "tz_mm"]
    missing = [c for c in need if c not in frame.columns]
    if missing:
        raise InputError(path, f"missing column(s) {missing}", f"columns: {', '.join(need)}")
    out = {}
    for side in sides:
        rows = frame[frame.side == side] if "side" in frame.columns else frame
        if rows.empty:
            raise InputError(path, f"no rows for side {side}", "add them", field="side")
        rot = None
        if {"rot_y_deg", "rot_x_deg"} <= set(frame.columns):
            rot = rows[["rot_y_deg", "rot_x_deg"]].to_numpy(dtype=float)
        try:
            out[side] = KneeCoupling(
                rows.flexion_deg.to_numpy(dtype=float),
                rows[["tx_mm", "ty_mm", "tz_mm"]].to_numpy(dtype=float) / 1000.0,
                rot,
                f"{path.name}",
            )
        except ValueError as exc:
            raise InputError(path, str(exc), "fix the table", field="flexion_deg") from None
    return out


def _check_inputs(cfg: GaitConfig):
    static = read_trc(cfg.static)
    walk = read_trc(cfg.walk)
    stance = {}
    if cfg.grf_setup is not None:
        time_s, vertical = read_vertical_grf(cfg.grf_setup)
        for side in cfg.sides:
            body = f"calcn_{side}"
            if body not in vertical:
                raise InputError(
                    cfg.grf_setup, f"no ExternalForce applied to {body}", "", field=body
                )
            fy = np.interp(walk.time_s, time_s, vertical[body])
            stance[side] = fy > STANCE_THRESHOLD_N
    return static, walk, stance


def run_gait_study(cfg: GaitConfig, log: Callable[[str], None] = print) -> GaitResult:
    """Run the whole study (see the module docstring).

    Parameters
    ----------
    cfg : GaitConfig
        A validated config (:func:`kneepipe.gait.config.load_gait_config`).
    log : callable, optional
        Receives one progress line per model.

    Returns
    -------
    GaitResult
        The output folder, the joint-centre table, the IK summary, the peak differences, the
        clinical decisions and the wall time per step (s).

    Raises
    ------
    KneepipeError
        OpenSim missing (with the fix), a bad input file (file, field, fix) or an output folder
        that cannot be written; nothing is then moved into the output folder.
    """
    require_opensim()
    t_start = time.perf_counter()
    seconds: dict[str, float] = {}
    static, walk, stance = _check_inputs(cfg)
    base = load_model(cfg.model)
    markers = model_markers(base)
    t0 = time.perf_counter()
    cals = {
        s: calibrate_side(
            static, walk, markers, s,
            hip_regression=cfg.hip_regression, cutoff_hz=cfg.filter_hz,
            knee_max_flexion_deg=cfg.knee_max_flexion_deg, stance=stance.get(s),
        )
        for s in cfg.sides
    }  # fmt: skip
    seconds["calibration"] = time.perf_counter() - t0
    specs = [
        s.__class__(**{**s.__dict__, "stance_limit_deg": cfg.stance_limit_deg})
        for s in study_models(cfg.hip_fc, cfg.knee_fc)
    ]
    couplings = None
    if cfg.knee_coupling is not None:
        couplings = read_knee_coupling(cfg.knee_coupling, cfg.sides)
        specs.append(ModelSpec("KF-C", "mb", cfg.knee_fc, "coupling", reference="KF"))
    out = make_output_folder(cfg.output)
    stage = Path(tempfile.mkdtemp(prefix=f".{out.name}.tmp-", dir=out.parent))
    try:
        (stage / "models").mkdir()
        (stage / "ik").mkdir()
        mt_parts, err_parts = [], []
        lower = [n for n in walk.names if n.startswith(LOWER_LIMB_PREFIXES)]
        for spec in specs:
            t0 = time.perf_counter()
            model = derive_model(base, spec, cals, couplings)
            seconds[f"derive {spec.name}"] = time.perf_counter() - t0
            model.printToXML(str(stage / "models" / f"{spec.name}.osim"))
            t0 = time.perf_counter()
            coords, errors = run_inverse_kinematics(
                model, cfg.walk, cfg.ik_setup, stage / "scratch" / spec.name, cfg.time_range_s
            )
            seconds[f"IK {spec.name}"] = time.perf_counter() - t0
            shutil.copyfile(
                stage / "scratch" / spec.name / "ik.mot", stage / "ik" / f"{spec.name}.mot"
            )
            per_marker = marker_errors_mm(
                errors.attrs["marker_locations"], walk.names, walk.points_mm, walk.time_s, lower
            )
            err_parts.append(
                pd.DataFrame(
                    {
                        "model": spec.name,
                        "time_s": errors["time"].to_numpy(),
                        "rms_all_markers_mm": errors["marker_error_RMS"].to_numpy() * 1000,
                        "max_all_markers_mm": errors["marker_error_max"].to_numpy() * 1000,
                        "rms_pelvis_leg_markers_mm": np.sqrt(
                            np.mean(per_marker.iloc[:, 1:].to_numpy() ** 2, axis=1)
                        ),
                    }
                )
            )
            t0 = time.perf_counter()
            lengths = muscle_tendon_lengths(model, coords, muscle_names(cfg.sides))
            mt_parts.append(
                _tidy_mt(spec.name, lengths, 1.0 / walk.rate_hz, cfg.velocity_window_frames)
            )
            seconds[f"MT {spec.name}"] = time.perf_counter() - t0
            log(f"  {spec.name}: IK marker RMS {err_parts[-1].rms_all_markers_mm.mean():.1f} mm")
        shutil.rmtree(stage / "scratch")
        mt = pd.concat(mt_parts, ignore_index=True)
        ik_err = pd.concat(err_parts, ignore_index=True)
        ik_summary = (
            ik_err.groupby("model", sort=False)
            .agg(
                rms_all_markers_mean_mm=("rms_all_markers_mm", "mean"),
                rms_all_markers_max_mm=("rms_all_markers_mm", "max"),
                max_marker_error_mm=("max_all_markers_mm", "max"),
                rms_pelvis_leg_mean_mm=("rms_pelvis_leg_markers_mm", "mean"),
                rms_pelvis_leg_max_mm=("rms_pelvis_leg_markers_mm", "max"),
            )
            .reset_index()
        )
        centres = joint_centre_table(cals, cfg.hip_fc, cfg.knee_fc)
        vs_paper = _summary_vs_paper(centres, cfg.hip_fc, cfg.knee_fc)
        strikes = {
            side: walk.time_s[1:][np.diff(mask.astype(int)) == 1] for side, mask in stance.items()
        }
        windows = analysis_windows(
            mt.time_s.min(), mt.time_s.max(), strikes, cfg.sides,
            cfg.velocity_window_frames / 2 / walk.rate_hz,
        )  # fmt: skip
        mt["in_window"] = _in_window(mt, windows)
        peaks = peak_table(mt[mt.in_window])
        refs = {s.name: s.reference for s in specs if s.reference}
        diffs = peak_differences(peaks, refs)
        decisions = clinical_decisions(peaks, _clinical_reference(cfg, peaks))
        seconds["total"] = time.perf_counter() - t_start
        _write_all(stage, cfg, cals, mt, ik_err, ik_summary, centres, vs_paper, peaks, diffs,
                   decisions, seconds, strikes, windows)  # fmt: skip
        _move_into(stage, out)
    finally:
        with contextlib.suppress(FileNotFoundError):
            shutil.rmtree(stage)
    return GaitResult(out, centres, ik_summary, diffs, decisions, seconds)


def _calibration_json(cfg: GaitConfig, cals: dict[str, SideCalibration]) -> dict:
    out = {"hip_regression": cfg.hip_regression, "hip_fc": cfg.hip_fc, "knee_fc": cfg.knee_fc}
    for side, c in cals.items():
        out[side] = {
            "hip_static_lab_mm": {k: v for k, v in c.hip_lab_mm.items()},
            "hip_pelvis_m": {k: c.hip_in_pelvis_m(k) for k in c.hip_lab_mm},
            "hip_femur_m": {k: c.hip_in_femur_m(k) for k in c.hip_lab_mm},
            "knee_centre_static_lab_mm": c.knee_centre_lab_mm,
            "knee_axis_static_lab": c.knee_axis_lab,
            "knee_centre_femur_m": {k: c.knee_centre_in_femur_m(k) for k in c.knee_centre_lab_mm},
            "knee_axis_femur": {k: c.knee_axis_in_femur(k) for k in c.knee_axis_lab},
            "static_lab_to_body_fit_rms_mm": c.body_fit_rms_mm,
            "diagnostics": c.diagnostics,
        }
    return out


def _write_all(stage, cfg, cals, mt, ik_err, ik_summary, centres, vs_paper, peaks, diffs,
               decisions, seconds, strikes, windows) -> None:  # fmt: skip
    def csv(name: str, frame: pd.DataFrame) -> None:
        frame.to_csv(stage / name, index=False, lineterminator="\n", float_format="%.6g")

    (stage / "calibration.json").write_text(dumps_json(_calibration_json(cfg, cals)))
    csv("mt.csv", mt)
    csv("ik_errors.csv", ik_err)
    csv("ik_summary.csv", ik_summary)
    (stage / "ik_summary.md").write_text(to_markdown(ik_summary, ".1f"))
    csv("joint_centres.csv", centres)
    (stage / "joint_centres.md").write_text(
        to_markdown(vs_paper) + "\n" + to_markdown(centres, ".1f")
    )
    csv("mt_peaks.csv", peaks)
    csv("mt_differences.csv", diffs)
    (stage / "mt_length_differences.md").write_text(
        to_markdown(differences_beside_paper(diffs, "length_diff_pct"))
    )
    (stage / "mt_velocity_differences.md").write_text(
        to_markdown(differences_beside_paper(diffs, "velocity_diff_pct"))
    )
    csv("clinical_decisions.csv", decisions)
    (stage / "clinical_decisions.md").write_text(to_markdown(decisions, ".4f"))
    for side in cfg.sides:
        title = "MT length and velocity per model (the walking trial; OpenSim, scaled gait2392)"
        if len(strikes.get(side, ())):
            title += "; dotted: foot strikes of this side (GRF)"
        fig = mt_curves_figure(mt, side, title, strikes.get(side, ()))
        write_figure(stage / f"mt_curves_{side}.png", fig, dpi=110)
        import matplotlib.pyplot as plt

        plt.close(fig)
    prov = _provenance(cfg, seconds)
    prov["peak_windows_s"] = {
        side: {"start": a, "end": b, "what": what} for side, (a, b, what) in windows.items()
    }
    (stage / "summary.json").write_text(dumps_json(prov))
    (stage / "summary.md").write_text(
        "# Gait calibration study\n\n## FC vs MB joint centres and axes\n\n"
        + to_markdown(vs_paper)
        + "\n## IK marker errors (OpenSim), mm\n\n"
        + to_markdown(ik_summary, ".1f")
        + "\n## Peak MT length differences (% of the reference peak)\n\n"
        + to_markdown(differences_beside_paper(diffs, "length_diff_pct"))
        + "\n## Peak MT velocity differences (% of the reference velocity range)\n\n"
        + to_markdown(differences_beside_paper(diffs, "velocity_diff_pct"))
        + "\nPeaks over: "
        + "; ".join(f"{side} {a:.2f}-{b:.2f} s ({w})" for side, (a, b, w) in windows.items())
        + f".\n\nWhole study: {seconds['total']:.1f} s.\n"
    )


def _sha256(path: Path) -> str:
    import hashlib

    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def _provenance(cfg: GaitConfig, seconds: dict[str, float]) -> dict:
    """Versions, settings, input files with their SHA-256, and wall times (summary.json)."""
    import dataclasses

    from kneepipe import __version__

    osim = require_opensim()
    settings = {k: v for k, v in dataclasses.asdict(cfg).items() if not isinstance(v, Path)}
    inputs = {
        k: {"path": str(v), "sha256": _sha256(v)}
        for k, v in dataclasses.asdict(cfg).items()
        if isinstance(v, Path) and k != "output" and v.is_file()
    }
    return {
        "kneepipe": __version__,
        "opensim": getattr(osim, "__version__", "unknown"),
        "settings": settings,
        "inputs": inputs,
        "seconds": seconds,
    }


def _move_into(stage: Path, out: Path) -> None:
    """Move every staged file into ``out`` (atomic rename per file, same file system)."""
    for src in sorted(p for p in stage.rglob("*") if p.is_file()):
        dest = out / src.relative_to(stage)
        try:
            dest.parent.mkdir(parents=True, exist_ok=True)
            with open(src, "rb+") as fh:
                os.fsync(fh.fileno())
            os.replace(src, dest)
        except OSError as exc:
            raise output_error(dest, exc) from None
