"""``kneepipe export``: a study's calibrated knee models as OpenSim models, gait knee couplings
or AnyScript joints (docs/export.md).

Reads, per subject, ``calibrate/<s>/models.json`` (the models, rebuilt by
:func:`kneepipe.stages.predict.load_models`), ``predict/<s>/curves.csv`` (the curve grid each
model is defined on, and the values the export must reproduce), the canonical landmarks (ACS)
and meshes; writes ``export/opensim/<s>/<s>_<model>.osim``, the meshes beside them
(``<bone>.stl``, metres) and ``export.json``.

Everything is read and checked for every subject and model first (a missing or stale input is an
:class:`~kneepipe.errors.InputError` naming the file, the field and the fix, and nothing is
written); then each file is written atomically.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from .. import __version__
from ..config import BONES, StudyConfig
from ..errors import InputError
from ..io.atomic import atomic_path, write_bytes, write_json, write_text
from ..io.study_files import read_import_side
from ..io.tables import read_curves
from ..models import KneeModel
from ..models.predict import MEASURES, flexion_grid_deg, measures_from_relative_poses
from ..paths import StudyPaths
from .tables import KneeTables, bone_poses_from_table, knee_tables, model_breakpoints_deg

FORMATS = ("opensim", "coupling", "anybody")
#: File suffix of the per-model file of each format.
SUFFIXES = {"opensim": "osim", "coupling": "csv", "anybody": "any"}
#: Largest difference (mm, deg) between curves.csv and the exported tables at the knots before
#: curves.csv is called out of date.
CURVES_TOL = 1e-6


@dataclass(frozen=True)
class ModelExport:
    """One model of one subject, checked and ready to write."""

    subject: str
    model_id: str
    model: KneeModel
    tables: KneeTables
    path: Path


@dataclass(frozen=True)
class SubjectExport:
    """One subject's models, meshes and ACS, checked and ready to write."""

    subject: str
    models: list[ModelExport]
    meshes: dict[str, Path]
    acs: dict[str, np.ndarray]
    folder: Path
    superior_pole_mm: np.ndarray | None = None
    side: str = "right"


@dataclass
class ExportResult:
    """What ``kneepipe export`` wrote."""

    files: list[Path] = field(default_factory=list)
    models: list[dict[str, Any]] = field(default_factory=list)
    seconds: float = 0.0


def _curves(paths: StudyPaths, subject: str) -> pd.DataFrame:
    path = paths.subject_curves(subject)
    if not path.is_file():
        raise InputError(path, "predict output is missing (the curves the export reproduces)",
                         f"run `kneepipe predict --subject {subject}`")
    return read_curves(path, f"re-run `kneepipe predict --force --subject {subject}`")


def _check_against_curves(
    subject: str, model_id: str, tables: KneeTables, curves: pd.DataFrame, grid: np.ndarray,
    acs: dict[str, np.ndarray], pf_translations: str, path: Path,
) -> None:
    """The tables reproduce curves.csv at every grid angle (else curves.csv is out of date)."""
    fix = f"re-run `kneepipe predict --force --subject {subject}`"
    rows = curves[curves["source"] == model_id]
    if rows.empty:
        raise InputError(path, f"no curve of model {model_id!r}", fix, "source")
    table = rows.pivot_table(index="tf_flexion_deg", columns="measure", values="value")
    knots = tables.tf.knots_deg
    on_grid = np.isin(knots, grid)
    if not np.array_equal(np.sort(table.index.to_numpy()), knots[on_grid]):
        raise InputError(path, f"model {model_id!r}: the curve's angles are not the models.json "
                         "model's (curves.csv is out of date)", fix, "tf_flexion_deg")
    T_femur_tibia = bone_poses_from_table(tables.tf, acs["femur"], acs["tibia"])[on_grid]
    T_femur_patella = bone_poses_from_table(tables.pf, acs["femur"], acs["patella"])[on_grid]
    mine = measures_from_relative_poses(T_femur_tibia, T_femur_patella, acs["femur"],
                                        acs["tibia"], acs["patella"],
                                        pf_translations=pf_translations)
    theirs = table.reindex(columns=list(MEASURES)).to_numpy()
    diff = np.abs(mine - theirs)
    if not np.all(np.isfinite(theirs)) or np.nanmax(diff) > CURVES_TOL:
        worst = MEASURES[int(np.nanargmax(np.nanmax(diff, axis=0)))]
        raise InputError(path, f"model {model_id!r}: the curve differs from the models.json model "
                         f"by {np.nanmax(diff):.3g} ({worst}; curves.csv is out of date)", fix,
                         "value")


