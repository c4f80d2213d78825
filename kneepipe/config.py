"""The study config: YAML (``yaml.safe_load`` only) -> one typed, validated :class:`StudyConfig`.

The schema below is both the defaults and the documentation (the README's study.yaml reference is
written from it). :func:`load_config` reports EVERY problem at once, each with the file, the key
path and what was expected, and raises :class:`~kneepipe.errors.ConfigError`. Relative paths
resolve against the folder of the config file.

Example
-------
>>> cfg = load_config("configs/sample-study.yaml")          # doctest: +SKIP
>>> cfg.evaluation_poses                                       # doctest: +SKIP
['EOS_20', 'EOS_45', 'EOS_60']
"""

from __future__ import annotations

import dataclasses
import difflib
import hashlib
import json
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from .errors import ConfigError

BONES = ("femur", "tibia", "patella")
VIEWS = ("frontal", "lateral")
PROJECTIONS = ("eos", "pinhole", "parallel")
POSE_ROLES = ("calibration", "evaluation", "ignore")
#: Model names models.ids accepts (the kneepipe.models registry; a test checks they agree). The
#: paper's six are the default; the functional models of issue 21 are opt-in.
TF_MODELS = ("hinge", "ma", "int", "fha", "fhas", "mfha", "sara", "delp", "fourbar")
PF_MODELS = ("hinge", "ma", "fha", "fhas", "ma5")
PAPER_MODELS = ("hinge-hinge", "hinge-ma", "ma-hinge", "ma-ma", "int-hinge", "int-ma")
SIDES = ("right", "left")


# --------------------------------------------------------------------------------------------
# Schema: one dataclass per section. ``doc`` metadata feeds the README reference and --help.
# --------------------------------------------------------------------------------------------
def _f(default: Any = dataclasses.MISSING, doc: str = "", **kw: Any) -> Any:
    if default is dataclasses.MISSING and "default_factory" not in kw:
        return field(metadata={"doc": doc}, **kw)
    if "default_factory" in kw:
        return field(metadata={"doc": doc}, **kw)
    return field(default=default, metadata={"doc": doc}, **kw)


@dataclass(frozen=True)
class ViewGeometry:
    """Imaging geometry of one view (EOS defaults as published: frontal 987/1300 mm)."""

    projection: str = _f("eos", "eos (slot scanner) | pinhole (cone beam) | parallel")
    source_isocentre_mm: float = _f(987.0, "source-to-isocentre distance f (mm)")
    source_detector_mm: float = _f(1300.0, "source-to-detector distance D (mm)")
    pixel_mm: float = _f(0.179, "detector pixel size referred to the isocentre plane (mm)")


@dataclass(frozen=True)
class ImagingConfig:
    frontal: ViewGeometry = _f(
        default_factory=lambda: ViewGeometry(source_isocentre_mm=987.0),
        doc="frontal view: source at (-f, 0, z) looking along +x",
    )
    lateral: ViewGeometry = _f(
        default_factory=lambda: ViewGeometry(source_isocentre_mm=918.0),
        doc="lateral view: source at (0, -f, z) looking along +y",
    )


@dataclass(frozen=True)
class PoseSpec:
    role: str = _f("evaluation", "calibration | evaluation | ignore")
    nominal_flexion_deg: float = _f(
        0.0, "nominal TF flexion of the pose (deg); models use the measured one"
    )


def _default_poses() -> dict[str, PoseSpec]:
    return {
        "EOS_0": PoseSpec("calibration", 0.0),
        "EOS_20": PoseSpec("evaluation", 20.0),
        "EOS_45": PoseSpec("evaluation", 45.0),
        "EOS_60": PoseSpec("evaluation", 60.0),
        "EOS_90": PoseSpec("calibration", 90.0),
    }


@dataclass(frozen=True)
class SubjectsConfig:
    root: Path = _f(doc="folder holding one folder per subject (input layout: README)")
    ids: tuple[str, ...] | None = _f(
        None, "subject ids to use; omit or 'all' for every folder under root"
    )
    side: str = _f("right", "default knee side: right | left")
    side_overrides: dict[str, str] = _f(
        default_factory=dict, doc="per-subject side, e.g. {S03: left}"
    )


