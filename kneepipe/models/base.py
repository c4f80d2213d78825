"""Interfaces of the knee joint models: calibration data, TF and PF model ABCs, errors.

Frames and units (DESIGN.md Conventions): every pose here is RELATIVE, in the femur mesh frame,
mm: ``T_femur_tibia = inv(T_world_femur) @ T_world_tibia`` and ``T_femur_patella`` likewise.
TF flexion is the Grood & Suntay JCS flexion (deg, positive in knee flexion) of the tibia ACS in
the femur ACS; models are driven by it (the subject's MEASURED flexion at each pose).

A new model type (contact-path or four-bar TF, functional helical-axis hinge, sliding knee, ...)
subclasses :class:`TFModel` or :class:`PFModel`, implements ``calibrate``, ``pose``,
``params`` / ``from_params``, and registers itself with
:func:`kneepipe.models.register_tf_model` / :func:`~kneepipe.models.register_pf_model`. The stages
never name a model class.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from typing import Any, ClassVar

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ..errors import KneepipeError
from ..geometry.transforms import check_transform

FloatArray = NDArray[np.float64]


# --------------------------------------------------------------------------------------------
# Errors
# --------------------------------------------------------------------------------------------
class ModelError(KneepipeError, ValueError):
    """A model cannot be calibrated or evaluated from the data given (names the subject)."""

    def __init__(self, message: str, subject: str = "") -> None:
        self.message = message
        self.subject = subject
        super().__init__(f"{subject}: {message}" if subject else message)

    def with_subject(self, subject: str) -> ModelError:
        """The same error with the subject named (stages call this)."""
        return type(self)(self.message, subject)


class MissingCalibrationData(ModelError):
    """A model needs an input (landmark, fitted axis, pose) that is absent."""


class NoTendonRootError(ModelError):
    """The rigid patellar tendon cannot be closed at some TF flexions.

    Attributes
    ----------
    model : str
        PF model name.
    tf_flexion_deg : (m,) float
        The driving TF flexions (deg) without a root.
    """

    def __init__(
        self, model: str, tf_flexion_deg: ArrayLike, subject: str = "", detail: str = ""
    ) -> None:
        self.model = model
        self.tf_flexion_deg = np.atleast_1d(np.asarray(tf_flexion_deg, dtype=float))
        self.detail = detail
        shown = ", ".join(f"{v:.1f}" for v in self.tf_flexion_deg[:8])
        more = "" if self.tf_flexion_deg.size <= 8 else f" (+{self.tf_flexion_deg.size - 8} more)"
        msg = (
            f"PF model '{model}': the rigid patellar tendon has no closing position at TF flexion "
            f"{shown}{more} deg (the tendon-origin circle about the PF axis does not reach the "
            f"tendon-length sphere about the tuberosity){detail}. Check the tendon_origin and "
            "tuberosity landmarks and the trochlear axis fits."
        )
        super().__init__(msg, subject)

    def with_subject(self, subject: str) -> NoTendonRootError:
        return NoTendonRootError(self.model, self.tf_flexion_deg, subject, self.detail)


class TFFlexionUnreachable(ModelError):
    """A TF joint axis cannot produce the requested JCS flexion (axis far from femoral ML)."""


# --------------------------------------------------------------------------------------------
# Calibration data
# --------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class CalibrationData:
    """Everything a model may be calibrated from, for one subject.

    Attributes
    ----------
    pose_names : tuple of str
        Active poses, in the order of the arrays below (e.g. EOS_0 ... EOS_90).
    tf_flexion_deg : (k,) float
        Measured TF JCS flexion of each pose (deg).
    T_femur_tibia, T_femur_patella : (k, 4, 4) float
        Measured relative poses, femur mesh frame, mm.
    extension_pose, flexion_pose : str
        The two calibration poses (lowest and highest nominal flexion among the calibration
        poses; EOS_0 and EOS_90 by default).
    T_femur_acs, T_tibia_acs, T_patella_acs : (4, 4) float
        Anatomical frames in their bone's mesh frame (DESIGN.md Conventions).
    landmarks : mapping bone -> name -> (3,) float
        Canonical landmarks, bone mesh frame, mm (docs/formats.md names).
    axes : mapping name -> (medial_centre (3,), lateral_centre (3,))
        Fitted axes from trochlea/fits.json, femur mesh frame, mm: 'hinge', 'efc', 'ffc',
        'tf_extension', 'tf_flexion' (any may be missing).
    subject : str
        Subject id (for error messages).
    """

    pose_names: tuple[str, ...]
    tf_flexion_deg: FloatArray
    T_femur_tibia: FloatArray
    T_femur_patella: FloatArray
    extension_pose: str
    flexion_pose: str
    T_femur_acs: FloatArray
    T_tibia_acs: FloatArray
    T_patella_acs: FloatArray
    landmarks: Mapping[str, Mapping[str, FloatArray]] = field(default_factory=dict)
    axes: Mapping[str, tuple[FloatArray, FloatArray]] = field(default_factory=dict)
    subject: str = ""

    def __post_init__(self) -> None:
        k = len(self.pose_names)
        th = np.asarray(self.tf_flexion_deg, dtype=float)
        if th.shape != (k,):
            raise ValueError(f"tf_flexion_deg must have shape ({k},), got {th.shape}")
        for name in ("T_femur_tibia", "T_femur_patella"):
            T = check_transform(getattr(self, name), name)
            if T.shape != (k, 4, 4):
                raise ValueError(f"{name} must have shape ({k}, 4, 4), got {T.shape}")
            object.__setattr__(self, name, T)
        for name in ("T_femur_acs", "T_tibia_acs", "T_patella_acs"):
            object.__setattr__(self, name, check_transform(getattr(self, name), name))
        object.__setattr__(self, "tf_flexion_deg", th)
        for p in (self.extension_pose, self.flexion_pose):
            if p not in self.pose_names:
                raise ValueError(f"calibration pose {p!r} is not among the poses {self.pose_names}")

    def index(self, pose: str) -> int:
        """Position of ``pose`` in the arrays."""
        return self.pose_names.index(pose)

    @property
    def evaluation_pose_names(self) -> tuple[str, ...]:
        """The poses other than the two calibration poses (the ones a model predicts)."""
        calibration = (self.extension_pose, self.flexion_pose)
        return tuple(p for p in self.pose_names if p not in calibration)

    def without_pose(self, pose: str) -> CalibrationData:
        """The same data with one evaluation pose removed (leave-one-pose-out calibration).

        Raises
        ------
        ValueError
            If ``pose`` is absent or is one of the two calibration poses.
        """
        if pose not in self.evaluation_pose_names:
            raise ValueError(
                f"cannot leave out pose {pose!r}: evaluation poses are {self.evaluation_pose_names}"
            )
        keep = [i for i, p in enumerate(self.pose_names) if p != pose]
        return replace(
            self,
            pose_names=tuple(self.pose_names[i] for i in keep),
            tf_flexion_deg=self.tf_flexion_deg[keep],
            T_femur_tibia=self.T_femur_tibia[keep],
            T_femur_patella=self.T_femur_patella[keep],
        )

    @property
    def i_ext(self) -> int:
        return self.index(self.extension_pose)

    @property
    def i_flex(self) -> int:
        return self.index(self.flexion_pose)

    def landmark(self, bone: str, name: str) -> FloatArray:
        """One landmark (3,), bone mesh frame, mm; MissingCalibrationData if absent."""
        try:
            p = np.asarray(self.landmarks[bone][name], dtype=float)
        except KeyError:
            raise MissingCalibrationData(
                f"landmark {bone}.{name} is missing (needed by the joint models); add it to the "
                "subject's landmarks file",
                self.subject,
            ) from None
        if p.ndim == 2:  # a patch: its mean is the landmark (docs/formats.md)
            p = p.mean(axis=0)
        return p.reshape(3)

    def axis(self, name: str, needed_by: str) -> tuple[FloatArray, FloatArray]:
        """Fitted axis ``name`` as (medial_centre, lateral_centre); a clear error if absent."""
        if name not in self.axes:
            raise MissingCalibrationData(
                f"trochlea fits.json has no axis '{name}' (needed by {needed_by}); re-run "
                f"`kneepipe trochlea` or drop models using {needed_by} from models.ids "
                f"(axes present: {sorted(self.axes) or 'none'})",
                self.subject,
            )
        m, lat = self.axes[name]
        return np.asarray(m, dtype=float).reshape(3), np.asarray(lat, dtype=float).reshape(3)


# --------------------------------------------------------------------------------------------
# Model interfaces
# --------------------------------------------------------------------------------------------
class _Model(ABC):
    name: ClassVar[str] = ""
    kind: ClassVar[str] = ""
    #: True for a model calibrated on evaluation poses too: it is then evaluated
    #: leave-one-pose-out (each evaluation pose predicted by :meth:`without_pose`).
    uses_evaluation_poses: ClassVar[bool] = False

    def held_out_poses(self) -> tuple[str, ...]:
        """Evaluation poses this model predicts leave-one-pose-out (``()`` for most models)."""
        return ()

    def without_pose(self, pose: str) -> _Model:
        """The model calibrated without ``pose`` (itself when it never used that pose)."""
        return self

    @classmethod
    @abstractmethod
    def calibrate(cls, data: CalibrationData, **options: Any) -> _Model:
        """Build the model from one subject's calibration data (options: model settings)."""

    @abstractmethod
    def params(self) -> dict[str, Any]:
        """JSON-able parameters (mm, deg; no radians in files)."""

    @classmethod
    @abstractmethod
    def from_params(cls, params: dict[str, Any]) -> _Model:
        """Inverse of :meth:`params`."""

    def to_dict(self) -> dict[str, Any]:
        """``{"kind": "tf"|"pf", "name": ..., "params": {...}}`` for models.json."""
        return {"kind": self.kind, "name": self.name, "params": self.params()}


