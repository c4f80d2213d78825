"""``kneepipe pedal``: the knee-model study of companion paper 001 on OpenSim (docs/pedal.md).

Per knee model of the config (contact = the reference): the pedaling model
(:mod:`~kneepipe.pedal.model`), its closed-chain kinematics (:mod:`~kneepipe.pedal.kinematics`),
one MocoInverse solve (:mod:`~kneepipe.pedal.solve`) and the outputs compared as the paper does
(:mod:`~kneepipe.pedal.compare`).

Outputs (``<output>/``, each file written atomically):

- ``solution_<knee>.csv``: the solution table per mesh time (activations, excitations, muscle
  forces, reserve torques, pedal forces, joint reactions, quadriceps moment arms and MT lengths,
  equation-of-motion residuals);
- ``curves_<knee>.csv``: the compared outputs (:func:`~kneepipe.pedal.compare.paper_outputs`);
- ``rms.csv`` (long: kind, name, model, rms, normaliser, rms_percent, paper_percent) and
  ``rms.md`` (the table beside the paper's Table 1);
- ``pedal.png``: the curves over the crank angle;
- ``summary.json``: per knee the assembly error, solve time, iterations, status, largest
  residual and reserve, mean pedal power, and for a subject knee the largest out-of-plane
  motion its table holds and the planar knee leaves out (``dropped_out_of_plane``); versions
  and settings.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable
from dataclasses import dataclass
from importlib import resources
from pathlib import Path

import numpy as np
import pandas as pd

from kneepipe.errors import InputError
from kneepipe.io.atomic import make_output_folder, write_csv, write_figure, write_json, write_text

from ..gait.osim_models import load_model, require_opensim
from ..gait.study import read_knee_coupling
from .compare import normalised_rms, paper_outputs
from .config import PedalConfig, contact_variant_name
from .kinematics import assemble_cycle
from .model import KneeSpec, build_pedal_model
from .solve import solve_cycle

REFERENCE = "contact"


@dataclass
class PedalResult:
    """What ``kneepipe pedal`` wrote: the output folder, the RMS table, per-knee summaries."""

    output: Path
    rms: pd.DataFrame
    knees: dict[str, dict]
    seconds: float


def paper_table1() -> pd.DataFrame:
    """The paper's Table 1 (four-bar and pin vs contact, %), as shipped in kneepipe/data.

    Returns
    -------
    pandas.DataFrame
        ``kind, name, fourbar, pin, normaliser, note``: one row per output, RMS in %.
    """
    with resources.files("kneepipe.data").joinpath("pedal_paper_table1.csv").open() as fh:
        return pd.read_csv(fh, comment="#")


def knee_spec(cfg: PedalConfig, knee: str) -> KneeSpec:
    """The knee model named ``knee``: one of the paper's three, a ``+/-k SD`` variant of the
    contact knee (``cfg.contact_sd``), or a subject knee of ``cfg.coupling_knees``.

    A subject knee is the right-side table of its knee_coupling CSV (written by ``kneepipe
    export STUDY --format coupling``: the tibia's displacement from its 0-deg pose in the
    femur ACS, mm). The pedaling knee is sagittal like the paper's three (flexion with the
    anterior and superior translations of gait2392's knee), so its ``tx``/``ty`` columns are
    used and ``tz``, ``rot_y`` and ``rot_x`` are not; the curves turn about gait2392's
    epicondylar midpoint (placement, not scaling: docs/pedal.md).

    Parameters
    ----------
    cfg : PedalConfig
        The validated pedal config.
    knee : str
        Knee model name.

    Returns
    -------
    KneeSpec
        The knee (a subject knee as ``coupling``: flexion in deg, translations in m).

    Raises
    ------
    InputError
        A subject knee's CSV is unusable (:func:`kneepipe.gait.study.read_knee_coupling`).
    """
    for k in cfg.contact_sd:
        if knee == contact_variant_name(k):
            return KneeSpec("contact", coupling_sd=k)
    if knee not in cfg.coupling_knees:
        return KneeSpec(knee)
    coupling = read_knee_coupling(cfg.coupling_knees[knee], ("r",))["r"]
    translation = np.asarray(coupling.translation_m, dtype=float)[:, :2]
    return KneeSpec(
        "coupling",
        flexion_deg=tuple(float(f) for f in coupling.flexion_deg),
        translation_m=tuple((float(x), float(y)) for x, y in translation),
    )


def dropped_motion(cfg: PedalConfig, knee: str) -> dict[str, float] | None:
    """What the planar pedaling knee leaves out of a subject knee's coupling table.

    Parameters
    ----------
    cfg : PedalConfig
        The validated pedal config.
    knee : str
        Knee model name.

    Returns
    -------
    dict or None
        The largest absolute ML translation ``tz_mm`` (mm) and rotations ``rot_y_deg``,
        ``rot_x_deg`` (deg) of the table's right side over its flexion range; None for a knee
        that is not a subject knee of ``cfg.coupling_knees``.

    Raises
    ------
    InputError
        A subject knee's CSV is unusable.
    """
    if knee not in cfg.coupling_knees:
        return None
    coupling = read_knee_coupling(cfg.coupling_knees[knee], ("r",))["r"]
    tz_mm = 1000.0 * np.abs(np.asarray(coupling.translation_m, dtype=float)[:, 2]).max()
    rot = coupling.rotation_deg
    rot_max = np.zeros(2) if rot is None else np.abs(np.asarray(rot, dtype=float)).max(axis=0)
    return {"tz_mm": float(tz_mm), "rot_y_deg": float(rot_max[0]), "rot_x_deg": float(rot_max[1])}


def _solve_knee(
    cfg: PedalConfig, base: object, knee: str, log: Callable[[str], None], guess: object = None
) -> tuple:
    seat, load, settings = cfg.seat(), cfg.load(), cfg.solver()
    dropped = dropped_motion(cfg, knee)
    if dropped is not None:
        log(
            f"{knee:<8} the planar pedaling knee leaves out the table's tz up to "
            f"{dropped['tz_mm']:.2f} mm, rot_y up to {dropped['rot_y_deg']:.2f} deg and rot_x "
            f"up to {dropped['rot_x_deg']:.2f} deg (docs/pedal.md)"
        )
    model = build_pedal_model(base, knee_spec(cfg, knee), seat, load, cfg.muscles)
    crank = np.arange(-settings.margin_deg, 360.0 + settings.margin_deg + 1e-9, settings.step_deg)
    cycle = assemble_cycle(model, seat, crank)
    sol = solve_cycle(model, cycle, load, settings, guess)
    t = sol.table
    power = (t["pedal_r_tangential"] + t["pedal_l_tangential"]).iloc[:-1].mean()
    summary = {
        "assembly_error_m": float(cycle["constraint_error"].max()),
        "solve_s": sol.seconds,
        "iterations": sol.iterations,
        "status": sol.status,
        "success": sol.success,
        "max_residual_Nm": sol.max_residual(),
        "max_reserve_Nm": sol.max_reserve(),
        "mean_pedal_power_W": float(power * seat.crank_length_m * load.omega_rad_s),
        "knee_flexion_range_deg": [
            float(-np.degrees(cycle["knee_angle_r"].max())),
            float(-np.degrees(cycle["knee_angle_r"].min())),
        ],
    }
    if dropped is not None:
        summary["dropped_out_of_plane"] = dropped
    log(
        f"{knee:<8} {sol.status} in {sol.seconds:.1f} s ({sol.iterations} iterations), "
        f"residual <= {summary['max_residual_Nm']:.2g} N m, reserves <= "
        f"{summary['max_reserve_Nm']:.2g} N m, pedal power {summary['mean_pedal_power_W']:.1f} W"
    )
    return t, summary, sol.moco


def rms_against_reference(curves: dict[str, pd.DataFrame]) -> pd.DataFrame:
    """Long table of every model's normalised RMS differences against the contact knee, with
    the paper's Table 1 value where it has one (``paper_percent``).

    Parameters
    ----------
    curves : dict of str to pandas.DataFrame
        Knee name -> its outputs over the crank angle
        (:func:`~kneepipe.pedal.compare.paper_outputs`); holds the contact knee.

    Returns
    -------
    pandas.DataFrame
        ``kind, name, model, rms, normaliser, rms_percent, paper_percent`` (NaN where the paper
        has no value); empty with those columns when only the contact knee was solved.
    """
    paper = paper_table1()
    frames = []
    for knee, c in curves.items():
        if knee == REFERENCE:
            continue
        r = normalised_rms(curves[REFERENCE], c)
        r.insert(2, "model", knee)
        frames.append(r)
    if not frames:
        return pd.DataFrame(
            columns=["kind", "name", "model", "rms", "normaliser", "rms_percent", "paper_percent"]
        )
    out = pd.concat(frames, ignore_index=True)
    long_paper = paper.melt(
        id_vars=["kind", "name"],
        value_vars=["fourbar", "pin"],
        var_name="model",
        value_name="paper_percent",
    )
    return out.merge(long_paper, on=["kind", "name", "model"], how="left")


def rms_markdown(rms: pd.DataFrame) -> str:
    """The RMS table as Markdown: one row per output, kneepipe's and the paper's % per model.

    Parameters
    ----------
    rms : pandas.DataFrame
        As :func:`rms_against_reference` returns.

    Returns
    -------
    str
        Markdown table with the normaliser (``100 % =``, with its unit) per output; one
        sentence when ``rms`` is empty.
    """
    if rms.empty:
        return "No model besides the contact knee was solved.\n"
    models = sorted(rms["model"].unique())
    head = ["output", *[f"{m} % (paper %)" for m in models], "100 % ="]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    by_output = rms.set_index(["kind", "name", "model"])
    for kind, name in dict.fromkeys(zip(rms["kind"], rms["name"], strict=True)):
        cells = [f"{kind} {name}"]
        for m in models:
            if (kind, name, m) not in by_output.index:
                cells.append("")
                continue
            row = by_output.loc[(kind, name, m)]
            paper = row["paper_percent"]
            cells.append(
                f"{row['rms_percent']:.1f}" + (f" ({paper:.1f})" if pd.notna(paper) else "")
            )
            n = row["normaliser"]
        unit = {"force": "N", "jrf": "N", "moment_arm": "m", "mt_length": "m"}.get(kind, "")
        cells.append("-" if kind == "excitation" else f"{n:.4g} {unit}")
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def curves_figure(curves: dict[str, pd.DataFrame]) -> object:
    """Knee reaction, quadriceps and hamstring forces, quadriceps moment arm and MT length over
    the crank angle, one line per knee model.

    Parameters
    ----------
    curves : dict of str to pandas.DataFrame
        Knee name -> its outputs over the crank angle
        (:func:`~kneepipe.pedal.compare.paper_outputs`).

    Returns
    -------
    matplotlib.figure.Figure
        2 x 3 panels over crank angle 0-360 deg (forces in N, moment arm and length in m).
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    panels = [
        ("jrf:knee_x", "knee reaction x (tibia, N)"),
        ("jrf:knee_y", "knee reaction y (tibia, N)"),
        ("force:VASL", "vastus lateralis force (N)"),
        ("force:BFSH", "biceps femoris SH force (N)"),
        ("moment_arm:vas_lat_r", "vastus lateralis moment arm (m)"),
        ("mt_length:vas_lat_r", "vastus lateralis MT length (m)"),
    ]
    fig, axes = plt.subplots(2, 3, figsize=(12, 6.5), constrained_layout=True)
    for ax, (col, title) in zip(axes.ravel(), panels, strict=True):
        for knee, c in curves.items():
            if col in c.columns:
                ax.plot(c["crank_deg"], c[col], label=knee, lw=1.5)
        ax.set_title(title, fontsize=10)
        ax.set_xlabel("crank angle (deg)")
        ax.set_xlim(0, 360)
    axes[0, 0].legend(fontsize=8)
    return fig


