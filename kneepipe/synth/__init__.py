"""Synthetic lunge cohort with ground truth (issue 4): the test bed of every other stage.

:func:`generate_cohort` writes, under ``OUT``::

    OUT/study.yaml                       a valid study config (subjects root OUT/subjects,
                                         output OUT/output, imaging as generated)
    OUT/truth/kinematics.csv             all subjects' truth rows (tidy), cohort.json (settings)
    OUT/subjects/<S01>/                  the INPUT layout of kneepipe.paths (import reads this)
        subject.yaml                     {side: right}
        mri/femur.stl, tibia.stl, patella.stl
                                         binary STL, mm, one subject-specific MRI frame (all
                                         three bones in their supine MRI pose, knee near full
                                         extension); the femur is a DISTAL segment (~155 mm)
                                         and the tibia a PROXIMAL one (~150 mm)
        landmarks.json                   docs/formats.md schema, MRI frame: femur medial/lateral
                                         epicondyle + hip_centre (the mesh is distal only, so
                                         the hip centre is given as a landmark, as the issue
                                         allows), patella superior/inferior/medial/lateral/
                                         tendon_origin, tibia medial/lateral condyle,
                                         ankle_centre (distal shaft-axis point), tuberosity
        eos/<pose>/<view>_<bone>.json    traced outlines (docs/formats.md outline JSON), detector
                                         mm at the isocentre plane; optional .png masks
        truth/                           NEVER read by a stage: poses.json, landmarks.json,
                                         kinematics.csv, trochlea.json, noise.json,
                                         generation.json

Generation of one subject (:func:`generate_subject`)
    1. shape (:func:`kneepipe.synth.anatomy.sample_shape`) and pre-seating kinematics
       (:func:`kneepipe.synth.kinematics.sample_kinematics`);
    2. femur and patella meshes (canonical frames), landmarks, ACS via
       :func:`kneepipe.kinematics.acs.acs_from_landmarks`;
    3. seating at EOS_0..EOS_90 and the MRI pose: the tibia is slid along its long axis to the
       sampled TF gap, the patella along the femoral AP axis (``ap``) to the sampled PF gap
       (bisection on python-fcl minimum distances; see :mod:`kneepipe.synth.kinematics`);
    4. the patellar tendon: the tibial tuberosity is drawn inside an anatomical box
       (:func:`kneepipe.synth.anatomy.sample_tuberosity`); the EOS_0 patella as sampled fixes
       the tendon length, and at every other pose the patella's ``si`` is solved so that the
       tendon has that length times a small sampled strain (1-4 mm range within a subject;
       :func:`kneepipe.synth.kinematics.sample_tendon_strain`); the lengths are recorded in
       generation.json; every gap is then re-checked on the final meshes: a violation raises
       RuntimeError naming subject and pose;
    5. lunge placement in the EOS cabin, outlines, segmentation error
       (:mod:`kneepipe.synth.imaging`), files.

If a draw is infeasible (a gap or tendon search fails, or the patella would touch the tibia),
the subject is redrawn from the same random stream (at most 20 attempts, recorded as
``attempts``; about 40 % of draws are infeasible once the tendon is a constraint).

Determinism: one ``numpy.random.SeedSequence(seed)`` spawns a child per subject; files are
written with fixed headers, fixed float formatting and fixed key order, so the same seed gives
byte-identical files.
"""

from . import anatomy, imaging, kinematics, truth
from .cohort import (
    BONES,
    MAX_ATTEMPTS,
    SOURCE_DETECTOR_MM,
    SOURCE_ISOCENTRE_MM,
    VIEWS,
    generate_cohort,
    generate_subject,
    render_subject_picture,
    sample_seated_pf,
    stl_bytes,
    study_yaml_text,
)
from .imaging import NoiseModel

__all__ = [
    "BONES",
    "MAX_ATTEMPTS",
    "SOURCE_DETECTOR_MM",
    "SOURCE_ISOCENTRE_MM",
    "VIEWS",
    "NoiseModel",
    "anatomy",
    "generate_cohort",
    "generate_subject",
    "imaging",
    "kinematics",
    "render_subject_picture",
    "sample_seated_pf",
    "stl_bytes",
    "study_yaml_text",
    "truth",
]
