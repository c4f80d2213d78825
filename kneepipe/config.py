"""The study config: YAML (``yaml.safe_load`` only) -> one typed, validated :class:`StudyConfig`.

The schema below is both the defaults and the documentation (docs/config.md is written from it):
one pydantic model per section, that is per stage, each strict (``"5"`` is not a number, ``1`` is
not ``true``), forbidding unknown keys and read-only, with the choices (``Literal``) and ranges
(``gt``, ``ge``, ``lt``) on the fields themselves and the checks that tie fields together in the
model they belong to. :func:`load_config` reports EVERY problem at once, each with the file, the
key path and what was expected: pydantic's errors are rewritten into kneepipe's messages
(:func:`_problem_of`), an unknown key gets a did-you-mean and a key that kneepipe no longer reads
the migration hint of :data:`REMOVED_KEYS`; then it raises :class:`~kneepipe.errors.ConfigError`.
Relative paths resolve against the folder of the config file.

Example
-------
>>> cfg = load_config("configs/sample-study.yaml")          # doctest: +SKIP
>>> cfg.evaluation_poses                                       # doctest: +SKIP
['EOS_20', 'EOS_45', 'EOS_60']
"""

from __future__ import annotations

import difflib
import hashlib
import json
import re
import types
from collections.abc import Callable
from pathlib import Path
from typing import Annotated, Any, ClassVar, Literal, Union, get_args, get_origin

import yaml
from pydantic import (
    AfterValidator,
    BaseModel,
    BeforeValidator,
    ConfigDict,
    Field,
    ValidationError,
    ValidationInfo,
    ValidatorFunctionWrapHandler,
    WrapValidator,
    model_validator,
)
from pydantic.fields import FieldInfo
from pydantic_core import InitErrorDetails, PydanticCustomError

from .errors import ConfigError

Bone = Literal["femur", "tibia", "patella"]
View = Literal["frontal", "lateral"]
Projection = Literal["eos", "pinhole", "parallel"]
PoseRole = Literal["calibration", "evaluation", "ignore"]
Side = Literal["right", "left"]
#: ``trochlea.facet_rule`` choices (kneepipe.trochlea.axes.FACET_RULES; a test checks they agree).
FacetRule = Literal["free", "free-bounded", "efc-constrained", "efc-constrained-bounded"]
BONES: tuple[str, ...] = get_args(Bone)
VIEWS: tuple[str, ...] = get_args(View)
PROJECTIONS: tuple[str, ...] = get_args(Projection)
POSE_ROLES: tuple[str, ...] = get_args(PoseRole)
SIDES: tuple[str, ...] = get_args(Side)
FACET_RULES: tuple[str, ...] = get_args(FacetRule)
#: Model names models.ids accepts (the kneepipe.models registry; a test checks they agree). The
#: paper's six are the default; the functional models of issue 21 are opt-in.
TF_MODELS = ("hinge", "ma", "int", "fha", "fhas", "mfha", "sara", "delp", "fourbar")
PF_MODELS = ("hinge", "ma", "fha", "fhas", "ma5")
PAPER_MODELS = ("hinge-hinge", "hinge-ma", "ma-hinge", "ma-ma", "int-hinge", "int-ma")

#: Keys kneepipe no longer reads: dotted key path -> what to write instead. A study file that
#: still has one is refused with this hint (not silently ignored). Add a row whenever a key is
#: renamed or removed, e.g. ``"registration.max_iter": "renamed in 0.2: write
#: registration.max_iterations"``. No key has been renamed or removed yet.
REMOVED_KEYS: dict[str, str] = {}


# --------------------------------------------------------------------------------------------
# Schema: one model per section. The description feeds docs/config.md; the hints feed messages.
# --------------------------------------------------------------------------------------------
def _f(
    default: Any = ...,
    doc: str = "",
    *,
    missing: str = "",
    expect: str = "",
    key: str = "",
    **kw: Any,
) -> Any:
    """A schema field: its default (``...``: required), documentation and message hints.

    Parameters
    ----------
    default : object
        The default value; ``...`` makes the key required.
    doc : str
        What the key means (a row of docs/config.md).
    missing : str
        What to write when a required key is missing.
    expect : str
        What a value out of range should be ("0 < alpha < 1"), instead of the constraint's text.
    key : str
        What a key of this mapping names ("bone") in an "unknown ..." message.
    **kw
        Further :func:`pydantic.Field` arguments (``default_factory``, ``gt``, ``ge``, ``lt``).
    """
    hints = {f"x-{k}": v for k, v in (("missing", missing), ("expect", expect), ("key", key)) if v}
    if "default_factory" not in kw:
        kw["default"] = default
    return Field(description=doc, json_schema_extra=hints or None, **kw)


def _invalid(*problems: tuple[str, str]) -> PydanticCustomError:
    """A validation error in kneepipe's words: (key below the failing value, message) pairs."""
    return PydanticCustomError(
        "kneepipe",
        "{message}",
        {"message": "; ".join(m for _, m in problems), "problems": problems},
    )


def _details(err: Any) -> InitErrorDetails:
    """An error of ``ValidationError.errors()`` as it can be raised again."""
    kind = err["type"]
    if kind == "kneepipe":
        kind = PydanticCustomError("kneepipe", "{message}", err["ctx"])
    return InitErrorDetails(type=kind, loc=tuple(err["loc"]), input=err["input"],
                            ctx=err.get("ctx", {}))  # fmt: skip


