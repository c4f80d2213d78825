"""MRI label volumes (NIfTI, NRRD) -> one bone surface per label, in physical millimetres.

Frames and units
----------------
The surface of a bone is extracted by marching cubes (:func:`skimage.measure.marching_cubes`, level
0.5 on the bone's binary mask) in **voxel index space** ``(i, j, k)`` -- the array axes of the file
-- and mapped to millimetres with the file's own 4x4 affine ``T_mm_index`` (``p_mm = T_mm_index @
[i, j, k, 1]``, voxel centres at integer indices). The mesh frame is the scanner frame of the file,
without conversion:

* NIfTI (nibabel): ``img.affine`` (sform, else qform), i.e. the file's RAS+ frame (x increases
  towards the patient's Right, y Anterior, z Superior).
  ``xyzt_units`` of metres or micrometres are converted to mm (recorded in the report).
* NRRD (pynrrd): ``space directions`` (row ``a`` is the mm step of array axis ``a``) and ``space
  origin`` give the mapping into the frame named by ``space``. A ``left-posterior-superior`` (LPS,
  the 3D Slicer and ITK default) file is converted to RAS by negating x and y -- a proper rotation
  (180 deg about z), so handedness and hence the knee's side are unaffected -- so that surfaces
  from NIfTI and NRRD, and landmarks from Slicer files (:mod:`kneepipe.io.landmarks` returns RAS),
  share one convention. ``right-anterior-superior`` is RAS already; ``scanner-xyz`` and
  ``3D-right-handed`` are kept as they are. Left-handed spaces (``3D-left-handed``,
  ``left-anterior-superior``) are refused. Without ``space directions`` the per-axis ``spacings``
  are used with the origin at 0. ``space units`` other than mm are converted.

Caveat: a mesh file exported separately (STL from Slicer is written in LPS by default) is read as
it is; kneepipe cannot tell its frame, so the lab must keep meshes and landmarks in one frame.

A file without any voxel size cannot give millimetres and is refused. The mask is padded by one
background voxel on every side so every surface is closed, then cropped to the label's bounding
box (speed). Optional smoothing is Taubin's lambda/mu filter (``trimesh.smoothing.filter_taubin``),
which shrinks the volume far less than Laplacian smoothing. The surfaces then go through the same
validation and safe repairs as mesh files (:func:`kneepipe.io.meshes.mesh_from_arrays`).
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import trimesh
from numpy.typing import NDArray
from skimage.measure import marching_cubes

from ..errors import InputError
from .meshes import MeshReport, mesh_from_arrays

_UNIT_TO_MM = {"mm": 1.0, "millimeter": 1.0, "millimetre": 1.0, "m": 1000.0, "meter": 1000.0,
               "metre": 1000.0, "cm": 10.0, "um": 1e-3, "micron": 1e-3, "micrometer": 1e-3}
_RIGHT_HANDED_NRRD = {"right-anterior-superior", "ras", "left-posterior-superior", "lps",
                      "scanner-xyz", "3d-right-handed"}
_LEFT_HANDED_NRRD = {"left-anterior-superior", "las", "3d-left-handed"}


@dataclass
class LabelVolume:
    """A label volume and its voxel-to-millimetre mapping.

    Attributes
    ----------
    labels : (I, J, K) int ndarray
        Label value per voxel, array (index) order of the file.
    T_mm_index : (4, 4) float ndarray
        Affine from voxel index ``(i, j, k, 1)`` (voxel centres at integers) to scanner mm.
    frame : str
        Name of the scanner frame (``"RAS"`` for NIfTI, the NRRD ``space`` field).
    source : str
        File name.
    notes : list of str
        Unit conversions and other remarks for the report.
    segments : dict of str to int
        Segment name -> label value, from a 3D Slicer segmentation (``.seg.nrrd``: the header's
        ``SegmentN_Name`` and ``SegmentN_LabelValue``); empty for other files.
    """

    labels: NDArray[np.integer]
    T_mm_index: NDArray[np.float64]
    frame: str
    source: str
    notes: list[str] = field(default_factory=list)
    segments: dict[str, int] = field(default_factory=dict)

    def label_of(self, bone: str) -> tuple[int, str] | None:
        """(label value, segment name) of the one segment named for ``bone``, or None.

        A segment is the bone's when its name, lower-cased, contains the bone's name as a word
        (``Femur``, ``femur_bone``, ``Right Patella``) and no word of
        :data:`kneepipe.paths.NOT_BONE_WORDS` (``femur cartilage`` is not the femur).
        """
        import re

        from ..paths import NOT_BONE_WORDS

        hits = [
            (value, name)
            for name, value in self.segments.items()
            if re.search(rf"(^|[^a-z]){bone}([^a-z]|$)", name.lower())
            and not any(w in name.lower() for w in NOT_BONE_WORDS)
        ]
        return hits[0] if len(hits) == 1 else None

    @property
    def voxel_size_mm(self) -> NDArray[np.float64]:
        """(3,) length of each index axis step (mm)."""
        return np.linalg.norm(self.T_mm_index[:3, :3], axis=0)

    def present_labels(self) -> list[int]:
        """Sorted non-zero label values present in the volume."""
        return [int(x) for x in np.unique(self.labels) if x != 0]


def read_label_volume(path: str | Path) -> LabelVolume:
    """Read a NIfTI (``.nii``, ``.nii.gz``) or NRRD (``.nrrd``) label volume.

    Parameters
    ----------
    path : str or Path

    Returns
    -------
    LabelVolume

    Raises
    ------
    InputError
        Unreadable or truncated file, not 3-D, non-integer labels, no or invalid voxel size,
        left-handed NRRD space.
    """
    path = Path(path)
    name = path.name.lower()
    if not path.is_file():
        raise InputError(path, "file not found", "check the subject's mri/ folder")
    segments: dict[str, int] = {}
    if name.endswith((".nii", ".nii.gz")):
        data, affine, frame, notes = _read_nifti(path)
    elif name.endswith(".nrrd"):
        data, affine, frame, notes, segments = _read_nrrd(path)
    else:
        raise InputError(path, "unsupported label volume format",
                         "save the label map as NIfTI (.nii/.nii.gz) or NRRD (.nrrd)")
    data = np.squeeze(np.asarray(data)) if np.asarray(data).ndim > 3 else np.asarray(data)
    if data.ndim != 3:
        raise InputError(path, f"expected a 3-D label volume, got an array of shape {data.shape}",
                         "save one 3-D label map (one integer label per bone)")
    if data.dtype.kind == "f":
        if not np.all(np.isfinite(data)) or not np.array_equal(data, np.round(data)):
            raise InputError(path, "voxel values are not integer labels (a grey-level image?)",
                             "export the segmentation as a label map")
        data = data.astype(np.int64)
    elif data.dtype.kind not in "iub":
        raise InputError(path, f"unsupported voxel type {data.dtype}",
                         "export the segmentation as an integer label map")
    if not np.all(np.isfinite(affine)) or abs(np.linalg.det(affine[:3, :3])) < 1e-12:
        raise InputError(path, "the voxel-to-mm mapping (affine / space directions) is missing, "
                         "singular or not finite", "save the label map with its voxel spacing")
    return LabelVolume(labels=data, T_mm_index=np.asarray(affine, dtype=float), frame=frame,
                       source=path.name, notes=notes, segments=segments)


def surface_from_labels(
    volume: LabelVolume, label: int, *, bone: str, smoothing_iterations: int = 0,
    path: str | Path | None = None,
) -> tuple[trimesh.Trimesh, MeshReport]:
    """Extract, validate and (optionally) smooth the surface of one label.

    Parameters
    ----------
    volume : LabelVolume
    label : int
        Label value of the bone (study.yaml ``import.label_map``).
    bone : str
        Bone name (for messages and the units check).
    smoothing_iterations : int, keyword-only
        Taubin smoothing passes (0: none).
    path : str or Path or None
        File named in errors (default: ``volume.source``).

    Returns
    -------
    mesh : trimesh.Trimesh
        Vertices (V, 3) in the volume's scanner frame, mm; outward winding.
    report : MeshReport

    Raises
    ------
    InputError
        The label is not in the volume (the message names the label, the bone and the labels
        present).
    """
    where = Path(path) if path is not None else Path(volume.source)
    mask = volume.labels == label
    if not np.any(mask):
        present = volume.present_labels()
        raise InputError(where, f"label {label} ({bone}) is not in the volume; labels present: "
                         f"{present[:20]}", f"set import.label_map.{bone} in study.yaml to the "
                         f"{bone}'s label, or add the {bone} to the segmentation",
                         field=f"import.label_map.{bone}")
    idx = np.argwhere(mask)
    lo = idx.min(axis=0) - 1
    hi = idx.max(axis=0) + 2
    padded = np.zeros(tuple(hi - lo), dtype=np.float32)
    crop_lo = np.maximum(lo, 0)
    crop_hi = np.minimum(hi, mask.shape)
    sub = mask[crop_lo[0]:crop_hi[0], crop_lo[1]:crop_hi[1], crop_lo[2]:crop_hi[2]]
    off = crop_lo - lo
    padded[off[0]:off[0] + sub.shape[0], off[1]:off[1] + sub.shape[1],
           off[2]:off[2] + sub.shape[2]] = sub
    verts_index, faces, _, _ = marching_cubes(padded, level=0.5, allow_degenerate=False)
    if np.linalg.det(volume.T_mm_index[:3, :3]) > 0:
        # marching_cubes winds faces inwards for a bright object in index space; an affine with
        # positive determinant keeps that, so flip to outward here (a negative one flips it).
        faces = faces[:, ::-1]
    verts_index = verts_index + lo  # back to the file's voxel indices
    verts_mm = verts_index @ volume.T_mm_index[:3, :3].T + volume.T_mm_index[:3, 3]
    repairs: list[str] = []
    if smoothing_iterations > 0:
        tmp = trimesh.Trimesh(verts_mm, faces, process=False, validate=False)
        tmp.merge_vertices()
        trimesh.smoothing.filter_taubin(tmp, lamb=0.5, nu=0.53,
                                        iterations=int(smoothing_iterations))
        verts_mm, faces = np.asarray(tmp.vertices), np.asarray(tmp.faces)
        repairs.append(f"Taubin smoothing, {int(smoothing_iterations)} passes")
    mesh, report = mesh_from_arrays(verts_mm, faces, source=where, bone=bone)
    report.repairs = repairs + report.repairs
    return mesh, report


def volume_info(volume: LabelVolume) -> dict[str, Any]:
    """JSON-able description of a volume for the import report.

    Parameters
    ----------
    volume : LabelVolume
        The label volume read for the import.

    Returns
    -------
    dict
        ``source``, ``frame``, ``shape`` (voxels), ``voxel_size_mm``, ``T_mm_index`` (4x4
        nested list: voxel index -> mm), ``labels_present``, ``segments`` and ``notes``.
    """
    return {"source": volume.source, "frame": volume.frame, "shape": list(volume.labels.shape),
            "voxel_size_mm": [float(x) for x in volume.voxel_size_mm],
            "T_mm_index": volume.T_mm_index.tolist(), "labels_present": volume.present_labels(),
            "segments": dict(volume.segments), "notes": list(volume.notes)}


# ------------------------------------------------------------------------------------------
def _read_nifti(path: Path) -> tuple[NDArray, NDArray, str, list[str]]:
    import nibabel as nib

    try:
        img = nib.load(str(path))
        data = np.asanyarray(img.dataobj)
        affine = np.array(img.affine, dtype=float)
        space_unit = img.header.get_xyzt_units()[0]
    except Exception as exc:  # nibabel / gzip / numpy raise many kinds on a corrupt file
        raise InputError(path, f"cannot read as NIfTI ({type(exc).__name__}: {str(exc)[:120]}); "
                         "the file is corrupt, truncated or not NIfTI",
                         "re-export the label map as .nii.gz") from None
    notes: list[str] = []
    factor = {"meter": 1000.0, "micron": 1e-3}.get(space_unit, 1.0)
    if factor != 1.0:
        affine[:3, :] *= factor
        notes.append(f"voxel units {space_unit} converted to mm (x{factor:g})")
    return data, affine, "RAS", notes


def _slicer_segments(header: dict) -> dict[str, int]:
    """Segment name -> label value of a 3D Slicer ``.seg.nrrd`` header (empty when none)."""
    out: dict[str, int] = {}
    for key, value in header.items():
        m = re.fullmatch(r"Segment(\d+)_Name", str(key))
        if not m:
            continue
        label = header.get(f"Segment{m.group(1)}_LabelValue", int(m.group(1)) + 1)
        try:
            out[str(value)] = int(label)
        except (TypeError, ValueError):
            continue
    return out


def _read_nrrd(path: Path) -> tuple[NDArray, NDArray, str, list[str], dict[str, int]]:
    import nrrd

    try:
        data, header = nrrd.read(str(path))
    except Exception as exc:  # pynrrd raises NRRDError, ValueError, zlib errors, ...
        raise InputError(path, f"cannot read as NRRD ({type(exc).__name__}: {str(exc)[:120]}); "
                         "the file is corrupt, truncated or not NRRD",
                         "re-export the label map as .nrrd") from None
    data = np.asarray(data)
    notes: list[str] = []
    space = str(header.get("space", "scanner-xyz")).lower()
    if space in _LEFT_HANDED_NRRD:
        raise InputError(path, f"left-handed NRRD space {space!r} is not supported",
                         "resave the label map in RAS or LPS space", field="space")
    if space not in _RIGHT_HANDED_NRRD:
        notes.append(f"unrecognised NRRD space {space!r}: taken as a right-handed mm frame")
    dirs = header.get("space directions")
    try:
        if dirs is not None:
            rows = [np.asarray(r, dtype=float) for r in dirs]
            spatial = [a for a, r in enumerate(rows) if r.shape == (3,) and np.all(np.isfinite(r))]
            if len(spatial) != 3:
                raise ValueError("need three spatial axes")
            other = [a for a in range(data.ndim) if a not in spatial]
            if any(data.shape[a] != 1 for a in other):
                raise ValueError(
                    "non-spatial axis with more than one sample (a 3D Slicer segmentation with "
                    "overlapping segments is stored in several layers: export it as a labelmap, "
                    "Segmentations module > Export to labelmap node)"
                )
            data = data.transpose(spatial + other).reshape(tuple(data.shape[a] for a in spatial))
            M = np.stack([rows[a] for a in spatial], axis=1)  # column a = mm step of axis a
            origin = np.asarray(header.get("space origin", np.zeros(3)), dtype=float)
        else:
            spacings = header.get("spacings")
            if spacings is None:
                raise ValueError("no voxel size")
            M = np.diag(np.asarray(spacings, dtype=float)[:3])
            origin = np.zeros(3)
            notes.append("no space directions: axis-aligned spacings used, origin 0")
        if origin.shape != (3,):
            raise ValueError("space origin must have 3 values")
    except (ValueError, TypeError, IndexError) as exc:
        raise InputError(path, f"cannot build the voxel-to-mm mapping: {exc}",
                         "save the label map with 'space directions' and 'space origin'",
                         field="space directions") from None
    units = header.get("space units")
    if units is not None:
        unit_list = [str(u).lower() for u in (units if not isinstance(units, str) else [units])]
        factors = {_UNIT_TO_MM.get(u) for u in unit_list}
        if None in factors or len(factors) != 1:
            raise InputError(path, f"unsupported space units {unit_list}",
                             "save the label map in millimetres", field="space units")
        factor = factors.pop()
        if factor != 1.0:
            M = M * factor
            origin = origin * factor
            notes.append(f"space units {unit_list[0]} converted to mm (x{factor:g})")
    T = np.eye(4)
    T[:3, :3] = M
    T[:3, 3] = origin
    frame = space
    if space in ("left-posterior-superior", "lps"):
        T = np.diag([-1.0, -1.0, 1.0, 1.0]) @ T  # LPS -> RAS: x and y negated
        frame = "RAS"
        notes.append("NRRD space LPS converted to RAS (x and y negated)")
    elif space in ("right-anterior-superior", "ras"):
        frame = "RAS"
    return data, T, frame, notes, _slicer_segments(header)
