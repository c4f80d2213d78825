"""Synthetic EOS radiographs of a generated subject, with what made them kept as truth.

For each pose and view: the X-ray line integral through the posed knee, exposed with quantum
noise and detector blur, written as a 16-bit EOS-like DICOM (or TIFF) with the geometry tags
:mod:`kneepipe.io.dicom` reads, and a JSON sidecar with the pixel grid.

What is rendered
----------------
Bones: a cortical shell of ``cortex_mm`` over a cancellous interior, each bone meshed from the
generator's exact implicit surface (:mod:`kneepipe.synth.anatomy`) at ``voxel_mm`` (the
outer surface at level 0 and the inner one at level ``-cortex_mm`` of the same field, so the
two cannot cross), much finer than the MRI meshes the pipeline reads (8,000 faces, ~2.5 mm).
Soft tissue: thigh and shank as cylinders of ``thigh_radius_mm`` / ``shank_radius_mm`` about
the femoral and tibial long axes, joined at the knee by a sphere of ``knee_radius_mm`` about
the epicondylar midpoint (one closed union, meshed at 4 mm). No fibula, no contralateral knee
(the generator has neither).

Physics: Beer-Lambert, ``I = I0 exp(-sum mu_k L_k)`` with path lengths ``L_k`` from
:func:`kneepipe.geometry.drr.path_length_image` and linear attenuation coefficients at an
effective energy of 60 keV (NIST XCOM mass attenuation of ICRU-44 tissues times their
densities, rounded; values from memory of the tables, not re-checked against them here):
cortical bone 0.060 /mm (1.92 g/cm^3), cancellous bone with marrow 0.026 /mm (~1.18 g/cm^3),
soft tissue 0.022 /mm (1.06 g/cm^3). The expected photon count ``I`` is blurred by a Gaussian
detector response of ``blur_fwhm_mm`` (at the isocentre plane), then drawn from a Poisson
law with ``photons_per_pixel`` unattenuated photons. The written value is
``round((-ln(counts / I0) + RESCALE_OFFSET) / RESCALE_SLOPE)`` (16 bit; the DICOM carries
``RescaleSlope`` / ``RescaleIntercept``), bright where the body attenuates, as EOS shows it.

What registration must not see (issue 24): the densities, the cortical shell, the soft
tissue and the exact surfaces are the renderer's; an image-based registration works from the
MRI meshes and the image alone. The path-length kernel is shared, and is tested on its own
against analytic chords (tests/geometry/test_drr.py).
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import trimesh
from numpy.typing import NDArray
from scipy.ndimage import gaussian_filter

from ..geometry.drr import DetectorGrid, path_length_image
from ..geometry.projection import Projection
from . import anatomy

FloatArray = NDArray[np.float64]
BONES = ("femur", "tibia", "patella")
VIEWS = ("frontal", "lateral")

#: 16-bit encoding of the log attenuation A = -ln(I / I0): value = (A + offset) / slope.
RESCALE_SLOPE = 1e-4
RESCALE_OFFSET = 0.5


@dataclass(frozen=True)
class RadiographModel:
    """The renderer's physics and anatomy (defaults: module docstring; lengths mm)."""

    mu_cortical_per_mm: float = 0.060
    mu_cancellous_per_mm: float = 0.026
    mu_soft_per_mm: float = 0.022
    cortex_mm: float = 1.5
    thigh_radius_mm: float = 62.0
    shank_radius_mm: float = 48.0
    knee_radius_mm: float = 56.0
    photons_per_pixel: float = 4000.0
    blur_fwhm_mm: float = 0.35
    pixel_mm: float = 0.179
    margin_mm: float = 30.0
    voxel_mm: float = 1.1

    def __post_init__(self) -> None:
        for name, value in asdict(self).items():
            if not value > 0:
                raise ValueError(f"RadiographModel.{name} must be > 0, got {value!r}")


@dataclass(frozen=True)
class BoneLayers:
    """One bone's outer (periosteal) and inner (endosteal) surface, canonical frame (mm)."""

    outer: trimesh.Trimesh
    inner: trimesh.Trimesh


