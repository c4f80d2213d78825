"""The ``kneepipe`` command line: one command per stage, plus run, synth and validate.

The CLI parses options, calls the stages through :mod:`kneepipe.stages.runner`, prints a summary
and sets the exit code: 0 success, 1 a user-fixable failure (bad input, bad config, failed units),
2 a stage that is not built yet (nothing is written for it).
"""

from __future__ import annotations

import contextlib
import functools
import os
import sys
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import click

from . import __version__
from .errors import EXIT_INTERRUPTED, KneepipeError, StageNotBuilt
from .log import get_logger, progress_enabled, setup_logging
from .stages import ALL_UNITS, SUBJECT_STAGES

log = get_logger("cli")

STAGE_HELP = {
    "import": (
        "subject folders: MRI meshes (STL/PLY/OBJ/OFF) or label volumes (NIfTI/NRRD), EOS "
        "outlines (CSV/JSON) or masks (PNG/TIFF), landmarks",
        "import/<subject>/: canonical meshes (<bone>.ply, mm, right-knee frame), outlines.json, "
        "landmarks.json, import_report.json",
    ),
    "register": (
        "import/<subject>/ meshes and outlines + imaging geometry from study.yaml",
        "register/<subject>/<pose>.json (4x4 pose per bone, residuals, flags), "
        "register/<subject>/qc/<pose>_<view>.png, register/summary.csv",
    ),
    "trochlea": (
        "import/<subject>/ meshes and landmarks + register/<subject>/<pose>.json",
        "trochlea/<subject>/fits.json (cylinder fits, hinge/EFC/FFC and condylar axes), "
        "selections.json, qc.png",
    ),
    "calibrate": (
        "register/, trochlea/ and import/ landmarks of each subject",
        "calibrate/<subject>/models.json (parameters of every model in study.yaml models.ids)",
    ),
    "predict": (
        "calibrate/<subject>/models.json + measured TF flexion of each pose",
        "predict/<subject>/kinematics.csv, predict/kinematics.csv (tidy: subject, source, pose, "
        "tf_flexion_deg, measure, value), predict/curves.csv",
    ),
}


#: ``--subject ID`` (repeatable) of every command that works on some of a study's subjects.
_subject_option = click.option(
    "--subject",
    "subjects",
    multiple=True,
    metavar="ID",
    help="Only this subject (repeatable). Default: every subject of the study.",
)


def _config_output_option(section: str) -> Callable:
    """``--output DIR`` of a command driven by a CONFIG file with a ``<section>:`` section."""
    return click.option(
        "--output",
        type=click.Path(file_okay=False, path_type=Path),
        default=None,
        help=f"Output folder (default: {section}.output of CONFIG).",
    )


@contextlib.contextmanager
def _exit_on_error() -> Iterator[None]:
    """A kneepipe error ends the command with its message and its exit code."""
    try:
        yield
    except KneepipeError as exc:
        click.echo(f"error: {exc}", err=True)
        sys.exit(exc.exit_code)


def _common(func: Callable) -> Callable:
    """Options every stage command takes."""

    @_subject_option
    @click.option(
        "--force", is_flag=True, help="Re-run even when inputs and settings are unchanged."
    )
    @click.option(
        "--workers",
        type=click.IntRange(min=1),
        default=None,
        help="Worker processes (default: study.yaml executor.workers, else the number of cores).",
    )
    @click.option(
        "--quiet/--verbose",
        "quiet",
        default=None,
        help="Less output (warnings only) or more (debug messages).",
    )
    @click.option(
        "--log-file",
        type=click.Path(dir_okay=False, path_type=Path),
        default=None,
        help="Also write a full debug log to this file.",
    )
    @functools.wraps(func)
    def wrapper(*args: Any, quiet: bool | None, log_file: Path | None, **kwargs: Any) -> Any:
        setup_logging({True: -1, None: 0, False: 1}[quiet], log_file)
        kwargs["quiet"] = bool(quiet)
        with _exit_on_error():
            return func(*args, **kwargs)

    return wrapper


def _on_sigint(signum: int, frame: Any) -> None:
    """Ctrl-C: remember it (the runner stops at the next unit even if a library swallows the
    exception) and raise KeyboardInterrupt as Python's default handler does."""
    from .interrupt import INTERRUPTED

    INTERRUPTED.set()
    raise KeyboardInterrupt


