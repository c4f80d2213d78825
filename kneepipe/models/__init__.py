"""Knee joint models (DESIGN.md "The six paper models") and their registry.

A paper model id is ``<tf>-<pf>`` (``hinge-hinge``, ``hinge-ma``, ``ma-hinge``, ``ma-ma``,
``int-hinge``, ``int-ma``). TF and PF models are registered separately by name, so a new model type
plugs in with one decorator and no change to the stages::

    @register_tf_model("contact")
    class TFContactPath(TFModel):
        @classmethod
        def calibrate(cls, data, **options): ...
        def pose(self, tf_flexion_deg): ...          # (n,) deg -> (n, 4, 4) T_femur_tibia
        def params(self): ...
        @classmethod
        def from_params(cls, params): ...

and ``models.ids: [contact-ma]`` in study.yaml then builds it (``fourbar``,
:mod:`kneepipe.models.fourbar`, is built that way).

Examples
--------
>>> model = build_model("ma-ma", data)                      # doctest: +SKIP
>>> T_femur_tibia, T_femur_patella = model.pose(np.arange(-10, 121))  # doctest: +SKIP
"""

from __future__ import annotations

from collections.abc import Callable, Iterable
from typing import Any, TypeVar

from .base import (
    CalibrationData,
    KneeModel,
    MissingCalibrationData,
    ModelError,
    NoTendonRootError,
    PFModel,
    TFFlexionUnreachable,
    TFModel,
)

TF_MODELS: dict[str, type[TFModel]] = {}
PF_MODELS: dict[str, type[PFModel]] = {}

_T = TypeVar("_T", bound=type)


def _registrar(registry: dict[str, type], kind: str, name: str) -> Callable[[_T], _T]:
    """Class decorator registering a model class under ``name`` in ``registry``."""

    def deco(cls: _T) -> _T:
        if name in registry and registry[name] is not cls:
            raise ValueError(f"{kind} model {name!r} is already registered ({registry[name]})")
        if "-" in name:
            raise ValueError(f"model names may not contain '-': {name!r}")
        cls.name = name
        registry[name] = cls
        return cls

    return deco


def register_tf_model(name: str) -> Callable[[_T], _T]:
    """Class decorator: register a :class:`TFModel` subclass under ``name``.

    Parameters
    ----------
    name : str
        The TF part of a model id (``'hinge'``, ``'ma'``, ...); must be new.

    Returns
    -------
    callable
        The decorator; it sets ``cls.name`` and returns the class unchanged.
    """
    return _registrar(TF_MODELS, "TF", name)


def register_pf_model(name: str) -> Callable[[_T], _T]:
    """Class decorator: register a :class:`PFModel` subclass under ``name``.

    Parameters
    ----------
    name : str
        The PF part of a model id (``'hinge'``, ``'ma'``, ...); must be new.

    Returns
    -------
    callable
        The decorator; it sets ``cls.name`` and returns the class unchanged.
    """
    return _registrar(PF_MODELS, "PF", name)


def split_model_id(model_id: str) -> tuple[str, str]:
    """Split a model id into its registered TF and PF names.

    Parameters
    ----------
    model_id : str
        ``'<tf>-<pf>'``, e.g. ``'int-ma'``.

    Returns
    -------
    tf, pf : str
        E.g. ``('int', 'ma')``.

    Raises
    ------
    ValueError
        Not two parts, or a part is not a registered model (the message names the known ones).
    """
    parts = str(model_id).split("-")
    if len(parts) != 2 or parts[0] not in TF_MODELS or parts[1] not in PF_MODELS:
        raise ValueError(
            f"unknown model id {model_id!r}: expected '<tf>-<pf>' with tf in "
            f"{sorted(TF_MODELS)} and pf in {sorted(PF_MODELS)}"
        )
    return parts[0], parts[1]


def build_tf_model(name: str, data: CalibrationData, **options: Any) -> TFModel:
    """Calibrate the registered TF model ``name``.

    Parameters
    ----------
    name : str
        A key of ``TF_MODELS``.
    data : CalibrationData
        One subject's measured poses, ACS frames, landmarks and fitted axes (femur mesh frame, mm).
    **options
        Model settings passed to ``calibrate`` (e.g. ``moving_axis_offset``).

    Returns
    -------
    TFModel

    Raises
    ------
    ModelError
        The model cannot be calibrated on these data; it names ``data.subject``.
    """
    if name not in TF_MODELS:
        raise ValueError(f"unknown TF model {name!r}; known: {sorted(TF_MODELS)}")
    try:
        return TF_MODELS[name].calibrate(data, **options)
    except ModelError as err:
        raise (err if err.subject else err.with_subject(data.subject)) from None


