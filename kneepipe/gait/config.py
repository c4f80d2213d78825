"""The gait study config: a YAML file with a ``gait:`` section, validated into :class:`GaitConfig`.

Example (``configs/gait-subject01.yaml``)::

    gait:
      model: ../../shared/opensim-models/models/subject01_simbody_adjusted.osim
      static: ../../shared/opensim-models/gait2392-subject01/subject01_static.trc
      walk: ../../shared/opensim-models/gait2392-subject01/subject01_walk1.trc
      ik_setup: ../../shared/opensim-models/gait2392-subject01/subject01_Setup_IK.xml
      output: ../build/gait-subject01

Relative paths resolve against the config file's folder. Every problem is reported at once
(file, key, what was expected, did-you-mean) as a :class:`kneepipe.errors.ConfigError`.
"""

from __future__ import annotations

import dataclasses
import difflib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from kneepipe.errors import ConfigError

from .calibration import HIP_FC_METHODS, HIP_REGRESSIONS, KNEE_FC_METHODS


def _f(default: Any = dataclasses.MISSING, doc: str = "", **kw: Any) -> Any:
    if default is dataclasses.MISSING:
        return field(metadata={"doc": doc}, **kw)
    return field(default=default, metadata={"doc": doc}, **kw)


@dataclass(frozen=True)
class GaitConfig:
    """Inputs and settings of ``kneepipe gait``."""

    model: Path = _f(doc="scaled gait2392-family OpenSim model (.osim) with virtual markers")
    static: Path = _f(doc="static standing trial (.trc) with epicondyle and malleolus markers")
    walk: Path = _f(doc="walking trial (.trc): pelvis, thigh and shank clusters (functional data)")
    ik_setup: Path = _f(
        doc="OpenSim InverseKinematicsTool set-up whose marker task weights are used"
    )
    output: Path = _f(doc="output folder (created; files are replaced atomically)")
    sides: tuple[str, ...] = _f(("r", "l"), "legs to calibrate and report: r, l or both")
    hip_regression: str = _f("harrington", "MB hip: harrington (default) | bell (the study's)")
    hip_fc: str = _f("sphere", "FC hip: sphere (the study's) | score")
    knee_fc: str = _f("helical", "FC knee: helical (mean IHA, the study's) | sara")
    filter_hz: float = _f(6.0, "Butterworth low-pass of the walking markers (Hz; 0 = none)")
    knee_max_flexion_deg: float = _f(40.0, "knee frames used for the FC axis: flexion <= this")
    stance_limit_deg: float = _f(40.0, "KF-S: knee translation held constant beyond this flexion")
    velocity_window_frames: int = _f(9, "Savitzky-Golay window for MT velocity (odd, frames)")
    clinical_sd_percent: float | None = _f(
        None, "SD of the unimpaired peaks, % of the mean, for the clinical decisions (none: no SD)"
    )
    clinical_reference: Path | None = _f(
        None, "CSV muscle,quantity,mean,sd,source of unimpaired normalised peaks (none: MB model)"
    )
    time_range_s: tuple[float, float] | None = _f(None, "IK time range [start, end] (s)")
    knee_coupling: Path | None = _f(
        None,
        "CSV of a knee model's coupled motions (flexion_deg, tx_mm, ty_mm, tz_mm[, rot_y_deg, "
        "rot_x_deg][, side]): adds model KF-C, the FC knee with them, compared with KF",
    )
    grf_setup: Path | None = _f(
        None, "OpenSim ExternalLoads XML of the walk: FC knee from stance frames only (> 20 N)"
    )


_PATH_KEYS = (
    "model",
    "static",
    "walk",
    "ik_setup",
    "output",
    "clinical_reference",
    "grf_setup",
    "knee_coupling",
)
_REQUIRED = ("model", "static", "walk", "ik_setup", "output")
_INPUT_FILES = (
    "model",
    "static",
    "walk",
    "ik_setup",
    "clinical_reference",
    "grf_setup",
    "knee_coupling",
)


def known_keys(section: str, mapping: dict, fields: dict, probs: list[str]) -> dict[str, Any]:
    """The entries of a config section whose key is a field; each other key appended to
    ``probs`` as ``<section>.<key>: unknown key`` with the closest field as a did-you-mean.

    Parameters
    ----------
    section : str
        Section name, in messages.
    mapping : dict
        The section as parsed.
    fields : dict
        Field name -> field of the section's dataclass.
    probs : list of str
        Problems found so far; appended to.

    Returns
    -------
    dict
        The entries whose key is a field.
    """
    values: dict[str, Any] = {}
    for key, value in mapping.items():
        if key not in fields:
            close = difflib.get_close_matches(str(key), list(fields), n=1)
            hint = f"; did you mean {close[0]!r}?" if close else ""
            probs.append(f"{section}.{key}: unknown key{hint}")
            continue
        values[key] = value
    return values