def _quiet_interrupt(unraisable: Any) -> None:
    """A Ctrl-C that landed in a ``__del__``: Python drops it; say nothing (the flag it set stops
    the run at the next checkpoint, :mod:`kneepipe.interrupt`). Anything else as usual."""
    if isinstance(unraisable.exc_value, KeyboardInterrupt):
        return
    sys.__unraisablehook__(unraisable)


class _Group(click.Group):
    """The ``kneepipe`` group: one table of exit codes (:data:`kneepipe.errors.EXIT_CODES`).

    Usage errors exit 2 (click), Ctrl-C exits 130 (not click's 1) with a note that finished
    units are kept; every other code comes from the command.
    """

    def main(  # type: ignore[override]
        self, args=None, prog_name=None, complete_var=None, standalone_mode=True, **extra
    ):
        if not standalone_mode:
            return super().main(args, prog_name, complete_var, standalone_mode, **extra)
        import signal

        previous = signal.signal(signal.SIGINT, _on_sigint)
        previous_hook, sys.unraisablehook = sys.unraisablehook, _quiet_interrupt
        try:
            rv = super().main(args, prog_name or "kneepipe", complete_var, False, **extra)
        except click.exceptions.Abort:
            click.echo(
                "interrupted: finished units are kept; run the command again to resume", err=True
            )
            # leave at once: a second KeyboardInterrupt in an exit handler would otherwise turn
            # the exit status into "killed by SIGINT" (every finally block has already run)
            sys.stdout.flush()
            sys.stderr.flush()
            os._exit(EXIT_INTERRUPTED)
        except click.ClickException as exc:
            exc.show()
            sys.exit(exc.exit_code)
        finally:
            signal.signal(signal.SIGINT, previous)
            sys.unraisablehook = previous_hook
        sys.exit(rv if isinstance(rv, int) else 0)


@click.group(
    cls=_Group,
    context_settings={"help_option_names": ["-h", "--help"], "max_content_width": 100},
)
@click.version_option(__version__, prog_name="kneepipe")
def main() -> None:
    """kneepipe: MRI bone meshes + biplanar EOS outlines of a lunge -> knee-model evaluation tables.

    Implements Dzialo et al. (2019) Med Eng Phys 73:85-91. Every stage reads and writes files
    under the study's output folder; `kneepipe run study.yaml` runs them all, skipping what is
    up to date.
    """


def _load(study: Path) -> Any:
    from .config import load_config

    return load_config(study)


# ------------------------------------------------------------------------------------------
# run and the per-subject stages
# ------------------------------------------------------------------------------------------
def _execute(
    study: Path,
    stages: tuple[str, ...],
    subjects: tuple[str, ...],
    force: bool,
    workers: int | None,
    quiet: bool,
    from_stage: str | None = None,
    dry_run: bool = False,
    keep_going: bool = False,
    executor: str | None = None,
    scheduler: str | None = None,
) -> None:
    from .stages.runner import RunOptions, summarise

    cfg = _load(study)
    unknown = [s for s in subjects if s not in cfg.subject_ids()]
    if unknown:
        raise KneepipeError(
            f"{study}: unknown subject(s) {', '.join(unknown)}; "
            f"the study has {', '.join(cfg.subject_ids()) or 'no subjects'}"
        )
    opts = RunOptions(
        stages=stages,
        subjects=subjects or None,
        force=force,
        from_stage=from_stage,
        dry_run=dry_run,
        workers=workers,
        executor=executor,
        scheduler=scheduler,
    )
    t0 = time.perf_counter()
    results = _run_with_progress(cfg, opts, quiet)
    summary = summarise(results)
    _print_summary(results, summary, time.perf_counter() - t0, dry_run)
    if summary["not_built"]:
        click.echo(
            f"error: stage(s) not built yet: {', '.join(summary['not_built'])}; "
            "nothing was written for them",
            err=True,
        )
        sys.exit(StageNotBuilt.exit_code)
    if summary["failed"] or summary["counts"]["failed"]:
        n = summary["counts"]["failed"]
        click.echo(
            f"error: {n} unit(s) failed"
            + " (every unit that did not depend on it ran)"
            + "; see the lines above",
            err=True,
        )
        sys.exit(1)
    if summary["subjects"] and not dry_run and not summary["ran"] + _up_to_date(results):
        click.echo("error: no subject could be processed", err=True)
        sys.exit(1)
    if any(
        r.stage == "evaluate" and r.summary.get("n_subjects_in_statistics") == 0 for r in results
    ):
        sys.exit(1)