def build_pf_model(name: str, data: CalibrationData, **options: Any) -> PFModel:
    """Calibrate the registered PF model ``name``.

    Parameters
    ----------
    name : str
        A key of ``PF_MODELS``.
    data : CalibrationData
        One subject's measured poses, ACS frames, landmarks and fitted axes (femur mesh frame, mm).
    **options
        Model settings passed to ``calibrate``.

    Returns
    -------
    PFModel

    Raises
    ------
    ModelError
        The model cannot be calibrated on these data; it names ``data.subject``.
    """
    if name not in PF_MODELS:
        raise ValueError(f"unknown PF model {name!r}; known: {sorted(PF_MODELS)}")
    try:
        return PF_MODELS[name].calibrate(data, **options)
    except ModelError as err:
        raise (err if err.subject else err.with_subject(data.subject)) from None


def build_model(model_id: str, data: CalibrationData, **options: Any) -> KneeModel:
    """Calibrate one ``<tf>-<pf>`` model.

    Parameters
    ----------
    model_id : str
        E.g. ``'ma-ma'``.
    data : CalibrationData
        One subject's measured poses, ACS frames, landmarks and fitted axes.
    **options
        Model settings passed to every ``calibrate`` (e.g. ``moving_axis_offset``).

    Returns
    -------
    KneeModel
        The calibrated TF and PF parts.
    """
    tf, pf = split_model_id(model_id)
    return KneeModel(build_tf_model(tf, data, **options), build_pf_model(pf, data, **options))


def build_models(
    model_ids: Iterable[str], data: CalibrationData, **options: Any
) -> dict[str, KneeModel]:
    """Calibrate several models, each TF and PF part once (shared between combinations).

    Parameters
    ----------
    model_ids : iterable of str
        ``'<tf>-<pf>'`` ids.
    data : CalibrationData
        One subject's calibration data.
    **options
        Model settings passed to every ``calibrate``.

    Returns
    -------
    dict of str to KneeModel
        By model id, in the order given. Any ModelError propagates.
    """
    ids = list(model_ids)
    pairs = [split_model_id(m) for m in ids]
    tfs = {tf: build_tf_model(tf, data, **options) for tf in dict.fromkeys(p[0] for p in pairs)}
    pfs = {pf: build_pf_model(pf, data, **options) for pf in dict.fromkeys(p[1] for p in pairs)}
    return {m: KneeModel(tfs[tf], pfs[pf]) for m, (tf, pf) in zip(ids, pairs, strict=True)}


def build_available_models(
    model_ids: Iterable[str], data: CalibrationData, **options: Any
) -> tuple[dict[str, KneeModel], dict[str, str]]:
    """Calibrate what can be calibrated: ``(models, undefined)``.

    A TF or PF part that cannot be calibrated (a :class:`ModelError`, e.g. a PF moving axis whose
    rigid tendon lies on another branch at the flexion pose than at extension) leaves only the
    models that use it undefined; ``undefined`` maps each such model id to the reason. Missing
    inputs (:class:`MissingCalibrationData`: a landmark, an axis) are raised at once, and so is
    the first error when no model can be calibrated: the inputs are at fault, not a model.

    Parameters
    ----------
    model_ids : iterable of str
        ``'<tf>-<pf>'`` ids.
    data : CalibrationData
        One subject's calibration data.
    **options
        Model settings passed to every ``calibrate``.

    Returns
    -------
    models : dict of str to KneeModel
        The calibrated models, in the order given.
    undefined : dict of str to str
        Model id -> why it could not be calibrated (``"TF <name>: ..."`` / ``"PF <name>: ..."``).
    """
    ids = list(model_ids)
    pairs = [split_model_id(m) for m in ids]
    parts: dict[tuple[str, str], Any] = {}
    errors: dict[tuple[str, str], ModelError] = {}
    for kind, build, names in (
        ("tf", build_tf_model, dict.fromkeys(p[0] for p in pairs)),
        ("pf", build_pf_model, dict.fromkeys(p[1] for p in pairs)),
    ):
        for name in names:
            try:
                parts[kind, name] = build(name, data, **options)
            except MissingCalibrationData:  # the inputs are incomplete: no model is at fault
                raise
            except ModelError as exc:
                errors[kind, name] = exc
    models, undefined = {}, {}
    for m, (tf, pf) in zip(ids, pairs, strict=True):
        if ("tf", tf) in parts and ("pf", pf) in parts:
            models[m] = KneeModel(parts["tf", tf], parts["pf", pf])
        else:
            undefined[m] = "; ".join(
                f"{kind.upper()} {name}: {errors[kind, name]}"
                for kind, name in (("tf", tf), ("pf", pf))
                if (kind, name) in errors
            )
    if not models and errors:
        raise next(iter(errors.values()))
    return models, undefined


