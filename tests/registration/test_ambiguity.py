"""Registration QC: competing minima the outlines cannot separate; implausible bone placement."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest
import trimesh

from kneepipe.config import RegistrationSettings
from kneepipe.geometry.projection import Projection
from kneepipe.geometry.silhouette import SilhouetteMesh
from kneepipe.registration import view_from_polylines
from kneepipe.registration.ambiguity import Z_AMBIGUOUS, separation
from kneepipe.registration.plausibility import (
    PENETRATION_MAX_MM,
    Contact,
    contact,
    plausibility_flags,
)
from kneepipe.stages import register

sys.path.insert(0, str(Path(__file__).resolve().parent))
from synthetic_bones import patella_mesh, raster_outline, resample_closed, true_pose
from testkit import sphere_surface, translation_x

PROJ = {
    "frontal": Projection("frontal", "eos", 987.0, 1300.0),
    "lateral": Projection("lateral", "eos", 918.0, 1300.0),
}


def _views(mesh: trimesh.Trimesh, T: np.ndarray) -> list:
    """Noise-free traced outlines (0.1 mm rasterisation, an independent code path)."""
    return [
        view_from_polylines(v, p, [resample_closed(raster_outline(mesh, T, p, 0.1), 1.0)], True)
        for v, p in PROJ.items()
    ]


def _ellipsoid_patella() -> trimesh.Trimesh:
    """A patella-sized ellipsoid (44 x 22 x 46 mm): a half turn about any of its axes gives the
    same outlines, so the outlines cannot determine its pose."""
    m = trimesh.creation.icosphere(subdivisions=4)
    m.apply_scale((22.0, 11.0, 23.0))
    return m


def test_a_symmetric_patella_is_flagged_ambiguous_with_its_alternative() -> None:
    mesh = _ellipsoid_patella()
    views = _views(mesh, true_pose("patella"))
    res = register.register_bone(SilhouetteMesh.from_trimesh(mesh), views, RegistrationSettings())
    comp = res.info["competitor"]
    assert comp is not None and comp.ambiguous and comp.z < Z_AMBIGUOUS
    assert comp.rotation_deg > 90.0  # the half-turned pose
    entry = register._entry(res, 1.0, [], 1.0, SilhouetteMesh.from_trimesh(mesh))
    assert entry["flagged"] and any("ambiguous" in r for r in entry["flag_reasons"])
    assert entry["competitor"]["ambiguous"] is True
    assert np.asarray(entry["competitor"]["T_world_bone"]).shape == (4, 4)


def test_an_asymmetric_patella_is_not_flagged() -> None:
    mesh = patella_mesh()
    T = true_pose("patella")
    res = register.register_bone(
        SilhouetteMesh.from_trimesh(mesh), _views(mesh, T), RegistrationSettings()
    )
    comp = res.info["competitor"]
    assert comp is None or not comp.ambiguous
    entry = register._entry(res, 1.0, [], 1.0, SilhouetteMesh.from_trimesh(mesh))
    assert not entry["flagged"], entry["flag_reasons"]


def test_the_separation_is_the_cost_difference_in_sds_of_its_noise() -> None:
    """Two minima 1 mm apart everywhere with residual SD 0.5 mm, independent errors: the cost
    difference of n points has SD 0.5 * sqrt(n) * 1 mm."""

    class _Res:
        def __init__(self, r: np.ndarray, cost: float) -> None:
            self.r, self.view_slices, self.cost = r, [slice(0, len(r))], cost
            self.residuals = self

    class _View:
        def whitener(self, *_):  # independent errors
            return None

    n = 400
    a = _Res(np.zeros(n), cost=10.0)
    b = _Res(np.full(n, 0.5), cost=10.0 + 3.0)
    model = {"correlated_fraction": 0.0, "correlation_mm": 0.0, "sd_mm": 0.5}
    z = separation(a, b, [_View()], 1.0, model)
    assert z == pytest.approx(3.0 / (0.5 * np.sqrt(n) * 0.5))


# ---- plausibility -------------------------------------------------------------------------------
def test_contact_measures_gap_and_interpenetration_of_two_spheres() -> None:
    a, b = sphere_surface(10.0), sphere_surface(10.0)
    apart = contact(a, b, np.eye(4), translation_x(25.0))
    assert apart.gap_mm == pytest.approx(5.0, abs=0.1) and apart.penetration_mm == 0.0
    # centres 15 mm apart: the deepest point of each lies 10 - 5 = 5 mm inside the other
    overlap = contact(a, b, np.eye(4), translation_x(15.0))
    assert overlap.gap_mm == 0.0 and overlap.penetration_mm == pytest.approx(5.0, abs=0.1)


def test_contact_sees_a_bone_wholly_inside_the_other() -> None:
    # no surfaces cross (the gap is positive), yet the small sphere lies inside the big one:
    # its deepest vertex is 30 - 7 = 23 mm inside, reported up to the 20 mm search cut-off
    inside = contact(sphere_surface(30.0), sphere_surface(10.0), np.eye(4), translation_x(3.0))
    assert inside.gap_mm > 0.0
    assert inside.penetration_mm == pytest.approx(20.0, abs=0.1)


def test_implausible_placements_flag_the_bone_they_concern() -> None:
    ok = {"patella": Contact(5.5, 0.0), "tibia": Contact(3.5, 0.2)}
    assert plausibility_flags(ok, 44.0, 45.0) == {}
    bad = {"patella": Contact(0.0, PENETRATION_MAX_MM + 2.0), "tibia": Contact(14.0, 0.0)}
    flags = plausibility_flags(bad, 80.0, 45.0)
    assert "interpenetrates the femur by 3.0 mm" in flags["patella"][0]
    assert any("14.0 mm from the femur" in r for r in flags["tibia"])
    assert any("35 deg from the pose's nominal 45 deg" in r for r in flags["tibia"])


# ---- what a competitor would change ------------------------------------------------------------
def test_a_competitor_records_what_it_would_change_in_the_pf_measures() -> None:
    from scipy.spatial.transform import Rotation

    from kneepipe.models.predict import PF_MEASURES, measures_from_relative_poses
    from kneepipe.stages.register import _record_pf_changes

    rng = np.random.default_rng(3)
    acs = tuple(
        np.block([[Rotation.random(random_state=rng).as_matrix(), rng.normal(0, 20, (3, 1))],
                  [np.zeros((1, 3)), np.ones((1, 1))]])
        for _ in range(3)
    )  # fmt: skip
    T_f = np.eye(4)
    T_t = translation_x(-40.0)
    T_p = translation_x(45.0)
    alt = T_p.copy()
    alt[:3, :3] = Rotation.from_rotvec([0.0, 0.0, np.radians(12.0)]).as_matrix()
    alt[:3, 3] += [1.0, -2.0, 0.5]
    bones = {
        "femur": {"T_world_bone": T_f, "competitor": {"T_world_bone": T_f}, "flag_reasons": []},
        "tibia": {"T_world_bone": T_t, "competitor": None, "flag_reasons": []},
        "patella": {"T_world_bone": T_p, "competitor": {"T_world_bone": alt},
                    "flag_reasons": ["ambiguous: another minimum 12 deg away"]},
    }  # fmt: skip
    _record_pf_changes(bones, acs, "jcs")
    # the femur's competitor is the winner itself: nothing changes
    assert bones["femur"]["competitor"]["pf_change"] == dict.fromkeys(PF_MEASURES, 0.0)
    # the patella's: exactly the change of the measures computed directly
    before, after = (
        measures_from_relative_poses(T_t[None], T[None], *acs)[0, :6] for T in (T_p, alt)
    )
    got = bones["patella"]["competitor"]["pf_change"]
    np.testing.assert_allclose([got[m] for m in PF_MEASURES], after - before, atol=1e-3)
    top = sorted(PF_MEASURES, key=lambda m: -abs(got[m]))[:2]
    reason = bones["patella"]["flag_reasons"][0]
    assert reason.startswith("ambiguous: another minimum 12 deg away; the other minimum would")
    assert all(f"{m} by " in reason for m in top)