def bone_layers(
    shape: anatomy.BoneShape, tuberosity_unit: FloatArray, model: RadiographModel
) -> dict[str, BoneLayers]:
    """The three bones' two surfaces from one evaluation of each exact field.

    Parameters
    ----------
    shape : BoneShape
        The subject's shape (truth/generation.json ``shape``).
    tuberosity_unit : (3,) float
        Tibial tuberosity (unit-scale canonical mm; truth/generation.json).
    model : RadiographModel

    Returns
    -------
    dict
        bone -> :class:`BoneLayers`, canonical frame of the bone scaled by ``shape.scale``.
    """
    tub = np.asarray(tuberosity_unit, dtype=float)
    fields = {
        "femur": (lambda p: anatomy.femur_sdf(p, shape), anatomy.FEMUR_BOUNDS),
        "tibia": (lambda p: anatomy.tibia_sdf(p, shape, tub), anatomy.TIBIA_BOUNDS),
        "patella": (lambda p: anatomy.patella_sdf(p, shape), anatomy.PATELLA_BOUNDS),
    }
    out = {}
    for bone, (sdf, bounds) in fields.items():
        volume, origin = anatomy.sdf_on_grid(sdf, bounds, shape.scale, model.voxel_mm)
        outer = anatomy.level_set_mesh(volume, origin, model.voxel_mm, 0.0)
        inner = anatomy.level_set_mesh(volume, origin, model.voxel_mm, -model.cortex_mm)
        out[bone] = BoneLayers(outer, inner)
    return out


#: Voxel of the soft tissue's marching cubes (mm): the limb is smooth (radius ~ 50-60 mm), so
#: linear interpolation of its distance field errs by ~ h^2 / (8 R) = 0.03 mm.
SOFT_TISSUE_VOXEL_MM = 4.0


def soft_tissue_mesh(
    T_world_femur_c: FloatArray,
    T_world_tibia_c: FloatArray,
    scale: float,
    model: RadiographModel,
) -> trimesh.Trimesh:
    """Thigh, knee and shank as one closed body in the world frame (mm).

    Parameters
    ----------
    T_world_femur_c, T_world_tibia_c : (4, 4) float
        The femur's and tibia's canonical frames (origin at the epicondylar midpoint and the
        plateau, y proximal) in the EOS world at this pose.
    scale : float
        Subject scale (the bones' lengths).
    model : RadiographModel
        Soft-tissue radii and image margin (mm).

    Returns
    -------
    trimesh.Trimesh
        Closed surface of two capsules (thigh, shank) and a knee sphere, EOS world, mm; it
        reaches past the bones' cut ends.
    """
    knee = T_world_femur_c[:3, 3]
    beyond = model.margin_mm + 20.0  # past the bones' cut ends: past the image's edge
    hip_ward = T_world_femur_c[:3, :3] @ np.array([0.0, anatomy.FEMUR_CUT_Y * scale + beyond, 0])
    ankle_ward = T_world_tibia_c[:3, :3] @ np.array(
        [0.0, -(anatomy.TIBIA_CUT_DEPTH * scale + beyond), 0.0]
    )
    thigh = (knee, knee + hip_ward, model.thigh_radius_mm)
    shank = (T_world_tibia_c[:3, 3], T_world_tibia_c[:3, 3] + ankle_ward, model.shank_radius_mm)
    reach = max(model.thigh_radius_mm, model.shank_radius_mm, model.knee_radius_mm) + 4.0
    ends = np.array([thigh[0], thigh[1], shank[0], shank[1]])
    lo, hi = ends.min(axis=0) - reach, ends.max(axis=0) + reach
    h = SOFT_TISSUE_VOXEL_MM
    axes = [np.arange(a, b + h, h) for a, b in zip(lo, hi, strict=True)]
    X, Y, Z = np.meshgrid(*axes, indexing="ij")
    p = np.stack([X.ravel(), Y.ravel(), Z.ravel()], axis=-1)
    field = np.minimum.reduce([
        _capsule_distance(p, *thigh),
        _capsule_distance(p, *shank),
        np.linalg.norm(p - knee, axis=1) - model.knee_radius_mm,
    ]).reshape(X.shape)
    return anatomy.level_set_mesh(np.pad(field, 1, constant_values=h), lo - h, h, 0.0)


def _capsule_distance(p: FloatArray, a: FloatArray, b: FloatArray, r: float) -> FloatArray:
    """Signed distance (mm) of points ``p`` (n, 3) to the capsule of radius ``r`` on a-b."""
    ab = b - a
    s = np.clip((p - a) @ ab / (ab @ ab), 0.0, 1.0)
    return np.linalg.norm(p - (a + s[:, None] * ab), axis=1) - r