def model_from_dict(d: dict[str, Any]) -> TFModel | PFModel:
    """Rebuild a TF or PF model from its ``to_dict()`` (models.json entry).

    Parameters
    ----------
    d : dict
        ``{"kind": "tf" | "pf", "name": str, "params": dict}``.

    Returns
    -------
    TFModel or PFModel

    Raises
    ------
    ValueError
        Unknown kind or name.
    """
    registry: dict[str, Any] = {"tf": TF_MODELS, "pf": PF_MODELS}.get(d.get("kind", ""), {})
    if d.get("name") not in registry:
        raise ValueError(
            f"models.json entry names an unknown model: {d.get('kind')}/{d.get('name')}"
        )
    return registry[d["name"]].from_params(d["params"])


def leave_one_out_model_ids(model_ids: Iterable[str]) -> list[str]:
    """The ids among ``model_ids`` evaluated leave-one-pose-out.

    A model is, when its TF or PF part is calibrated on the evaluation poses too
    (``uses_evaluation_poses``; :mod:`kneepipe.models.loo`).

    Parameters
    ----------
    model_ids : iterable of str
        ``'<tf>-<pf>'`` ids; unknown ids are skipped.

    Returns
    -------
    list of str
        In the order given.
    """
    out = []
    for m in model_ids:
        tf, _, pf = str(m).partition("-")
        classes = (TF_MODELS.get(tf), PF_MODELS.get(pf))
        if any(c is not None and c.uses_evaluation_poses for c in classes):
            out.append(str(m))
    return out


# Register the paper's models (import after the registry exists).
from .coupled import TFCoupledTranslation  # noqa: E402
from .fourbar import TFFourBar, TFFourBarLeaveOneOut  # noqa: E402
from .helical import (  # noqa: E402
    PFHelicalHinge,
    PFSlidingHelicalHinge,
    TFHelicalHinge,
    TFMeanHelicalHinge,
    TFSaraHinge,
    TFSlidingHelicalHinge,
)
from .multipose import PFMovingAxisAllPoses  # noqa: E402
from .pf import PFHinge, PFMovingAxis  # noqa: E402
from .tf import TFHinge, TFInterpolated, TFMovingAxis  # noqa: E402

register_tf_model("hinge")(TFHinge)
register_tf_model("ma")(TFMovingAxis)
register_tf_model("int")(TFInterpolated)
register_pf_model("hinge")(PFHinge)
register_pf_model("ma")(PFMovingAxis)

# Issue 21 models (not in the default models.ids; docs/method.md "More knee models").
register_tf_model("fha")(TFHelicalHinge)
register_tf_model("fhas")(TFSlidingHelicalHinge)
register_tf_model("mfha")(TFMeanHelicalHinge)
register_tf_model("sara")(TFSaraHinge)
register_tf_model("delp")(TFCoupledTranslation)
register_tf_model("fourbar")(TFFourBarLeaveOneOut)
register_pf_model("fha")(PFHelicalHinge)
register_pf_model("fhas")(PFSlidingHelicalHinge)
register_pf_model("ma5")(PFMovingAxisAllPoses)

__all__ = [
    "PF_MODELS",
    "TF_MODELS",
    "CalibrationData",
    "KneeModel",
    "MissingCalibrationData",
    "ModelError",
    "NoTendonRootError",
    "PFHelicalHinge",
    "PFHinge",
    "PFModel",
    "PFMovingAxis",
    "PFMovingAxisAllPoses",
    "PFSlidingHelicalHinge",
    "TFCoupledTranslation",
    "TFFlexionUnreachable",
    "TFFourBar",
    "TFFourBarLeaveOneOut",
    "TFHelicalHinge",
    "TFHinge",
    "TFInterpolated",
    "TFMeanHelicalHinge",
    "TFModel",
    "TFMovingAxis",
    "TFSaraHinge",
    "TFSlidingHelicalHinge",
    "build_available_models",
    "build_model",
    "build_models",
    "leave_one_out_model_ids",
    "model_from_dict",
    "register_pf_model",
    "register_tf_model",
    "split_model_id",
]