def _up_to_date(results: list) -> list[str]:
    return sorted({r.subject for r in results if r.status == "skipped"})


def _run_with_progress(cfg: Any, opts: Any, quiet: bool) -> list:
    from .stages.runner import run_study

    def line(res: Any) -> None:
        if res.status == "failed":
            first = res.error.splitlines()[0] if res.error else ""
            log.error(f"FAILED {res.stage} {res.subject}: {first}")
        elif res.status in ("ok", "would_run"):
            verb = "ran" if res.status == "ok" else "would run"
            msg = res.summary.get("summary") if isinstance(res.summary, dict) else None
            log.info(
                f"{verb:>9} {res.stage:<9} {res.subject:<10} {res.reason}"
                + (f"  [{res.seconds:.1f} s]" if res.status == "ok" else "")
                + (f"  {msg}" if msg else "")
            )
        else:
            log.debug(f"{res.status:>9} {res.stage:<9} {res.subject:<10} {res.reason}")

    from . import progress as events

    def started(event: Any) -> None:
        kind, stage, subject, detail, _ = event
        if kind == "start":
            log.debug(f"{'started':>9} {stage:<9} {subject:<10} {detail}")

    if not progress_enabled(quiet):
        events.listen(started)
        try:
            return run_study(cfg, opts, on_result=line)
        finally:
            events.listen(None)
    return _run_with_live_display(cfg, opts, line)