def plan_subject(
    cfg: StudyConfig, paths: StudyPaths, subject: str, model_ids: Sequence[str], fmt: str,
    into: Path | None = None,
) -> SubjectExport:
    """Read and check one subject's inputs for the export (nothing is written).

    Parameters
    ----------
    cfg : StudyConfig
        The validated study config.
    paths : StudyPaths
        The study's input and output paths (:mod:`kneepipe.paths`).
    subject : str
        Subject id.
    model_ids : sequence of str
        ``<tf>-<pf>`` ids; empty: every model of ``models.ids`` that calibrate defined.
    fmt : str
        Export format (``"opensim"``, ``"coupling"`` or ``"anybody"``): names the files.
    into : Path, optional
        A generic full-body model to put the knee into (needs the patella's superior pole).

    Returns
    -------
    SubjectExport
        The models with their export tables (checked against predict's curves), the canonical
        mesh paths, the ACS frames (4, 4; bone mesh frame, mm), the output folder, the
        patella's superior pole (3,) mm (with ``into``) and the knee's side.

    Raises
    ------
    InputError
        Missing calibrate / predict / import output, an unknown or undefined model, a curves.csv
        that does not match models.json.
    """
    from ..io.artefacts import acs_frames, read_canonical_landmarks
    from ..io.models_file import read_models_file
    from ..stages.predict import load_models

    models_file = paths.models_file(subject)
    if not models_file.is_file():
        raise InputError(models_file, "calibrate output is missing",
                         f"run `kneepipe calibrate --subject {subject}`")
    calibrated = read_models_file(models_file, subject)
    undefined = dict(calibrated.undefined)
    ids = list(model_ids) or [m for m in cfg.models.ids if m not in undefined]
    for m in ids:
        if m in undefined:
            raise InputError(models_file, f"model {m!r} is undefined for subject {subject} "
                             f"({undefined[m]})", "export another model (--model ID)",
                             f"undefined.{m}")
    models = load_models(models_file, ids, calibrated)
    landmarks = read_canonical_landmarks(paths, subject)
    T_femur_acs, T_tibia_acs, T_patella_acs = acs_frames(
        landmarks, paths.canonical_landmarks(subject)
    )
    acs = {"femur": T_femur_acs, "tibia": T_tibia_acs, "patella": T_patella_acs}
    pole = None
    if into is not None:
        if "superior" not in landmarks.get("patella", {}):
            raise InputError(paths.canonical_landmarks(subject), "no patella superior pole (the "
                             "quadriceps insertion of --into)", "add the landmark and re-run "
                             "`kneepipe import`", "landmarks.patella.superior")
        pole = landmarks["patella"]["superior"]
    meshes = {b: paths.canonical_mesh(subject, b) for b in BONES}
    for p in meshes.values():
        if not p.is_file():
            raise InputError(p, "canonical mesh missing",
                             f"run `kneepipe import --subject {subject}`")
    curves = _curves(paths, subject)
    grid = flexion_grid_deg(cfg.models.curve_range_deg, cfg.models.curve_step_deg)
    planned = []
    for m, km in models.items():
        try:
            tables = knee_tables(km, T_femur_acs, T_tibia_acs, T_patella_acs, grid)
        except ValueError as exc:
            raise InputError(models_file, f"model {m!r}: {exc}",
                             "export another model (--model ID)", f"tf|pf of {m}") from None
        _check_against_curves(subject, m, tables, curves, grid, acs,
                              cfg.kinematics.pf_translations, paths.subject_curves(subject))
        planned.append(ModelExport(subject, m, km, tables,
                                   paths.export_model(fmt, subject, m, SUFFIXES[fmt])))
    return SubjectExport(subject, planned, meshes, acs, paths.export_dir(fmt, subject), pole,
                         read_import_side(paths.import_report(subject), subject))


def _mesh_geometry(src: Path, dest: Path) -> tuple[bytes, np.ndarray]:
    """Binary STL bytes of a canonical mesh in metres, and its centroid (mm)."""
    import trimesh

    try:
        mesh = trimesh.load(src, process=False, force="mesh")
    except (ValueError, OSError) as exc:
        raise InputError(src, f"cannot read the mesh: {exc}", "re-run `kneepipe import`") from None
    centroid = np.asarray(mesh.vertices, dtype=float).mean(axis=0)
    mesh.apply_scale(1e-3)
    return mesh.export(file_type="stl"), centroid