def line_integral(
    bones_world: dict[str, BoneLayers],
    soft_world: trimesh.Trimesh,
    projection: Projection,
    grid: DetectorGrid,
    model: RadiographModel,
) -> FloatArray:
    """``sum_k mu_k L_k`` per pixel (dimensionless), bones replacing the soft tissue they fill.

    Parameters
    ----------
    bones_world : dict
        bone -> :class:`BoneLayers` already posed in the EOS world (mm).
    soft_world : trimesh.Trimesh
        The soft-tissue body in the world (mm).
    projection : Projection
        The view's projection model.
    grid : DetectorGrid
        The image's pixel grid (detector mm at the isocentre plane).
    model : RadiographModel
        Attenuation coefficients of the tissues (per mm).

    Returns
    -------
    (n_rows, n_cols) float
    """
    def length(mesh: trimesh.Trimesh) -> FloatArray:
        return path_length_image(mesh.vertices, mesh.faces, projection, grid)

    total = model.mu_soft_per_mm * smooth_path_length(soft_world, projection, grid)
    for layers in bones_world.values():
        outer, inner = length(layers.outer), length(layers.inner)
        total += (model.mu_cortical_per_mm - model.mu_soft_per_mm) * (outer - inner)
        total += (model.mu_cancellous_per_mm - model.mu_soft_per_mm) * inner
    return total


#: The soft tissue is rendered on pixels this many times coarser and interpolated (it is
#: smooth inside the limb; at the skin the interpolation blurs its edge by ~ 0.7 mm).
SOFT_TISSUE_COARSENING = 4


def smooth_path_length(
    mesh: trimesh.Trimesh, projection: Projection, grid: DetectorGrid
) -> FloatArray:
    """Path length (mm) through a smooth body on ``grid``, rendered on a coarser grid
    (:data:`SOFT_TISSUE_COARSENING`) and interpolated bilinearly.

    Parameters
    ----------
    mesh : trimesh.Trimesh
        A closed body, EOS world, mm.
    projection : Projection
        The view's projection model.
    grid : DetectorGrid
        The image's pixel grid (detector mm at the isocentre plane).

    Returns
    -------
    (n_rows, n_cols) float
        Path length of each pixel's ray through the body (mm).
    """
    from scipy.ndimage import map_coordinates

    k = SOFT_TISSUE_COARSENING
    coarse = DetectorGrid(
        grid.pixel_mm * k, grid.n_rows // k + 2, grid.n_cols // k + 2, grid.c0 / k, grid.r0 / k
    )
    image = path_length_image(mesh.vertices, mesh.faces, projection, coarse)
    rows, cols = np.meshgrid(np.arange(grid.n_rows), np.arange(grid.n_cols), indexing="ij")
    # a fine pixel's (u, v) in coarse pixel indices
    at = np.stack([(rows - grid.r0) / k + coarse.r0, (cols - grid.c0) / k + coarse.c0])
    return map_coordinates(image, at, order=1, mode="nearest")


def expose(attenuation: FloatArray, model: RadiographModel, rng: np.random.Generator) -> FloatArray:
    """Blurred, photon-counted log attenuation ``-ln(counts / I0)`` (per pixel).

    The expected counts ``I0 exp(-attenuation)`` are blurred by the detector's Gaussian
    (``blur_fwhm_mm``) and drawn from a Poisson law; a pixel that counts nothing is given half
    a photon (its log attenuation stays finite).

    Parameters
    ----------
    attenuation : (n_rows, n_cols) float
        Line integral of the attenuation per pixel (dimensionless).
    model : RadiographModel
        The renderer's physics and anatomy (lengths mm).
    rng : numpy.random.Generator
        The photon noise.

    Returns
    -------
    (n_rows, n_cols) float
        Measured log attenuation (dimensionless).
    """
    sigma_px = model.blur_fwhm_mm / (2.0 * np.sqrt(2.0 * np.log(2.0))) / model.pixel_mm
    expected = gaussian_filter(
        model.photons_per_pixel * np.exp(-attenuation), sigma_px, mode="nearest"
    )
    counts = rng.poisson(expected).astype(float)
    return -np.log(np.maximum(counts, 0.5) / model.photons_per_pixel)


def encode_uint16(log_attenuation: FloatArray) -> NDArray[np.uint16]:
    """The 16-bit pixel values of :data:`RESCALE_SLOPE` / :data:`RESCALE_OFFSET`.

    Parameters
    ----------
    log_attenuation : (n_rows, n_cols) float
        Log attenuation (dimensionless).

    Returns
    -------
    (n_rows, n_cols) uint16
        ``round((log_attenuation + RESCALE_OFFSET) / RESCALE_SLOPE)``, clipped to 0-65535.
    """
    value = np.round((log_attenuation + RESCALE_OFFSET) / RESCALE_SLOPE)
    return np.clip(value, 0, 65535).astype(np.uint16)


