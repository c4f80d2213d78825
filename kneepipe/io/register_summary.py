"""``register/summary.csv``: one row per subject, pose and bone, across the study.

Written by ``kneepipe run`` after every subject chain; kept apart from the register stage so
that writing it does not import the registration code (trimesh, fcl).
"""

from __future__ import annotations

import csv
import io
from pathlib import Path

from ..config import VIEWS, StudyConfig
from ..paths import StudyPaths
from .artefacts import read_registered_pose_file
from .atomic import write_text

SUMMARY_COLUMNS = (
    "subject",
    "pose",
    "bone",
    "flagged",
    "converged",
    "iterations",
    "seconds",
    "init",
    "frontal_rms_mm",
    "frontal_p95_mm",
    "frontal_n",
    "lateral_rms_mm",
    "lateral_p95_mm",
    "lateral_n",
    "predicted_vertex_rms_mm",
    "predicted_rotation_sd_deg",
    "flag_reasons",
    "competitor_z",
    "competitor_rotation_deg",
    "competitor_mtre_mm",
)


def write_summary(cfg: StudyConfig, paths: StudyPaths, subjects: list[str] | None = None) -> Path:
    """Rewrite ``register/summary.csv``: one row per subject, pose and bone (flags included).

    Parameters
    ----------
    cfg : StudyConfig
        The validated study config.
    paths : StudyPaths
        The study's input and output paths (:mod:`kneepipe.paths`).
    subjects : list of str, optional
        Subjects to list (default: every folder under ``register/``); poses without a register
        file are skipped.

    Returns
    -------
    Path
        ``register/summary.csv`` (columns ``SUMMARY_COLUMNS``; RMS in mm, uncertainty in mm and
        deg).

    Raises
    ------
    InputError
        A register file does not match its schema.
    """
    root = paths.output / "register"
    if subjects is None:
        subjects = sorted(p.name for p in root.iterdir() if p.is_dir()) if root.is_dir() else []
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(SUMMARY_COLUMNS)
    for s in subjects:
        for pose in cfg.active_poses:
            f = paths.registered_pose(s, pose)
            if not f.is_file():
                continue
            doc = read_registered_pose_file(f)
            for bone, e in doc.bones.items():
                row = [s, pose, bone, e.flagged, e.converged, e.iterations, e.seconds, e.init]
                for v in VIEWS:
                    fv = e.views.get(v)
                    row += [fv.rms_mm, fv.p95_mm, fv.n_points] if fv else ["", "", 0]
                u = e.uncertainty
                row += [u.vertex_rms_mm, u.rotation_sd_deg] if u else ["", ""]
                row.append("; ".join(e.flag_reasons))
                c = e.competitor or {}
                row += [c.get("z", ""), c.get("rotation_deg", ""), c.get("mtre_mm", "")]
                w.writerow(row)
            for bone, reason in doc.missing.items():
                blank = [""] * (len(SUMMARY_COLUMNS) - 6)
                blank[SUMMARY_COLUMNS.index("flag_reasons") - 6] = reason
                w.writerow([s, pose, bone, True, False, 0, *blank])
    return write_text(paths.register_summary, buf.getvalue())