def _resolve(base: Path, value: str) -> Path:
    p = Path(value).expanduser()
    return (p if p.is_absolute() else base / p).resolve()


def _in_study(what: str, as_str: bool = False) -> BeforeValidator:
    """A path given relative to the study file's folder (the validation context's ``base``)."""

    def resolve(value: Any, info: ValidationInfo) -> Any:
        if isinstance(value, Path):
            return str(value) if as_str else value
        if not isinstance(value, str):
            raise _invalid(("", f"expected {what} string, got {value!r}"))
        path = _resolve((info.context or {}).get("base", Path.cwd()), value)
        return str(path) if as_str else path

    return BeforeValidator(resolve)


def _list_as_tuple(value: Any) -> Any:
    return tuple(value) if isinstance(value, list) else value


class _Section(BaseModel):
    """Base of the schema models: strict types, unknown keys refused, read-only once built."""

    model_config = ConfigDict(strict=True, extra="forbid", frozen=True)
    #: what the keys of this section name, in an "unknown ..." message
    KEY_NOUN: ClassVar[str] = "key"

    def _together(self) -> list[tuple[str, str]]:
        """Problems that involve several fields: (key in the section, message) pairs."""
        return []

    @model_validator(mode="wrap")
    @classmethod
    def _check_together(cls, data: Any, handler: ValidatorFunctionWrapHandler) -> Any:
        """Validate, then check the fields together; when some fields fail, check the others
        with the defaults in their place, so that one pass reports every problem."""
        found: list[InitErrorDetails] = []
        try:
            model = handler(data)
        except ValidationError as exc:
            found = [_details(e) for e in exc.errors()]
            failed = {e["loc"][0] for e in exc.errors() if e["loc"]}
            model = None
            if isinstance(data, dict) and failed:
                try:
                    model = handler({k: v for k, v in data.items() if k not in failed})
                except ValidationError:
                    pass
        if model is not None:
            for key, message in model._together():
                found.append(InitErrorDetails(type=_invalid((key, message)), loc=(), input=data))
        if found:
            raise ValidationError.from_exception_data(cls.__name__, found)
        return model


class ViewGeometry(_Section):
    """Imaging geometry of one view (EOS defaults as published: frontal 987/1300 mm)."""

    projection: Projection = _f("eos", "eos (slot scanner) | pinhole (cone beam) | parallel")
    source_isocentre_mm: float = _f(987.0, "source-to-isocentre distance f (mm)")
    source_detector_mm: float = _f(1300.0, "source-to-detector distance D (mm)")
    pixel_mm: float = _f(
        0.179,
        "detector pixel size referred to the isocentre plane (mm)",
        gt=0,
        expect="a positive pixel size",
    )

    def _together(self) -> list[tuple[str, str]]:
        if 0 < self.source_isocentre_mm < self.source_detector_mm:
            return []
        return [
            (
                "",
                "need 0 < source_isocentre_mm < source_detector_mm "
                f"(got {self.source_isocentre_mm} and {self.source_detector_mm})",
            )
        ]


class LateralViewGeometry(ViewGeometry):
    """The lateral view: the same keys, its own source-to-isocentre default (918 mm)."""

    source_isocentre_mm: float = _f(918.0, "source-to-isocentre distance f (mm)")


class ImagingConfig(_Section):
    """``imaging``: the geometry of the two views (read by import and register)."""

    KEY_NOUN: ClassVar[str] = "view"

    frontal: ViewGeometry = _f(
        default_factory=ViewGeometry, doc="frontal view: source at (-f, 0, z) looking along +x"
    )
    lateral: LateralViewGeometry = _f(
        default_factory=LateralViewGeometry,
        doc="lateral view: source at (0, -f, z) looking along +y",
    )


class PoseSpec(_Section):
    """One entry of ``poses``: what the pose is for and its nominal TF flexion."""

    role: PoseRole = _f(
        doc="calibration | evaluation | ignore",
        missing=f"give a role ({' | '.join(POSE_ROLES)})",
    )
    nominal_flexion_deg: float = _f(
        doc="nominal TF flexion of the pose (deg); models use the measured one",
        missing="give the nominal TF flexion in degrees",
    )


def _default_poses() -> dict[str, PoseSpec]:
    return {
        "EOS_0": PoseSpec(role="calibration", nominal_flexion_deg=0.0),
        "EOS_20": PoseSpec(role="evaluation", nominal_flexion_deg=20.0),
        "EOS_45": PoseSpec(role="evaluation", nominal_flexion_deg=45.0),
        "EOS_60": PoseSpec(role="evaluation", nominal_flexion_deg=60.0),
        "EOS_90": PoseSpec(role="calibration", nominal_flexion_deg=90.0),
    }


def _two_calibration_poses(poses: Any) -> None:
    """The moving-axis models are calibrated on exactly two poses (counted in the raw mapping,
    so that the count is reported together with a bad pose entry)."""
    if not isinstance(poses, dict):
        return
    roles = [s.role if isinstance(s, PoseSpec) else s.get("role") for s in poses.values()
             if isinstance(s, (PoseSpec, dict))]  # fmt: skip
    n_cal = roles.count("calibration")
    if n_cal == 0:
        raise _invalid(
            ("", "no calibration pose: mark the extension and flexion poses 'role: calibration'")
        )
    if n_cal != 2:
        raise _invalid(
            ("", f"the paper's moving-axis models need exactly 2 calibration poses, got {n_cal}")
        )


