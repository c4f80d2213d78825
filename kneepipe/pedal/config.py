"""The pedaling study config: a YAML file with a ``pedal:`` section, validated into
:class:`PedalConfig`.

Example (``configs/pedal-gait2392.yaml``)::

    pedal:
      model: ../../shared/opensim-models/models/gait2392_thelen2003muscle.osim
      output: ../build/pedal-gait2392
      knees: [contact, fourbar, pin, S01-ma-hinge]
      coupling_knees:   # subject knees: `kneepipe export STUDY --format coupling` tables
        S01-ma-hinge: ../out/sample/export/coupling/S01/S01_ma-hinge.csv

Relative paths resolve against the config file's folder. Every problem is reported at once as
a :class:`kneepipe.errors.ConfigError` (unknown keys with a did-you-mean).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from kneepipe.config import is_plain_id
from kneepipe.errors import ConfigError

from ..gait.config import known_keys
from .model import KNEE_MODELS, LEG_MUSCLES, CrankLoad, SeatGeometry
from .solve import SolverSettings

_SEAT, _LOAD, _SOLVER = SeatGeometry(), CrankLoad(), SolverSettings()


def _f(default: Any = dataclasses.MISSING, doc: str = "") -> Any:
    if default is dataclasses.MISSING:
        return field(metadata={"doc": doc})
    return field(default=default, metadata={"doc": doc})


@dataclass(frozen=True)
class PedalConfig:
    """Inputs and settings of ``kneepipe pedal``."""

    model: Path = _f(doc="generic gait2392-type OpenSim model (.osim; the contact knee)")
    output: Path = _f(doc="output folder (created; files are replaced)")
    knees: tuple[str, ...] = _f(
        KNEE_MODELS,
        "knee models to solve: contact (the reference), fourbar, pin and any name of "
        "coupling_knees",
    )
    coupling_knees: dict[str, Path] = field(
        default_factory=dict,
        metadata={
            "doc": "subject knees: name -> knee_coupling CSV of `kneepipe export STUDY "
            "--format coupling` (its sagittal translations drive the knee; docs/pedal.md)"
        },
    )
    contact_sd: tuple[float, ...] = _f(
        (),
        "k of the +/-k SD variants of the contact knee's curves to solve beside it (the 001 "
        "paper's sensitivity study: [-2, 2]; SD = 26 % of each curve's excursion)",
    )
    power_w: float = _f(_LOAD.power_w, "crank load work rate at the cadence (W)")
    cadence_rpm: float = _f(_LOAD.cadence_rpm, "cadence (rev/min)")
    crank_from_hip_m: tuple[float, float] = _f(
        _SEAT.crank_from_hip_m, "crank centre minus right hip centre [x forward, y up] (m)"
    )
    pelvis_recline_deg: float = _f(_SEAT.pelvis_recline_deg, "pelvis recline (deg)")
    crank_length_m: float = _f(_SEAT.crank_length_m, "crank arm length (m)")
    mesh_interval_s: float = _f(_SOLVER.mesh_interval_s, "MocoInverse mesh interval (s)")
    muscles: tuple[str, ...] = _f(
        LEG_MUSCLES, "muscles per leg (gait2392 names without _r/_l; default all 39)"
    )

    def solved_knees(self) -> tuple[str, ...]:
        """Every knee the study solves: ``knees`` and the contact variants
        (``contact+2sd``, ``contact-2sd``, ...)."""
        return (*self.knees, *(contact_variant_name(k) for k in self.contact_sd))

    def seat(self) -> SeatGeometry:
        """The seat geometry of these settings."""
        return dataclasses.replace(
            _SEAT,
            crank_from_hip_m=tuple(self.crank_from_hip_m),
            pelvis_recline_deg=self.pelvis_recline_deg,
            crank_length_m=self.crank_length_m,
        )

    def load(self) -> CrankLoad:
        """The crank load of these settings."""
        return dataclasses.replace(_LOAD, power_w=self.power_w, cadence_rpm=self.cadence_rpm)

    def solver(self) -> SolverSettings:
        """The MocoInverse settings."""
        return dataclasses.replace(_SOLVER, mesh_interval_s=self.mesh_interval_s)


def contact_variant_name(k: float) -> str:
    """The knee name of the contact knee's ``k`` SD variant, e.g. ``contact+2sd``.

    Parameters
    ----------
    k : float
        SD multiple of the contact knee's curves, e.g. 2 or -1.5.

    Returns
    -------
    str
        ``contact<signed k>sd``, e.g. ``contact+2sd``, ``contact-1.5sd``.
    """
    return f"contact{k:+g}sd"


def _check_coupling_knees(values: dict[str, Any], base: Path, probs: list[str]) -> None:
    raw = values.get("coupling_knees")
    if raw is None:
        return
    if not isinstance(raw, dict):
        probs.append(f"pedal.coupling_knees: expected a mapping name -> CSV, got {raw!r}")
        values.pop("coupling_knees")
        return
    out = {}
    for name, path in raw.items():
        key = f"pedal.coupling_knees.{name}"
        if not isinstance(name, str) or not is_plain_id(name) or name in KNEE_MODELS:
            probs.append(
                f"{key}: a knee name must be a plain id (letters, digits, '-', '_') other than "
                f"{', '.join(KNEE_MODELS)}"
            )
        elif not isinstance(path, str) or not path:
            probs.append(f"{key}: expected the path of a knee_coupling CSV, got {path!r}")
        else:
            p = Path(path).expanduser()
            p = p if p.is_absolute() else (base / p).resolve()
            if not p.is_file():
                probs.append(
                    f"{key}: {p} not found (write it with `kneepipe export STUDY --format "
                    "coupling`)"
                )
            out[name] = p
    values["coupling_knees"] = out


def _check_values(values: dict[str, Any], probs: list[str]) -> None:
    knees = values.get("knees")
    if knees is not None:
        knees = [knees] if isinstance(knees, str) else knees
        known = [*KNEE_MODELS, *values.get("coupling_knees", {})]
        bad = [k for k in knees if k not in known] if isinstance(knees, list) else knees
        if not isinstance(knees, list) or bad or "contact" not in knees:
            probs.append(
                f"pedal.knees: expected a list of {', '.join(known)} including contact "
                f"(the reference), got {values['knees']!r}"
            )
        else:
            values["knees"] = tuple(knees)
    for key in (
        "power_w",
        "cadence_rpm",
        "pelvis_recline_deg",
        "crank_length_m",
        "mesh_interval_s",
    ):
        if key in values and not isinstance(values[key], int | float):
            probs.append(f"pedal.{key}: expected a number, got {values[key]!r}")
    sds = values.get("contact_sd")
    if sds is not None:
        ok = isinstance(sds, list) and all(
            isinstance(k, int | float) and not isinstance(k, bool) and k != 0 for k in sds
        )
        if not ok:
            probs.append(f"pedal.contact_sd: expected a list of nonzero numbers, got {sds!r}")
        else:
            values["contact_sd"] = tuple(float(k) for k in sds)
    muscles = values.get("muscles")
    if muscles is not None:
        bad = [m for m in muscles if m not in LEG_MUSCLES] if isinstance(muscles, list) else [1]
        if bad or not muscles:
            probs.append(
                f"pedal.muscles: expected a list of {', '.join(LEG_MUSCLES)}; got {muscles!r}"
            )
        else:
            values["muscles"] = tuple(muscles)
    pair = values.get("crank_from_hip_m")
    if pair is not None:
        if not (isinstance(pair, list) and len(pair) == 2):
            probs.append(f"pedal.crank_from_hip_m: expected [x, y] in metres, got {pair!r}")
        else:
            values["crank_from_hip_m"] = (float(pair[0]), float(pair[1]))


def load_pedal_config(path: Path) -> PedalConfig:
    """Read and validate the ``pedal:`` section of ``path``.

    Parameters
    ----------
    path : Path
        The pedal config file (relative paths resolve against its folder).

    Returns
    -------
    PedalConfig
        The validated config.

    Raises
    ------
    ConfigError
        Listing every problem (missing file, unknown or invalid keys).
    """
    path = Path(path)
    if not path.is_file():
        raise ConfigError(path, ["file not found"])
    raw = yaml.safe_load(path.read_text()) or {}
    if not isinstance(raw, dict) or not isinstance(raw.get("pedal"), dict):
        raise ConfigError(path, ["no 'pedal:' mapping (see docs/pedal.md for an example)"])
    fields = {f.name: f for f in dataclasses.fields(PedalConfig)}
    probs: list[str] = []
    values = known_keys("pedal", raw["pedal"], fields, probs)
    for key in ("model", "output"):
        v = values.get(key)
        if not isinstance(v, str) or not v:
            probs.append(f"pedal.{key}: required ({fields[key].metadata['doc']})")
            values.pop(key, None)
            continue
        p = Path(v).expanduser()
        values[key] = p if p.is_absolute() else (path.parent / p).resolve()
    _check_coupling_knees(values, path.parent, probs)
    _check_values(values, probs)
    if probs:
        raise ConfigError(path, probs)
    return PedalConfig(**values)