class TFModel(_Model):
    """Tibiofemoral model: tibia pose in the femur mesh frame as a function of TF flexion."""

    kind = "tf"

    @abstractmethod
    def pose(self, tf_flexion_deg: ArrayLike) -> FloatArray:
        """Tibia poses for driving TF flexions.

        Parameters
        ----------
        tf_flexion_deg : (n,) float
            Driving TF JCS flexion (deg).

        Returns
        -------
        T_femur_tibia : (n, 4, 4) float
            Tibia mesh frame -> femur mesh frame, mm.
        """


class PFModel(_Model):
    """Patellofemoral model: patella pose given TF flexion and the tibia pose."""

    kind = "pf"

    @abstractmethod
    def pose(
        self, tf_flexion_deg: ArrayLike, T_femur_tibia: ArrayLike, *, on_no_root: str = "raise"
    ) -> FloatArray:
        """Patella poses.

        Parameters
        ----------
        tf_flexion_deg : (n,) float
            Driving TF JCS flexion (deg).
        T_femur_tibia : (n, 4, 4) float
            Tibia poses from the TF model (femur mesh frame, mm); the tendon insertion follows it.
        on_no_root : {'raise', 'nan'}, keyword-only
            Where the joint cannot be closed: raise (default) or return NaN poses there (curves).

        Returns
        -------
        T_femur_patella : (n, 4, 4) float
            Patella mesh frame -> femur mesh frame, mm.

        Raises
        ------
        NoTendonRootError
            Where the rigid tendon cannot be closed.
        """

    def tendon_length_mm(self, tf_flexion_deg: ArrayLike) -> FloatArray | None:
        """Tendon length (n,) mm the model imposes, or None for models without a rigid tendon."""
        return None