def _run_with_live_display(cfg: Any, opts: Any, line: Callable[[Any], None]) -> list:
    """A terminal display: one line per running unit (stage, subject, what it is fitting) and
    the units done with an estimate of the time left."""
    import threading

    from rich.progress import (
        BarColumn,
        MofNCompleteColumn,
        Progress,
        TextColumn,
        TimeElapsedColumn,
        TimeRemainingColumn,
    )

    from . import progress as events
    from .stages.runner import run_study

    n_subjects = len(opts.subjects or cfg.subject_ids())
    study_units = [s for s in opts.stages if s in ("gather", "evaluate", "report")]
    total = n_subjects * (len(opts.stages) - len(study_units)) + len(study_units)
    lock = threading.Lock()
    running: dict[tuple[str, str], Any] = {}
    with Progress(
        TextColumn("{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        TimeElapsedColumn(),
        TextColumn("left"),
        TimeRemainingColumn(),
        transient=True,
    ) as display:
        overall = display.add_task("units", total=total)

        def on_event(event: Any) -> None:
            kind, stage, subject, detail, _ = event
            with lock:
                key = (stage, subject)
                if kind == "start":
                    running[key] = display.add_task(
                        f"  {stage:<9} {subject:<10}", total=None, visible=True
                    )
                elif kind == "detail" and key in running:
                    display.update(running[key], description=f"  {stage:<9} {subject:<10} {detail}")
                elif kind == "done":
                    if key in running:
                        display.remove_task(running.pop(key))
                    display.advance(overall)

        def on_result(res: Any) -> None:
            line(res)
            if res.status not in ("ok", "failed"):  # skipped, blocked: no start/done events
                with lock:
                    display.advance(overall)

        events.listen(on_event)
        try:
            return run_study(cfg, opts, on_result=on_result)
        finally:
            events.listen(None)


def _print_summary(results: list, summary: dict, seconds: float, dry_run: bool) -> None:
    c = summary["counts"]
    head = "dry run" if dry_run else "done"
    click.echo(
        f"{head}: {summary['subjects']} subject(s); units ok {c['ok']}, skipped (up to date) "
        f"{c['skipped']}, failed {c['failed']}, blocked {c['blocked']}, not built {c['not_built']}"
        + (f", would run {c['would_run']}" if dry_run else "")
        + f"; {seconds:.1f} s",
        err=True,
    )
    if summary["seconds_per_stage"] and not dry_run:
        ran = {k: v for k, v in summary["seconds_per_stage"].items() if v >= 0.05}
        per = ", ".join(f"{k} {v:.1f} s" for k, v in ran.items()) or "nothing ran"
        cpu = summary.get("cpu_seconds_per_stage", {})
        cpu_text = ", ".join(f"{k} {cpu[k]:.1f} s" for k in ran if k in cpu)
        click.echo(
            f"unit time per stage (wall, summed over the workers; the run: {seconds:.1f} s): "
            f"{per}" + (f"; CPU: {cpu_text}" if cpu_text else ""),
            err=True,
        )
    for r in results:
        qc = r.summary.get("qc") if r.stage == "evaluate" else None
        if qc and r.status in ("ok", "skipped"):
            click.echo(
                f"QC: {qc['flags']} flag(s), {qc['warnings']} warning(s), "
                f"{qc.get('undefined_models', 0)} undefined model(s); left out of the "
                f"statistics: {qc['excluded_subjects']} subject(s), {qc['excluded_poses']} "
                "subject-pose(s) (report/qc.md)",
                err=True,
            )
            if r.summary.get("n_subjects_in_statistics") == 0:
                click.echo(
                    "error: no subject is left in the statistics (the tables are empty): see "
                    "report/qc.md; fix those inputs, or set qc.exclude_flagged: false to keep "
                    "flagged results",
                    err=True,
                )
    for r in results:
        if r.status == "failed":
            where = f" ({r.error_file})" if r.error_file else ""
            click.echo(
                f"  failed: {r.stage} {r.subject}{where}: {r.error.splitlines()[0]}", err=True
            )


@main.command()
@click.argument("study", type=click.Path(dir_okay=False, path_type=Path))
@click.option(
    "--from",
    "from_stage",
    type=click.Choice(
        list(ALL_UNITS)
    ),
    default=None,
    help="Re-run this stage and every later one.",
)
@click.option("--dry-run", is_flag=True, help="List what would run and why; run nothing.")
@click.option(
    "--keep-going",
    is_flag=True,
    help="Accepted for scripts; changes nothing: every unit that does not depend on a failed "
    "one always runs, and the exit code is 1 whenever a unit failed.",
)
@click.option(
    "--executor",
    type=click.Choice(["local", "dask"]),
    default=None,
    help="Where units run (default: study.yaml executor.kind).",
)
@click.option(
    "--scheduler",
    default=None,
    metavar="ADDRESS",
    help="dask.distributed scheduler address (with --executor dask); default: a LocalCluster.",
)
@_common
def run(
    study: Path,
    from_stage: str | None,
    dry_run: bool,
    keep_going: bool,
    executor: str | None,
    scheduler: str | None,
    subjects: tuple[str, ...],
    force: bool,
    workers: int | None,
    quiet: bool,
) -> None:
    """Run the whole pipeline on STUDY (study.yaml), redoing only what changed.

    Reads the subject folders named in STUDY and writes every stage's outputs, manifest.json and
    the report under the study's output folder.
    """
    _execute(
        study,
        ALL_UNITS,
        subjects,
        force,
        workers,
        quiet,
        from_stage=from_stage,
        dry_run=dry_run,
        keep_going=keep_going,
        executor=executor,
        scheduler=scheduler,
    )


def _make_stage_command(stage: str) -> None:
    reads, writes = STAGE_HELP[stage]

    @click.argument("study", type=click.Path(dir_okay=False, path_type=Path))
    @_common
    def command(
        study: Path, subjects: tuple[str, ...], force: bool, workers: int | None, quiet: bool
    ) -> None:
        _execute(study, (stage,), subjects, force, workers, quiet)

    command.__doc__ = (
        f"Run the {stage} stage of STUDY (study.yaml).\n\nReads: {reads}.\n\nWrites: {writes}."
    )
    main.command(name=stage)(command)


for _stage in SUBJECT_STAGES:
    _make_stage_command(_stage)


# ------------------------------------------------------------------------------------------
# evaluate and report: with a study.yaml, or standalone on any tidy kinematics table
# ------------------------------------------------------------------------------------------
@main.command()
@click.argument(
    "study", required=False, type=click.Path(dir_okay=False, path_type=Path)
)
@click.option(
    "--kinematics",
    type=click.Path(exists=True, dir_okay=False, path_type=Path),
    help="A tidy kinematics CSV (subject, source, pose, tf_flexion_deg, measure, value), "
    "e.g. exported from AnyBody or OpenSim. Use with --out instead of STUDY.",
)
@click.option(
    "--out",
    type=click.Path(file_okay=False, path_type=Path),
    help="Output folder (with --kinematics).",
)
@click.option("--reference", default=None, help="Reference source (default EOS).")
@click.option(
    "--poses", default=None, help="Comma-separated evaluation poses (default EOS_20,EOS_45,EOS_60)."
)
@click.option("--alpha", type=float, default=None, help="Family-wise alpha (default 0.05).")
@click.option("--family", type=int, default=None, help="Bonferroni family size (default 18).")
@_common
def evaluate(
    study: Path | None,
    kinematics: Path | None,
    out: Path | None,
    reference: str | None,
    poses: str | None,
    alpha: float | None,
    family: int | None,
    subjects: tuple[str, ...],
    force: bool,
    workers: int | None,
    quiet: bool,
) -> None:
    """Compute the paper's statistics from a kinematics table.

    Reads predict/kinematics.csv of STUDY (or --kinematics FILE). Writes evaluate/rmse.csv,
    mean_diff.csv, predictive.csv, normality.csv, anova.csv, posthoc.csv, descriptives.csv and
    meta.json (or the same under --out).
    """
    if kinematics is None:
        if study is None:
            raise click.UsageError("give STUDY, or --kinematics FILE --out DIR")
        _execute(study, ("gather", "evaluate"), subjects, force, workers, quiet)
        return
    if out is None:
        raise click.UsageError("--kinematics needs --out DIR")
    mod = _require_stage("evaluate")
    cfg = _load(study) if study else None
    written = mod.evaluate_file(
        kinematics,
        out,
        reference=reference or (cfg.stats.reference if cfg else "EOS"),
        evaluation_poses=poses.split(",") if poses else (cfg.evaluation_poses if cfg else None),
        alpha=alpha if alpha is not None else (cfg.stats.alpha if cfg else 0.05),
        family=family if family is not None else (cfg.stats.family if cfg else 18),
    )
    click.echo(f"wrote {len(written)} file(s) to {out}", err=True)


@main.command()
@click.argument(
    "study", required=False, type=click.Path(dir_okay=False, path_type=Path)
)
@click.option(
    "--evaluation",
    type=click.Path(exists=True, file_okay=False, path_type=Path),
    help="An evaluate output folder. Use with --out instead of STUDY.",
)
@click.option(
    "--out",
    type=click.Path(file_okay=False, path_type=Path),
    help="Output folder (with --evaluation).",
)
@click.option(
    "--kinematics",
    type=click.Path(exists=True, dir_okay=False, path_type=Path),
    help="Kinematics CSV for Figure 3's measured points (with --evaluation).",
)
@click.option(
    "--curves",
    type=click.Path(exists=True, dir_okay=False, path_type=Path),
    help="Curves CSV for Figure 3's lines (with --evaluation).",
)
@click.option("--compare-paper", is_flag=True, help="Also write our values beside the paper's.")
@_common
def report(
    study: Path | None,
    evaluation: Path | None,
    out: Path | None,
    kinematics: Path | None,
    curves: Path | None,
    compare_paper: bool,
    subjects: tuple[str, ...],
    force: bool,
    workers: int | None,
    quiet: bool,
) -> None:
    """Write the paper's tables (CSV, Markdown, LaTeX) and Figure 3.

    Reads evaluate/ of STUDY (or --evaluation DIR). Writes report/table1..table3,
    supp_table1..supp_table9 (.csv/.md/.tex) and figure3.png/.svg (or the same under --out).
    """
    if evaluation is None:
        if study is None:
            raise click.UsageError("give STUDY, or --evaluation DIR --out DIR")
        _execute(study, ("report",), subjects, force, workers, quiet)
        return
    if out is None:
        raise click.UsageError("--evaluation needs --out DIR")
    mod = _require_stage("report")
    written = mod.report_from_dir(
        evaluation, out, kinematics_csv=kinematics, curves_csv=curves, compare_paper=compare_paper
    )
    click.echo(f"wrote {len(written)} file(s) to {out}", err=True)


def _require_stage(stage: str) -> Any:
    from .errors import StageNotBuilt
    from .stages import load_stage

    mod = load_stage(stage)
    if mod is None:
        raise StageNotBuilt(f"the {stage} stage is not built yet; nothing was written")
    return mod


# ------------------------------------------------------------------------------------------
# synth and validate
# ------------------------------------------------------------------------------------------
@main.command()
@click.argument("out", type=click.Path(file_okay=False, path_type=Path))
@click.option(
    "--subjects",
    "n_subjects",
    type=click.IntRange(min=1),
    default=3,
    show_default=True,
    help="Number of synthetic subjects.",
)
@click.option(
    "--seed",
    type=int,
    default=0,
    show_default=True,
    help="Random seed (same seed: identical files).",
)
@click.option(
    "--projection",
    type=click.Choice(["eos", "pinhole", "parallel"]),
    default="eos",
    show_default=True,
    help="Projection model of the rendered outlines.",
)
@click.option("--masks", is_flag=True, help="Also write binary outline masks (PNG).")
@click.option(
    "--images",
    is_flag=True,
    help="Also render the radiographs (eos/<pose>/<view>.dcm; about a minute per subject).",
)
@click.option(
    "--image-format",
    type=click.Choice(["dicom", "tiff"]),
    default="dicom",
    show_default=True,
    help="Radiograph file format (TIFF with a JSON sidecar; DICOM needs kneepipe[dicom]).",
)
@click.option("--quiet/--verbose", "quiet", default=None, help="Less or more output.")
def synth(
    out: Path,
    n_subjects: int,
    seed: int,
    projection: str,
    masks: bool,
    images: bool,
    image_format: str,
    quiet: bool | None,
) -> None:
    """Generate a synthetic lunge cohort with ground truth in OUT.

    Writes OUT/subjects/<id>/ in the input layout `kneepipe import` reads (ground truth kept
    apart in each subject's truth/ folder, which no stage reads) and OUT/study.yaml, so that
    `kneepipe synth OUT && kneepipe run OUT/study.yaml` is the whole end-to-end test.
    """
    setup_logging({True: -1, None: 0, False: 1}[quiet])
    try:
        from .synth import generate_cohort
    except ImportError:
        click.echo("error: the synth command is not built yet; nothing was written", err=True)
        sys.exit(StageNotBuilt.exit_code)
    with _exit_on_error():
        folders = generate_cohort(out, n_subjects, seed, projection=projection, write_masks=masks)
        if images:
            from .synth.radiograph import render_cohort

            written = render_cohort(out, seed, image_format=image_format)
            click.echo(f"wrote {len(written)} radiograph(s)", err=True)
    click.echo(f"wrote {len(folders)} subject(s) and {out / 'study.yaml'}", err=True)


@main.command()
@click.argument("config", type=click.Path(dir_okay=False, path_type=Path))
@_config_output_option("gait")
@click.option("--quiet/--verbose", "quiet", default=None, help="Less or more output.")
def gait(config: Path, output: Path | None, quiet: bool | None) -> None:
    """Marker-based vs functional hip and knee calibration on a gait trial, on OpenSim.

    CONFIG is a YAML file with a gait: section (docs/gait.md): the scaled OpenSim model, the
    static and walking .trc trials, the IK set-up and the output folder. Writes the six models
    (MB, HF, KF, HKF, KF-D, KF-S), IK marker errors, MT lengths and velocities, the study's
    tables and a figure. Needs OpenSim: pip install 'kneepipe[opensim]'.
    """
    import dataclasses

    setup_logging({True: -1, None: 0, False: 1}[quiet])
    with _exit_on_error():
        from .gait.config import load_gait_config
        from .gait.study import run_gait_study

        cfg = load_gait_config(config)
        if output is not None:
            cfg = dataclasses.replace(cfg, output=output)
        res = run_gait_study(cfg, log=(lambda msg: None) if quiet else click.echo)
    click.echo(f"wrote {res.output} ({res.seconds['total']:.1f} s)", err=True)


@main.command()
@click.argument("config", type=click.Path(dir_okay=False, path_type=Path))
@_config_output_option("pedal")
@click.option(
    "--knee",
    "knees",
    multiple=True,
    type=click.Choice(["contact", "fourbar", "pin"]),
    help="Only this knee model (repeatable; contact, the reference, is always solved).",
)
@click.option("--quiet/--verbose", "quiet", default=None, help="Less or more output.")
def pedal(config: Path, output: Path | None, knees: tuple[str, ...], quiet: bool | None) -> None:
    """Recumbent pedaling with the contact, four-bar and pin knees, on OpenSim Moco.

    CONFIG is a YAML file with a pedal: section (docs/pedal.md): the generic gait2392 model and
    the output folder, optionally the seat, crank load and mesh settings. Per knee model one
    MocoInverse solve of a steady crank cycle; writes the solutions (muscle forces and
    excitations, pedal forces, joint reaction forces, quadriceps moment arms and MT lengths),
    the normalised RMS differences against the contact knee beside the paper's, a figure and a
    summary. Needs OpenSim: pip install 'kneepipe[opensim]'.
    """
    import dataclasses

    setup_logging({True: -1, None: 0, False: 1}[quiet])
    with _exit_on_error():
        from .pedal.config import load_pedal_config
        from .pedal.study import run_pedal_study

        cfg = load_pedal_config(config)
        if output is not None:
            cfg = dataclasses.replace(cfg, output=output)
        if knees:
            cfg = dataclasses.replace(cfg, knees=tuple(dict.fromkeys(("contact", *knees))))
        res = run_pedal_study(cfg, log=(lambda msg: None) if quiet else click.echo)
    click.echo(f"wrote {res.output} ({res.seconds:.1f} s)", err=True)


@main.command()
@click.argument("study", type=click.Path(dir_okay=False, path_type=Path))
@click.option(
    "--format",
    "fmt",
    type=click.Choice(["opensim", "coupling", "anybody"]),
    required=True,
    help="Output format: opensim (.osim models with the subject's meshes), coupling (each TF "
    "model as the gait study's knee_coupling CSV, docs/gait.md) or anybody (the TF and PF "
    "joints as AnyScript text, not runnable as is: docs/export.md).",
)
@click.option(
    "--model",
    "model_ids",
    multiple=True,
    metavar="ID",
    help="Only this model (<tf>-<pf>, repeatable). Default: every defined model of models.ids.",
)
@_subject_option
@click.option(
    "--into",
    type=click.Path(dir_okay=False, path_type=Path),
    default=None,
    help="Also put each knee into this generic gait2392-type .osim (replacing knee_r, adding the "
    "patella; docs/export.md lists the approximations).",
)
@click.option("--quiet", is_flag=True, help="Print only errors.")
def export(
    study: Path,
    fmt: str,
    model_ids: tuple[str, ...],
    subjects: tuple[str, ...],
    into: Path | None,
    quiet: bool,
) -> None:
    """Write each subject's calibrated knee models as simulation models (docs/export.md).

    Reads calibrate/<s>/models.json, predict/<s>/curves.csv and the import/<s>/ meshes and
    landmarks; writes export/opensim/<s>/<s>_<model>.osim (femur, tibia and patella bodies; the
    TF and PF joints as CustomJoints on one coordinate, knee_flexion_r = TF flexion), the meshes
    beside them (<bone>.stl, metres) and export.json. Needs OpenSim: pip install
    'kneepipe[opensim]'. With --format coupling: export/coupling/<s>/<s>_<model>.csv, the TF
    model as the gait study's knee_coupling table (no OpenSim needed). With --format anybody:
    export/anybody/<s>/<s>_<model>.any, the TF and PF joints as AnyScript (AMMR-style kinematic
    measures driven by interpolation functions of the knee flexion angle; frame names to be
    mapped to the user's AnyBody model). Nothing is written unless every input is usable.
    """
    setup_logging(-1 if quiet else 0)
    with _exit_on_error():
        from .export.study import export_study

        res = export_study(_load(study), fmt, model_ids, subjects, into)
    if not quiet:
        for m in res.models:
            lo, hi = m["range_deg"]
            click.echo(
                f"{m['subject']:<10} {m['model']:<12} {m['file']}  {lo:g}..{hi:g} deg, "
                f"{m['knots']} knots" + (f", gaps at {m['gaps_deg']}" if m["gaps_deg"] else "")
                + (f"; {m['into']['file']}" if "into" in m else "")
                + ("; a LEFT knee, exported mirrored to a right knee" if m["side"] == "left"
                   else "")
            )
        click.echo(f"wrote {len(res.files)} files ({res.seconds:.2f} s)", err=True)


def missing_inputs(cfg: Any, subjects: list[str]) -> list[str]:
    """Every required input file that a subject lacks, with its folder and the fix.

    Parameters
    ----------
    cfg : StudyConfig
        The validated study config.
    subjects : list of str
        Subject ids to check.

    Returns
    -------
    list of str
        One message per missing mesh (when there is no label volume either) or outline of an
        active pose, with a did-you-mean when a close name exists; an unusable subject folder
        gives its error's text instead. Empty when nothing is missing.
    """
    from .config import BONES, VIEWS
    from .errors import InputError
    from .paths import OUTLINE_SUFFIXES, StudyPaths

    paths = StudyPaths.from_config(cfg)
    out: list[str] = []
    for s in subjects:
        inp = paths.inputs(s)
        try:
            has_volume = inp.label_volume() is not None
            for bone in BONES:
                if inp.mesh(bone) is None and not has_volume:
                    close = inp.mesh_suggestions(bone)
                    out.append(
                        f"{inp.mri_dir}: no {bone} mesh ({bone}.stl|.ply|.obj|.off) and no label "
                        "volume" + (f"; did you mean {' or '.join(close)}?" if close else "")
                    )
            for pose in cfg.active_poses:
                for view in VIEWS:
                    for bone in BONES:
                        if inp.outline(pose, view, bone) is None:
                            close = inp.outline_suggestions(pose, view, bone)
                            out.append(
                                f"{inp.eos_dir / pose}: no {view}_{bone} outline "
                                f"({'/'.join(OUTLINE_SUFFIXES)})"
                                + (f"; did you mean {' or '.join(close)}?" if close else "")
                                + f" (or set pose {pose}'s role to ignore)"
                            )
        except InputError as exc:
            out.append(str(exc))
    return out


@main.command()
@click.argument("study", type=click.Path(dir_okay=False, path_type=Path))
def validate(study: Path) -> None:
    """Check STUDY (study.yaml) and list EVERY problem with the file and key; exit 1 if any.

    Reads STUDY and looks at the subject folders it names (every subject needs a mesh or a
    label volume per bone and an outline per active pose, view and bone); writes nothing.
    """
    from .config import load_config
    from .errors import ConfigError
    from .stages import built_stages

    try:
        cfg = load_config(study)
    except ConfigError as exc:
        click.echo(str(exc), err=True)
        sys.exit(1)
    subjects = cfg.subject_ids()
    missing = missing_inputs(cfg, subjects)
    if missing:
        click.echo(f"{study}: {len(missing)} problem(s) with the subjects' inputs", err=True)
        for line in missing:
            click.echo(f"  - {line}", err=True)
        sys.exit(1)
    click.echo(f"{study}: valid")
    click.echo(f"  study      {cfg.study}")
    click.echo(
        f"  subjects   {len(subjects)} under {cfg.subjects.root}: "
        f"{', '.join(subjects[:8])}{' ...' if len(subjects) > 8 else ''}"
    )
    lefts = [s for s in subjects if cfg.side_of(s) == "left"]
    click.echo(
        f"  side       {cfg.subjects.side}" + (f" (left: {', '.join(lefts)})" if lefts else "")
    )
    click.echo(
        "  poses      "
        + ", ".join(f"{p} ({s.role}, {s.nominal_flexion_deg:g} deg)" for p, s in cfg.poses.items())
    )
    for view in ("frontal", "lateral"):
        g = getattr(cfg.imaging, view)
        click.echo(
            f"  {view:<10} {g.projection}, f = {g.source_isocentre_mm:g} mm, "
            f"D = {g.source_detector_mm:g} mm, pixel {g.pixel_mm:g} mm"
        )
    click.echo(f"  models     {', '.join(cfg.models.ids)}")
    click.echo(
        f"  stats      reference {cfg.stats.reference}, alpha {cfg.stats.alpha:g} / "
        f"family {cfg.stats.family}"
    )
    click.echo(f"  output     {cfg.output}")
    missing = [s for s, ok in built_stages().items() if not ok]
    if missing:
        click.echo(f"  note       stage(s) not built yet: {', '.join(missing)}")


if __name__ == "__main__":  # pragma: no cover
    main()