@dataclass(frozen=True)
class ImportSettings:
    outline_spacing_mm: float = _f(0.5, "arc spacing of resampled EOS outlines (mm)")
    label_map: dict[str, int] = _f(
        default_factory=lambda: {"femur": 1, "tibia": 2, "patella": 3},
        doc="bone -> label value in MRI label volumes",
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


@dataclass(frozen=True)
class RegistrationSettings:
    max_iterations: int = _f(60, "Levenberg-Marquardt iterations per bone and pose")
    tolerance_mm: float = _f(1e-2, "stop when the pose update moves the bone less than this (mm)")
    robust_scale_mm: float = _f(1.0, "Huber scale of the point-to-outline residuals (mm)")
    flag_rms_mm: float = _f(1.0, "flag a registration whose RMS outline distance exceeds this (mm)")
    init: str = _f("auto", "auto | file (the subject folder's init/<pose>.json must then exist)")
    n_starts: int = _f(24, "orientations tried by the automatic initialisation")
    qc_figures: bool = _f(True, "write QC overlay PNGs")
    point_spacing_mm: float = _f(
        1.0, "arc spacing of the traced-outline points matched to the projected outline (mm)"
    )
    outline_error_correlation_mm: float = _f(
        0.0,
        "FIXED Gaussian correlation length along the traced arc of the outline error model; the "
        "residuals are whitened with it (generalised least squares) throughout. 0 = no fixed "
        "model (see estimate_outline_error) (mm)",
    )
    outline_error_correlated_fraction: float = _f(
        0.75, "share of the outline error variance that is correlated (0 to < 1; with a length > 0)"
    )
    estimate_outline_error: bool = _f(
        True,
        "when no fixed model is set: after the independent-error fit, estimate the outline error "
        "correlation along the arc from its residuals and, if correlated, re-fit with it "
        "(feasible generalised least squares); false = plain Huber fit",
    )


@dataclass(frozen=True)
class TrochleaSettings:
    gap_margin_mm: float = _f(
        2.5, "select femoral vertices within (smallest gap + margin) of the facing bone (mm)"
    )
    min_points: int = _f(30, "fewest points a facet patch may have")
    robust: bool = _f(True, "down-weight outliers (Huber) in the cylinder fits")
    axis_sd_warn_deg: float = _f(5.0, "warn when the fitted axis direction SD exceeds this (deg)")
    hinge_poses: str = _f(
        "all", "poses whose patellar contact forms the PF hinge surface: all | calibration"
    )


@dataclass(frozen=True)
class KinematicsSettings:
    pf_translations: str = _f(
        "jcs",
        "jcs: ml/ap/si along the JCS axes e1/e2/e3 (paper Fig. 1) | femur: along the "
        "femur ACS z/x/y (the reading that reproduces the paper's published AP/SI magnitudes)",
    )


@dataclass(frozen=True)
class ModelSettings:
    ids: tuple[str, ...] = _f(
        PAPER_MODELS,
        "models to build, '<tf>-<pf>' (tf: hinge|ma|int|fha|fhas|mfha|sara|delp|fourbar; "
        "pf: hinge|ma|fha|fhas|ma5; docs/method.md 'More knee models')",
    )
    moving_axis_offset: str = _f(
        "interpolate", "interpolate (exact at 0 and 90) | fixed (exact at 0 only)"
    )
    curve_range_deg: tuple[float, float] = _f(
        (-10.0, 120.0), "TF flexion range of predict/curves.csv (deg)"
    )
    curve_step_deg: float = _f(1.0, "TF flexion step of predict/curves.csv (deg)")
    opensim_knee: str | None = _f(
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


@dataclass(frozen=True)
class StatsSettings:
    alpha: float = _f(0.05, "family-wise significance level")
    family: int = _f(
        18, "number of ANOVAs in the family (Bonferroni divisor: 6 measures x 3 poses)"
    )
    reference: str = _f("EOS", "source the models are compared with")


@dataclass(frozen=True)
class QCSettings:
    exclude_flagged: bool = _f(
        True,
        "flagged registrations leave the statistics: at an evaluation pose that subject's pose, "
        "at a calibration pose the whole subject (kneepipe.qc); false keeps them (the QC table "
        "says so)",
    )


@dataclass(frozen=True)
class ExecutorSettings:
    kind: str = _f("local", "local (process pool) | dask (dask.distributed cluster)")
    workers: int | None = _f(None, "worker processes (default: number of cores)")
    scheduler: str | None = _f(None, "dask scheduler address, e.g. tcp://host:8786 (kind: dask)")


@dataclass(frozen=True)
class StudyConfig:
    """A validated study. Build it with :func:`load_config` (or :func:`config_from_dict`)."""

    study: str = _f(doc="study name (used in reports)")
    subjects: SubjectsConfig = _f(doc="where the subject folders are")
    output: Path = _f(doc="output folder (must not be inside an input folder)")
    imaging: ImagingConfig = _f(default_factory=ImagingConfig, doc="geometry per view")
    poses: dict[str, PoseSpec] = _f(
        default_factory=_default_poses, doc="pose name -> role and nominal flexion"
    )
    import_: ImportSettings = _f(
        default_factory=ImportSettings, doc="import stage settings (key: import)"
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
    config_path: Path | None = field(default=None, compare=False)
    raw: dict = field(default_factory=dict, compare=False, repr=False)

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
        root = self.subjects.root
        if not root.is_dir():
            return []
        return sorted(p.name for p in root.iterdir() if p.is_dir() and not p.name.startswith("."))


def _jsonable(obj: Any) -> Any:
    if dataclasses.is_dataclass(obj):
        return {f.name: _jsonable(getattr(obj, f.name)) for f in dataclasses.fields(obj)}
    if isinstance(obj, dict):
        return {str(k): _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_jsonable(v) for v in obj]
    if isinstance(obj, Path):
        return str(obj)
    return obj


# --------------------------------------------------------------------------------------------
# Validation
# --------------------------------------------------------------------------------------------
_SECTION_KEY = {"import": "import_"}  # YAML key -> dataclass field where a keyword clashes


class _Problems:
    def __init__(self, path: Path) -> None:
        self.path = path
        self.items: list[str] = []

    def add(self, key: str, message: str) -> None:
        self.items.append(f"{self.path}: {key}: {message}")


def _did_you_mean(key: str, options: list[str]) -> str:
    close = difflib.get_close_matches(key, options, n=1, cutoff=0.6)
    return f" (did you mean '{close[0]}'?)" if close else f" (known keys: {', '.join(options)})"


def _yaml_keys(cls: type) -> list[str]:
    inv = {v: k for k, v in _SECTION_KEY.items()}
    return [
        inv.get(f.name, f.name)
        for f in dataclasses.fields(cls)
        if f.name not in ("config_path", "raw")
    ]


def _check_type(value: Any, kind: str, key: str, probs: _Problems) -> Any:
    """Coerce/validate a scalar; records a problem and returns None when it does not fit."""
    if kind == "float":
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            probs.add(key, f"expected a number, got {type(value).__name__} {value!r}")
            return None
        return float(value)
    if kind == "int":
        if isinstance(value, bool) or not isinstance(value, int):
            probs.add(key, f"expected an integer, got {type(value).__name__} {value!r}")
            return None
        return value
    if kind == "str":
        if not isinstance(value, str):
            probs.add(key, f"expected a string, got {type(value).__name__} {value!r}")
            return None
        return value
    if kind == "bool":
        if not isinstance(value, bool):
            probs.add(key, f"expected true or false, got {value!r}")
            return None
        return value
    raise AssertionError(kind)  # pragma: no cover - schema bug


def _build_simple(cls: type, raw: Any, key: str, probs: _Problems, **overrides: Any) -> Any:
    """Build a flat dataclass of scalars from a mapping, recording every problem."""
    base = cls(**overrides) if overrides else cls()
    if raw is None:
        return base
    if not isinstance(raw, dict):
        probs.add(key, f"expected a mapping, got {type(raw).__name__}")
        return base
    known = _yaml_keys(cls)
    values: dict[str, Any] = {}
    for k, v in raw.items():
        if k not in known:
            probs.add(f"{key}.{k}", "unknown key" + _did_you_mean(str(k), known))
            continue
        fdef = next(f for f in dataclasses.fields(cls) if f.name == k)
        default = getattr(base, k)
        kind = _kind_of(fdef, default)
        if v is None and _optional(fdef):
            values[k] = None
            continue
        if kind in ("float", "int", "str", "bool"):
            got = _check_type(v, kind, f"{key}.{k}", probs)
            if got is not None:
                values[k] = got
        elif kind == "pair":
            if not (
                isinstance(v, list) and len(v) == 2 and all(isinstance(x, (int, float)) for x in v)
            ):
                probs.add(f"{key}.{k}", f"expected a list of two numbers, got {v!r}")
            else:
                values[k] = (float(v[0]), float(v[1]))
        elif kind == "strtuple":
            if isinstance(v, str):
                v = [v]
            if not (isinstance(v, list) and all(isinstance(x, str) for x in v)):
                probs.add(f"{key}.{k}", f"expected a list of strings, got {v!r}")
            else:
                values[k] = tuple(v)
        elif kind == "intmap":
            if not (
                isinstance(v, dict)
                and all(isinstance(x, int) and not isinstance(x, bool) for x in v.values())
            ):
                probs.add(f"{key}.{k}", f"expected a mapping of names to integers, got {v!r}")
            else:
                values[k] = {str(a): int(b) for a, b in v.items()}
    return dataclasses.replace(base, **values)


def _optional(fdef: dataclasses.Field) -> bool:
    return "None" in str(fdef.type)


def _kind_of(fdef: dataclasses.Field, default: Any) -> str:
    t = str(fdef.type)
    if t.startswith("tuple[float, float]"):
        return "pair"
    if t.startswith("tuple[str"):
        return "strtuple"
    if t.startswith("dict[str, int]"):
        return "intmap"
    if t.startswith("bool"):
        return "bool"
    if t.startswith("int"):
        return "int"
    if t.startswith("float"):
        return "float"
    return "str"


def _resolve(base: Path, value: str) -> Path:
    p = Path(value).expanduser()
    return (p if p.is_absolute() else base / p).resolve()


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
    """
    path = Path(path)
    probs = _Problems(path)
    base = path.parent.resolve() if path.name != "<study.yaml>" else Path.cwd()
    if not isinstance(raw, dict):
        raise ConfigError(
            path, [f"{path}: expected a YAML mapping at the top level, got {type(raw).__name__}"]
        )

    known_top = _yaml_keys(StudyConfig)
    for k in raw:
        if k not in known_top:
            probs.add(str(k), "unknown key" + _did_you_mean(str(k), known_top))

    study = raw.get("study")
    if study is None:
        probs.add("study", "missing: give the study a name, e.g. 'study: lunge2019'")
        study = "study"
    elif not isinstance(study, str):
        probs.add("study", f"expected a string, got {study!r}")
        study = str(study)

    subjects = _parse_subjects(raw.get("subjects"), base, probs)
    output = raw.get("output")
    if output is None:
        probs.add("output", "missing: give an output folder, e.g. 'output: ../out/lunge2019'")
        output_path = base / "kneepipe-output"
    elif not isinstance(output, str):
        probs.add("output", f"expected a folder path string, got {output!r}")
        output_path = base / "kneepipe-output"
    else:
        output_path = _resolve(base, output)

    imaging = _parse_imaging(raw.get("imaging"), probs)
    poses = _parse_poses(raw.get("poses"), probs)
    import_ = _build_simple(ImportSettings, raw.get("import"), "import", probs)
    registration = _build_simple(
        RegistrationSettings, raw.get("registration"), "registration", probs
    )
    trochlea = _build_simple(TrochleaSettings, raw.get("trochlea"), "trochlea", probs)
    kinematics = _build_simple(KinematicsSettings, raw.get("kinematics"), "kinematics", probs)
    if kinematics.pf_translations not in ("jcs", "femur"):
        probs.add(
            "kinematics.pf_translations",
            f"expected jcs or femur, got {kinematics.pf_translations!r}",
        )
    models = _build_simple(ModelSettings, raw.get("models"), "models", probs)
    if models.opensim_knee is not None:
        models = dataclasses.replace(
            models, opensim_knee=str(_resolve(base, models.opensim_knee))
        )
    stats = _build_simple(StatsSettings, raw.get("stats"), "stats", probs)
    qc = _build_simple(QCSettings, raw.get("qc"), "qc", probs)
    executor = _build_simple(ExecutorSettings, raw.get("executor"), "executor", probs)

    _check_values(probs, registration, trochlea, models, stats, executor, import_)
    cfg = StudyConfig(
        study=study,
        subjects=subjects,
        output=output_path,
        imaging=imaging,
        poses=poses,
        import_=import_,
        registration=registration,
        trochlea=trochlea,
        kinematics=kinematics,
        models=models,
        stats=stats,
        qc=qc,
        executor=executor,
        config_path=path if path.name != "<study.yaml>" else None,
        raw=raw,
    )
    if check_files:
        _check_files(cfg, probs)
    if probs.items:
        raise ConfigError(path, probs.items)
    return cfg


#: Longest subject id (characters): ids are folder names (a file system allows 255 bytes).
MAX_ID_LENGTH = 64
_PLAIN_ID = re.compile(r"[A-Za-z0-9][A-Za-z0-9._-]*")


def is_plain_id(name: str) -> bool:
    """A subject id that is safe as one path component (see ``subjects.ids``)."""
    return bool(_PLAIN_ID.fullmatch(name)) and len(name) <= MAX_ID_LENGTH and ".." not in name


def _parse_subjects(raw: Any, base: Path, probs: _Problems) -> SubjectsConfig:
    if raw is None:
        probs.add(
            "subjects", "missing: give 'subjects: {root: <folder with one folder per subject>}'"
        )
        return SubjectsConfig(root=base)
    if isinstance(raw, str):
        raw = {"root": raw}
    if not isinstance(raw, dict):
        probs.add("subjects", f"expected a mapping with 'root' (and optional 'ids'), got {raw!r}")
        return SubjectsConfig(root=base)
    known = _yaml_keys(SubjectsConfig)
    for k in raw:
        if k not in known:
            probs.add(f"subjects.{k}", "unknown key" + _did_you_mean(str(k), known))
    root_raw = raw.get("root")
    if not isinstance(root_raw, str):
        probs.add("subjects.root", f"expected a folder path string, got {root_raw!r}")
        root = base
    else:
        root = _resolve(base, root_raw)
    ids_raw = raw.get("ids", "all")
    ids: tuple[str, ...] | None
    if ids_raw in (None, "all"):
        ids = None
    elif isinstance(ids_raw, list) and all(isinstance(x, (str, int)) for x in ids_raw):
        ids = tuple(str(x) for x in ids_raw)
        seen: set[str] = set()
        for s in ids:
            if s in seen:
                probs.add("subjects.ids", f"duplicate subject id '{s}': list each subject once")
            seen.add(s)
            if not is_plain_id(s):
                probs.add(
                    "subjects.ids",
                    f"subject id {s!r} is not a plain folder name: an id names a folder under "
                    "subjects.root and under the output folder, so it may hold letters, digits, "
                    f"'.', '_' and '-', start with a letter or digit, and be at most "
                    f"{MAX_ID_LENGTH} characters (no '/', '..' or spaces)",
                )
    else:
        probs.add("subjects.ids", f"expected 'all' or a list of subject ids, got {ids_raw!r}")
        ids = None
    side = raw.get("side", "right")
    if side not in SIDES:
        probs.add("subjects.side", f"expected right or left, got {side!r}")
        side = "right"
    overrides_raw = raw.get("side_overrides", {}) or {}
    overrides: dict[str, str] = {}
    if not isinstance(overrides_raw, dict):
        probs.add(
            "subjects.side_overrides",
            f"expected a mapping subject -> right|left, got {overrides_raw!r}",
        )
    else:
        for sid, sd in overrides_raw.items():
            if sd not in SIDES:
                probs.add(f"subjects.side_overrides.{sid}", f"expected right or left, got {sd!r}")
            else:
                overrides[str(sid)] = sd
    return SubjectsConfig(root=root, ids=ids, side=side, side_overrides=overrides)


def _parse_imaging(raw: Any, probs: _Problems) -> ImagingConfig:
    default = ImagingConfig()
    if raw is None:
        return default
    if not isinstance(raw, dict):
        probs.add("imaging", f"expected a mapping with 'frontal' and 'lateral', got {raw!r}")
        return default
    views = {}
    for k in raw:
        if k not in VIEWS:
            probs.add(f"imaging.{k}", "unknown view" + _did_you_mean(str(k), list(VIEWS)))
    for view in VIEWS:
        base_view: ViewGeometry = getattr(default, view)
        geo = _build_simple(
            ViewGeometry,
            raw.get(view),
            f"imaging.{view}",
            probs,
            source_isocentre_mm=base_view.source_isocentre_mm,
        )
        if geo.projection not in PROJECTIONS:
            probs.add(
                f"imaging.{view}.projection",
                f"expected one of {', '.join(PROJECTIONS)}, got {geo.projection!r}",
            )
        if geo.source_isocentre_mm <= 0 or geo.source_detector_mm <= geo.source_isocentre_mm:
            probs.add(
                f"imaging.{view}",
                "need 0 < source_isocentre_mm < source_detector_mm "
                f"(got {geo.source_isocentre_mm} and {geo.source_detector_mm})",
            )
        if geo.pixel_mm <= 0:
            probs.add(
                f"imaging.{view}.pixel_mm", f"expected a positive pixel size, got {geo.pixel_mm}"
            )
        views[view] = geo
    return ImagingConfig(**views)


def _parse_poses(raw: Any, probs: _Problems) -> dict[str, PoseSpec]:
    if raw is None:
        return _default_poses()
    if not isinstance(raw, dict) or not raw:
        probs.add(
            "poses", f"expected a mapping pose name -> {{role, nominal_flexion_deg}}, got {raw!r}"
        )
        return _default_poses()
    poses: dict[str, PoseSpec] = {}
    for name, spec in raw.items():
        key = f"poses.{name}"
        if not isinstance(spec, dict):
            probs.add(
                key, f"expected a mapping with 'role' and 'nominal_flexion_deg', got {spec!r}"
            )
            continue
        if "role" not in spec:
            probs.add(f"{key}.role", f"missing: give a role ({' | '.join(POSE_ROLES)})")
        pose = _build_simple(PoseSpec, spec, key, probs)
        if pose.role not in POSE_ROLES:
            probs.add(f"{key}.role", f"expected one of {', '.join(POSE_ROLES)}, got {pose.role!r}")
        if "nominal_flexion_deg" not in spec:
            probs.add(
                f"{key}.nominal_flexion_deg", "missing: give the nominal TF flexion in degrees"
            )
        poses[str(name)] = pose
    n_cal = sum(p.role == "calibration" for p in poses.values())
    if n_cal == 0:
        probs.add(
            "poses", "no calibration pose: mark the extension and flexion poses 'role: calibration'"
        )
    elif n_cal != 2:
        probs.add(
            "poses", f"the paper's moving-axis models need exactly 2 calibration poses, got {n_cal}"
        )
    return poses


def _check_values(
    probs: _Problems,
    reg: RegistrationSettings,
    trochlea: TrochleaSettings,
    models: ModelSettings,
    stats: StatsSettings,
    executor: ExecutorSettings,
    imp: ImportSettings,
) -> None:
    for mid in models.ids:
        tf, _, pf = mid.partition("-")
        if tf not in TF_MODELS or pf not in PF_MODELS:
            probs.add(
                "models.ids",
                f"unknown model '{mid}': use '<tf>-<pf>' with tf in "
                f"{'|'.join(TF_MODELS)} and pf in {'|'.join(PF_MODELS)}"
                + _did_you_mean(mid, list(PAPER_MODELS)),
            )
    if models.opensim_knee is None and any(m.partition("-")[0] == "delp" for m in models.ids):
        probs.add(
            "models.opensim_knee",
            "the 'delp' TF model needs an OpenSim model's knee curves: set models.opensim_knee "
            "to e.g. ../shared/opensim-models/models/gait2392_thelen2003muscle.osim",
        )
    if models.moving_axis_offset not in ("interpolate", "fixed"):
        probs.add(
            "models.moving_axis_offset",
            f"expected interpolate or fixed, got {models.moving_axis_offset!r}",
        )
    lo, hi = models.curve_range_deg
    if not lo < hi or models.curve_step_deg <= 0:
        probs.add(
            "models.curve_range_deg",
            f"expected [low, high] with low < high and a positive step, got {[lo, hi]}",
        )
    if not 0 < stats.alpha < 1:
        probs.add("stats.alpha", f"expected 0 < alpha < 1, got {stats.alpha}")
    if stats.family < 1:
        probs.add("stats.family", f"expected a positive integer, got {stats.family}")
    if executor.kind not in ("local", "dask"):
        probs.add("executor.kind", f"expected local or dask, got {executor.kind!r}")
    if executor.workers is not None and executor.workers < 1:
        probs.add("executor.workers", f"expected a positive integer, got {executor.workers}")
    if trochlea.hinge_poses not in ("all", "calibration"):
        probs.add(
            "trochlea.hinge_poses", f"expected all or calibration, got {trochlea.hinge_poses!r}"
        )
    if reg.init not in ("auto", "file"):
        probs.add("registration.init", f"expected auto or file, got {reg.init!r}")
    if reg.max_iterations < 1:
        probs.add(
            "registration.max_iterations", f"expected a positive integer, got {reg.max_iterations}"
        )
    for key in ("tolerance_mm", "robust_scale_mm", "flag_rms_mm", "point_spacing_mm"):
        if not getattr(reg, key) > 0:
            probs.add(f"registration.{key}", f"expected a positive number, got {getattr(reg, key)}")
    if reg.n_starts < 1:
        probs.add("registration.n_starts", f"expected a positive integer, got {reg.n_starts}")
    if not reg.outline_error_correlation_mm >= 0:
        probs.add(
            "registration.outline_error_correlation_mm",
            f"expected a length >= 0 (0 = off), got {reg.outline_error_correlation_mm}",
        )
    if not 0 <= reg.outline_error_correlated_fraction < 1:
        probs.add(
            "registration.outline_error_correlated_fraction",
            f"expected 0 <= fraction < 1, got {reg.outline_error_correlated_fraction}",
        )
    if imp.outline_spacing_mm <= 0:
        probs.add(
            "import.outline_spacing_mm",
            f"expected a positive spacing, got {imp.outline_spacing_mm}",
        )
    for bone in imp.label_map:
        if bone not in BONES:
            probs.add(f"import.label_map.{bone}", "unknown bone" + _did_you_mean(bone, list(BONES)))


def _check_files(cfg: StudyConfig, probs: _Problems) -> None:
    root = cfg.subjects.root
    if not root.is_dir():
        probs.add("subjects.root", f"folder {root} does not exist")
    elif cfg.subjects.ids is not None:
        for sid in cfg.subjects.ids:
            if not (root / sid).is_dir():
                probs.add("subjects.ids", f"subject folder {root / sid} does not exist")
    elif not cfg.subject_ids():
        probs.add("subjects.root", f"folder {root} holds no subject folders")
    out = cfg.output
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
    """Read and validate a study.yaml; raise ConfigError with every problem found."""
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
    """SHA-256 of the whole validated config (recorded in manifest.json)."""
    return hashlib.sha256(
        json.dumps(_jsonable(cfg), sort_keys=True, default=str).encode()
    ).hexdigest()


def schema_reference() -> list[tuple[str, str, str]]:
    """(key path, default, description) rows for the README's study.yaml reference."""
    rows: list[tuple[str, str, str]] = []

    def walk(cls: type, prefix: str, inst: Any) -> None:
        inv = {v: k for k, v in _SECTION_KEY.items()}
        for f in dataclasses.fields(cls):
            if f.name in ("config_path", "raw"):
                continue
            key = f"{prefix}{inv.get(f.name, f.name)}"
            val = getattr(inst, f.name, None) if inst is not None else None
            if dataclasses.is_dataclass(val):
                walk(type(val), key + ".", val)
            else:
                shown = (
                    "required"
                    if val is None
                    and f.default is dataclasses.MISSING
                    and "default_factory" not in repr(f)
                    else repr(_jsonable(val))
                )
                rows.append((key, shown, f.metadata.get("doc", "")))

    example = StudyConfig(study="", subjects=SubjectsConfig(root=Path(".")), output=Path("."))
    walk(StudyConfig, "", example)
    return rows


def reference_markdown() -> str:
    """The study.yaml reference as Markdown (docs/config.md is this text; a test keeps it so)."""
    lines = [
        "# study.yaml reference",
        "",
        "<!-- generated by kneepipe.config.reference_markdown(); `make docs` rewrites it -->",
        "",
        "Relative paths resolve against the folder of the study file. `kneepipe validate "
        "study.yaml` reports every problem at once (unknown keys with a did-you-mean, wrong "
        "types, values out of range, missing inputs).",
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
