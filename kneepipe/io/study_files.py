"""The smaller artefacts that a later stage reads: ``predict/<s>/checks.json``,
``evaluate/meta.json``, ``excluded_subjects.json`` and the side of ``import/<s>/import_report.json``
(readers and writers; schemas in docs/formats.md).

``predict/<s>/checks.json`` (mm)::

    {"units": "mm", "limits": {"pf_gap_max_mm", "penetration_max_mm"},
     "models": {model: {pose: {"gap_mm", "penetration_mm"}}},
     "implausible": [{"model", "pose", "reason"}, ...]}

``evaluate/meta.json``: what the evaluation covered (keys of :class:`EvaluationMeta`).
``excluded_subjects.json``: ``{"excluded": {subject: reason}}`` (the subjects ``kneepipe run``
left out because a unit failed).
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any, Literal

from pydantic import ConfigDict

from ._schema import Artefact, ArtefactPart, command_fix, read_artefact, write_artefact


# ------------------------------------------------------------------------------------------
# predict/<s>/checks.json
# ------------------------------------------------------------------------------------------
class CheckLimits(ArtefactPart):
    """The thresholds of the plausibility checks (mm)."""

    pf_gap_max_mm: float
    penetration_max_mm: float


class ContactCheck(ArtefactPart):
    """A predicted patella's gap to the femur and its penetration (mm)."""

    gap_mm: float
    penetration_mm: float


class ImplausiblePrediction(ArtefactPart):
    """One implausible model prediction."""

    model: str
    pose: str
    reason: str


class PredictionChecks(Artefact):
    """A subject's ``predict/<s>/checks.json`` (module docstring)."""

    WHAT = "prediction checks"

    units: Literal["mm"]
    limits: CheckLimits
    models: dict[str, dict[str, ContactCheck]]
    implausible: list[ImplausiblePrediction]


def read_prediction_checks(path: Path, subject: str | None = None) -> PredictionChecks:
    """Read and validate a ``checks.json`` (InputError naming the field and the fix).

    Parameters
    ----------
    path : Path
        ``predict/<s>/checks.json``.
    subject : str, optional
        Named in the fix.

    Returns
    -------
    PredictionChecks
        The validated, read-only document.

    Raises
    ------
    InputError
        Missing, not JSON, or a field that does not match the schema.
    """
    return read_artefact(PredictionChecks, path, command_fix("predict", subject),
                         command_fix("predict", subject, force=False))


def write_prediction_checks(path: Path, checks: PredictionChecks | Mapping[str, Any]) -> Path:
    """Validate and atomically write a ``checks.json``.

    Parameters
    ----------
    path : Path
        ``predict/<s>/checks.json``.
    checks : PredictionChecks or mapping
        The typed document, or the one the predict stage built.

    Returns
    -------
    Path
        ``path``.

    Raises
    ------
    ValueError
        The document does not match the schema (a bug in the caller: nothing is written).
    """
    return write_artefact(PredictionChecks, path, checks)


# ------------------------------------------------------------------------------------------
# evaluate/meta.json
# ------------------------------------------------------------------------------------------
class EvaluationMeta(Artefact):
    """``evaluate/meta.json``: what the statistics cover.

    Attributes
    ----------
    reference : str
        The reference source (``EOS``).
    evaluation_poses, all_poses : list of str
        The poses evaluated; every pose with reference values (by mean TF flexion).
    models, measures : list of str
        The sources compared with the reference; the measures evaluated.
    alpha, family, per_test_alpha : float, int, float
        Family-wise level, number of ANOVAs, ``alpha / family``.
    n_subjects : int
        Subjects in the statistics.
    n_per_cell : dict of str to int
        ``"<measure>/<pose>"`` -> subjects in that ANOVA.
    dropped_listwise : dict of str to list of str
        ``"<measure>/<pose>"`` -> subjects removed for a missing value.
    excluded, excluded_poses : dict of str to str
        Subject (``"<subject>/<pose>"``) -> why it left the statistics.
    emptied_poses : list of str, optional
        Evaluation poses no subject is left at; ``note`` says so.
    """

    WHAT = "evaluation meta"

    kneepipe_version: str
    kinematics_csv: str
    reference: str
    evaluation_poses: list[str]
    all_poses: list[str]
    models: list[str]
    measures: list[str]
    alpha: float
    family: int
    per_test_alpha: float
    n_subjects: int
    n_per_cell: dict[str, int]
    dropped_listwise: dict[str, list[str]]
    excluded: dict[str, str]
    mean_diff_sign: str
    posthoc_sign: str
    excluded_poses: dict[str, str]
    emptied_poses: list[str] | None = None
    note: str | None = None


