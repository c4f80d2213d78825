"""The stage graph, incremental execution, fault isolation and executors of ``kneepipe run``.

Units of work
-------------
Per subject, in order: ``import``, ``register``, ``trochlea``, ``calibrate``, ``predict``. Per
study, after every subject: ``gather`` (the subjects' kinematics into ``predict/kinematics.csv``),
``evaluate``, ``report``. A subject's chain runs in one worker (so results do not depend on the
number of workers); subjects run in parallel on a process pool or a dask.distributed cluster.

Caching
-------
A unit is skipped when its record (``<output>/.kneepipe/units/<stage>/<subject>.json``) says it
succeeded with the same code (:func:`kneepipe.stages.cache.code_fingerprint`: the sources of the
modules the stage runs, the versions of the packages they import, the floating-point path), the
same hash of the settings the stage declares it reads (the only settings its ``run`` is given:
:class:`kneepipe.stages.cache.StageConfig`) and the same SHA-256 of every input file, and every
output it wrote still has the recorded hash. Records are
written atomically the moment a unit finishes, so a run killed at any point (Ctrl-C, kill -9)
resumes without redoing finished units. ``manifest.json`` is assembled from the records.

Faults
------
A unit that raises is recorded as failed (stage, subject, error, file); the rest of that subject's
chain is blocked, the subject is left out of the study-level units, and the report warns. Other
subjects go on.
"""

from __future__ import annotations

import hashlib
import json
import multiprocessing
import os
import platform
import threading
import time
import traceback
from collections.abc import Callable, Iterable
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import asdict, dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from threadpoolctl import threadpool_limits

from .. import __version__, progress
from ..config import StudyConfig, config_hash
from ..errors import KneepipeError
from ..interrupt import checkpoint
from ..io.atomic import make_output_folder, write_json
from ..io.lock import die_with_parent, study_lock
from ..io.register_summary import write_summary as write_register_summary
from ..io.study_files import write_excluded_subjects
from ..log import get_logger
from ..numerics import numerics_report
from ..paths import StudyPaths
from . import ALL_UNITS, STAGE_ORDER, STUDY_STAGES, SUBJECT_STAGES, load_stage
from .cache import code_changes, code_fingerprint, fingerprint_hash

log = get_logger("run")
STUDY_SUBJECT = "_study"


@dataclass
class UnitResult:
    """What happened to one unit of work."""

    stage: str
    subject: str
    status: str  # ok | skipped | failed | blocked | not_built | would_run
    reason: str = ""
    seconds: float = 0.0  # wall time of the unit
    cpu_seconds: float = 0.0  # CPU time of the process that ran it
    error: str = ""
    error_file: str = ""
    inputs: dict[str, str] = field(default_factory=dict)
    outputs: dict[str, str] = field(default_factory=dict)
    settings_hash: str = ""
    code: dict[str, str] = field(default_factory=dict)  # kneepipe.stages.cache.code_fingerprint
    version: str = __version__
    summary: dict[str, Any] = field(default_factory=dict)
    finished: str = ""


@dataclass
class RunOptions:
    """Options of one run (CLI flags)."""

    stages: tuple[str, ...] = ALL_UNITS
    subjects: tuple[str, ...] | None = None
    force: bool = False
    from_stage: str | None = None
    dry_run: bool = False
    workers: int | None = None
    executor: str | None = None  # local | dask (None: study.yaml)
    scheduler: str | None = None


# ------------------------------------------------------------------------------------------
# Hashing and records
# ------------------------------------------------------------------------------------------
def file_sha256(path: Path, _cache: dict[tuple[str, int, int], str] | None = None) -> str:
    """SHA-256 of a file's content ('' when it does not exist).

    Parameters
    ----------
    path : Path
        The file.
    _cache : dict, optional
        Digests keyed by ``(path, size, mtime_ns)``, read and filled, so a file unchanged
        within one run is hashed once.

    Returns
    -------
    str
        Hex SHA-256, or ``''`` when the file does not exist.
    """
    try:
        st = path.stat()
    except FileNotFoundError:
        return ""
    key = (str(path), st.st_size, st.st_mtime_ns)
    if _cache is not None and key in _cache:
        return _cache[key]
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    digest = h.hexdigest()
    if _cache is not None:
        _cache[key] = digest
    return digest


