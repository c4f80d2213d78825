"""Anatomical frames and joint coordinate systems (pure, vectorised; no file I/O).

* :mod:`kneepipe.kinematics.landmark_names`: canonical landmark names and patches;
  :mod:`kneepipe.kinematics.landmarks`: automatic estimates.
* :mod:`kneepipe.kinematics.acs`: femur / patella / tibia anatomical frames, side checks, and the
  left-to-right mirroring.
* :mod:`kneepipe.kinematics.jcs`: PF (paper Fig. 1) and TF (Grood & Suntay) six-measure kinematics,
  forward and inverse; the PF translations in the JCS reading (default) or in femur ACS axes
  (``translations="femur"``, :data:`PF_TRANSLATIONS`).

Conventions: DESIGN.md "Conventions"; every sign is written out in :mod:`kneepipe.kinematics.jcs`.
"""

from kneepipe.kinematics.acs import (
    MAX_ML_TILT_DEG,
    MIN_SEPARATION_MM,
    MIRROR_AXIS,
    acs_from_landmarks,
    check_patella_side,
    femur_acs,
    is_patella_side_consistent,
    mirror_landmarks,
    mirror_points,
    mirror_pose,
    patella_acs,
    tibia_acs,
)
from kneepipe.kinematics.jcs import (
    GIMBAL_COS_TOL,
    PF_MEASURES,
    PF_TRANSLATIONS,
    TF_MEASURES,
    cardan_zxy_from_matrix,
    jcs_from_relative_acs,
    jcs_translations,
    matrix_from_cardan_zxy,
    pf_measures_from_poses,
    pose_from_pf_measures,
    pose_from_tf_measures,
    relative_acs_from_jcs,
    tf_measures_from_poses,
)
from kneepipe.kinematics.landmark_names import LANDMARKS, landmark_point
from kneepipe.kinematics.landmarks import estimate_landmarks

__all__ = [
    "GIMBAL_COS_TOL",
    "LANDMARKS",
    "MAX_ML_TILT_DEG",
    "MIN_SEPARATION_MM",
    "MIRROR_AXIS",
    "PF_MEASURES",
    "PF_TRANSLATIONS",
    "TF_MEASURES",
    "acs_from_landmarks",
    "cardan_zxy_from_matrix",
    "check_patella_side",
    "estimate_landmarks",
    "femur_acs",
    "is_patella_side_consistent",
    "jcs_from_relative_acs",
    "jcs_translations",
    "landmark_point",
    "matrix_from_cardan_zxy",
    "mirror_landmarks",
    "mirror_points",
    "mirror_pose",
    "patella_acs",
    "pf_measures_from_poses",
    "pose_from_pf_measures",
    "pose_from_tf_measures",
    "relative_acs_from_jcs",
    "tf_measures_from_poses",
    "tibia_acs",
]
