"""A synthetic, physiological calibration subject for tests, benchmarks and examples.

Not the cohort generator (``kneepipe synth``): this builds one :class:`CalibrationData` directly,
with random mesh frames (so no code may confuse mesh frame and ACS), smooth TF and PF kinematics
given as Grood & Suntay measures (trends of Dzialo et al. 2019 Supplementary Table 2: patella
about 50 mm anterior and +10 deg PF flexion at 0 deg, about -47 deg at 90 deg), measured TF
flexions a few degrees off the nominal ones, landmarks and fitted axes near their anatomical
places (femur ACS: x anterior, y superior, z lateral; mm).
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from ..geometry.transforms import apply_transform, make_transform
from ..kinematics.jcs import pose_from_pf_measures, pose_from_tf_measures
from .base import CalibrationData, FloatArray

NOMINAL_POSES = {"EOS_0": 0.0, "EOS_20": 20.0, "EOS_45": 45.0, "EOS_60": 60.0, "EOS_90": 90.0}


def _random_frame(rng: np.random.Generator, spread_mm: float = 80.0) -> FloatArray:
    R = Rotation.random(random_state=rng).as_matrix()
    return make_transform(R, rng.uniform(-spread_mm, spread_mm, 3))


def truth_tf_measures(tf_flexion_deg: FloatArray, rng_offsets: FloatArray) -> FloatArray:
    """TF measures of the synthetic truth (screw-home, roll-back).

    Parameters
    ----------
    tf_flexion_deg : (n,) float
        TF flexion (deg).
    rng_offsets : (5,) float
        Per-subject offsets of adduction, internal rotation (deg), medial, anterior, proximal (mm).

    Returns
    -------
    (n, 6) float
        ``tf_flexion, tf_adduction, tf_internal_rotation`` (deg), ``tf_medial, tf_anterior,
        tf_proximal`` (mm): Grood & Suntay, right knee.
    """
    th = np.asarray(tf_flexion_deg, dtype=float)
    u = th / 90.0
    o = rng_offsets
    return np.stack(
        [
            th,
            1.0 + o[0] + 1.5 * u,  # adduction (deg)
            -2.0 + o[1] + 12.0 * u - 3.0 * u**2,  # internal rotation (deg): screw home
            1.0 + o[2] + 0.5 * u,  # medial (mm)
            2.0 + o[3] - 6.0 * u + 2.0 * u**2,  # anterior (mm): roll-back
            -26.0 + o[4] + 2.0 * u,  # proximal (mm)
        ],
        axis=-1,
    )


def truth_pf_measures(tf_flexion_deg: FloatArray, rng_offsets: FloatArray) -> FloatArray:
    """PF measures of the synthetic truth (trends of the paper's Supplementary Table 2).

    Parameters
    ----------
    tf_flexion_deg : (n,) float
        TF flexion (deg).
    rng_offsets : (6,) float
        Per-subject offsets of the six measures (mm, mm, mm, deg, deg, deg).

    Returns
    -------
    (n, 6) float
        ``ml, ap, si`` (mm), ``flexion, rotation, tilt`` (deg), the paper's signs (PF flexion
        negative in flexion).
    """
    th = np.asarray(tf_flexion_deg, dtype=float)
    u = th / 90.0
    o = rng_offsets
    return np.stack(
        [
            3.0 + o[0] + 1.0 * u,  # ml
            50.0 + o[1] - 12.0 * u + 4.0 * u**2,  # ap
            8.0 + o[2] - 44.0 * u + 4.0 * u**2,  # si
            10.0 + o[3] - 57.0 * u - 5.0 * u**2,  # flexion (paper sign: negative in flexion)
            1.0 + o[4] + 3.0 * u,  # rotation
            4.0 + o[5] - 4.0 * u,  # tilt
        ],
        axis=-1,
    )


def synthetic_subject(seed: int = 0, *, subject: str = "SYN") -> tuple[CalibrationData, dict]:
    """One synthetic subject.

    Parameters
    ----------
    seed : int
        Seed of ``numpy.random.default_rng``: the same seed gives the same subject.
    subject : str
        The subject id of the returned data.

    Returns
    -------
    data : CalibrationData
        Five poses EOS_0 ... EOS_90 (calibration poses EOS_0 and EOS_90), ACS frames, landmarks
        and fitted axes ('hinge', 'efc', 'ffc', 'tf_extension', 'tf_flexion').
    truth : dict
        ``T_femur_acs``, ``T_tibia_acs``, ``T_patella_acs`` and callables ``tf_measures(th)``,
        ``pf_measures(th)``, ``T_femur_tibia(th)``, ``T_femur_patella(th)`` of the generating
        kinematics (femur mesh frame, mm, deg).
    """
    rng = np.random.default_rng(seed)
    T_femur_acs = _random_frame(rng)
    T_tibia_acs = _random_frame(rng)
    T_patella_acs = _random_frame(rng, 30.0)
    tf_off = rng.normal(0.0, [1.0, 2.0, 1.0, 1.5, 1.5])
    pf_off = rng.normal(0.0, [1.5, 2.0, 2.0, 3.0, 1.5, 2.0])

    eye = np.eye(4)

    def T_femur_tibia(th: FloatArray) -> FloatArray:
        return pose_from_tf_measures(truth_tf_measures(th, tf_off), eye, T_femur_acs, T_tibia_acs)

    def T_femur_patella(th: FloatArray) -> FloatArray:
        m = truth_pf_measures(th, pf_off)
        return pose_from_pf_measures(m, eye, T_femur_acs, T_patella_acs)

    names = tuple(NOMINAL_POSES)
    measured = np.array([NOMINAL_POSES[p] for p in names]) + rng.uniform(-4.0, 4.0, len(names))
    T_femur_tibia_by_pose = T_femur_tibia(measured)
    T_femur_patella_by_pose = T_femur_patella(measured)
    # Small registration noise on the "measured" poses (not on the flexion they define).
    noise = np.stack(
        [make_transform(Rotation.from_rotvec(rng.normal(0, 0.004, 3)).as_matrix(),
                        rng.normal(0, 0.2, 3)) for _ in names]
    )
    T_femur_patella_by_pose = T_femur_patella_by_pose @ noise

    def in_mesh(T_bone_acs: FloatArray, pts_acs: dict[str, list[float]]) -> dict[str, FloatArray]:
        jitter = {
            k: np.asarray(v, dtype=float) + rng.normal(0.0, 1.0, 3) for k, v in pts_acs.items()
        }
        return {k: apply_transform(T_bone_acs, v[None])[0] for k, v in jitter.items()}

    landmarks = {
        "femur": in_mesh(T_femur_acs, {
            "medial_epicondyle": [0.0, 0.0, -42.0],
            "lateral_epicondyle": [0.0, 0.0, 40.0],
            "hip_centre": [10.0, 420.0, -30.0],
        }),
        "tibia": in_mesh(T_tibia_acs, {
            "medial_condyle": [0.0, 0.0, -22.0],
            "lateral_condyle": [0.0, 0.0, 22.0],
            "ankle_centre": [0.0, -370.0, 0.0],
            "tuberosity": [32.0, -28.0, 4.0],
        }),
        "patella": in_mesh(T_patella_acs, {
            "superior": [0.0, 22.0, 0.0],
            "inferior": [0.0, -22.0, 0.0],
            "medial": [0.0, 0.0, -21.0],
            "lateral": [0.0, 0.0, 21.0],
            "tendon_origin": [2.0, -20.0, 0.0],
        }),
    }
    axes_acs = {
        "hinge": ([14.0, 12.0, -20.0], [16.0, 13.0, 20.0]),
        "efc": ([18.0, 16.0, -18.0], [20.0, 17.0, 18.0]),
        "ffc": ([6.0, 2.0, -20.0], [7.0, 2.0, 20.0]),
        "tf_extension": ([-2.0, -4.0, -30.0], [-1.0, -3.0, 30.0]),
        "tf_flexion": ([-12.0, 2.0, -28.0], [-10.0, 3.0, 28.0]),
    }
    axes = {
        k: tuple(apply_transform(T_femur_acs, np.asarray(v) + rng.normal(0.0, 1.0, (2, 3))))
        for k, v in axes_acs.items()
    }
    data = CalibrationData(
        pose_names=names,
        tf_flexion_deg=measured,
        T_femur_tibia=T_femur_tibia_by_pose,
        T_femur_patella=T_femur_patella_by_pose,
        extension_pose="EOS_0",
        flexion_pose="EOS_90",
        T_femur_acs=T_femur_acs,
        T_tibia_acs=T_tibia_acs,
        T_patella_acs=T_patella_acs,
        landmarks=landmarks,
        axes=axes,
        subject=subject,
    )
    truth = {
        "T_femur_acs": T_femur_acs,
        "T_tibia_acs": T_tibia_acs,
        "T_patella_acs": T_patella_acs,
        "T_femur_tibia": T_femur_tibia,
        "T_femur_patella": T_femur_patella,
        "tf_measures": lambda th: truth_tf_measures(th, tf_off),
        "pf_measures": lambda th: truth_pf_measures(th, pf_off),
    }
    return data, truth