def decode_uint16(pixels: NDArray[np.integer]) -> FloatArray:
    """Log attenuation from the 16-bit values (the inverse of :func:`encode_uint16`).

    Parameters
    ----------
    pixels : (n_rows, n_cols) integer
        Stored values.

    Returns
    -------
    (n_rows, n_cols) float
        ``pixels * RESCALE_SLOPE - RESCALE_OFFSET``.
    """
    return np.asarray(pixels, dtype=float) * RESCALE_SLOPE - RESCALE_OFFSET


def knee_grid(
    bones_world: dict[str, BoneLayers], projection: Projection, model: RadiographModel
) -> DetectorGrid:
    """The pixel grid covering the projected bones plus ``margin_mm`` on every side.

    Parameters
    ----------
    bones_world : dict of str to BoneLayers
        The posed bones, EOS world, mm.
    projection : Projection
        The view's projection model.
    model : RadiographModel
        The renderer's physics and anatomy (lengths mm).

    Returns
    -------
    DetectorGrid
        Pitch ``model.pixel_mm``; bounds rounded outward to whole pixels from ``u = v = 0``.
    """
    uv = np.vstack([projection.project(b.outer.vertices) for b in bones_world.values()])
    lo, hi = uv.min(axis=0) - model.margin_mm, uv.max(axis=0) + model.margin_mm
    px = model.pixel_mm  # whole pixels from u = v = 0, so that the origin is a pixel centre
    lo, hi = np.floor(lo / px) * px, np.ceil(hi / px) * px
    return DetectorGrid.covering((lo[0], hi[0]), (lo[1], hi[1]), model.pixel_mm)


def posed(layers: BoneLayers, T_world_c: FloatArray) -> BoneLayers:
    """Both surfaces moved by ``T_world_c`` (4, 4).

    Parameters
    ----------
    layers : BoneLayers
        Outer and inner surfaces, bone canonical frame (mm).
    T_world_c : (4, 4) float
        Bone canonical frame -> EOS world (mm).

    Returns
    -------
    BoneLayers
        Moved copies (``layers`` is unchanged).
    """
    return BoneLayers(
        layers.outer.copy().apply_transform(T_world_c),
        layers.inner.copy().apply_transform(T_world_c),
    )


def subject_poses(subject_dir: Path) -> tuple[dict, dict[str, dict[str, FloatArray]]]:
    """truth/generation.json and, per EOS pose, each bone's canonical frame in the world.

    ``T_world_c = T_world_mesh @ T_mri_canonical`` from truth/poses.json and
    truth/generation.json (the truth the generator wrote; nothing the pipeline computes).

    Parameters
    ----------
    subject_dir : Path
        A subject folder written by :func:`kneepipe.synth.generate_subject`.

    Returns
    -------
    generation : dict
        The content of truth/generation.json.
    frames : dict of str to dict of str to (4, 4) float
        Pose -> bone -> ``T_world_c`` (mm), for every pose of truth/poses.json.
    """
    truth = subject_dir / "truth"
    gen = json.loads((truth / "generation.json").read_text())
    poses = json.loads((truth / "poses.json").read_text())
    T_mri_c = {b: np.asarray(gen["T_mri_canonical"][b], dtype=float) for b in BONES}
    frames = {
        pose: {b: np.asarray(doc[b], dtype=float) @ T_mri_c[b] for b in BONES}
        for pose, doc in poses.items()
    }
    return gen, frames


