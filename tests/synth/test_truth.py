"""truth/trochlea.json: exact contact patches and the truth's own fits, independent of the stage."""

from __future__ import annotations

import ast
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import trimesh

from kneepipe.synth import trochlea_truth as tt
from kneepipe.synth import truth

SURFACES = ("hinge", "efc", "ffc", "tf_extension", "tf_flexion")
REPO = Path(__file__).resolve().parents[2]
ML = np.array([0.1, -0.05, 1.0]) / np.linalg.norm([0.1, -0.05, 1.0])


def _sphere_field(radius: float):
    return lambda P: np.linalg.norm(P, axis=1) - radius


def _two_spheres() -> tuple[np.ndarray, np.ndarray, float, tt.FacingBone]:
    """Dense samples (points, normals, mm^2 per sample) of a 20 mm sphere about the origin, and
    the samples of a 10 mm sphere about the origin as a facing bone (mm)."""
    big = trimesh.creation.icosphere(subdivisions=4, radius=20.0)
    p, n, area_pp = truth.dense_surface(big, np.ones(len(big.vertices), bool), _sphere_field(20.0))
    small = trimesh.creation.icosphere(subdivisions=4, radius=10.0)
    q, m, _ = truth.dense_surface(
        small, np.ones(len(small.vertices), bool), _sphere_field(10.0), spacing_mm=0.35
    )
    return p, n, area_pp, tt.FacingBone.from_samples(q, m)


def _patch(
    centre: np.ndarray,
    direction: np.ndarray,
    radius: float,
    *,
    arc_deg: float = 50.0,
    length_mm: float = 16.0,
    n: int = 1500,
    seed: int = 0,
) -> tuple[np.ndarray, np.ndarray]:
    """Points and outward normals of an exact cylinder patch (axis through ``centre``)."""
    rng = np.random.default_rng(seed)
    d = direction / np.linalg.norm(direction)
    u, v = tt._plane_basis(d)
    th = np.radians(rng.uniform(-arc_deg / 2, arc_deg / 2, n)) + 2.0
    s = rng.uniform(-length_mm / 2, length_mm / 2, n)
    radial = np.cos(th)[:, None] * u + np.sin(th)[:, None] * v
    return centre + radius * radial + s[:, None] * d, radial


def test_dense_surface_lies_on_the_implicit_surface() -> None:
    mesh = trimesh.creation.icosphere(subdivisions=2, radius=20.0)  # coarse: 1.7 mm chords off
    mask = mesh.vertices[:, 2] > 10.0
    p, n, area_pp = truth.dense_surface(mesh, mask, _sphere_field(20.0), spacing_mm=0.5)
    assert len(p) > 1500
    assert np.abs(np.linalg.norm(p, axis=1) - 20.0).max() < 1e-6
    assert np.abs(np.einsum("ij,ij->i", n, p / 20.0) - 1.0).max() < 1e-6
    # even sampling: about one point per 0.5 mm cube crossing
    assert 0.1 < area_pp < 0.5


def test_facing_distances_of_two_spheres() -> None:
    p, n, _, small = _two_spheres()
    T = np.eye(4)
    T[:3, 3] = [0.0, 0.0, 35.0]  # 5 mm gap along +z
    d = tt.facing_distances(p, n, small, T)
    assert abs(d[np.isfinite(d)].min() - 5.0) < 0.02
    # facing: the segment to the small sphere within FACING_ANGLE_DEG of the big sphere's
    # normal (and along the small one's); at polar angle t that angle is
    # t + atan(20 sin t / (35 - 20 cos t))
    t = np.radians(np.linspace(0.0, 90.0, 90001))
    angle = np.degrees(t + np.arctan(20 * np.sin(t) / (35 - 20 * np.cos(t))))
    t_edge = np.degrees(t[np.searchsorted(angle, tt.FACING_ANGLE_DEG)])
    polar = np.degrees(np.arccos(np.clip(p[:, 2] / 20.0, -1.0, 1.0)))
    assert np.isfinite(d[polar < t_edge - 1.0]).all()
    assert np.isinf(d[polar > t_edge + 1.0]).all()
    # a facing axis: the normal must also lie within PLATEAU_NORMAL_DEG of its reverse
    d_axis = tt.facing_distances(p, n, small, T, facing_axis=np.array([1.0, 0.0, 0.0]))
    assert np.isinf(d_axis).all()  # the cap faces +z, not -x