@dataclass(frozen=True)
class KneeModel:
    """One paper model ``<tf>-<pf>``: a TF model and a PF model evaluated in series."""

    tf: TFModel
    pf: PFModel

    @property
    def model_id(self) -> str:
        return f"{self.tf.name}-{self.pf.name}"

    def pose(self, tf_flexion_deg: ArrayLike) -> tuple[FloatArray, FloatArray]:
        """``(T_femur_tibia, T_femur_patella)``, each (n, 4, 4), femur mesh frame, mm."""
        T_femur_tibia = self.tf.pose(tf_flexion_deg)
        return T_femur_tibia, self.pf.pose(tf_flexion_deg, T_femur_tibia)

    def held_out_poses(self) -> tuple[str, ...]:
        """Poses at which the TF or the PF part is evaluated leave-one-pose-out."""
        return tuple(dict.fromkeys((*self.tf.held_out_poses(), *self.pf.held_out_poses())))

    def without_pose(self, pose: str) -> KneeModel:
        """Both parts calibrated without ``pose`` (the leave-one-pose-out prediction there)."""
        tf, pf = self.tf.without_pose(pose), self.pf.without_pose(pose)
        if not isinstance(tf, TFModel) or not isinstance(pf, PFModel):
            raise TypeError("without_pose must return a model of the same kind")
        return KneeModel(tf, pf)