def run_pedal_study(cfg: PedalConfig, log: Callable[[str], None] = print) -> PedalResult:
    """Solve every knee model of ``cfg`` and write the outputs (see the module docstring).

    Parameters
    ----------
    cfg : PedalConfig
        The validated pedal config.
    log : callable
        Called with a progress line per step.

    Returns
    -------
    PedalResult
        Output folder, RMS table, per-knee summaries and wall time (s).

    Raises
    ------
    KneepipeError
        OpenSim missing (with the fix), the model file missing or unreadable, an output folder
        that cannot be written.
    """
    osim = require_opensim()
    t_start = time.perf_counter()
    if not cfg.model.is_file():
        raise InputError(cfg.model, "model file not found", "check pedal.model in the config")
    base = load_model(cfg.model)
    out = make_output_folder(cfg.output)
    curves, knees = {}, {}
    guess = None
    # the reference first; its solution warm-starts the others (same variables and mesh)
    for knee in sorted(cfg.solved_knees(), key=lambda k: k != REFERENCE):
        table, summary, solution = _solve_knee(cfg, base, knee, log, guess)
        guess = solution if knee == REFERENCE else guess
        write_csv(out / f"solution_{knee}.csv", table, index=False)
        curves[knee] = paper_outputs(table)
        write_csv(out / f"curves_{knee}.csv", curves[knee], index=False)
        knees[knee] = summary
    rms = rms_against_reference(curves)
    write_csv(out / "rms.csv", rms, index=False)
    write_text(out / "rms.md", rms_markdown(rms))
    write_figure(out / "pedal.png", curves_figure(curves), dpi=120)
    seconds = time.perf_counter() - t_start
    settings = {
        k: (str(v) if isinstance(v, Path) else v) for k, v in dataclasses.asdict(cfg).items()
    }
    settings["coupling_knees"] = {k: str(v) for k, v in cfg.coupling_knees.items()}
    write_json(
        out / "summary.json",
        {
            "opensim": getattr(osim, "__version__", "unknown"),
            "settings": settings,
            "knees": knees,
            "seconds": seconds,
        },
    )
    return PedalResult(out, rms, knees, seconds)