def _also(check: Callable[[Any], None]) -> WrapValidator:
    """Run ``check`` on the raw value beside the type's own validation, keeping the errors of
    both (an after-validator would not run once an item fails)."""

    def validate(value: Any, handler: ValidatorFunctionWrapHandler) -> Any:
        found: list[InitErrorDetails] = []
        result = None
        try:
            result = handler(value)
        except ValidationError as exc:
            found = [_details(e) for e in exc.errors()]
        try:
            check(value)
        except PydanticCustomError as err:
            found.append(InitErrorDetails(type=err, loc=(), input=value))
        if found:
            raise ValidationError.from_exception_data("study.yaml", found)
        return result

    return WrapValidator(validate)


#: Longest subject id (characters): ids are folder names (a file system allows 255 bytes).
MAX_ID_LENGTH = 64
_PLAIN_ID = re.compile(r"[A-Za-z0-9][A-Za-z0-9._-]*")


def is_plain_id(name: str) -> bool:
    """A subject id that is safe as one path component (see ``subjects.ids``).

    Parameters
    ----------
    name : str
        A subject id.

    Returns
    -------
    bool
        True when it starts with a letter or digit, holds only letters, digits, ``.``, ``_`` and
        ``-``, has no ``..`` and is at most ``MAX_ID_LENGTH`` characters.
    """
    return bool(_PLAIN_ID.fullmatch(name)) and len(name) <= MAX_ID_LENGTH and ".." not in name


def _subject_ids(value: Any) -> tuple[str, ...] | None:
    """``subjects.ids``: 'all' (or nothing) -> None, else the listed ids, each once, plain."""
    if value is None or value == "all":
        return None
    if not (isinstance(value, list) and all(isinstance(x, (str, int)) for x in value)):
        raise _invalid(("", f"expected 'all' or a list of subject ids, got {value!r}"))
    ids = tuple(str(x) for x in value)
    problems: list[tuple[str, str]] = []
    seen: set[str] = set()
    for s in ids:
        if s in seen:
            problems.append(("", f"duplicate subject id '{s}': list each subject once"))
        seen.add(s)
        if not is_plain_id(s):
            problems.append(
                (
                    "",
                    f"subject id {s!r} is not a plain folder name: an id names a folder under "
                    "subjects.root and under the output folder, so it may hold letters, digits, "
                    f"'.', '_' and '-', start with a letter or digit, and be at most "
                    f"{MAX_ID_LENGTH} characters (no '/', '..' or spaces)",
                )
            )
    if problems:
        raise _invalid(*problems)
    return ids


class SubjectsConfig(_Section):
    """``subjects``: where the subject folders are, which to use, and their knee side."""

    root: Annotated[Path, _in_study("a folder path")] = _f(
        doc="folder holding one folder per subject (input layout: README)",
        missing="give the folder that holds one folder per subject",
    )
    ids: Annotated[tuple[str, ...] | None, BeforeValidator(_subject_ids)] = _f(
        None, "subject ids to use; omit or 'all' for every folder under root"
    )
    side: Side = _f("right", "default knee side: right | left")
    side_overrides: Annotated[
        dict[str, Side], BeforeValidator(lambda v: {} if v is None else v)
    ] = _f(default_factory=dict, doc="per-subject side, e.g. {S03: left}")

    @model_validator(mode="before")
    @classmethod
    def _root_alone(cls, data: Any) -> Any:
        """``subjects: <folder>`` is short for ``subjects: {root: <folder>}``."""
        return {"root": data} if isinstance(data, str) else data


class ImportSettings(_Section):
    """``import``: the import stage's settings."""

    outline_spacing_mm: float = _f(
        0.5, "arc spacing of resampled EOS outlines (mm)", gt=0, expect="a positive spacing"
    )
    label_map: dict[Bone, int] = _f(
        default_factory=lambda: {"femur": 1, "tibia": 2, "patella": 3},
        doc="bone -> label value in MRI label volumes",
        key="bone",
    )
    smoothing_iterations: int = _f(
        0, "Taubin (volume-preserving) smoothing passes for label-volume surfaces"
    )
    mask_pixel_mm: float | None = _f(
        None, "pixel size of outline mask images (mm); default imaging pixel_mm"
    )
    max_faces: int = _f(
        50_000,
        "bone surfaces (mesh files and label-volume surfaces) with more triangles are decimated "
        "to this many (quadric error metric; registration time grows with the face count); "
        "0 keeps every face",
    )