def render_subject(
    subject_dir: str | Path,
    rng: np.random.Generator,
    *,
    model: RadiographModel | None = None,
    image_format: str = "dicom",
    source_isocentre_mm: dict[str, float] | None = None,
    source_detector_mm: float = 1300.0,
) -> list[Path]:
    """Render every EOS pose and view of a generated subject and write the images.

    Writes ``eos/<pose>/<view>.dcm`` (``image_format="dicom"``, needs pydicom) or
    ``eos/<pose>/<view>.tif`` (``"tiff"``), each with ``eos/<pose>/<view>_image.json`` (the
    pixel grid: ``pixel_mm``, ``c0``, ``r0``, size, and f, D), and ``truth/radiographs.json``
    (the model). Reads only the subject's truth (poses, shape).

    Parameters
    ----------
    subject_dir : str or Path
        A subject folder written by :func:`kneepipe.synth.generate_subject`.
    rng : numpy.random.Generator
        The photon noise.
    model : RadiographModel, optional
    image_format : {'dicom', 'tiff'}
    source_isocentre_mm : dict, optional
        f per view (default the generator's, frontal 987 and lateral 918 mm).
    source_detector_mm : float
        D (mm).

    Returns
    -------
    list of Path
        The image files written.
    """
    from ..io.atomic import write_json, write_text

    if image_format not in ("dicom", "tiff"):
        raise ValueError(f"image_format must be 'dicom' or 'tiff', got {image_format!r}")
    model = model or RadiographModel()
    f_of = source_isocentre_mm or {"frontal": 987.0, "lateral": 918.0}
    subject_dir = Path(subject_dir)
    gen, frames = subject_poses(subject_dir)
    shape = anatomy.BoneShape(**gen["shape"])
    layers = bone_layers(shape, np.asarray(gen["tuberosity_unit"]), model)
    written = []
    for pose, T_world_c in frames.items():
        bones = {b: posed(layers[b], T_world_c[b]) for b in BONES}
        soft = soft_tissue_mesh(T_world_c["femur"], T_world_c["tibia"], shape.scale, model)
        for view in VIEWS:
            projection = Projection(view, gen["projection"], f_of[view], source_detector_mm)
            grid = knee_grid(bones, projection, model)
            image = encode_uint16(
                expose(line_integral(bones, soft, projection, grid, model), model, rng)
            )
            folder = subject_dir / "eos" / pose
            sidecar = {**grid.to_dict(), "source_isocentre_mm": f_of[view],
                       "source_detector_mm": source_detector_mm,
                       "value": "log attenuation = value * rescale_slope + rescale_intercept",
                       "rescale_slope": RESCALE_SLOPE, "rescale_intercept": -RESCALE_OFFSET}
            write_json(folder / f"{view}_image.json", sidecar)
            written.append(_write_image(folder, view, image, image_format, model.pixel_mm,
                                        f_of[view], source_detector_mm))
    doc = {"model": asdict(model), "image_format": image_format,
           "rescale_slope": RESCALE_SLOPE, "rescale_intercept": -RESCALE_OFFSET}
    write_text(subject_dir / "truth" / "radiographs.json", json.dumps(doc, indent=1))
    return written


def _write_image(
    folder: Path, view: str, image: NDArray[np.uint16], image_format: str,
    pixel_mm: float, f: float, d: float,
) -> Path:
    if image_format == "dicom":
        from ..io.dicom import write_eos_dicom

        return write_eos_dicom(
            folder / f"{view}.dcm", image, pixel_mm=pixel_mm, source_isocentre_mm=f,
            source_detector_mm=d, rescale_slope=RESCALE_SLOPE,
            rescale_intercept=-RESCALE_OFFSET,
        )
    import tifffile

    from ..io.atomic import atomic_path

    dest = folder / f"{view}.tif"
    with atomic_path(dest, suffix=".tif") as tmp:
        tifffile.imwrite(tmp, image)
    return dest


#: Entropy appended to the cohort seed for the photon noise, so that the images have their own
#: random stream and a cohort generated without images is the same file for file.
IMAGE_STREAM = 24


def render_cohort(
    out_dir: str | Path,
    seed: int,
    *,
    model: RadiographModel | None = None,
    image_format: str = "dicom",
) -> list[Path]:
    """Render every subject of a cohort written by :func:`kneepipe.synth.generate_cohort`.

    Subject ``i`` (in folder order) draws its photon noise from
    ``SeedSequence([seed, IMAGE_STREAM]).spawn(n)[i]``: the same seed gives the same images.

    Parameters
    ----------
    out_dir : str or Path
        The cohort folder (it holds ``subjects/``).
    seed : int
        The image seed.
    model : RadiographModel, optional
        Passed to :func:`render_subject`.
    image_format : {'dicom', 'tiff'}
        Passed to :func:`render_subject`.

    Returns
    -------
    list of Path
        The image files written.
    """
    subjects = sorted(p for p in (Path(out_dir) / "subjects").iterdir() if p.is_dir())
    streams = np.random.SeedSequence([int(seed), IMAGE_STREAM]).spawn(len(subjects))
    written: list[Path] = []
    for folder, stream in zip(subjects, streams, strict=True):
        written += render_subject(
            folder, np.random.default_rng(stream), model=model, image_format=image_format
        )
    return written