def gait_config_from_dict(raw: Any, path: Path, check_files: bool = True) -> GaitConfig:
    """Validate a parsed YAML document; raise ConfigError listing every problem.

    Parameters
    ----------
    raw : object
        The parsed YAML document (a mapping with a ``gait`` section).
    path : Path
        The config file (relative paths resolve against its folder; named in messages).
    check_files : bool
        Also check that the files it names exist.

    Returns
    -------
    GaitConfig
        The validated config.

    Raises
    ------
    ConfigError
        Every problem found (no ``gait`` section, unknown or missing keys, wrong types or
        choices, missing files).
    """
    base = path.parent
    probs: list[str] = []
    if not isinstance(raw, dict) or "gait" not in raw:
        raise ConfigError(path, ["no 'gait:' section (see docs/gait.md for an example)"])
    sec = raw["gait"]
    if not isinstance(sec, dict):
        raise ConfigError(path, ["gait: must be a mapping of keys"])
    fields = {f.name: f for f in dataclasses.fields(GaitConfig)}
    values = known_keys("gait", sec, fields, probs)
    for key in _REQUIRED:
        if values.get(key) in (None, ""):
            probs.append(f"gait.{key}: required ({fields[key].metadata['doc']})")
    for key in _PATH_KEYS:
        v = values.get(key)
        if v is None:
            continue
        if not isinstance(v, str):
            probs.append(f"gait.{key}: expected a path (string), got {type(v).__name__}")
            values.pop(key)
            continue
        p = Path(v).expanduser()
        values[key] = p if p.is_absolute() else (base / p).resolve()
    choices = {
        "hip_regression": HIP_REGRESSIONS,
        "hip_fc": HIP_FC_METHODS,
        "knee_fc": KNEE_FC_METHODS,
    }
    for key, allowed in choices.items():
        if key in values and values[key] not in allowed:
            probs.append(f"gait.{key}: {values[key]!r} is not one of {', '.join(allowed)}")
    if "sides" in values:
        s = values["sides"]
        s = [s] if isinstance(s, str) else s
        if s == ["both"]:
            s = ["r", "l"]
        if not isinstance(s, list) or not s or any(x not in ("r", "l") for x in s):
            probs.append(f"gait.sides: expected r, l or both (or a list of them), got {s!r}")
        else:
            values["sides"] = tuple(dict.fromkeys(s))
    for key, lo, hi in (
        ("filter_hz", 0.0, 1000.0),
        ("knee_max_flexion_deg", 5.0, 120.0),
        ("stance_limit_deg", 0.0, 120.0),
        ("clinical_sd_percent", 0.0, 100.0),
    ):
        if values.get(key) is None:
            continue
        v = values[key]
        if isinstance(v, bool) or not isinstance(v, int | float) or not lo <= v <= hi:
            probs.append(f"gait.{key}: expected a number in [{lo:g}, {hi:g}], got {v!r}")
        else:
            values[key] = float(v)
    w = values.get("velocity_window_frames")
    if w is not None and (isinstance(w, bool) or not isinstance(w, int) or w < 5 or w % 2 == 0):
        probs.append(f"gait.velocity_window_frames: expected an odd integer >= 5, got {w!r}")
    tr = values.get("time_range_s")
    if tr is not None:
        ok = isinstance(tr, list) and len(tr) == 2 and all(isinstance(x, int | float) for x in tr)
        if not ok or tr[0] >= tr[1]:
            probs.append(f"gait.time_range_s: expected [start, end] with start < end, got {tr!r}")
        else:
            values["time_range_s"] = (float(tr[0]), float(tr[1]))
    if check_files:
        for key in _INPUT_FILES:
            p = values.get(key)
            if isinstance(p, Path) and not p.is_file():
                probs.append(f"gait.{key}: file not found: {p} (fix the path; relative to {base})")
    if probs:
        raise ConfigError(path, probs)
    return GaitConfig(**values)


def load_gait_config(path: str | Path, check_files: bool = True) -> GaitConfig:
    """Read and validate a gait config file (``yaml.safe_load``).

    Parameters
    ----------
    path : str or Path
        The gait config file.
    check_files : bool
        Also check that the files it names exist.

    Returns
    -------
    GaitConfig
        The validated config.

    Raises
    ------
    ConfigError
        The file cannot be read, is not valid YAML, or does not validate.
    """
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as exc:
        raise ConfigError(path, [f"cannot read the file ({exc.strerror or exc})"]) from None
    try:
        raw = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise ConfigError(path, [f"not valid YAML: {exc}"]) from None
    return gait_config_from_dict(raw, path, check_files)
