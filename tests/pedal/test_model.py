"""The pedaling model built from ../shared's gait2392 (skips without OpenSim or ../shared):
closed chains assembled at every crank angle, knee models swapped without touching muscles,
the crank load's power balance, the four-bar knee in OpenSim equal to its linkage."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from testkit import write_coupling_csv

SHARED = Path(__file__).resolve().parents[2].parent / "shared" / "opensim-models"
GAIT2392 = SHARED / "models" / "gait2392_thelen2003muscle.osim"
CRANK_12 = np.arange(0.0, 360.0, 30.0)


@pytest.fixture(scope="module")
def osim():
    osim = pytest.importorskip("opensim")
    if not GAIT2392.is_file():
        pytest.skip("../shared/opensim-models is not available")
    return osim


@pytest.fixture(scope="module")
def models(osim):
    from kneepipe.gait.osim_models import load_model
    from kneepipe.pedal.model import KNEE_MODELS, KneeSpec, build_pedal_model

    base = load_model(GAIT2392)
    return base, {k: build_pedal_model(base, KneeSpec(k)) for k in KNEE_MODELS}


@pytest.mark.parametrize("knee", ["contact", "fourbar", "pin"])
def test_the_closed_chains_assemble_at_every_crank_angle(models, knee) -> None:
    from kneepipe.pedal.kinematics import assemble_cycle
    from kneepipe.pedal.model import SeatGeometry

    cycle = assemble_cycle(models[1][knee], SeatGeometry(), CRANK_12)
    assert cycle["constraint_error"].max() < 1e-6, cycle["constraint_error"].max()
    flexion = -np.degrees(cycle[["knee_angle_r", "knee_angle_l"]].to_numpy())
    assert 15.0 < flexion.min() and flexion.max() < 135.0  # a physiological knee range


def test_the_model_has_the_papers_joints_and_39_muscles_per_leg(models) -> None:
    model = models[1]["contact"]
    coords = {c.getName() for c in model.getCoordinateSet()}
    assert coords == {"crank_angle"} | {
        f"{j}_{s}" for j in ("hip_flexion", "knee_angle", "ankle_angle") for s in "rl"
    }
    names = [model.getMuscles().get(i).getName() for i in range(model.getMuscles().getSize())]
    assert len(names) == 78 and sum(n.endswith("_r") for n in names) == 39
    assert model.getConstraintSet().getSize() == 2  # one pedal-on-crank constraint per side


def _muscle_xml(model, path: Path) -> dict[str, str]:
    """Every muscle's XML (path points, wrapping, parameters) as OpenSim writes it."""
    import xml.etree.ElementTree as ET

    model.printToXML(str(path))
    return {
        el.get("name"): ET.tostring(el, encoding="unicode")
        for el in ET.parse(path).getroot().iter()
        if el.tag.endswith("Muscle") and el.get("name")
    }


def test_swapping_the_knee_model_leaves_every_muscle_unchanged(models, tmp_path) -> None:
    contact = _muscle_xml(models[1]["contact"], tmp_path / "contact.osim")
    assert len(contact) == 78
    for knee in ("fourbar", "pin"):
        assert _muscle_xml(models[1][knee], tmp_path / f"{knee}.osim") == contact


def _tibia_in_femur(osim, model, state, angle_rad: float) -> np.ndarray:
    model.getCoordinateSet().get("knee_angle_r").setValue(state, angle_rad, False)
    model.realizePosition(state)
    femur = model.getBodySet().get("femur_r")
    tibia = model.getBodySet().get("tibia_r")
    X = tibia.findTransformBetween(state, femur)
    R = np.array([[X.R().get(i, j) for j in range(3)] for i in range(3)])
    return R, np.array([X.p().get(i) for i in range(3)])


def test_the_pin_knee_turns_about_the_epicondylar_axis(osim, models) -> None:
    from kneepipe.pedal.model import EPICONDYLE_MIDPOINT_M

    model = models[1]["pin"]
    state = model.initSystem()
    c = np.asarray(EPICONDYLE_MIDPOINT_M)
    R0, p0 = _tibia_in_femur(osim, model, state, 0.0)
    local = R0.T @ (c - p0)  # the tibial point on the axis
    for q in np.radians([-10.0, -45.0, -90.0, -120.0]):
        R, p = _tibia_in_femur(osim, model, state, q)
        np.testing.assert_allclose(p + R @ local, c, atol=1e-12)