class RegistrationSettings(_Section):
    """``registration``: the register stage's settings."""

    max_iterations: int = _f(60, "Levenberg-Marquardt iterations per bone and pose", gt=0)
    tolerance_mm: float = _f(
        1e-2, "stop when the pose update moves the bone less than this (mm)", gt=0
    )
    robust_scale_mm: float = _f(1.0, "Huber scale of the point-to-outline residuals (mm)", gt=0)
    flag_rms_mm: float = _f(
        1.0, "flag a registration whose RMS outline distance exceeds this (mm)", gt=0
    )
    init: Literal["auto", "file"] = _f(
        "auto", "auto | file (the subject folder's init/<pose>.json must then exist)"
    )
    n_starts: int = _f(24, "orientations tried by the automatic initialisation", gt=0)
    qc_figures: bool = _f(True, "write QC overlay PNGs")
    point_spacing_mm: float = _f(
        1.0,
        "arc spacing of the traced-outline points matched to the projected outline (mm)",
        gt=0,
    )
    outline_error_correlation_mm: float = _f(
        0.0,
        "FIXED Gaussian correlation length along the traced arc of the outline error model; the "
        "residuals are whitened with it (generalised least squares) throughout. 0 = no fixed "
        "model (see estimate_outline_error) (mm)",
        ge=0,
        expect="a length >= 0 (0 = off)",
    )
    outline_error_correlated_fraction: float = _f(
        0.75,
        "share of the outline error variance that is correlated (0 to < 1; with a length > 0)",
        ge=0,
        lt=1,
        expect="0 <= fraction < 1",
    )
    estimate_outline_error: bool = _f(
        True,
        "when no fixed model is set: after the independent-error fit, estimate the outline error "
        "correlation along the arc from its residuals and, if correlated, re-fit with it "
        "(feasible generalised least squares); false = plain Huber fit",
    )


class TrochleaSettings(_Section):
    """``trochlea``: the trochlea stage's settings: surface selection (the rules of
    kneepipe.trochlea.selection; their defaults are the pure functions' defaults there, which
    the synthetic truth uses) and the facet fits."""

    gap_margin_mm: float = _f(
        2.5, "select femoral vertices within (smallest gap + margin) of the facing bone (mm)"
    )
    min_points: int = _f(30, "fewest points a facet patch may have")
    robust: bool = _f(True, "down-weight outliers (Huber) in the cylinder fits")
    axis_sd_warn_deg: float = _f(5.0, "warn when the fitted axis direction SD exceeds this (deg)")
    hinge_poses: Literal["all", "calibration"] = _f(
        "all", "poses whose patellar contact forms the PF hinge surface: all | calibration"
    )
    facet_rule: FacetRule = _f(
        "free",
        "how the EFC/FFC trochlear facets are fitted: free | free-bounded | efc-constrained | "
        "efc-constrained-bounded (docs/method.md, 'Trochlear facet rule')",
    )
    facing_angle_deg: float = _f(
        60.0,
        "a femoral vertex faces the other bone when both bones' normals lie within this angle "
        "of the line between them (deg; selection rule 1)",
        gt=0,
        le=90,
        expect="an angle 0 < angle <= 90 (deg)",
    )
    side_gap_search_mm: float = _f(
        8.0,
        "a side whose closest facing vertex is more than this (plus the widest margin) above "
        "the pose's smallest gap faces nothing at that pose (mm; selection rule 1b)",
        ge=0,
    )
    min_patch_area_mm2: float = _f(
        150.0,
        "a side patch covering less than this is widened through margin_steps_mm "
        "(mm^2; selection rule 1c)",
        ge=0,
    )
    margin_steps_mm: Annotated[
        tuple[Annotated[float, Field(gt=0)], ...], BeforeValidator(_list_as_tuple)
    ] = _f(
        (4.0, 6.0, 8.0, 10.0),
        "wider margins tried in turn for a side patch below min_patch_area_mm2 "
        "(mm; selection rule 1c)",
        expect="a list of positive margins (mm)",
    )
    notch_search_mm: float = _f(
        12.0,
        "half-width of the notch search about the epicondyle midpoint (mm; selection rule 2b)",
        gt=0,
    )
    tf_window_deg: float = _f(
        30.0,
        "half-width of the condylar arc window about the epicondylar axis (deg; selection rule 5)",
        gt=0,
        le=180,
        expect="an angle 0 < angle <= 180 (deg)",
    )
    dense_spacing_mm: float = _f(
        0.5,
        "spacing of the dense face samples the facet cylinders are fitted to "
        "(mm; selection rule 6)",
        gt=0,
    )


class KinematicsSettings(_Section):
    """``kinematics``: how the six PF measures are computed (register, predict)."""

    pf_translations: Literal["jcs", "femur"] = _f(
        "jcs",
        "jcs: ml/ap/si along the JCS axes e1/e2/e3 (paper Fig. 1) | femur: along the "
        "femur ACS z/x/y (the reading that reproduces the paper's published AP/SI magnitudes)",
    )


def _did_you_mean(key: str, options: list[str] | tuple[str, ...]) -> str:
    close = difflib.get_close_matches(key, options, n=1, cutoff=0.6)
    return f" (did you mean '{close[0]}'?)" if close else f" (known keys: {', '.join(options)})"


def _known_model(model_id: str) -> str:
    tf, _, pf = model_id.partition("-")
    if tf not in TF_MODELS or pf not in PF_MODELS:
        raise _invalid(
            (
                "",
                f"unknown model '{model_id}': use '<tf>-<pf>' with tf in {'|'.join(TF_MODELS)} "
                f"and pf in {'|'.join(PF_MODELS)}" + _did_you_mean(model_id, PAPER_MODELS),
            )
        )
    return model_id


