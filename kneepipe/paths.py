"""Every file name of kneepipe's input layout and output contract. Nothing else builds a path.

Input layout (one folder per subject under ``subjects.root``; ``kneepipe synth`` writes it)::

    <root>/<subject>/
        subject.yaml                      optional: {side: right|left}
        mri/<bone>.stl|.ply|.obj|.off     bone surfaces, MRI frame, mm   (bone: femur tibia patella)
        mri/labels.nii.gz|.nii|.nrrd      or one label volume (import.label_map gives the labels)
        landmarks.json|.csv|.fcsv|.mrk.json   optional anatomical landmarks (MRI frame, mm)
        eos/<pose>/<view>_<bone>.json|.csv|.png|.tif   traced outline or mask, per pose and view
        eos/<pose>/<view>.dcm             optional EOS DICOM: pixel spacing and distances only
        init/<pose>.json                  optional initial poses for registration
        truth/                            ground truth of synthetic subjects: NEVER read by a stage

Output layout (under ``output``)::

    manifest.json
    import/<subject>/<bone>.ply, outlines.json, landmarks.json, import_report.json
    register/<subject>/<pose>.json, register/<subject>/qc/<pose>_<view>.png, register/summary.csv
    trochlea/<subject>/fits.json, selections.json, qc.png
    calibrate/<subject>/models.json
    predict/<subject>/kinematics.csv, predict/kinematics.csv, predict/curves.csv
    evaluate/rmse.csv mean_diff.csv predictive.csv normality.csv anova.csv posthoc.csv ...
    report/table1.{csv,md,tex} ... supp_table9.*, figure3.{png,svg}
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from .config import BONES, VIEWS, StudyConfig

MESH_SUFFIXES = (".stl", ".ply", ".obj", ".off")
VOLUME_NAMES = ("labels.nii.gz", "labels.nii", "labels.nrrd")
LANDMARK_NAMES = ("landmarks.json", "landmarks.mrk.json", "landmarks.fcsv", "landmarks.csv")
OUTLINE_SUFFIXES = (".json", ".csv", ".png", ".tif", ".tiff")
STAGE_NAMES = ("import", "register", "trochlea", "calibrate", "predict", "evaluate", "report")


@dataclass(frozen=True)
class SubjectInputs:
    """Paths of one subject's input folder (the files may or may not exist)."""

    folder: Path

    @property
    def subject_yaml(self) -> Path:
        return self.folder / "subject.yaml"

    @property
    def mri_dir(self) -> Path:
        return self.folder / "mri"

    @property
    def eos_dir(self) -> Path:
        return self.folder / "eos"

    @property
    def truth_dir(self) -> Path:
        return self.folder / "truth"

    def mesh_candidates(self, bone: str) -> list[Path]:
        return [self.mri_dir / f"{bone}{sfx}" for sfx in MESH_SUFFIXES]

    def mesh(self, bone: str) -> Path | None:
        """The first existing mesh file of ``bone``, or None."""
        return next((p for p in self.mesh_candidates(bone) if p.is_file()), None)

    def label_volume(self) -> Path | None:
        return next((self.mri_dir / n for n in VOLUME_NAMES if (self.mri_dir / n).is_file()), None)

    def landmarks(self) -> Path | None:
        return next((self.folder / n for n in LANDMARK_NAMES if (self.folder / n).is_file()), None)

    def outline_candidates(self, pose: str, view: str, bone: str) -> list[Path]:
        return [self.eos_dir / pose / f"{view}_{bone}{sfx}" for sfx in OUTLINE_SUFFIXES]

    def outline(self, pose: str, view: str, bone: str) -> Path | None:
        return next((p for p in self.outline_candidates(pose, view, bone) if p.is_file()), None)

    def eos_dicom(self, pose: str, view: str) -> Path:
        """Optional EOS DICOM image of one view: ``eos/<pose>/<view>.dcm`` (geometry only)."""
        return self.eos_dir / pose / f"{view}.dcm"

    def mask_sidecar(self, pose: str, view: str, bone: str) -> Path:
        """Optional ``{pixel_mm, c0, r0}`` beside a mask image (kneepipe.io.outlines)."""
        return self.eos_dir / pose / f"{view}_{bone}.mask.json"

    def init_pose(self, pose: str) -> Path:
        return self.folder / "init" / f"{pose}.json"

    def all_files(self) -> list[Path]:
        """Every input file of the subject except truth/ (for input hashing)."""
        files = [p for p in sorted(self.folder.rglob("*")) if p.is_file()]
        return [p for p in files if self.truth_dir not in p.parents and not p.name.startswith(".")]