def _write_subject(
    plan: SubjectExport, fmt: str, paths: StudyPaths, generic: Any = None,
    generic_path: Path | None = None,
) -> ExportResult:
    from .opensim import (
        COORDINATE,
        PF_COORDINATE,
        PF_JOINT,
        TF_JOINT,
        BoneGeometry,
        build_knee_model,
        print_model,
        spline_columns,
    )

    res = ExportResult()
    bones = {}
    for bone, src in plan.meshes.items():
        dest = paths.export_mesh(fmt, plan.subject, bone)
        data, centroid = _mesh_geometry(src, dest)
        res.files.append(write_bytes(dest, data))
        bones[bone] = BoneGeometry(dest.name, centroid, plan.acs[bone])
    entries = []
    for me in plan.models:
        t0 = time.perf_counter()
        model = build_knee_model(
            f"{me.subject}_{me.model_id}", me.tables, bones,
            f"kneepipe {__version__}: subject {me.subject}, knee model {me.model_id}; "
            f"{COORDINATE} = TF JCS flexion (rad, positive in flexion)",
        )
        with atomic_path(me.path) as tmp:
            print_model(model, tmp, {TF_JOINT: spline_columns(me.tables.tf),
                                     PF_JOINT: spline_columns(me.tables.pf)})
        res.files.append(me.path)
        into_entry = None
        if generic is not None and generic_path is not None:
            into_entry = _write_into(plan, me, bones, generic, generic_path, fmt, paths)
            res.files.append(me.path.parent / into_entry["file"])
        lo, hi = me.tables.range_deg
        entry = {
            "model": me.model_id,
            "file": me.path.name,
            "coordinate": COORDINATE,
            "patella_coordinate": PF_COORDINATE,
            "range_deg": [lo, hi],
            "knots": len(me.tables.tf.knots_deg),
            "breakpoints_deg": model_breakpoints_deg(me.model).tolist(),
            "gaps_deg": me.tables.gaps_deg,
            "seconds": round(time.perf_counter() - t0, 4),
        }
        if into_entry is not None:
            entry["into"] = into_entry
        entries.append(entry)
        res.models.append({"subject": me.subject, "side": plan.side, **entry})
    report = {
        "kneepipe_version": __version__,
        "format": fmt,
        "subject": plan.subject,
        "side": plan.side if plan.side == "right" else
        "left, exported mirrored to a right knee as kneepipe analyses it (docs/conventions.md)",
        "units": "m, rad (the .osim and the meshes)",
        "frames": "body frames = canonical mesh frames (right knee); joint frames = ACS",
        "meshes": {b: paths.export_mesh(fmt, plan.subject, b).name for b in BONES},
        "models": _merged_entries(paths.export_report(fmt, plan.subject), entries),
    }
    res.files.append(write_json(paths.export_report(fmt, plan.subject), report))
    return res


def _write_couplings(plans: list[SubjectExport], t0: float) -> ExportResult:
    """``export/coupling/<s>/<s>_<model>.csv``: each TF model as a gait knee_coupling CSV."""
    from .coupling import (
        COUPLING_COLUMNS,
        coupling_rows,
        knee_coupling_from_table,
        mirrored_coupling,
    )

    out = ExportResult()
    for plan in plans:
        for me in plan.models:
            try:
                right = knee_coupling_from_table(
                    me.tables.tf, source=f"kneepipe {me.subject} {me.model_id}")
            except ValueError as exc:
                raise InputError(me.path, f"model {me.model_id!r}: {exc}",
                                 "include 0 deg in models.curve_range_deg",
                                 "models.curve_range_deg") from None
            rows = coupling_rows(right, "r") + coupling_rows(mirrored_coupling(right), "l")
            frame = pd.DataFrame(rows, columns=list(COUPLING_COLUMNS))
            with atomic_path(me.path) as tmp:
                frame.to_csv(tmp, index=False, float_format="%.9g")
            out.files.append(me.path)
            lo, hi = float(right.flexion_deg[0]), float(right.flexion_deg[-1])
            out.models.append({"subject": me.subject, "side": plan.side, "model": me.model_id,
                               "file": me.path.name, "range_deg": [lo, hi],
                               "knots": len(right.flexion_deg), "gaps_deg": me.tables.gaps_deg})
    out.seconds = time.perf_counter() - t0
    return out


def _write_anyscripts(plans: list[SubjectExport], t0: float) -> ExportResult:
    """``export/anybody/<s>/<s>_<model>.any``: each model's TF and PF joints as AnyScript."""
    from .anybody import anyscript_text

    out = ExportResult()
    for plan in plans:
        for me in plan.models:
            text = anyscript_text(me.tables, me.subject, me.model_id, plan.side,
                                  f"kneepipe {__version__}")
            out.files.append(write_text(me.path, text))
            out.models.append({"subject": me.subject, "side": plan.side, "model": me.model_id,
                               "file": me.path.name, "range_deg": list(me.tables.range_deg),
                               "knots": len(me.tables.tf.knots_deg),
                               "gaps_deg": me.tables.gaps_deg})
    out.seconds = time.perf_counter() - t0
    return out


