"""Quality control: which flagged results leave the statistics, and the QC table (pure).

Every stage that can tell a result is not determined by its inputs says so: ``register`` flags a
bone-pose (not converged, an outline RMS above ``registration.flag_rms_mm``, a missing view, an
ambiguous minimum, an implausible placement), ``trochlea`` warns about an axis. This module turns
those records into one table and decides what the statistics use.

Rule (``qc.exclude_flagged``, default true)
    * a flagged bone at an EVALUATION pose: that subject's pose leaves the statistics (every
      source: the EOS measurement it would be compared with is not trustworthy);
    * a flagged bone at a CALIBRATION pose: the subject leaves the statistics (every model of
      the subject is calibrated on that pose);
    * warnings (trochlear axes) are listed, never excluded.

With ``qc.exclude_flagged: false`` everything is kept and the table says so: the choice is the
analyst's, but it is written down next to the results.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from dataclasses import dataclass

import pandas as pd

#: Columns of the QC table (``evaluate/qc.csv``, the report's QC section).
QC_COLUMNS = ("subject", "pose", "bone", "stage", "kind", "reason", "action")


@dataclass(frozen=True)
class Finding:
    """One flag or warning of one stage.

    Attributes
    ----------
    subject, pose, bone, stage : str
        Where (``pose`` / ``bone`` empty when the finding is not about one).
    kind : str
        ``"flag"`` (the result may be wrong), ``"warning"`` (worth a look; never excluded) or
        ``"undefined"`` (a model calibrate could not define for the subject).
    reason : str
        The stage's words.
    """

    subject: str
    pose: str
    bone: str
    stage: str
    kind: str
    reason: str


def register_findings(subject: str, pose: str, doc: Mapping) -> list[Finding]:
    """The flags of one ``register/<subject>/<pose>.json`` document.

    Parameters
    ----------
    subject, pose : str
        Where the document comes from.
    doc : mapping
        The register file's document (``bones``, and ``missing`` for bones not registered).

    Returns
    -------
    list of Finding
        One ``"flag"`` per flagged bone (its reasons joined) and per bone not registered.
    """
    out = []
    for bone, entry in doc.get("bones", {}).items():
        if entry.get("flagged"):
            reasons = entry.get("flag_reasons") or ["flagged"]
            out.append(Finding(subject, pose, bone, "register", "flag", "; ".join(reasons)))
    for bone, reason in doc.get("missing", {}).items():
        out.append(Finding(subject, pose, bone, "register", "flag", f"not registered: {reason}"))
    return out


def calibrate_findings(subject: str, doc: Mapping) -> list[Finding]:
    """The models one ``calibrate/<subject>/models.json`` leaves undefined.

    Parameters
    ----------
    subject : str
        Subject id.
    doc : mapping
        The models.json document.

    Returns
    -------
    list of Finding
        One ``"undefined"`` finding per model (``bone`` holds the model id; ``pose`` empty).
    """
    return [
        Finding(subject, "", m, "calibrate", "undefined", f"model {m} undefined: {reason}")
        for m, reason in (doc.get("undefined") or {}).items()
    ]


def predict_findings(subject: str, doc: Mapping) -> list[Finding]:
    """The implausible model predictions of one ``predict/<subject>/checks.json``: warnings
    (a model's wrong prediction is part of its evaluation, so it stays in the statistics).

    Parameters
    ----------
    subject : str
        Subject id.
    doc : mapping
        The checks.json document.

    Returns
    -------
    list of Finding
        One ``"warning"`` per implausible prediction (``bone`` holds the model id).
    """
    return [
        Finding(subject, str(f["pose"]), str(f["model"]), "predict", "warning", str(f["reason"]))
        for f in doc.get("implausible", [])
    ]


def trochlea_findings(subject: str, doc: Mapping) -> list[Finding]:
    """The warnings of one ``trochlea/<subject>/fits.json`` document.

    Parameters
    ----------
    subject : str
        Subject id.
    doc : mapping
        The fits.json document.

    Returns
    -------
    list of Finding
        One ``"warning"`` per entry of its ``warnings`` (``pose`` and ``bone`` empty).
    """
    warnings = doc.get("warnings", [])
    return [Finding(subject, "", "", "trochlea", "warning", str(w)) for w in warnings]


@dataclass(frozen=True)
class Exclusions:
    """What leaves the statistics.

    Attributes
    ----------
    subjects : dict
        Subject -> reason.
    poses : dict
        ``(subject, pose)`` -> reason (subjects already excluded are not repeated).
    table : pandas.DataFrame
        Every finding with its ``action`` (columns :data:`QC_COLUMNS`).
    """

    subjects: dict[str, str]
    poses: dict[tuple[str, str], str]
    table: pd.DataFrame


def decide(
    findings: Iterable[Finding], roles: Mapping[str, str], exclude_flagged: bool = True
) -> Exclusions:
    """Apply the module's rule to the findings of a study.

    Parameters
    ----------
    findings : iterable of Finding
    roles : mapping pose -> role
        ``"calibration"`` or ``"evaluation"`` (study.yaml ``poses``).
    exclude_flagged : bool
        ``qc.exclude_flagged``.

    Returns
    -------
    Exclusions
        With ``exclude_flagged``: the subjects flagged at a calibration pose and the
        subject-poses flagged at an evaluation pose (excluded, with reasons); always the
        table of every finding with its action (columns :data:`QC_COLUMNS`, sorted by
        subject, pose, bone, stage, reason).
    """
    findings = sorted(findings, key=lambda f: (f.subject, f.pose, f.bone, f.stage, f.reason))
    subjects: dict[str, str] = {}
    poses: dict[tuple[str, str], str] = {}
    for f in findings:
        if f.kind != "flag" or not exclude_flagged:
            continue
        if roles.get(f.pose) == "calibration":
            subjects.setdefault(f.subject, f"{f.pose} {f.bone} flagged (a calibration pose)")
    for f in findings:
        if f.kind == "flag" and exclude_flagged and roles.get(f.pose) == "evaluation":
            if f.subject not in subjects:
                poses.setdefault((f.subject, f.pose), f"{f.bone} flagged")
    rows = []
    for f in findings:
        if f.kind == "undefined":
            action = "that model has no values for the subject (its statistics use the others)"
        elif f.kind != "flag":
            action = "listed (warnings are never excluded)"
        elif not exclude_flagged:
            action = "kept (qc.exclude_flagged is false)"
        elif f.subject in subjects:
            action = "subject excluded"
        elif (f.subject, f.pose) in poses:
            action = "pose excluded"
        else:
            action = "kept (pose not in the statistics)"
        rows.append((f.subject, f.pose, f.bone, f.stage, f.kind, f.reason, action))
    table = pd.DataFrame(rows, columns=list(QC_COLUMNS))
    return Exclusions(subjects, poses, table)


def drop_excluded(data: pd.DataFrame, exclusions: Exclusions) -> pd.DataFrame:
    """Rows of a tidy kinematics table left after the exclusions (every source).

    Parameters
    ----------
    data : pandas.DataFrame
        Tidy kinematics table (``subject, source, pose, tf_flexion_deg, measure, value``).
    exclusions : Exclusions
        As :func:`decide` returns.

    Returns
    -------
    pandas.DataFrame
        ``data`` without the excluded subjects' rows and the excluded subject-poses' rows.
    """
    keep = ~data["subject"].isin(list(exclusions.subjects))
    if exclusions.poses:
        pairs = pd.MultiIndex.from_tuples(list(exclusions.poses), names=["subject", "pose"])
        keep &= ~pd.MultiIndex.from_arrays([data["subject"], data["pose"]]).isin(pairs)
    return data[keep]