def read_evaluation_meta(path: Path, fix: str) -> EvaluationMeta:
    """Read and validate an ``evaluate/meta.json``; ``fix`` is what recreates it.

    Parameters
    ----------
    path : Path
        ``evaluate/meta.json``.
    fix : str
        E.g. ``"re-run `kneepipe evaluate --force`"``.

    Returns
    -------
    EvaluationMeta
        The validated, read-only document.

    Raises
    ------
    InputError
        Missing, not JSON, or a field that does not match the schema.
    """
    return read_artefact(EvaluationMeta, path, fix)


def write_evaluation_meta(path: Path, meta: EvaluationMeta | Mapping[str, Any]) -> Path:
    """Validate and atomically write an ``evaluate/meta.json``.

    Parameters
    ----------
    path : Path
        ``evaluate/meta.json``.
    meta : EvaluationMeta or mapping
        The typed document, or the one the evaluate stage built.

    Returns
    -------
    Path
        ``path``.

    Raises
    ------
    ValueError
        The document does not match the schema (a bug in the caller: nothing is written).
    """
    return write_artefact(EvaluationMeta, path, meta)


# ------------------------------------------------------------------------------------------
# excluded_subjects.json
# ------------------------------------------------------------------------------------------
class ExcludedSubjects(Artefact):
    """``excluded_subjects.json``: subject -> why ``kneepipe run`` left it out."""

    WHAT = "excluded subjects"

    excluded: dict[str, str]


def read_excluded_subjects(path: Path) -> dict[str, str]:
    """Subject -> reason of ``excluded_subjects.json`` (empty when the file is absent).

    Parameters
    ----------
    path : Path
        ``<output>/excluded_subjects.json``.

    Returns
    -------
    dict of str to str
        Subject -> reason.

    Raises
    ------
    InputError
        The file exists but is not JSON or does not match the schema.
    """
    if not Path(path).is_file():
        return {}
    return dict(read_artefact(ExcludedSubjects, path, "re-run `kneepipe run`").excluded)


def write_excluded_subjects(path: Path, excluded: Mapping[str, str]) -> Path:
    """Validate and atomically write ``excluded_subjects.json``.

    Parameters
    ----------
    path : Path
        ``<output>/excluded_subjects.json``.
    excluded : mapping of str to str
        Subject -> reason.

    Returns
    -------
    Path
        ``path``.

    Raises
    ------
    ValueError
        The document does not match the schema (a bug in the caller: nothing is written).
    """
    return write_artefact(ExcludedSubjects, path, {"excluded": dict(excluded)})


# ------------------------------------------------------------------------------------------
# import/<s>/import_report.json (the side only; the report is for people)
# ------------------------------------------------------------------------------------------
class ImportSide(Artefact):
    """The part of ``import_report.json`` a later stage reads: the knee's side."""

    model_config = ConfigDict(strict=True, frozen=True, extra="allow")
    WHAT = "import report"

    side: Literal["right", "left"]


def read_import_side(path: Path, subject: str | None = None) -> str:
    """The knee's side as import recorded it (``right`` when there is no report).

    Parameters
    ----------
    path : Path
        ``import/<s>/import_report.json``.
    subject : str, optional
        Named in the fix.

    Returns
    -------
    str
        ``"right"`` or ``"left"``.

    Raises
    ------
    InputError
        The report exists but is not JSON or its ``side`` is not ``right`` / ``left``.
    """
    if not Path(path).is_file():
        return "right"
    return read_artefact(ImportSide, path, command_fix("import", subject)).side