class ModelSettings(_Section):
    """``models``: which knee models calibrate and predict build, and their curves."""

    ids: Annotated[
        tuple[Annotated[str, AfterValidator(_known_model)], ...],
        BeforeValidator(lambda v: (v,) if isinstance(v, str) else _list_as_tuple(v)),
    ] = _f(
        PAPER_MODELS,
        "models to build, '<tf>-<pf>' (tf: hinge|ma|int|fha|fhas|mfha|sara|delp|fourbar; "
        "pf: hinge|ma|fha|fhas|ma5; docs/method.md 'More knee models')",
        expect="a list of model ids",
    )
    moving_axis_offset: Literal["interpolate", "fixed"] = _f(
        "interpolate", "interpolate (exact at 0 and 90) | fixed (exact at 0 only)"
    )
    curve_range_deg: Annotated[tuple[float, float], BeforeValidator(_list_as_tuple)] = _f(
        (-10.0, 120.0),
        "TF flexion range of predict/curves.csv (deg)",
        expect="a list of two numbers [low, high]",
    )
    curve_step_deg: float = _f(
        1.0, "TF flexion step of predict/curves.csv (deg)", gt=0, expect="a positive step"
    )
    opensim_knee: Annotated[str, _in_study("a file path", as_str=True)] | None = _f(
        None,
        "OpenSim model whose knee_r translation curves the 'delp' TF model uses (e.g. "
        "gait2392_thelen2003muscle.osim; read at calibration, never copied; relative to "
        "study.yaml)",
    )
    coupling_sd: float = _f(
        0.0,
        "k of the +/-k SD variant of the 'delp' TF model's translation curves (SD = 26 % of "
        "each curve's excursion from full extension; docs/method.md); 0 = the curves as given",
    )

    def _together(self) -> list[tuple[str, str]]:
        problems = []
        lo, hi = self.curve_range_deg
        if not lo < hi:
            problems.append(
                ("curve_range_deg", f"expected [low, high] with low < high, got {[lo, hi]}")
            )
        if self.opensim_knee is None and any(m.partition("-")[0] == "delp" for m in self.ids):
            problems.append(
                (
                    "opensim_knee",
                    "the 'delp' TF model needs an OpenSim model's knee curves: set "
                    "models.opensim_knee to e.g. "
                    "../shared/opensim-models/models/gait2392_thelen2003muscle.osim",
                )
            )
        return problems


class StatsSettings(_Section):
    """``stats``: the evaluate stage's statistics."""

    alpha: float = _f(0.05, "family-wise significance level", gt=0, lt=1, expect="0 < alpha < 1")
    family: int = _f(
        18, "number of ANOVAs in the family (Bonferroni divisor: 6 measures x 3 poses)", gt=0
    )
    reference: str = _f("EOS", "source the models are compared with")


class QCSettings(_Section):
    """``qc``: what flagged results do to the statistics (evaluate)."""

    exclude_flagged: bool = _f(
        True,
        "flagged registrations leave the statistics: at an evaluation pose that subject's pose, "
        "at a calibration pose the whole subject (kneepipe.qc); false keeps them (the QC table "
        "says so)",
    )


class ExecutorSettings(_Section):
    """``executor``: how ``kneepipe run`` executes its units (not in any cache key)."""

    kind: Literal["local", "dask"] = _f(
        "local", "local (process pool) | dask (dask.distributed cluster)"
    )
    workers: Annotated[int, Field(gt=0)] | None = _f(
        None, "worker processes (default: number of cores)"
    )
    scheduler: str | None = _f(None, "dask scheduler address, e.g. tcp://host:8786 (kind: dask)")


class StudySettings(_Section):
    """The keys of a study.yaml (what :func:`config_from_dict` validates)."""

    study: str = _f(
        doc="study name (used in reports)",
        missing="give the study a name, e.g. 'study: lunge2019'",
    )
    subjects: SubjectsConfig = _f(
        doc="where the subject folders are",
        missing="give 'subjects: {root: <folder with one folder per subject>}'",
    )
    output: Annotated[Path, _in_study("a folder path")] = _f(
        doc="output folder (must not be inside an input folder)",
        missing="give an output folder, e.g. 'output: ../out/lunge2019'",
    )
    imaging: ImagingConfig = _f(default_factory=ImagingConfig, doc="geometry per view")
    poses: Annotated[dict[str, PoseSpec], _also(_two_calibration_poses)] = _f(
        default_factory=_default_poses, doc="pose name -> role and nominal flexion"
    )
    import_: ImportSettings = _f(
        default_factory=ImportSettings, doc="import stage settings (key: import)", alias="import"
    )
    registration: RegistrationSettings = _f(
        default_factory=RegistrationSettings, doc="register stage"
    )
    trochlea: TrochleaSettings = _f(default_factory=TrochleaSettings, doc="trochlea stage")
    kinematics: KinematicsSettings = _f(
        default_factory=KinematicsSettings, doc="how the six PF measures are computed"
    )
    models: ModelSettings = _f(default_factory=ModelSettings, doc="calibrate and predict stages")
    stats: StatsSettings = _f(default_factory=StatsSettings, doc="evaluate stage")
    qc: QCSettings = _f(default_factory=QCSettings, doc="what flagged results do (evaluate stage)")
    executor: ExecutorSettings = _f(
        default_factory=ExecutorSettings, doc="how kneepipe run executes units"
    )