def _merged_entries(path: Path, entries: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """This export's model entries, after those of an earlier export.json whose models were not
    exported again and whose files are still there (one export.json describes the folder)."""
    import json

    new = {e["model"] for e in entries}
    kept = []
    if path.is_file():
        try:
            old = json.loads(path.read_text()).get("models") or []
        except (json.JSONDecodeError, AttributeError):
            old = []
        kept = [e for e in old if isinstance(e, dict) and e.get("model") not in new
                and (path.parent / str(e.get("file", ""))).is_file()]
    return kept + entries


def _write_into(plan: SubjectExport, me: ModelExport, bones: dict, generic: Any,
                generic_path: Path, fmt: str, paths: StudyPaths) -> dict[str, Any]:
    from .into import KNEE_COORDINATE, KNEE_JOINT, build_into_model
    from .opensim import PF_JOINT, print_model, spline_columns

    dest = paths.export_into_model(fmt, me.subject, me.model_id, generic_path)
    assert plan.superior_pole_mm is not None
    model, frames = build_into_model(generic, dest.stem, me.tables, bones, plan.superior_pole_mm)
    with atomic_path(dest) as tmp:
        print_model(model, tmp, {KNEE_JOINT: spline_columns(me.tables.tf, True),
                                 PF_JOINT: spline_columns(me.tables.pf)})
    return {
        "file": dest.name,
        "generic": str(generic_path),
        "coordinate": f"{KNEE_COORDINATE} = -TF flexion (rad)",
        "femur_acs_in_femur_r_m": frames["P"],
        "tibia_acs_in_tibia_r_m": frames["C"],
    }


def export_study(
    cfg: StudyConfig,
    fmt: str = "opensim",
    model_ids: Sequence[str] = (),
    subjects: Sequence[str] = (),
    into: Path | None = None,
) -> ExportResult:
    """Export every (or the given) subject's models.

    Parameters
    ----------
    cfg : StudyConfig
        The validated study config.
    fmt : {"opensim", "coupling", "anybody"}
        ``coupling``: per subject and model, the TF model as the gait study's knee_coupling
        CSV (:mod:`kneepipe.export.coupling`; rows for both sides, the left mirrored; no
        OpenSim needed, no meshes written). ``anybody``: per subject and model, the TF and PF
        joints as an AnyScript file (:mod:`kneepipe.export.anybody`; text only, no meshes).
    model_ids : sequence of str
        Models to export (empty: every defined model of ``models.ids``).
    subjects : sequence of str
        Subjects (empty: every subject of the study).
    into : Path, optional
        Also put each knee into this generic gait2392-type model
        (:mod:`kneepipe.export.into`).

    Returns
    -------
    ExportResult
        The files written, one entry per exported model, and the wall time (s).

    Raises
    ------
    InputError
        Any subject's input is missing or stale (nothing is written then).
    KneepipeError
        Unknown subject or format; ``into`` with a format other than ``opensim``; OpenSim
        missing (:class:`~kneepipe.gait.osim_models.OpenSimMissing`).
    """
    from ..errors import KneepipeError
    from ..gait.osim_models import require_opensim

    if fmt not in FORMATS:
        raise KneepipeError(f"unknown export format {fmt!r} (one of {', '.join(FORMATS)})")
    if into is not None and fmt != "opensim":
        raise KneepipeError(f"--into is for --format opensim only (got --format {fmt})")
    t0 = time.perf_counter()
    known = cfg.subject_ids()
    unknown = [s for s in subjects if s not in known]
    if unknown:
        raise KneepipeError(f"unknown subject(s) {', '.join(unknown)}; the study has "
                            f"{', '.join(known) or 'no subjects'}")
    paths = StudyPaths.from_config(cfg)
    plans = [plan_subject(cfg, paths, s, model_ids, fmt, into) for s in (subjects or known)]
    if fmt == "coupling":
        return _write_couplings(plans, t0)
    if fmt == "anybody":
        return _write_anyscripts(plans, t0)
    require_opensim()
    generic = None
    if into is not None:
        from .into import load_generic

        generic = load_generic(Path(into))
    out = ExportResult()
    for plan in plans:
        res = _write_subject(plan, fmt, paths, generic, into)
        out.files += res.files
        out.models += res.models
    out.seconds = time.perf_counter() - t0
    return out