def unit_record_path(paths: StudyPaths, stage: str, subject: str) -> Path:
    """Where the record of one unit (stage, subject) is kept.

    Parameters
    ----------
    paths : StudyPaths
        The study's input and output paths (:mod:`kneepipe.paths`).
    stage : str
        Stage name.
    subject : str
        Subject id, or ``STUDY_SUBJECT`` for a study-level stage.

    Returns
    -------
    Path
        ``<output>/.kneepipe/units/<stage>/<subject>.json``.
    """
    return paths.output / ".kneepipe" / "units" / stage / f"{subject}.json"


def read_record(paths: StudyPaths, stage: str, subject: str) -> dict | None:
    """The record of one unit's last run (:func:`unit_record_path`).

    Parameters
    ----------
    paths : StudyPaths
        The study's input and output paths (:mod:`kneepipe.paths`).
    stage : str
        Stage name.
    subject : str
        Subject id, or ``STUDY_SUBJECT`` for a study-level stage.

    Returns
    -------
    dict or None
        The record (settings hash, input hashes, code fingerprint, status, summary, ...); None
        when it is missing or not valid JSON.
    """
    try:
        return json.loads(unit_record_path(paths, stage, subject).read_text())
    except (FileNotFoundError, json.JSONDecodeError):
        return None


def _stage_api(stage: str) -> tuple[Any, Callable, Callable, Callable, Callable] | None:
    """(module, settings, inputs, outputs, run) of a unit, or None when not built."""
    if stage == "gather":
        mod = load_stage("predict")
        if mod is None or not hasattr(mod, "gather"):
            return None
        return (mod, mod.settings, _gather_inputs, _gather_outputs, mod.gather)
    mod = load_stage(stage)
    if mod is None:
        return None
    return (mod, mod.settings, mod.inputs, mod.outputs, mod.run)


def _gather_inputs(cfg: StudyConfig, paths: StudyPaths, subjects: list[str]) -> list[Path]:
    return [p for s in subjects for p in (paths.subject_kinematics(s), paths.subject_curves(s))]


def _gather_outputs(cfg: StudyConfig, paths: StudyPaths, subjects: list[str]) -> list[Path]:
    return [paths.kinematics, paths.curves]


def _path_key(path: Path, paths: StudyPaths) -> str:
    """Record key of a file: relative to the subjects root or the output folder when inside one,
    so that a study folder can be moved or copied without invalidating its cache."""
    p = Path(path).resolve()
    for tag, root in (
        ("output", paths.output.resolve()),
        ("subjects", paths.subjects_root.resolve()),
    ):
        if p == root or root in p.parents:
            return f"{tag}:{p.relative_to(root).as_posix()}"
    return str(p)


def _path_from_key(key: str, paths: StudyPaths) -> Path:
    tag, sep, rel = key.partition(":")
    if sep and tag == "output":
        return paths.output / rel
    if sep and tag == "subjects":
        return paths.subjects_root / rel
    return Path(key)


def _why_run(
    record: dict | None,
    s_hash: str,
    inputs: dict[str, str],
    paths: StudyPaths,
    code: dict[str, str] | None = None,
) -> str:
    """'' when the unit is up to date, else the reason it must run."""
    if record is None:
        return "never run"
    if record.get("status") != "ok":
        return f"last run {record.get('status')}"
    changed_code = code_changes(record.get("code"), code or {})
    if changed_code:
        more = f" (+{len(changed_code) - 1})" if len(changed_code) > 1 else ""
        return f"code changed: {changed_code[0]}{more}"
    if record.get("settings_hash") != s_hash:
        return "settings changed"
    old = record.get("inputs", {})
    if set(old) != set(inputs):
        return "input files added or removed"
    changed = [p for p, h in inputs.items() if old.get(p) != h]
    if changed:
        return f"input changed: {Path(changed[0].partition(':')[2] or changed[0]).name}" + (
            f" (+{len(changed) - 1})" if len(changed) > 1 else ""
        )
    for key, h in record.get("outputs", {}).items():
        p = _path_from_key(key, paths)
        if file_sha256(p) != h:
            return f"output missing or modified: {p.name}"
    return ""