class StudyConfig(StudySettings):
    """A validated study. Build it with :func:`load_config` (or :func:`config_from_dict`)."""

    model_config = ConfigDict(validate_by_name=True)

    config_path: Path | None = None
    raw: dict = Field(default_factory=dict, repr=False)

    # ---- derived views -------------------------------------------------------------------
    @property
    def calibration_poses(self) -> list[str]:
        return [p for p, s in self.poses.items() if s.role == "calibration"]

    @property
    def evaluation_poses(self) -> list[str]:
        return [p for p, s in self.poses.items() if s.role == "evaluation"]

    @property
    def active_poses(self) -> list[str]:
        """Poses in study order, sorted by nominal flexion (ignored poses left out)."""
        active = [(s.nominal_flexion_deg, p) for p, s in self.poses.items() if s.role != "ignore"]
        return [p for _, p in sorted(active)]

    def side_of(self, subject: str) -> str:
        return self.subjects.side_overrides.get(subject, self.subjects.side)

    def subject_ids(self) -> list[str]:
        """Subject ids in sorted order: the configured list, or every folder under root."""
        if self.subjects.ids is not None:
            return list(self.subjects.ids)
        return _subject_folders(self.subjects.root)


def _subject_folders(root: Path) -> list[str]:
    if not root.is_dir():
        return []
    return sorted(p.name for p in root.iterdir() if p.is_dir() and not p.name.startswith("."))


def _jsonable(obj: Any) -> Any:
    """Plain JSON types of a config value (models as dicts of their fields, by field name)."""
    if isinstance(obj, BaseModel):
        return {name: _jsonable(getattr(obj, name)) for name in type(obj).model_fields}
    if isinstance(obj, dict):
        return {str(k): _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_jsonable(v) for v in obj]
    if isinstance(obj, Path):
        return str(obj)
    return obj


# --------------------------------------------------------------------------------------------
# Validation: pydantic checks the document; its errors become kneepipe's messages here
# --------------------------------------------------------------------------------------------
class _Problems:
    def __init__(self, path: Path) -> None:
        self.path = path
        self.items: list[str] = []

    def add(self, key: str, message: str) -> None:
        self.items.append(f"{self.path}: {key}: {message}")


def _key(loc: tuple[int | str, ...]) -> str:
    """Dotted key path of a pydantic error location (list positions as ``[i]``)."""
    out = ""
    for part in loc:
        out += f"[{part}]" if isinstance(part, int) else (f".{part}" if out else str(part))
    return out


def _unwrapped(tp: Any) -> Any:
    """``tp`` without ``Annotated`` and ``None`` alternatives."""
    while True:
        origin = get_origin(tp)
        if origin is Annotated:
            tp = get_args(tp)[0]
        elif origin in (Union, types.UnionType):
            tp = next(a for a in get_args(tp) if a is not type(None))
        else:
            return tp


def _schema_at(loc: tuple[int | str, ...]) -> tuple[Any, FieldInfo | None]:
    """(type, innermost model field) that the value at ``loc`` of a study.yaml is checked as."""
    tp: Any = StudySettings
    info: FieldInfo | None = None
    for part in loc:
        tp = _unwrapped(tp)
        if isinstance(tp, type) and issubclass(tp, BaseModel):
            name = next((n for n, f in tp.model_fields.items() if (f.alias or n) == part), None)
            if name is None:
                return None, info
            info = tp.model_fields[name]
            tp = info.annotation
        elif get_origin(tp) is dict:
            tp = get_args(tp)[1]
        elif get_origin(tp) is tuple:
            tp = get_args(tp)[0]
        else:
            return None, info
    return _unwrapped(tp), info


def _bound(kind: str, ctx: dict[str, Any], annotation: Any) -> str:
    """A constraint in words: gt 0 on an int -> 'a positive integer'."""
    number = "integer" if annotation is int else "number"
    op, bound = {"greater_than": (">", "gt"), "greater_than_equal": (">=", "ge"),
                 "less_than": ("<", "lt"), "less_than_equal": ("<=", "le")}[kind]  # fmt: skip
    if op == ">" and ctx[bound] == 0:
        return f"a positive {number}"
    return f"a{'n' if number == 'integer' else ''} {number} {op} {ctx[bound]}"


_EXPECTED = {"float_type": "a number", "int_type": "an integer", "string_type": "a string"}
_LIST_ERRORS = ("tuple_type", "list_type", "too_short", "too_long")
_BOUND_ERRORS = ("greater_than", "greater_than_equal", "less_than", "less_than_equal")


