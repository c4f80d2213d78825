"""Synthetic knee for the trochlea tests: exact cylinder facets with a known axis.

Model frame (anatomical): x anterior, y proximal, z lateral. The femur is a grid surface
``(R(s) cos t, R(s) sin t, s)`` for t in [-200, 60] deg (anterior-proximal, through distal, to
posterior) and s in [-20, 20] mm, with R = 20 mm on the medial facet (s <= -3), 24 mm on the lateral
facet (s >= 3) and 15 mm in the groove between. Every facet is therefore an exact cylinder about
the z axis. The patella is two patches 5 mm outside the facets (4 <= |s| <= 15, none over the
groove) over t in [-12, 12] deg of its own frame; the tibia two patches 3 mm outside the
condyles. Placing them with ``Rz(angle)`` moves the contact along the trochlea / condyles.
Everything is then moved by random rigid transforms (femur mesh frame, patella mesh frame, world
per pose) so that frame mistakes show.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pytest

from kneepipe.geometry.transforms import (
    apply_transform,
    invert_transform,
    make_transform,
    rot_z,
    transform_from_params,
)

R_MED, R_LAT, R_GROOVE, GROOVE_HALF = 20.0, 24.0, 15.0, 3.0


def radius_profile(s: np.ndarray) -> np.ndarray:
    return np.where(s <= -GROOVE_HALF, R_MED, np.where(s >= GROOVE_HALF, R_LAT, R_GROOVE))


def grid_mesh(
    t_deg: np.ndarray, s: np.ndarray, radius: np.ndarray, outward: bool
) -> tuple[np.ndarray, np.ndarray]:
    """Grid surface (len(t) x len(s)) around z; faces wound outward (or inward)."""
    T, S = np.meshgrid(np.radians(t_deg), s, indexing="ij")
    Rr = np.broadcast_to(radius, S.shape)
    v = np.column_stack([(Rr * np.cos(T)).ravel(), (Rr * np.sin(T)).ravel(), S.ravel()])
    nt, ns = T.shape
    idx = np.arange(nt * ns).reshape(nt, ns)
    a, b, c, d = idx[:-1, :-1], idx[1:, :-1], idx[:-1, 1:], idx[1:, 1:]
    f = np.concatenate(
        [np.stack([a, b, c], -1).reshape(-1, 3), np.stack([b, d, c], -1).reshape(-1, 3)]
    )
    if not outward:
        f = f[:, ::-1]
    return v, f


def _concat(parts: list[tuple[np.ndarray, np.ndarray]]) -> tuple[np.ndarray, np.ndarray]:
    verts, faces, off = [], [], 0
    for v, f in parts:
        verts.append(v)
        faces.append(f + off)
        off += len(v)
    return np.concatenate(verts), np.concatenate(faces)


@dataclass
class SyntheticKnee:
    femur_v: np.ndarray
    femur_f: np.ndarray
    patella_v: np.ndarray
    patella_f: np.ndarray
    tibia_v: np.ndarray
    tibia_f: np.ndarray
    T_femur_model: np.ndarray  # model (anatomical) frame -> femur mesh frame
    T_model_patella: np.ndarray  # patella mesh frame -> patella model frame (inverse of its frame)
    T_model_tibia: np.ndarray
    landmarks: dict
    patella_angle: dict
    tibia_angle: dict

    def T_femur_patella(self, angle_deg: float) -> np.ndarray:
        R = make_transform(rot_z(np.radians(angle_deg)), np.zeros(3))
        return self.T_femur_model @ R @ self.T_model_patella

    def T_femur_tibia(self, angle_deg: float) -> np.ndarray:
        R = make_transform(rot_z(np.radians(angle_deg)), np.zeros(3))
        return self.T_femur_model @ R @ self.T_model_tibia

    @property
    def axis_dir(self) -> np.ndarray:
        return self.T_femur_model[:3, 2]

    def model_points(self, femur_points: np.ndarray) -> np.ndarray:
        return apply_transform(invert_transform(self.T_femur_model), femur_points)


def make_knee(seed: int = 1, dt_deg: float = 2.0, ds_mm: float = 0.5) -> SyntheticKnee:
    rng = np.random.default_rng(seed)
    s = np.arange(-20.0, 20.0 + 1e-9, ds_mm)
    t = np.arange(-200.0, 60.0 + 1e-9, dt_deg)
    fv, ff = grid_mesh(t, s, radius_profile(s), outward=True)
    # Patella and tibia: one patch over each facet (none over the groove), 5 mm / 3 mm outside.
    sp = np.arange(4.0, 15.0 + 1e-9, 0.5)
    parts_p = [
        grid_mesh(np.arange(-12.0, 12.0 + 1e-9, 1.5), np.sort(side * sp), r + 5.0, outward=False)
        for side, r in ((-1.0, R_MED), (1.0, R_LAT))
    ]
    parts_t = [
        grid_mesh(np.arange(-15.0, 15.0 + 1e-9, 1.5), np.sort(side * sp), r + 3.0, outward=False)
        for side, r in ((-1.0, R_MED), (1.0, R_LAT))
    ]
    pv, pf = _concat(parts_p)
    tv, tf = _concat(parts_t)
    T_fm = transform_from_params(np.concatenate([rng.normal(0, 0.6, 3), rng.normal(0, 30, 3)]))
    T_pm = transform_from_params(np.concatenate([rng.normal(0, 0.6, 3), rng.normal(0, 30, 3)]))
    T_tm = transform_from_params(np.concatenate([rng.normal(0, 0.6, 3), rng.normal(0, 30, 3)]))
    lm_model = {
        "medial_epicondyle": np.array([0.0, 0.0, -30.0]),
        "lateral_epicondyle": np.array([0.0, 0.0, 30.0]),
        "hip_centre": np.array([0.0, 400.0, 0.0]),
    }
    return SyntheticKnee(
        femur_v=apply_transform(T_fm, fv),
        femur_f=ff,
        patella_v=apply_transform(invert_transform(T_pm), pv),
        patella_f=pf,
        tibia_v=apply_transform(invert_transform(T_tm), tv),
        tibia_f=tf,
        T_femur_model=T_fm,
        T_model_patella=T_pm,
        T_model_tibia=T_tm,
        landmarks={k: apply_transform(T_fm, v[None])[0] for k, v in lm_model.items()},
        patella_angle=dict(PATELLA_ANGLE),
        tibia_angle=dict(TIBIA_ANGLE),
    )


#: Patella placement angle (deg about the model z axis) per pose; tibia angle per pose.
PATELLA_ANGLE = {"EOS_0": 30.0, "EOS_20": 10.0, "EOS_45": -20.0, "EOS_60": -45.0, "EOS_90": -75.0}
TIBIA_ANGLE = {
    "EOS_0": -90.0,
    "EOS_20": -110.0,
    "EOS_45": -135.0,
    "EOS_60": -150.0,
    "EOS_90": -180.0,
}


@pytest.fixture(scope="session")
def knee() -> SyntheticKnee:
    return make_knee()


@pytest.fixture(scope="session")
def knee_surfaces(knee):
    from kneepipe.geometry.mesh import Surface

    return (
        Surface(knee.femur_v, knee.femur_f),
        Surface(knee.patella_v, knee.patella_f),
        Surface(knee.tibia_v, knee.tibia_f),
    )


@pytest.fixture(scope="session")
def knee_ml(knee):
    return knee.landmarks["lateral_epicondyle"] - knee.landmarks["medial_epicondyle"]


@pytest.fixture(scope="session")
def select_knee(knee, knee_surfaces, knee_ml):
    """``select_knee(**options)``: automatic selections of the synthetic knee over all five
    poses (margin 1.5 mm), with extra ``select_surfaces`` options."""
    from kneepipe.trochlea import select_surfaces

    def run(**options):
        F, P, T = knee_surfaces
        return select_surfaces(
            F,
            P,
            T,
            {p: knee.T_femur_patella(a) for p, a in knee.patella_angle.items()},
            {p: knee.T_femur_tibia(a) for p, a in knee.tibia_angle.items()},
            extension_pose="EOS_0",
            flexion_pose="EOS_90",
            ml_dir=knee_ml,
            gap_margin_mm=1.5,
            **options,
        )

    return run


@pytest.fixture(scope="session")
def knee_selections(select_knee):
    """Automatic selections over all five poses (margin 1.5 mm)."""
    return select_knee()