# ------------------------------------------------------------------------------------------
# Running units
# ------------------------------------------------------------------------------------------
def run_unit(
    cfg: StudyConfig,
    paths: StudyPaths,
    stage: str,
    subject: str,
    force: bool = False,
    dry_run: bool = False,
    study_subjects: list[str] | None = None,
    force_reason: str = "forced",
) -> UnitResult:
    """Run (or skip) one unit; never raises for a user error: the result says failed.

    ``force`` runs it even when up to date; its reason is then the unit's own when it has one
    (``never run``, ``input changed: ...``), else ``force_reason``.

    Parameters
    ----------
    cfg : StudyConfig
        The validated study config.
    paths : StudyPaths
        The study's input and output paths (:mod:`kneepipe.paths`).
    stage : str
        Stage name.
    subject : str
        Subject id, or ``STUDY_SUBJECT`` for a study-level stage.
    force : bool
        Run even when up to date.
    dry_run : bool
        Decide only: status ``would_run`` or ``skipped``; nothing is run or written.
    study_subjects : list of str, optional
        The subjects a study-level stage covers.
    force_reason : str
        The reason recorded when only ``force`` makes it run.

    Returns
    -------
    UnitResult
        Status (``ok``, ``skipped``, ``failed``, ``not_built``, ``would_run``), reason, summary,
        error and timing.
    """
    api = _stage_api(stage)
    if api is None:
        return UnitResult(stage, subject, "not_built", reason=f"stage '{stage}' is not built yet")
    module, settings_fn, inputs_fn, outputs_fn, run_fn = api
    target: Any = study_subjects if subject == STUDY_SUBJECT else subject
    hash_cache: dict = {}
    try:
        # the unit sees only the settings its cache key hashes (kneepipe.stages.cache)
        view = settings_fn(cfg)
        s_hash = view.hash()
        input_paths = [Path(p) for p in inputs_fn(view, paths, target)]
    except KneepipeError as exc:
        return UnitResult(
            stage, subject, "failed", error=str(exc), error_file=str(getattr(exc, "path", "") or "")
        )
    inputs = {_path_key(p, paths): file_sha256(p, hash_cache) for p in input_paths}
    if stage == "gather":
        inputs["subjects"] = ",".join(study_subjects or [])
    # the unit's own reason first ("never run", "settings changed", ...), then why it is forced
    code = code_fingerprint(module.__name__)
    own = _why_run(read_record(paths, stage, subject), s_hash, inputs, paths, code)
    reason = own or (force_reason if force else "")
    if not reason:
        rec = read_record(paths, stage, subject) or {}
        return UnitResult(
            stage,
            subject,
            "skipped",
            reason="up to date",
            summary=rec.get("summary", {}),
            inputs=inputs,
            settings_hash=s_hash,
            code=code,
        )
    if dry_run:
        return UnitResult(stage, subject, "would_run", reason=reason)
    progress.emit("start", stage, subject, reason)
    t0, c0 = time.perf_counter(), time.process_time()
    result = UnitResult(
        stage, subject, "ok", reason=reason, inputs=inputs, settings_hash=s_hash, code=code
    )
    try:
        # one BLAS/OpenMP thread in every executor: a pool process, a dask worker (whose nanny
        # already sets one) and an in-process run then do the same floating-point sums, so the
        # results are bit-identical whatever --workers and --executor say
        with threadpool_limits(limits=1):
            summary = run_fn(view, paths, target) or {}
        result.summary = json.loads(json.dumps(summary, default=str))
        result.outputs = {
            _path_key(Path(p), paths): file_sha256(Path(p)) for p in outputs_fn(view, paths, target)
        }
    except KneepipeError as exc:
        result.status, result.error = "failed", str(exc)
        result.error_file = str(getattr(exc, "path", "") or "")
    except Exception as exc:  # a bug in kneepipe: keep the traceback for the report
        result.status = "failed"
        result.error = f"internal error {type(exc).__name__}: {exc}\n{traceback.format_exc()}"
    result.seconds = time.perf_counter() - t0
    result.cpu_seconds = time.process_time() - c0
    progress.emit("done", stage, subject, result.status)
    result.finished = datetime.now(UTC).isoformat(timespec="seconds")
    write_json(unit_record_path(paths, stage, subject), asdict(result))
    return result


