"""Synthetic EOS radiographs (kneepipe.synth.radiograph): physics, encoding, files, truth."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import trimesh

from kneepipe.geometry.drr import DetectorGrid, path_length_image
from kneepipe.geometry.projection import Projection
from kneepipe.synth import generate_cohort
from kneepipe.synth import radiograph as rg

COARSE = rg.RadiographModel(pixel_mm=0.5, voxel_mm=2.0, margin_mm=10.0)


def test_bones_replace_the_soft_tissue_they_fill() -> None:
    """A cortical shell over a cancellous core inside soft tissue: mu L adds up per layer."""
    projection = Projection("lateral", "parallel")
    outer = trimesh.creation.box(extents=(20.0, 20.0, 20.0))
    inner = trimesh.creation.box(extents=(16.0, 16.0, 16.0))
    soft = trimesh.creation.box(extents=(60.0, 60.0, 60.0))
    grid = DetectorGrid.covering((-5.0, 5.0), (-5.0, 5.0), 1.0)
    model = rg.RadiographModel()
    got = rg.line_integral(
        {"femur": rg.BoneLayers(outer, inner)}, soft, projection, grid, model
    )
    want = 0.060 * 4.0 + 0.026 * 16.0 + 0.022 * 40.0  # shell 2 x 2 mm, core 16, tissue 40
    np.testing.assert_allclose(got, want, atol=1e-9)


def test_photon_noise_has_the_spread_of_counting_statistics() -> None:
    model = rg.RadiographModel(photons_per_pixel=4000.0, blur_fwhm_mm=1e-6)
    attenuation = np.full((300, 300), 2.0)
    log_image = rg.expose(attenuation, model, np.random.default_rng(3))
    # var(-ln(N / I0)) ~ 1 / E[N] for Poisson N of mean I0 exp(-A)
    assert log_image.mean() == pytest.approx(2.0, abs=0.005)
    assert log_image.std() == pytest.approx(np.sqrt(np.exp(2.0) / 4000.0), rel=0.03)


def test_sixteen_bit_values_encode_the_log_attenuation() -> None:
    a = np.array([[-0.4, 0.0, 1.2345], [3.0, 5.5, 6.0]])
    back = rg.decode_uint16(rg.encode_uint16(a))
    np.testing.assert_allclose(back, a, atol=rg.RESCALE_SLOPE / 2 + 1e-12)
    assert rg.encode_uint16(np.array([9.0]))[0] == 65535  # saturates, never wraps


def test_soft_tissue_coarse_rendering_matches_the_full_resolution_inside_the_limb() -> None:
    projection = Projection("frontal", "eos")
    limb = trimesh.creation.cylinder(radius=60.0, height=300.0, sections=128)
    grid = DetectorGrid.covering((-70.0, 70.0), (-60.0, 60.0), 0.25)
    full = path_length_image(limb.vertices, limb.faces, projection, grid)
    smooth = rg.smooth_path_length(limb, projection, grid)
    # bilinear interpolation on 1 mm pixels errs by h^2 |L''| / 8, L = 2 sqrt(R^2 - b^2):
    # 0.03 mm where the chord is over 60 mm, 0.3 mm at 30 mm, more at the kinks of a 128-gon
    # (x 0.022 / mm: < 0.01 in the log image, whose bone edges are 0.05-0.3)
    for chord, atol in ((60.0, 0.1), (30.0, 0.4)):
        inside = full > chord
        np.testing.assert_allclose(smooth[inside], full[inside], atol=atol)


@pytest.fixture(scope="module")
def rendered(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("radiographs")
    from kneepipe.synth import cohort

    # the radiographs do not depend on the trochlear truth: skip it
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(cohort, "_trochlea_truth", lambda *args: {"skipped": True})
        generate_cohort(out, 1, 5, target_faces=6000)
    rg.render_cohort(out, 5, model=COARSE)
    return out / "subjects" / "S01"


def test_every_pose_and_view_gets_a_dicom_the_importer_reads(rendered: Path) -> None:
    pytest.importorskip("pydicom")
    from kneepipe.io.dicom import read_eos_dicom

    gen = json.loads((rendered / "truth" / "generation.json").read_text())
    for pose in gen["poses"][:-1]:  # the EOS poses (the last is the MRI pose)
        for view, f in (("frontal", 987.0), ("lateral", 918.0)):
            info, image = read_eos_dicom(rendered / "eos" / pose / f"{view}.dcm", with_image=True)
            grid = json.loads((rendered / "eos" / pose / f"{view}_image.json").read_text())
            assert info.isocentre_pixel_mm() == pytest.approx(0.5)
            assert info.source_isocentre_mm == f and info.source_detector_mm == 1300.0
            assert image.shape == (grid["n_rows"], grid["n_cols"]) and image.dtype == np.uint16
    truth = json.loads((rendered / "truth" / "radiographs.json").read_text())
    assert truth["model"]["pixel_mm"] == 0.5 and truth["image_format"] == "dicom"


def test_the_bones_appear_where_the_true_poses_project_them(rendered: Path) -> None:
    """The patella's footprint in the image (brighter than the soft tissue around it) covers
    the projection of the posed MRI patella mesh."""
    from kneepipe.io.dicom import read_eos_dicom

    poses = json.loads((rendered / "truth" / "poses.json").read_text())
    mesh = trimesh.load(rendered / "mri" / "patella.stl", force="mesh")
    for view, f in (("frontal", 987.0), ("lateral", 918.0)):
        _, image = read_eos_dicom(rendered / "eos" / "EOS_0" / f"{view}.dcm", with_image=True)
        g = json.loads((rendered / "eos" / "EOS_0" / f"{view}_image.json").read_text())
        grid = DetectorGrid(g["pixel_mm"], g["n_rows"], g["n_cols"], g["c0"], g["r0"])
        T = np.asarray(poses["EOS_0"]["patella"])
        v_world = trimesh.transform_points(mesh.vertices, T)
        centre = Projection(view, "eos", f, 1300.0).project(v_world.mean(axis=0)[None])[0]
        col = round(centre[0] / grid.pixel_mm + grid.c0)
        row = round(grid.r0 - centre[1] / grid.pixel_mm)
        a = rg.decode_uint16(image)
        assert 0 < row < grid.n_rows and 0 < col < grid.n_cols
        # the patella centre attenuates more than a point of the image's empty corner
        assert a[row, col] > a[2, 2] + 0.3, view


def test_same_seed_same_images(rendered: Path, tmp_path: Path) -> None:
    import shutil

    from kneepipe.io.dicom import read_eos_dicom

    tiny = rg.RadiographModel(pixel_mm=2.0, voxel_mm=2.5, margin_mm=5.0)
    images = []
    for copy in ("a", "b"):
        shutil.copytree(rendered, tmp_path / copy / "subjects" / "S01")
        rg.render_cohort(tmp_path / copy, 5, model=tiny)
        images.append(read_eos_dicom(tmp_path / copy / "subjects" / "S01" / "eos" / "EOS_45"
                                     / "lateral.dcm", with_image=True)[1])
    np.testing.assert_array_equal(images[0], images[1])


def test_the_register_stage_hashes_the_radiographs_its_qc_draws_on(rendered: Path) -> None:
    from kneepipe.config import load_config
    from kneepipe.paths import StudyPaths
    from kneepipe.stages import register

    cfg = load_config(rendered.parents[1] / "study.yaml", check_files=False)
    paths = StudyPaths.from_config(cfg)
    files = register.inputs(register.settings(cfg), paths, "S01")
    for view in ("frontal", "lateral"):
        assert rendered / "eos" / "EOS_20" / f"{view}.dcm" in files
        assert rendered / "eos" / "EOS_20" / f"{view}_image.json" in files