def _problem_of(err: dict[str, Any]) -> list[tuple[str, str]]:
    """(key, message) pairs for one pydantic error, in kneepipe's words."""
    loc, kind, value = tuple(err["loc"]), err["type"], err.get("input")
    ctx = err.get("ctx") or {}
    key = _key(loc)
    if kind == "kneepipe":
        return [(_key(loc + ((sub,) if sub else ())), msg) for sub, msg in ctx["problems"]]
    if kind == "extra_forbidden":
        if key in REMOVED_KEYS:
            return [(key, REMOVED_KEYS[key])]
        model, _ = _schema_at(loc[:-1])
        if not (isinstance(model, type) and issubclass(model, _Section)):
            return [(key, "unknown key")]
        known = [f.alias or n for n, f in model.model_fields.items()]
        return [(key, f"unknown {model.KEY_NOUN}" + _did_you_mean(str(loc[-1]), known))]
    if loc and loc[-1] == "[key]":  # a mapping key that is not one of its choices
        loc = loc[:-1]
        _, info = _schema_at(loc[:-1])
        noun = ((info.json_schema_extra if info else None) or {}).get("x-key", "key")
        choices = re.findall(r"'([^']*)'", ctx.get("expected", ""))
        return [(_key(loc), f"unknown {noun}" + _did_you_mean(str(loc[-1]), choices))]
    if kind == "missing" and loc and isinstance(loc[-1], int):  # a list that is too short
        loc, kind = loc[:-1], "too_short"
        key = _key(loc)
    annotation, info = _schema_at(loc)
    hints: dict[str, Any] = (info.json_schema_extra if info else None) or {}  # type: ignore[assignment]
    if kind in _EXPECTED:
        return [(key, f"expected {_EXPECTED[kind]}, got {type(value).__name__} {value!r}")]
    if kind == "bool_type":
        return [(key, f"expected true or false, got {value!r}")]
    if kind == "literal_error":
        choices = re.findall(r"'([^']*)'", ctx.get("expected", ""))
        want = " or ".join(choices) if len(choices) == 2 else "one of " + ", ".join(choices)
        close = difflib.get_close_matches(value, choices, n=1) if isinstance(value, str) else []
        guess = f" (did you mean '{close[0]}'?)" if close else ""
        return [(key, f"expected {want}, got {value!r}" + guess)]
    if kind in _BOUND_ERRORS:
        return [(key, f"expected {hints.get('x-expect') or _bound(kind, ctx, annotation)}, "
                      f"got {value!r}")]  # fmt: skip
    if kind in ("model_type", "dict_type"):
        return [(key, f"expected a mapping, got {type(value).__name__} {value!r}")]
    if kind in _LIST_ERRORS:
        shown = list(value) if isinstance(value, tuple) else value
        return [(key, f"expected {hints.get('x-expect') or 'a list'}, got {shown!r}")]
    if kind == "missing":
        return [(key, "missing" + (f": {hints['x-missing']}" if "x-missing" in hints else ""))]
    return [(key, err["msg"])]


def config_from_dict(
    raw: Any, path: str | Path = "<study.yaml>", check_files: bool = True
) -> StudyConfig:
    """Validate a parsed YAML mapping; raise ConfigError listing every problem.

    Parameters
    ----------
    raw : dict
        The parsed YAML document.
    path : str or Path
        The config file (relative paths resolve against its folder; named in every message).
    check_files : bool
        Also check that folders exist (subject folders, output not inside inputs).

    Returns
    -------
    StudyConfig
        The validated study (read-only).

    Raises
    ------
    ConfigError
        With every problem found, each ``<file>: <key>: <what is wrong>``.
    """
    path = Path(path)
    probs = _Problems(path)
    base = path.parent.resolve() if path.name != "<study.yaml>" else Path.cwd()
    if not isinstance(raw, dict):
        raise ConfigError(
            path, [f"{path}: expected a YAML mapping at the top level, got {type(raw).__name__}"]
        )
    doc = {k: v for k, v in raw.items() if v is not None}  # 'key:' with no value: the default
    settings: StudySettings | None = None
    try:
        settings = StudySettings.model_validate(doc, context={"base": base})
    except ValidationError as exc:
        for err in exc.errors(include_url=False):
            for key, message in _problem_of(err):
                probs.add(key, message)
    if check_files:
        if settings is not None:
            _check_files(settings.subjects.root, settings.subjects.ids, settings.output, probs)
        else:
            _check_files(*_locations(doc, base), probs)
    if probs.items:
        raise ConfigError(path, probs.items)
    assert settings is not None
    return StudyConfig.model_construct(
        **{name: getattr(settings, name) for name in StudySettings.model_fields},
        config_path=path if path.name != "<study.yaml>" else None,
        raw=raw,
    )


def _locations(doc: dict, base: Path) -> tuple[Path | None, tuple[str, ...] | None, Path | None]:
    """Subjects root, ids and output of a document that failed validation, where readable
    (the file checks still run, so that one pass lists every problem)."""
    subjects = doc.get("subjects")
    subjects = {"root": subjects} if isinstance(subjects, str) else subjects
    subjects = subjects if isinstance(subjects, dict) else {}
    root = subjects.get("root")
    ids = subjects.get("ids")
    output = doc.get("output")
    return (
        _resolve(base, root) if isinstance(root, str) else None,
        tuple(str(s) for s in ids) if isinstance(ids, list) else None,
        _resolve(base, output) if isinstance(output, str) else None,
    )


def _check_files(
    root: Path | None, ids: tuple[str, ...] | None, out: Path | None, probs: _Problems
) -> None:
    if root is None:
        return
    if not root.is_dir():
        probs.add("subjects.root", f"folder {root} does not exist")
    elif ids is not None:
        for sid in ids:
            if not (root / sid).is_dir():
                probs.add("subjects.ids", f"subject folder {root / sid} does not exist")
    elif not _subject_folders(root):
        probs.add("subjects.root", f"folder {root} holds no subject folders")
    if out is None:
        return
    for inp in [root]:
        if out == inp or inp in out.parents:
            probs.add(
                "output",
                f"output folder {out} is inside the input folder {inp}: choose a folder beside it",
            )
        if inp != out and out in inp.parents:
            probs.add(
                "output",
                f"input folder {inp} is inside the output folder {out}: choose a separate folder",
            )


