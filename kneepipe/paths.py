"""Every file name of kneepipe's input layout and output contract. Nothing else builds a path.

Input layout (one folder per subject under ``subjects.root``; ``kneepipe synth`` writes it)::

    <root>/<subject>/
        subject.yaml                      optional: {side: right|left}
        mri/<bone>.stl|.ply|.obj|.off     bone surfaces, MRI frame, mm   (bone: femur tibia patella)
        mri/labels.nii.gz|.nii|.nrrd      or one label volume (import.label_map gives the labels)
        landmarks.json|.csv|.fcsv|.mrk.json   optional anatomical landmarks (MRI frame, mm)
        eos/<pose>/<view>_<bone>.json|.csv|.png|.tif   traced outline or mask, per pose and view
        eos/<pose>/<view>.dcm             optional EOS DICOM: pixel spacing, distances, the image
        eos/<pose>/<view>.tif|.tiff       or the image as TIFF (kneepipe.io.radiograph)
        eos/<pose>/<view>_image.json      optional pixel grid of the image (pixel_mm, c0, r0)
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
    export/opensim/<subject>/<subject>_<model>.osim, <bone>.stl, export.json   (kneepipe export)
    export/opensim/<subject>/<subject>_<model>_in_<generic>.osim            (kneepipe export --into)
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

from .config import BONES, VIEWS, StudyConfig
from .stages import STAGE_ORDER

MESH_SUFFIXES = (".stl", ".ply", ".obj", ".off")
RADIOGRAPH_SUFFIXES = (".dcm", ".tif", ".tiff")
VOLUME_NAMES = ("labels.nii.gz", "labels.nii", "labels.nrrd")
LANDMARK_NAMES = ("landmarks.json", "landmarks.mrk.json", "landmarks.fcsv", "landmarks.csv")
OUTLINE_SUFFIXES = (".json", ".csv", ".png", ".tif", ".tiff")


#: Words that mark a mesh as something other than the bone (cartilage, a subchondral patch).
NOT_BONE_WORDS = ("cartilage", "cart", "subchondral", "menisc", "ligament", "tendon")


def _split_suffix(name: str, suffixes: tuple[str, ...]) -> tuple[str, str] | None:
    low = name.lower()
    for sfx in sorted(suffixes, key=len, reverse=True):
        if low.endswith(sfx):
            return low[: -len(sfx)], sfx
    return None


def find_named_file(
    folder: Path, stem: str, suffixes: tuple[str, ...], *, what: str, prefixed: bool = True
) -> Path | None:
    """The one file in ``folder`` named ``<stem><suffix>``, matched without regard to case.

    With ``prefixed`` a name may also continue after the stem with ``_``, ``-``, ``.``, a space
    or a digit (``femur_bone.stl``, ``Tibia_001.ply``, ``femur-left.obj``), unless it names
    something that is not the bone (:data:`NOT_BONE_WORDS`, e.g. ``femur_cartilage.stl``). An
    exact name wins over prefixed ones; between the suffixes, the order of ``suffixes``.

    Parameters
    ----------
    folder : Path
        The folder to look in (a missing folder gives None).
    stem : str
        The name without suffix, e.g. ``"femur"``.
    suffixes : tuple of str
        Accepted suffixes in order of preference, e.g. ``(".stl", ".ply")``.
    what : str
        What the file is, for the error.
    prefixed : bool
        Also accept names that continue after the stem.

    Returns
    -------
    Path or None
        The file, or None when none matches.

    Raises
    ------
    InputError
        Two or more files match equally well (name both and ask to keep one).
    """
    if not folder.is_dir():
        return None
    exact, loose = [], []
    for p in sorted(folder.iterdir()):
        parts = _split_suffix(p.name, suffixes) if p.is_file() else None
        if parts is None:
            continue
        name, sfx = parts
        if name == stem.lower():
            exact.append((suffixes.index(sfx), p))
        elif (
            prefixed
            and name.startswith(stem.lower())
            and (name[len(stem)] in "_-. " or name[len(stem)].isdigit())
            and not any(w in name for w in NOT_BONE_WORDS)
        ):
            loose.append(p)
    if exact:
        return min(exact)[1]
    if len(loose) > 1:
        from .errors import InputError

        raise InputError(
            folder,
            f"{len(loose)} files could be the {what}: {', '.join(p.name for p in loose)}",
            f"keep one, or rename it {stem}{suffixes[0]}",
        )
    return loose[0] if loose else None


def close_names(
    folder: Path, stem: str, suffixes: tuple[str, ...], taken: Iterable[str] = ()
) -> list[str]:
    """Names of files in ``folder`` with one of ``suffixes`` whose stem is close to ``stem``
    (leaving out stems in ``taken``: files that are already something else's).

    Parameters
    ----------
    folder : Path
        The folder to look in (a missing folder gives an empty list).
    stem : str
        The expected name without suffix.
    suffixes : tuple of str
        Accepted suffixes.
    taken : iterable of str
        Stems to leave out.

    Returns
    -------
    list of str
        Up to three file names, closest first (``difflib`` ratio at least 0.6).
    """
    import difflib

    if not folder.is_dir():
        return []
    names = {}
    for p in sorted(folder.iterdir()):
        parts = _split_suffix(p.name, suffixes) if p.is_file() else None
        if parts is not None and parts[0] not in set(taken):
            names.setdefault(parts[0], p.name)
    return [names[n] for n in difflib.get_close_matches(stem.lower(), list(names), n=3, cutoff=0.6)]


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
        """The canonical names of a bone's mesh file (``mri/<bone>.stl`` ...)."""
        return [self.mri_dir / f"{bone}{sfx}" for sfx in MESH_SUFFIXES]

    def mesh(self, bone: str) -> Path | None:
        """The bone's mesh file, or None: see :func:`find_named_file` (``Femur.STL``,
        ``femur_bone.stl`` and ``Tibia_001.ply`` are found; cartilage meshes are not bones).

        Raises
        ------
        InputError
            Two files could be the bone's mesh.
        """
        return find_named_file(self.mri_dir, bone, MESH_SUFFIXES, what=f"{bone} mesh")

    def mesh_suggestions(self, bone: str) -> list[str]:
        """Mesh files in ``mri/`` whose names are close to the bone's (for did-you-mean)."""
        return close_names(self.mri_dir, bone, MESH_SUFFIXES, taken=BONES)

    def label_volume(self) -> Path | None:
        """``mri/labels.nii.gz|.nii|.nrrd``, else the one 3D Slicer ``mri/*.seg.nrrd``, or None."""
        named = next((self.mri_dir / n for n in VOLUME_NAMES if (self.mri_dir / n).is_file()), None)
        if named is not None or not self.mri_dir.is_dir():
            return named
        slicer = sorted(p for p in self.mri_dir.iterdir() if p.name.lower().endswith(".seg.nrrd"))
        if len(slicer) > 1:
            from .errors import InputError

            raise InputError(
                self.mri_dir,
                f"{len(slicer)} 3D Slicer segmentations: {', '.join(p.name for p in slicer)}",
                "keep one, or name the one to use labels.nrrd",
            )
        return slicer[0] if slicer else None

    def landmarks(self) -> Path | None:
        return next((self.folder / n for n in LANDMARK_NAMES if (self.folder / n).is_file()), None)

    def outline_candidates(self, pose: str, view: str, bone: str) -> list[Path]:
        """The canonical names of one outline file (``eos/<pose>/<view>_<bone>.json`` ...)."""
        return [self.eos_dir / pose / f"{view}_{bone}{sfx}" for sfx in OUTLINE_SUFFIXES]

    def outline(self, pose: str, view: str, bone: str) -> Path | None:
        """The outline file of one pose, view and bone, or None (case-insensitive names;
        :func:`find_named_file`)."""
        return find_named_file(
            self.eos_dir / pose,
            f"{view}_{bone}",
            OUTLINE_SUFFIXES,
            what=f"{view} {bone} outline",
            prefixed=False,
        )

    def outline_suggestions(self, pose: str, view: str, bone: str) -> list[str]:
        """Outline files of the pose whose names are close to ``<view>_<bone>``."""
        taken = [f"{v}_{b}" for v in VIEWS for b in BONES]
        return close_names(self.eos_dir / pose, f"{view}_{bone}", OUTLINE_SUFFIXES, taken=taken)

    def eos_dicom(self, pose: str, view: str) -> Path:
        """Optional EOS DICOM image of one view: ``eos/<pose>/<view>.dcm`` (geometry only)."""
        return self.eos_dir / pose / f"{view}.dcm"

    def eos_radiograph(self, pose: str, view: str) -> Path | None:
        """The view's radiograph, ``eos/<pose>/<view>.dcm`` (first) or ``.tif``/``.tiff``;
        None when there is none (:mod:`kneepipe.io.radiograph`)."""
        for suffix in RADIOGRAPH_SUFFIXES:
            path = self.eos_dir / pose / f"{view}{suffix}"
            if path.is_file():
                return path
        return None

    def eos_radiograph_grid(self, pose: str, view: str) -> Path:
        """Optional ``{pixel_mm, c0, r0}`` of the view's radiograph."""
        return self.eos_dir / pose / f"{view}_image.json"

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
        if stage not in STAGE_ORDER:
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

    def prediction_checks(self, subject: str) -> Path:
        return self.output / "predict" / subject / "checks.json"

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

    # ---- export (``kneepipe export``, not a stage of ``run``) ----------------------------------
    def export_dir(self, fmt: str, subject: str) -> Path:
        """``export/<fmt>/<subject>/``: one subject's exported models and their meshes."""
        return self.output / "export" / fmt / subject

    def export_model(self, fmt: str, subject: str, model_id: str, suffix: str) -> Path:
        """``export/<fmt>/<subject>/<subject>_<model>.<suffix>`` (e.g. ``S01_ma-ma.osim``)."""
        return self.export_dir(fmt, subject) / f"{subject}_{model_id}.{suffix.lstrip('.')}"

    def export_into_model(self, fmt: str, subject: str, model_id: str, generic: Path) -> Path:
        """``export/<fmt>/<subject>/<subject>_<model>_in_<generic stem>.osim``: the subject's knee
        in a generic full-body model (``kneepipe export --into``)."""
        return self.export_dir(fmt, subject) / f"{subject}_{model_id}_in_{Path(generic).stem}.osim"

    def export_mesh(self, fmt: str, subject: str, bone: str) -> Path:
        """``export/<fmt>/<subject>/<bone>.stl``: the bone's display mesh (metres), beside the
        models that reference it by its bare name."""
        if bone not in BONES:
            raise ValueError(f"unknown bone {bone!r}")
        return self.export_dir(fmt, subject) / f"{bone}.stl"

    def export_report(self, fmt: str, subject: str) -> Path:
        """``export/<fmt>/<subject>/export.json``: what was exported, knots, ranges, gaps."""
        return self.export_dir(fmt, subject) / "export.json"


def evaluation_file(folder: Path, name: str) -> Path:
    """``<folder>/<name>.csv`` for the evaluate stage's tables (rmse, mean_diff, ...).

    Parameters
    ----------
    folder : Path
        The evaluate folder.
    name : str
        Table name.

    Returns
    -------
    Path
        ``<folder>/<name>.csv``.
    """
    return Path(folder) / f"{name}.csv"


def report_file(folder: Path, name: str, suffix: str) -> Path:
    """``<folder>/<name>.<suffix>`` for report tables and figures.

    Parameters
    ----------
    folder : Path
        The report folder.
    name : str
        Table or figure name.
    suffix : str
        File suffix, with or without the dot.

    Returns
    -------
    Path
        ``<folder>/<name>.<suffix>``.
    """
    return Path(folder) / f"{name}.{suffix.lstrip('.')}"