def run_subject_chain(
    cfg: StudyConfig,
    stages: tuple[str, ...],
    subject: str,
    force_stages: tuple[str, ...] = (),
    dry_run: bool = False,
) -> list[UnitResult]:
    """Run one subject's per-subject stages in order (the unit of parallel work).

    A failed or unbuilt stage blocks the later ones (status ``blocked``); in a dry run a stage
    that would run makes every later stage report ``would_run`` too.

    Parameters
    ----------
    cfg : StudyConfig
        The validated study config.
    stages : tuple of str
        The stages requested; per-subject stages among them run in pipeline order.
    subject : str
        Subject id.
    force_stages : tuple of str
        Stages to run even when up to date.
    dry_run : bool
        Decide only; run and write nothing.

    Returns
    -------
    list of UnitResult
        One per requested per-subject stage, in order.
    """
    paths = StudyPaths.from_config(cfg)
    results: list[UnitResult] = []
    blocked_by = ""
    after: dict[str, str] = {}  # stage -> the upstream stage whose re-run makes it run (dry run)
    for stage in SUBJECT_STAGES:
        if stage not in stages:
            continue
        if blocked_by:
            results.append(
                UnitResult(stage, subject, "blocked", reason=f"{blocked_by} did not succeed")
            )
            continue
        res = run_unit(
            cfg, paths, stage, subject, force=stage in force_stages or stage in after,
            dry_run=dry_run,
            force_reason=f"{after[stage]} would run first" if stage in after else "forced",
        )  # fmt: skip
        results.append(res)
        if res.status in ("failed", "not_built"):
            blocked_by = stage
        elif res.status == "would_run":
            # downstream inputs will change: they would run too
            for later in SUBJECT_STAGES[SUBJECT_STAGES.index(stage) + 1 :]:
                after.setdefault(later, stage)
    return results


def _forced(opts: RunOptions) -> tuple[str, ...]:
    """Units that must re-run whatever their records say (--force, --from STAGE)."""
    if opts.force:
        return ALL_UNITS
    if opts.from_stage:
        return ALL_UNITS[ALL_UNITS.index(opts.from_stage) :]
    return ()


def run_study(
    cfg: StudyConfig, opts: RunOptions, on_result: Callable[[UnitResult], None] | None = None
) -> list[UnitResult]:
    """Run the requested stages for the study; returns every unit result in order.

    A run that writes holds the study lock (:func:`kneepipe.io.lock.study_lock`) throughout: a
    second run on the same output folder raises :class:`kneepipe.io.lock.StudyLocked`.

    Parameters
    ----------
    cfg : StudyConfig
        The validated study config.
    opts : RunOptions
        Stages, subjects, force, dry run, parallel jobs (the CLI flags).
    on_result : callable, optional
        Called with each :class:`UnitResult` as it finishes (progress output).

    Returns
    -------
    list of UnitResult
        Every unit's result in order.

    Raises
    ------
    kneepipe.io.lock.StudyLocked
        Another run holds the output folder's lock.
    """
    paths = StudyPaths.from_config(cfg)
    if opts.dry_run:
        return _run_study_locked(cfg, opts, paths, on_result)
    make_output_folder(paths.output)
    with study_lock(paths.output):
        return _run_study_locked(cfg, opts, paths, on_result)


def _run_study_locked(
    cfg: StudyConfig,
    opts: RunOptions,
    paths: StudyPaths,
    on_result: Callable[[UnitResult], None] | None,
) -> list[UnitResult]:
    subjects = list(opts.subjects) if opts.subjects else cfg.subject_ids()
    forced = _forced(opts)
    subject_stages = tuple(s for s in opts.stages if s in SUBJECT_STAGES)
    results: list[UnitResult] = []

    def note(res: UnitResult) -> None:
        results.append(res)
        if on_result:
            on_result(res)
        checkpoint()  # a Ctrl-C that a library swallowed: stop at this safe point

    if subject_stages:
        for res_list in _map_subjects(cfg, subject_stages, subjects, forced, opts):
            for res in res_list:
                note(res)

    if "register" in subject_stages and not opts.dry_run:
        write_register_summary(cfg, paths, cfg.subject_ids())

    study_stages = [s for s in opts.stages if s in STUDY_STAGES]
    if study_stages:
        ok_subjects, excluded = _subjects_for_study(paths, subjects, results)
        if not opts.dry_run:
            write_excluded_subjects(paths.excluded_subjects, excluded)
        blocked = ""
        for stage in study_stages:
            if blocked:
                note(
                    UnitResult(stage, STUDY_SUBJECT, "blocked", reason=f"{blocked} did not succeed")
                )
                continue
            if not ok_subjects:
                note(
                    UnitResult(
                        stage, STUDY_SUBJECT, "blocked", reason="no subject completed predict"
                    )
                )
                blocked = stage
                continue
            force = stage in forced
            res = run_unit(
                cfg,
                paths,
                stage,
                STUDY_SUBJECT,
                force=force,
                dry_run=opts.dry_run,
                study_subjects=ok_subjects,
            )
            note(res)
            if res.status in ("failed", "not_built"):
                blocked = stage
            elif res.status == "would_run":
                forced = (*forced, *STUDY_STAGES)
    if not opts.dry_run:
        write_manifest(cfg, paths)
    return results