def test_contact_patch_is_the_nearest_area_of_each_side(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(tt, "CONTACT_AREA_MM2", 10.0)  # the facing cap is small
    p, n, area_pp, small = _two_spheres()
    T = np.eye(4)
    T[:3, 3] = 35.0 * np.array([0.05, 0.0, 1.0]) / np.linalg.norm([0.05, 0.0, 1.0])
    d = tt.facing_distances(p, n, small, T)
    medial = p[:, 0] < 0  # farther from the small sphere, which sits towards +x
    patches = {side: tt.contact_patch(d, sm, area_pp) for side, sm in
               (("medial", medial), ("lateral", ~medial))}  # fmt: skip
    n_expected = int(np.ceil(tt.CONTACT_AREA_MM2 / area_pp))
    for side, sm in (("medial", medial), ("lateral", ~medial)):
        sel = patches[side]
        assert sel.sum() == n_expected and not (sel & ~sm).any()
        # the nearest: every selected point is at most as far as every unselected one
        assert d[sel].max() <= d[sm & ~sel].min()
    # each side by its own nearest points: the medial patch sits next to the x = 0 meridian
    assert d[patches["medial"]].min() > d[patches["lateral"]].min() + 0.05
    assert p[patches["medial"], 0].max() > -1.0


def test_circle_fit_recovers_an_ml_cylinder_exactly() -> None:
    c = np.array([3.0, -4.0, 5.0])
    p, _ = _patch(c, ML, 22.0, arc_deg=40.0)
    for slice_mm in (None, tt.SLICE_MM):
        fit = tt.circle_fit(p, ML, slice_mm=slice_mm)
        centroid = p.mean(axis=0)
        expected = c + ((centroid - c) @ ML) * ML
        np.testing.assert_allclose(fit.centre, expected, atol=1e-6)
        assert abs(fit.radius - 22.0) < 1e-6 and fit.rms_mm < 1e-6
        np.testing.assert_allclose(fit.direction, ML, atol=1e-12)


def test_circle_fit_recovers_the_axis_of_a_surface_of_revolution() -> None:
    # sagittal sections (1.3 mm apart along ML) of a barrel-cone about an ML-parallel axis:
    # each section its own radius; a single circle would be biased, the slice fit is exact
    c = np.array([-2.0, 7.0, 1.0])
    u, v = tt._plane_basis(ML)
    rng = np.random.default_rng(3)
    pts = []
    for k in range(11):
        s = 1.3 * k - 6.5
        r = 25.0 + 0.3 * s - 0.04 * s**2
        th = np.radians(rng.uniform(-20.0, 20.0, 80)) + 1.0
        pts.append(c + s * ML + r * (np.cos(th)[:, None] * u + np.sin(th)[:, None] * v))
    p = np.concatenate(pts)
    fit = tt.circle_fit(p, ML)
    expected = c + ((p.mean(axis=0) - c) @ ML) * ML
    np.testing.assert_allclose(fit.centre, expected, atol=1e-6)
    assert fit.rms_mm < 1e-6
    single = tt.circle_fit(p, ML, slice_mm=None)
    assert np.linalg.norm(single.centre - expected) > 1.0


def test_cylinder_fit_recovers_a_tilted_cylinder_exactly() -> None:
    u, _ = tt._plane_basis(ML)
    axis = np.cos(np.radians(20.0)) * ML + np.sin(np.radians(20.0)) * u
    c = np.array([1.0, 2.0, -3.0])
    p, _ = _patch(c, axis, 30.0, arc_deg=60.0, length_mm=18.0)
    fit = tt.cylinder_fit(p, ML)
    np.testing.assert_allclose(fit.direction, axis, atol=1e-6)
    expected = c + ((p.mean(axis=0) - c) @ axis) * axis
    np.testing.assert_allclose(fit.centre, expected, atol=1e-6)
    assert abs(fit.radius - 30.0) < 1e-6 and fit.rms_mm < 1e-6
    assert abs(fit.angle_to_ml_deg - 20.0) < 1e-4 and fit.fit == "free"


def test_facet_rules_decide_the_fit() -> None:
    u, _ = tt._plane_basis(ML)
    tilted = np.cos(np.radians(20.0)) * ML + np.sin(np.radians(20.0)) * u
    p, nrm = _patch(np.zeros(3), tilted, 30.0)
    for rule in tt.FACET_RULES:
        assert tt.fit_facet(p, nrm, ML, "hinge", rule).fit == "free"
        for axis in ("ffc", "tf_extension", "tf_flexion"):
            assert tt.fit_facet(p, nrm, ML, axis, rule).fit == "ml_constrained", (axis, rule)
        efc = tt.fit_facet(p, nrm, ML, "efc", rule)
        assert efc.fit == ("ml_constrained" if rule.startswith("efc-") else "free"), rule
    # bounded rules: the ML-constrained EFC/FFC radius of a flat facet stops at 60 mm
    flat, flat_n = _patch(np.zeros(3), ML, 90.0, arc_deg=12.0)
    for rule, axis, bounded in (
        ("free", "ffc", False),
        ("free-bounded", "ffc", True),
        ("efc-constrained", "efc", False),
        ("efc-constrained-bounded", "efc", True),
        ("efc-constrained-bounded", "tf_flexion", False),
    ):
        r = tt.fit_facet(flat, flat_n, ML, axis, rule).radius
        if bounded:  # at the bound (to the solver's tolerance on a bound, 0.01 mm)
            assert tt.MAX_BOUNDED_RADIUS_MM - 0.01 < r <= tt.MAX_BOUNDED_RADIUS_MM, (rule, axis)
        else:
            assert abs(r - 90.0) < 1e-6, (rule, axis, r)
    # free facets fall back to the ML-constrained fit far from ML or concave
    steep = np.cos(np.radians(70.0)) * ML + np.sin(np.radians(70.0)) * u
    p70, n70 = _patch(np.zeros(3), steep, 25.0, arc_deg=70.0, length_mm=25.0)
    fit = tt.fit_facet(p70, n70, ML, "efc", "free")
    assert fit.fit == "ml_constrained" and "from ML" in fit.reason
    fit = tt.fit_facet(p, -nrm, ML, "hinge", "free")  # normals towards the axis: concave
    assert fit.fit == "ml_constrained" and "concave" in fit.reason
    with pytest.raises(ValueError, match="unknown facet_rule"):
        tt.fit_facet(p, nrm, ML, "efc", "sphere")


def test_facet_rule_names_are_the_stages() -> None:
    from kneepipe.trochlea.axes import FACET_RULES, ML_CONSTRAINED_AXES

    assert set(tt.FACET_RULES) == set(FACET_RULES)
    assert set(tt.ALWAYS_ML_CONSTRAINED) == set(ML_CONSTRAINED_AXES)
    for name, rule in FACET_RULES.items():
        assert set(tt.FACET_RULES[name].ml_constrained) == set(rule.ml_constrained), name
        assert set(tt.FACET_RULES[name].bounded_radius) == set(rule.bounded_radius), name


def _imports(path: Path, module: str) -> set[str]:
    """kneepipe modules a source file imports anywhere (module level or inside functions)."""
    tree = ast.parse(path.read_text())
    package = module if path.name == "__init__.py" else module.rpartition(".")[0]
    out = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out |= {a.name for a in node.names}
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                parts = package.split(".")
                base = ".".join(parts[: len(parts) - node.level + 1] + ([base] if base else []))
            out.add(base)
            out |= {f"{base}.{a.name}" for a in node.names}
    return {m for m in out if m.split(".")[0] == "kneepipe"}


def _source(module: str) -> Path | None:
    p = REPO.joinpath(*module.split("."))
    if (p / "__init__.py").is_file():
        return p / "__init__.py"
    return p.with_suffix(".py") if p.with_suffix(".py").is_file() else None


def test_truth_imports_nothing_of_the_code_it_tests() -> None:
    """The import graph of the truth modules (every kneepipe import, function-level ones
    included, followed transitively, without the package ``__init__`` files, whose own
    imports the truth does not use) holds no trochlea, fits or stage module."""
    todo = ["kneepipe.synth.trochlea_truth", "kneepipe.synth.truth"]
    seen: set[str] = set()
    while todo:
        mod = todo.pop()
        if mod in seen:
            continue
        seen.add(mod)
        src = _source(mod)
        if src is None or src.name == "__init__.py":
            continue
        todo += sorted(_imports(src, mod) - seen)
    banned = ("kneepipe.trochlea", "kneepipe.geometry.fits", "kneepipe.stages")
    assert not [m for m in seen if m.startswith(banned)], sorted(seen)
    assert "kneepipe.synth.trochlea_truth" in _imports(_source("kneepipe.synth.truth"),
                                                       "kneepipe.synth.truth")  # fmt: skip


def test_truth_runs_without_loading_the_code_it_tests() -> None:
    """Importing the truth and fitting with it, in a fresh interpreter, loads no trochlea, fits
    or stage module (the package ``__init__`` files included)."""
    code = (
        "import sys, numpy as np\n"
        "from kneepipe.synth import trochlea_truth as tt\n"
        "th = np.linspace(1.5, 2.5, 400); s = np.tile(np.linspace(-8, 8, 20), 20)\n"
        "p = np.c_[22 * np.cos(th), 22 * np.sin(th), s]\n"
        "n = np.c_[np.cos(th), np.sin(th), 0 * s]\n"
        "for rule in tt.FACET_RULES:\n"
        "    for axis in tt.AXES:\n"
        "        tt.fit_facet(p, n, np.array([0.0, 0.0, 1.0]), axis, rule)\n"
        "bad = ('kneepipe.trochlea', 'kneepipe.geometry.fits', 'kneepipe.stages')\n"
        "print(sorted(m for m in sys.modules if m.startswith(bad)))\n"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, check=True, cwd=REPO
    )
    assert out.stdout.strip() == "[]", out.stdout + out.stderr


def test_trochlea_truth_patches_are_exact_and_fitted(subject: Path) -> None:
    doc = json.loads((subject / "truth" / "trochlea.json").read_text())
    assert set(doc["axes"]) == set(SURFACES)
    assert doc["contact_area_mm2"] == tt.CONTACT_AREA_MM2
    for name in SURFACES:
        sel = doc["selection"][name]
        n_poses = len(sel["side_gap_mm"]["medial"])
        assert n_poses == (5 if name == "hinge" else 1)
        for side in ("medial", "lateral"):
            s = doc["surfaces"][f"{name}_{side}"]
            area = sel["area_mm2"][side]
            if name == "hinge":  # a union of five patches of the contact area
                assert tt.CONTACT_AREA_MM2 < area <= 5 * tt.CONTACT_AREA_MM2 + 5, (name, side)
            else:
                assert abs(area - tt.CONTACT_AREA_MM2) < 1.0, (name, side)
            assert s["n_points"] == sel["n_points"][side] > 500
            # the patch reaches at most a few mm beyond its side's own smallest distance
            assert 0.0 < min(sel["edge_mm"][side]) - min(sel["side_gap_mm"][side]) < 6.0
            assert 10.0 < s["radius"] < 60.0 and s["rms_mm"] < 0.5, (name, side, s["radius"])
            np.testing.assert_allclose(s["centre"], doc["axes"][name][f"{side}_centre"])
            assert abs(np.linalg.norm(s["direction"]) - 1.0) < 1e-5
            assert s["fit"] in ("free", "ml_constrained")
            # every point of the entry is in the femur MESH frame: the sphere centre lies
            # within a few radii of the facet centre
            sph = s["sphere"]
            gap = np.linalg.norm(np.subtract(sph["centre"], s["centre"]))
            assert gap < 2.0 * sph["radius"] + s["radius"], (name, side)
    # the PF axes are close to the epicondylar (ML) direction on this anatomy
    lm = json.loads((subject / "truth" / "landmarks.json").read_text())["landmarks"]["femur"]
    ml = np.subtract(lm["lateral_epicondyle"], lm["medial_epicondyle"])
    ml /= np.linalg.norm(ml)
    for name in ("hinge", "ffc"):
        a = np.subtract(doc["axes"][name]["lateral_centre"], doc["axes"][name]["medial_centre"])
        assert np.degrees(np.arccos(a @ ml / np.linalg.norm(a))) < 20.0, name
