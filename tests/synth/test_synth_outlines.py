"""Written outlines are valid tracings: simple, >= 10 points, accepted by ``kneepipe import``."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import shapely
import trimesh

from kneepipe.geometry.projection import Projection
from kneepipe.io.outlines import MIN_POINTS, check_polyline, read_outline
from kneepipe.synth import anatomy, generate_cohort, imaging
from kneepipe.synth.imaging import NoiseModel, noisy_outline, simple_polyline, true_outline
from kneepipe.synth.kinematics import POSES

BONES = ("femur", "tibia", "patella")
VIEWS = ("frontal", "lateral")
SID = {"frontal": 987.0, "lateral": 918.0}


def _assert_importable(folder: Path) -> int:
    """Every outline JSON under ``folder`` passes import's checks; returns the number read."""
    n = 0
    for pose in POSES:
        for view in VIEWS:
            for bone in BONES:
                path = folder / "eos" / pose / f"{view}_{bone}.json"
                doc = json.loads(path.read_text())
                for i, line in enumerate(doc["polylines"]):
                    assert len(line) >= MIN_POINTS, (path, i)
                    check_polyline(np.asarray(line), doc["closed"], source=path, index=i)
                # what import does: read, check, resample at the default 0.5 mm
                read_outline(path, spacing_mm=0.5, view=view, bone=bone, pose=pose)
                n += 1
    return n


def test_simple_polyline_cuts_out_a_small_loop() -> None:
    t = np.linspace(0.0, 20.0, 41)
    line = np.stack([t, np.zeros_like(t)], axis=-1)
    # a small loop: the points 20..23 swing back across the line
    line[20:24] = [[10.4, 0.3], [9.6, 0.3], [9.6, -0.3], [10.4, -0.3]]
    assert not shapely.LineString(line).is_simple
    out = simple_polyline(line, closed=False)
    assert shapely.LineString(out).is_simple
    assert len(line) - 6 <= len(out) < len(line)
    # a subset of the input points, in order
    idx = [int(np.flatnonzero(np.all(line == p, axis=1))[0]) for p in out]
    assert idx == sorted(idx)


def test_simple_polyline_closed_ring_and_spikes() -> None:
    a = np.linspace(0, 2 * np.pi, 200, endpoint=False)
    ring = np.stack([10 * np.cos(a), 10 * np.sin(a)], axis=-1)
    ring[50] = ring[48]  # touches an earlier point: a degenerate loop
    ring = np.insert(ring, 120, [ring[119] + [0.5, 0.0], ring[119]], axis=0)  # a spike
    out = simple_polyline(ring, closed=True)
    assert shapely.LinearRing(out).is_simple
    check_polyline(out, True, source="ring")
    assert len(out) >= 190


@pytest.mark.parametrize("white", [0.15, 0.6])
def test_noisy_star_outlines_are_simple_for_many_seeds(white: float) -> None:
    """Sharp convex and concave corners (where loops form) and the default or a high noise."""
    a = np.linspace(0, 2 * np.pi, 1600, endpoint=False)
    r = 60.0 + 12.0 * np.sign(np.sin(7 * a)) * np.abs(np.sin(7 * a)) ** 0.3
    star = np.stack([r * np.cos(a), r * np.sin(a)], axis=-1)
    noise = NoiseModel(white_sd_mm=white)
    other = shapely.box(0.0, 0.0, 80.0, 80.0)
    for seed in range(12):
        rng = np.random.default_rng(seed)
        closed_out, _ = noisy_outline(rng, [star], True, [], noise)
        assert len(closed_out) == 1
        check_polyline(closed_out[0], True, source=f"star seed {seed}")
        open_out, _ = noisy_outline(rng, [star[100:1500]], False, [other], noise)
        for i, p in enumerate(open_out):
            check_polyline(p, False, source=f"open star seed {seed}", index=i)


def test_outlines_of_a_real_subject_for_several_noise_seeds(subject: Path) -> None:
    """True outlines of every pose, view and bone of the shared subject, re-noised with five
    seeds: every polyline passes import's check."""
    gen = json.loads((subject / "truth" / "generation.json").read_text())
    poses = json.loads((subject / "truth" / "poses.json").read_text())
    scale = gen["shape"]["scale"]
    noise = NoiseModel()
    for pose in POSES:
        for view in VIEWS:
            proj = Projection(view, "eos", SID[view], 1300.0)
            true = {}
            for bone in BONES:
                mesh = trimesh.load(subject / "mri" / f"{bone}.stl", force="mesh")
                T_mri_c = np.asarray(gen["T_mri_canonical"][bone])
                v_c = trimesh.transform_points(mesh.vertices, np.linalg.inv(T_mri_c))
                cut = {
                    "femur": v_c[:, 1] > anatomy.FEMUR_CUT_Y * scale - anatomy.CUT_MARGIN_MM,
                    "tibia": v_c[:, 1] < -anatomy.TIBIA_CUT_DEPTH * scale + anatomy.CUT_MARGIN_MM,
                    "patella": None,
                }[bone]
                v_w = trimesh.transform_points(mesh.vertices, np.asarray(poses[pose][bone]))
                true[bone] = true_outline(v_w, mesh.faces, proj, noise.spacing_mm, cut)
            for bone in BONES:
                lines, closed, _ = true[bone]
                others = [true[o][2] for o in BONES if o != bone]
                for seed in range(5):
                    out, stats = noisy_outline(
                        np.random.default_rng(seed), lines, closed, others, noise
                    )
                    assert out, (pose, view, bone, seed)
                    for i, p in enumerate(out):
                        check_polyline(p, closed, source=f"{pose} {view} {bone} {seed}", index=i)
                    assert stats["loop_points_removed"] <= 0.02 * stats["n_points"]


def test_written_outlines_import_and_noise_matches_model(subject: Path) -> None:
    assert _assert_importable(subject) == len(POSES) * len(VIEWS) * len(BONES)
    doc = json.loads((subject / "truth" / "noise.json").read_text())
    expected = NoiseModel().expected_rms_mm
    assert doc["realised"]["rms_mm"] == pytest.approx(expected, rel=0.2)
    removed = sum(o["loop_points_removed"] for o in doc["outlines"].values())
    assert removed <= 0.01 * doc["realised"]["n_points"]


@pytest.mark.slow
@pytest.mark.parametrize("seed", [2019, 7, 123])
def test_generated_cohorts_import(
    tmp_path: Path, seed: int, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Three seeds, one subject each (30 outline files), every outline through import's reader
    (more noise seeds, cheaper: test_outlines_of_a_real_subject_for_several_noise_seeds)."""
    from kneepipe.synth import cohort as generator

    # the outlines do not depend on the trochlear truth (two thirds of a subject's generation)
    monkeypatch.setattr(generator, "_trochlea_truth", lambda *args: {"skipped": True})
    generate_cohort(tmp_path, 1, seed)
    for folder in sorted((tmp_path / "subjects").iterdir()):
        _assert_importable(folder)
    assert imaging.MIN_POLYLINE_POINTS == MIN_POINTS