def _subjects_for_study(
    paths: StudyPaths, subjects: list[str], results: list[UnitResult]
) -> tuple[list[str], dict[str, str]]:
    """Subjects whose predict unit is ok now (or recorded ok); the others with the reason."""
    ok: list[str] = []
    excluded: dict[str, str] = {}
    latest = {(r.stage, r.subject): r for r in results}
    for s in subjects:
        bad = [
            r for r in results if r.subject == s and r.status in ("failed", "blocked", "not_built")
        ]
        if bad:
            first = bad[0]
            excluded[s] = (
                f"{first.stage} {first.status}: {(first.error or first.reason).splitlines()[0]}"
            )
            continue
        rec = latest.get(("predict", s))
        if rec is None:
            disk = read_record(paths, "predict", s)
            if not disk or disk.get("status") != "ok":
                excluded[s] = "predict has not run"
                continue
        ok.append(s)
    return ok, excluded


def _map_subjects(
    cfg: StudyConfig,
    stages: tuple[str, ...],
    subjects: list[str],
    forced: tuple[str, ...],
    opts: RunOptions,
) -> Iterable[list[UnitResult]]:
    """Run subject chains on the chosen executor, yielding results as chains finish."""
    kind = opts.executor or cfg.executor.kind
    workers = opts.workers or cfg.executor.workers or os.cpu_count() or 1
    if opts.dry_run or len(subjects) <= 1 or (kind == "local" and workers == 1):
        for s in subjects:
            yield run_subject_chain(cfg, stages, s, forced, opts.dry_run)
        return
    if kind == "dask":
        yield from _map_dask(
            cfg, stages, subjects, forced, opts.scheduler or cfg.executor.scheduler
        )
        return
    ctx = multiprocessing.get_context()
    queue = ctx.Queue()
    forward = threading.Thread(target=_forward_progress, args=(queue,), daemon=True)
    forward.start()
    try:
        with ProcessPoolExecutor(
            max_workers=min(workers, len(subjects)),
            mp_context=ctx,
            initializer=_init_worker,
            initargs=(queue,),
        ) as pool:
            futures = {pool.submit(run_subject_chain, cfg, stages, s, forced): s for s in subjects}
            done: dict[str, list[UnitResult]] = {}
            for fut in as_completed(futures):
                done[futures[fut]] = fut.result()
                yield done[futures[fut]]
    finally:
        queue.put(None)
        forward.join(timeout=5)


def _init_worker(queue: Any) -> None:
    """Pool initializer: die with the parent, and send progress events to it."""
    die_with_parent()
    progress.use_queue(queue)


def _forward_progress(queue: Any) -> None:
    """In the main process: hand the workers' progress events to this process's listener."""
    while True:
        try:
            event = queue.get()
        except (EOFError, OSError):
            return
        if event is None:
            return
        progress.emit(*event[:4])


def _map_dask(
    cfg: StudyConfig,
    stages: tuple[str, ...],
    subjects: list[str],
    forced: tuple[str, ...],
    scheduler: str | None,
) -> Iterable[list[UnitResult]]:
    try:
        from distributed import Client, LocalCluster
        from distributed import as_completed as dask_completed
    except ImportError as exc:  # pragma: no cover - depends on the install
        raise KneepipeError(
            "the dask executor needs dask.distributed: pip install 'kneepipe[dask]'"
        ) from exc
    if scheduler:
        client = Client(scheduler)
        cluster = None
    else:
        cluster = LocalCluster(n_workers=os.cpu_count() or 1, threads_per_worker=1, processes=True)
        client = Client(cluster)
    try:
        futures = [
            client.submit(run_subject_chain, cfg, stages, s, forced, pure=False) for s in subjects
        ]
        for fut in dask_completed(futures):
            yield fut.result()
    finally:
        client.close()
        if cluster is not None:
            cluster.close()