@dataclass(frozen=True)
class StudyPaths:
    """All paths of one study: ``StudyPaths.from_config(cfg)``."""

    subjects_root: Path
    output: Path

    @classmethod
    def from_config(cls, cfg: StudyConfig) -> StudyPaths:
        return cls(subjects_root=cfg.subjects.root, output=cfg.output)

    # ---- inputs --------------------------------------------------------------------------
    def inputs(self, subject: str) -> SubjectInputs:
        return SubjectInputs(self.subjects_root / subject)

    # ---- study-level ---------------------------------------------------------------------
    @property
    def manifest(self) -> Path:
        return self.output / "manifest.json"

    @property
    def excluded_subjects(self) -> Path:
        """Subjects left out of the study-level units by ``kneepipe run``, with the reason."""
        return self.output / "excluded_subjects.json"

    def stage_dir(self, stage: str) -> Path:
        if stage not in STAGE_NAMES:
            raise ValueError(f"unknown stage {stage!r}")
        return self.output / stage

    # ---- import --------------------------------------------------------------------------
    def import_dir(self, subject: str) -> Path:
        return self.output / "import" / subject

    def canonical_mesh(self, subject: str, bone: str) -> Path:
        if bone not in BONES:
            raise ValueError(f"unknown bone {bone!r}")
        return self.import_dir(subject) / f"{bone}.ply"

    def canonical_outlines(self, subject: str) -> Path:
        return self.import_dir(subject) / "outlines.json"

    def canonical_landmarks(self, subject: str) -> Path:
        return self.import_dir(subject) / "landmarks.json"

    def import_report(self, subject: str) -> Path:
        return self.import_dir(subject) / "import_report.json"

    # ---- register ------------------------------------------------------------------------
    def register_dir(self, subject: str) -> Path:
        return self.output / "register" / subject

    def registered_pose(self, subject: str, pose: str) -> Path:
        return self.register_dir(subject) / f"{pose}.json"

    def register_qc(self, subject: str, pose: str, view: str) -> Path:
        if view not in VIEWS:
            raise ValueError(f"unknown view {view!r}")
        return self.register_dir(subject) / "qc" / f"{pose}_{view}.png"

    @property
    def register_summary(self) -> Path:
        return self.output / "register" / "summary.csv"

    # ---- trochlea ------------------------------------------------------------------------
    def trochlea_dir(self, subject: str) -> Path:
        return self.output / "trochlea" / subject

    def trochlea_fits(self, subject: str) -> Path:
        return self.trochlea_dir(subject) / "fits.json"

    def trochlea_selections(self, subject: str) -> Path:
        return self.trochlea_dir(subject) / "selections.json"

    def trochlea_qc(self, subject: str) -> Path:
        return self.trochlea_dir(subject) / "qc.png"

    # ---- calibrate / predict ---------------------------------------------------------------
    def models_file(self, subject: str) -> Path:
        return self.output / "calibrate" / subject / "models.json"

    def subject_kinematics(self, subject: str) -> Path:
        return self.output / "predict" / subject / "kinematics.csv"

    def subject_curves(self, subject: str) -> Path:
        return self.output / "predict" / subject / "curves.csv"

    @property
    def kinematics(self) -> Path:
        return self.output / "predict" / "kinematics.csv"

    @property
    def curves(self) -> Path:
        return self.output / "predict" / "curves.csv"

    # ---- evaluate / report -------------------------------------------------------------------
    @property
    def evaluate_dir(self) -> Path:
        return self.output / "evaluate"

    @property
    def report_dir(self) -> Path:
        return self.output / "report"


def evaluation_file(folder: Path, name: str) -> Path:
    """``<folder>/<name>.csv`` for the evaluate stage's tables (rmse, mean_diff, ...)."""
    return Path(folder) / f"{name}.csv"


def report_file(folder: Path, name: str, suffix: str) -> Path:
    """``<folder>/<name>.<suffix>`` for report tables and figures."""
    return Path(folder) / f"{name}.{suffix.lstrip('.')}"