def test_the_fourbar_knee_in_opensim_follows_the_linkage(osim, models) -> None:
    from kneepipe.models.fourbar import DEFAULT_FOURBAR, fourbar_pose
    from kneepipe.pedal.model import EPICONDYLE_MIDPOINT_M

    model = models[1]["fourbar"]
    state = model.initSystem()
    c = np.asarray(EPICONDYLE_MIDPOINT_M)
    R0, p0 = _tibia_in_femur(osim, model, state, 0.0)
    local = R0.T @ (c - p0)  # the tibia's copy of the knee frame origin
    flexion = np.array([10.0, 37.5, 65.0, 90.0, 115.0])  # knots and between knots
    _, t_fb = fourbar_pose(DEFAULT_FOURBAR, flexion)
    for th, t in zip(flexion, t_fb, strict=True):
        R, p = _tibia_in_femur(osim, model, state, np.radians(-th))
        # the spline through 2.5-deg knots: within 0.01 mm of the linkage
        np.testing.assert_allclose((p + R @ local)[:2] - c[:2], t, atol=1e-5)
    assert np.ptp(t_fb[:, 0]) > 0.005  # the four-bar really translates (not a pin)


def test_a_subject_knee_from_its_coupling_table_follows_the_table(osim, models, tmp_path):
    from kneepipe.pedal.config import load_pedal_config
    from kneepipe.pedal.model import EPICONDYLE_MIDPOINT_M, build_pedal_model
    from kneepipe.pedal.study import knee_spec

    f = np.arange(0.0, 121.0, 5.0)
    tx, ty = -6.0 * np.sin(np.radians(f)), 2.0 * (1.0 - np.cos(np.radians(f)))  # mm
    write_coupling_csv(tmp_path / "k.csv", f, tx, ty)
    (tmp_path / "p.yaml").write_text(
        f"pedal:\n  model: {GAIT2392}\n  output: out\n  knees: [contact, S01]\n"
        "  coupling_knees: {S01: k.csv}\n"
    )
    cfg = load_pedal_config(tmp_path / "p.yaml")
    model = build_pedal_model(models[0], knee_spec(cfg, "S01"))
    state = model.initSystem()
    c = np.asarray(EPICONDYLE_MIDPOINT_M)
    R0, p0 = _tibia_in_femur(osim, model, state, 0.0)
    local = R0.T @ (c - p0)
    for th in (20.0, 47.5, 90.0):
        R, p = _tibia_in_femur(osim, model, state, np.radians(-th))
        want = np.array([np.interp(th, f, tx), np.interp(th, f, ty)]) / 1000.0
        # OpenSim's spline through the 5-deg knots against the table's linear interpolation
        np.testing.assert_allclose((p + R @ local)[:2] - c[:2], want, atol=2e-5)


def test_the_contact_knees_sd_variant_scales_its_curves_excursion(osim, models):
    from kneepipe.models.coupled import COUPLING_SD_FRACTION
    from kneepipe.pedal.model import KneeSpec, build_pedal_model

    def curves(model, q):
        st = osim.CustomJoint.safeDownCast(model.getJointSet().get("knee_r")).getSpatialTransform()
        return np.array([
            [st.getTransformAxis(3 + i).get_function().calcValue(osim.Vector(1, x)) for i in (0, 1)]
            for x in q
        ])

    varied = build_pedal_model(models[0], KneeSpec("contact", coupling_sd=2.0))
    q = np.radians(-np.array([0.0, 17.3, 46.0, 88.8, 121.0]))  # between the 2.5-deg knots too
    base, var = curves(models[1]["contact"], q), curves(varied, q)
    want = base + 2.0 * COUPLING_SD_FRACTION * (base - base[0])
    np.testing.assert_allclose(var, want, atol=2e-6)  # m: the resampled spline
    assert np.abs(var - base).max() > 1e-3  # the variant really moves the tibia (> 1 mm)


def test_at_extension_every_knee_puts_the_tibia_where_the_contact_model_does(osim, models):
    poses = {}
    for knee, model in models[1].items():
        state = model.initSystem()
        poses[knee] = _tibia_in_femur(osim, model, state, 0.0)
    for knee in ("fourbar", "pin"):
        np.testing.assert_allclose(poses[knee][0], poses["contact"][0], atol=1e-12)
        np.testing.assert_allclose(poses[knee][1], poses["contact"][1], atol=1e-12)


def test_the_crank_load_dissipates_the_work_rate_over_a_cycle(osim, models) -> None:
    from kneepipe.pedal.model import CrankLoad

    load = CrankLoad()
    model = models[1]["contact"]
    state = model.initSystem()
    force = model.getForceSet().get("crank_load")
    coord = model.getCoordinateSet().get("crank_angle")
    omega = load.omega_rad_s
    powers = []
    for th in np.radians(CRANK_12):
        coord.setValue(state, float(th), False)
        coord.setSpeedValue(state, omega)
        model.realizeVelocity(state)
        torque = force.getRecordValues(state).get(0)  # generalized force on crank_angle (N m)
        powers.append(-torque * omega)
    assert np.mean(powers) == pytest.approx(250.0, rel=1e-9)
    assert load.power_w / omega == pytest.approx(26.53, abs=0.01)  # 250 W at 90 rpm