def write_manifest(cfg: StudyConfig, paths: StudyPaths) -> Path:
    """Assemble ``manifest.json`` from the unit records on disk.

    Parameters
    ----------
    cfg : StudyConfig
        The validated study config.
    paths : StudyPaths
        The study's input and output paths (:mod:`kneepipe.paths`).

    Returns
    -------
    Path
        ``<output>/manifest.json``: version, config and its hash, platform, numerics, and per
        stage and unit the status, timing, settings hash, input and output hashes and code hash.
    """
    units_dir = paths.output / ".kneepipe" / "units"
    stages: dict[str, dict[str, Any]] = {}
    for stage in ALL_UNITS:
        folder = units_dir / stage
        if not folder.is_dir():
            continue
        for rec_path in sorted(folder.glob("*.json")):
            try:
                rec = json.loads(rec_path.read_text())
            except json.JSONDecodeError:
                continue
            entry = {
                k: rec.get(k)
                for k in (
                    "status",
                    "seconds",
                    "finished",
                    "version",
                    "settings_hash",
                    "inputs",
                    "outputs",
                    "error",
                )
            }
            entry["code_hash"] = fingerprint_hash(rec.get("code") or {})
            stages.setdefault(stage, {})[rec_path.stem] = entry
    manifest = {
        "kneepipe_version": __version__,
        "config": str(cfg.config_path) if cfg.config_path else None,
        "config_hash": config_hash(cfg),
        "written": datetime.now(UTC).isoformat(timespec="seconds"),
        "platform": {
            "python": platform.python_version(),
            "system": platform.platform(),
            "cpu_count": os.cpu_count(),
        },
        "numerics": numerics_report(),
        "stages": stages,
    }
    return write_json(paths.manifest, manifest)


def summarise(results: list[UnitResult]) -> dict[str, Any]:
    """Counts per status, subjects ok/failed, seconds per stage.

    Parameters
    ----------
    results : list of UnitResult
        The results of a run.

    Returns
    -------
    dict
        ``subjects`` (count), ``failed``, ``incomplete`` (blocked or not built) and ``ran``
        (subject lists), ``counts`` per status, ``seconds_per_stage``,
        ``cpu_seconds_per_stage`` and ``not_built`` (stages).
    """
    per_stage: dict[str, float] = {}
    cpu_stage: dict[str, float] = {}
    for r in results:
        per_stage[r.stage] = per_stage.get(r.stage, 0.0) + r.seconds
        cpu_stage[r.stage] = cpu_stage.get(r.stage, 0.0) + r.cpu_seconds
    subjects = sorted({r.subject for r in results if r.subject != STUDY_SUBJECT})
    failed = sorted(
        {r.subject for r in results if r.status == "failed" and r.subject != STUDY_SUBJECT}
    )
    blocked = sorted(
        {
            r.subject
            for r in results
            if r.status in ("blocked", "not_built") and r.subject != STUDY_SUBJECT
        }
        - set(failed)
    )
    ran = sorted({r.subject for r in results if r.status == "ok" and r.subject != STUDY_SUBJECT})
    return {
        "subjects": len(subjects),
        "failed": failed,
        "incomplete": blocked,
        "ran": ran,
        "counts": {
            s: sum(r.status == s for r in results)
            for s in ("ok", "skipped", "failed", "blocked", "not_built", "would_run")
        },
        "seconds_per_stage": {s: round(per_stage[s], 3) for s in ALL_UNITS if s in per_stage},
        "cpu_seconds_per_stage": {
            s: round(cpu_stage[s], 3) for s in ALL_UNITS if s in cpu_stage
        },
        "not_built": sorted(
            {r.stage for r in results if r.status == "not_built"}, key=lambda s: ALL_UNITS.index(s)
        ),
    }


__all__ = [
    "ALL_UNITS",
    "STAGE_ORDER",
    "RunOptions",
    "UnitResult",
    "run_study",
    "run_unit",
    "summarise",
    "write_manifest",
]