def load_config(path: str | Path, check_files: bool = True) -> StudyConfig:
    """Read and validate a study.yaml; raise ConfigError with every problem found.

    Parameters
    ----------
    path : str or Path
        The study.yaml (relative paths in it resolve against its folder).
    check_files : bool
        Also check that folders exist (subject folders, output not inside inputs).

    Returns
    -------
    StudyConfig
        The validated study (read-only).

    Raises
    ------
    ConfigError
        The file is missing, not UTF-8, not valid YAML, has a key twice in one mapping, or
        does not match the schema (``problems`` lists every problem).
    """
    path = Path(path)
    if not path.is_file():
        raise ConfigError(path, [f"{path}: file not found"])
    try:
        raw, duplicates = _load_yaml_checking_duplicates(path.read_text(encoding="utf-8"))
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f" at line {mark.line + 1}, column {mark.column + 1}" if mark else ""
        raise ConfigError(
            path, [f"{path}: not valid YAML{where}: {getattr(exc, 'problem', exc)}"]
        ) from None
    except UnicodeDecodeError:
        raise ConfigError(path, [f"{path}: not a UTF-8 text file"]) from None
    if duplicates:
        raise ConfigError(
            path,
            [
                f"{path}: '{key}' is given twice in one mapping (lines {a} and {b}); YAML would "
                "silently keep the later one: keep one"
                for key, a, b in duplicates
            ],
        )
    return config_from_dict(raw, path.resolve(), check_files=check_files)


def _load_yaml_checking_duplicates(text: str) -> tuple[Any, list[tuple[str, int, int]]]:
    """``yaml.safe_load`` that also returns every duplicate mapping key (key, line, line)."""
    duplicates: list[tuple[str, int, int]] = []

    class Loader(yaml.SafeLoader):
        pass

    def construct_mapping(loader: yaml.SafeLoader, node: yaml.MappingNode, deep: bool = False):
        first: dict[Any, int] = {}
        for key_node, _ in node.value:
            key = loader.construct_object(key_node, deep=deep)
            line = key_node.start_mark.line + 1
            try:
                if key in first:
                    duplicates.append((str(key), first[key], line))
                else:
                    first[key] = line
            except TypeError:  # an unhashable key: the normal constructor reports it
                pass
        return loader.construct_mapping(node, deep=deep)

    Loader.add_constructor(yaml.resolver.BaseResolver.DEFAULT_MAPPING_TAG, construct_mapping)
    return yaml.load(text, Loader=Loader), duplicates


def config_hash(cfg: StudyConfig) -> str:
    """SHA-256 of the whole validated config (recorded in manifest.json).

    Parameters
    ----------
    cfg : StudyConfig
        The validated study config.

    Returns
    -------
    str
        Hex SHA-256 of its key-sorted JSON.
    """
    return hashlib.sha256(
        json.dumps(_jsonable(cfg), sort_keys=True, default=str).encode()
    ).hexdigest()


def schema_reference() -> list[tuple[str, str, str]]:
    """(key path, default, description) rows of the study.yaml reference (docs/config.md).

    Returns
    -------
    list of (str, str, str)
        One row per key, sections expanded (``registration.max_iterations``); the default is
        ``"required"`` or the ``repr`` of its JSON value.
    """
    rows: list[tuple[str, str, str]] = []

    def walk(model: BaseModel, prefix: str) -> None:
        for name, info in type(model).model_fields.items():
            key = f"{prefix}{info.alias or name}"
            value = getattr(model, name)
            if isinstance(value, BaseModel):
                walk(value, key + ".")
            else:
                shown = "required" if info.is_required() else repr(_jsonable(value))
                rows.append((key, shown, info.description or ""))

    example = StudySettings.model_construct(
        study="", subjects=SubjectsConfig.model_construct(root=Path(".")), output=Path(".")
    )
    walk(example, "")
    return rows


def reference_markdown() -> str:
    """The study.yaml reference as Markdown (docs/config.md is this text; a test keeps it so).

    Returns
    -------
    str
        The page: intro and one table row per key (key, default, meaning).
    """
    lines = [
        "# study.yaml reference",
        "",
        "<!-- generated by kneepipe.config.reference_markdown(); `make docs` rewrites it -->",
        "",
        "Relative paths resolve against the folder of the study file. `kneepipe validate "
        "study.yaml` reports every problem at once (unknown keys with a did-you-mean, wrong "
        'types, values out of range, missing inputs). Values are not coerced: `"5"` is not a '
        "number, `1` is not `true`; a whole number is read as a float where a float is expected. "
        "A key that kneepipe no longer reads is refused with what to write instead.",
        "",
        "| key | default | meaning |",
        "|---|---|---|",
    ]
    shown_as = {"study": "required", "subjects.root": "required", "output": "required",
                "subjects.ids": "`all`"}  # fmt: skip
    for key, default, doc in schema_reference():
        text = default.strip("'") if default.startswith("'") else default
        shown = shown_as.get(key, "required" if default == "required" else f"`{text}`")
        lines.append(f"| `{key}` | {shown} | {doc.replace('|', '&#124;')} |")
    return "\n".join(lines) + "\n"
