"""Bone surface meshes: read STL (ASCII and binary), PLY, OBJ and OFF; write binary PLY.

Reading is strict. A file is parsed with trimesh (``process=False``, so nothing is changed
silently), then only these SAFE repairs are applied, each recorded in the
:class:`MeshReport`:

* merge duplicate vertices (STL stores every triangle's corners separately) and drop vertices no
  face uses;
* drop faces that collapse to a line or a point once duplicates are merged (two equal corner
  indices) and exact duplicate faces (the same three vertices twice);
* make the face winding consistent across each connected surface and, for closed surfaces, turn
  it outwards (positive volume); normals are recomputed from the winding (normals stored in the
  file are not kept).

Everything else is refused with :class:`~kneepipe.errors.InputError`: unreadable, truncated or
empty files, NaN or inf coordinates, face indices out of range, edges shared by more than two
faces (non-manifold), surfaces whose winding cannot be made consistent (non-orientable), and sizes
that say the file is not in millimetres (see :func:`units_check`). Open surfaces (edges used by one
face only, e.g. a tibia cut at the shaft) are accepted and reported as ``watertight: false`` with no
volume; holes are not filled, and their winding is made consistent but their overall orientation
(which side is outside) is kept as in the file, since an open surface does not define it.

Coordinates are kept exactly as in the file (the MRI frame, mm): no recentring, no rescaling.
Known limitation: non-manifold *vertices* (two surfaces touching at one vertex) are not detected.
"""

from __future__ import annotations

import io
import struct
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import trimesh
from numpy.typing import NDArray

from ..errors import InputError
from ..geometry.mesh import Surface
from .atomic import atomic_path

MESH_FORMATS = {".stl": "stl", ".ply": "ply", ".obj": "obj", ".off": "off"}

#: Plausible bounding-box diagonal (mm) of each bone's mesh: (low, high, typical). Knee MRI usually
#: covers the distal femur and proximal tibia (diagonal ~100-250 mm); whole bones reach ~550 mm.
PLAUSIBLE_DIAGONAL_MM: dict[str | None, tuple[float, float, float]] = {
    "femur": (40.0, 900.0, 200.0),
    "tibia": (40.0, 900.0, 200.0),
    "patella": (20.0, 150.0, 55.0),
    None: (20.0, 1000.0, 150.0),
}
#: Unit conversions tried when a size is implausible: factor to multiply by -> unit name.
_UNIT_FACTORS = (
    (1000.0, "metres"), (25.4, "inches"), (10.0, "centimetres"), (0.001, "micrometres"),
)


@dataclass
class MeshReport:
    """What was read and what was repaired (one entry of ``import_report.json``).

    Attributes
    ----------
    source : str
        File name the mesh came from.
    n_vertices, n_faces : int
        Counts after the safe repairs.
    n_components : int
        Connected surfaces (face-adjacency components).
    watertight : bool
        Every edge is shared by exactly two faces.
    volume_mm3 : float or None
        Enclosed volume (mm^3), only for watertight meshes.
    bbox_min_mm, bbox_max_mm : list of 3 float
        Axis-aligned bounding box in the mesh (MRI) frame, mm.
    bbox_diagonal_mm : float
        Length of the bounding-box diagonal (mm).
    units_check : dict
        ``{"status": "ok", "bbox_diagonal_mm": d, "plausible_range_mm": [lo, hi]}``.
    repairs : list of str
        One sentence per repair made (empty when the file needed none).
    """

    source: str
    n_vertices: int
    n_faces: int
    n_components: int
    watertight: bool
    volume_mm3: float | None
    bbox_min_mm: list[float]
    bbox_max_mm: list[float]
    bbox_diagonal_mm: float
    units_check: dict[str, Any]
    repairs: list[str] = field(default_factory=list)

    def to_dict(self) -> dict[str, Any]:
        """JSON-able dict of the report."""
        return asdict(self)


# ------------------------------------------------------------------------------------------
# public API
# ------------------------------------------------------------------------------------------
#: A face whose doubled area is below this fraction of the squared bounding-box diagonal has zero
#: area (collinear corners; 1e-12 of a 100 mm bone is 1e-8 mm^2).
ZERO_AREA_REL = 1e-12


def read_mesh(path: str | Path, *, bone: str | None = None) -> tuple[trimesh.Trimesh, MeshReport]:
    """Read a bone surface mesh, apply the safe repairs and check its units.

    Parameters
    ----------
    path : str or Path
        ``.stl`` (ASCII or binary), ``.ply`` (ASCII or binary), ``.obj`` or ``.off`` file.
    bone : {'femur', 'tibia', 'patella'} or None, keyword-only
        Selects the plausible size range of the units check (None: any bone).

    Returns
    -------
    mesh : trimesh.Trimesh
        Repaired mesh; ``vertices`` (V, 3) float64 in the file's frame (MRI frame, mm),
        ``faces`` (F, 3) int64, consistent winding, outward for closed surfaces.
    report : MeshReport

    Raises
    ------
    InputError
        Unreadable, truncated or empty file, NaN/inf coordinates, non-manifold or non-orientable
        surface, or a size that says metres/inches (the message gives the factor to use).
    """
    path = Path(path)
    fmt = MESH_FORMATS.get(path.suffix.lower())
    if fmt is None:
        raise InputError(path, f"unsupported mesh format {path.suffix!r}",
                         "export the bone as STL, PLY, OBJ or OFF")
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise InputError(path, f"cannot read the file ({exc.strerror or exc})",
                         "check that the file exists and is readable") from None
    vertices, faces = _parse(path, fmt, data)
    return mesh_from_arrays(vertices, faces, source=path, bone=bone)


def mesh_from_arrays(
    vertices: NDArray[np.floating], faces: NDArray[np.integer], *, source: str | Path,
    bone: str | None = None, check_units: bool = True,
) -> tuple[trimesh.Trimesh, MeshReport]:
    """Validate and safely repair a triangle mesh given as arrays (the core of :func:`read_mesh`).

    Parameters
    ----------
    vertices : (V, 3) float
        Vertex coordinates, mm, in the mesh's own frame.
    faces : (F, 3) int
        Vertex indices of each triangle.
    source : str or Path
        File named in errors and in the report.
    bone : str or None
        Bone for the units check.
    check_units : bool
        Run :func:`units_check` (raises for implausible sizes).

    Returns
    -------
    mesh : trimesh.Trimesh
    report : MeshReport
    """
    source = Path(source)
    v = np.asarray(vertices)
    f = np.asarray(faces)
    if v.ndim != 2 or v.shape[1] != 3 or f.ndim != 2 or f.shape[1] != 3:
        raise InputError(source, f"expected (V, 3) vertices and (F, 3) triangles, got {v.shape} "
                         f"and {f.shape}", "export the surface as a triangle mesh")
    if len(v) == 0 or len(f) == 0:
        raise InputError(source, f"empty mesh ({len(v)} vertices, {len(f)} faces)",
                         "re-export the bone surface; the file holds no triangles")
    v = v.astype(np.float64)
    if not np.all(np.isfinite(v)):
        n_bad = int(np.count_nonzero(~np.all(np.isfinite(v), axis=1)))
        raise InputError(source, f"{n_bad} vertices have NaN or infinite coordinates",
                         "re-export the mesh from the segmentation software")
    if np.abs(v).max() > 1e9:
        raise InputError(source, f"coordinates reach {np.abs(v).max():.3g}: implausible in any "
                         "unit", "re-export the mesh in millimetres")
    if not np.issubdtype(f.dtype, np.integer):
        raise InputError(source, "face indices are not integers", "re-export the mesh")
    f = f.astype(np.int64)
    if f.min() < 0 or f.max() >= len(v):
        raise InputError(source, f"face indices out of range (0..{len(v) - 1} allowed, found "
                         f"{int(f.min())}..{int(f.max())}): the file is corrupt or truncated",
                         "re-export the mesh")

    repairs: list[str] = []
    mesh = trimesh.Trimesh(vertices=v, faces=f, process=False, validate=False)

    # -- merge duplicate vertices (exact or to trimesh's 1e-8 merge tolerance) ---------------
    n_v0 = len(mesh.vertices)
    mesh.merge_vertices(merge_tex=True, merge_norm=True)
    mesh.remove_unreferenced_vertices()
    if len(mesh.vertices) < n_v0:
        repairs.append(f"merged duplicate or dropped unused vertices: {n_v0} -> "
                       f"{len(mesh.vertices)}")

    # -- faces that collapsed (repeated corner) and exact duplicates ---------------------------
    fc = mesh.faces
    keep = (fc[:, 0] != fc[:, 1]) & (fc[:, 1] != fc[:, 2]) & (fc[:, 0] != fc[:, 2])
    n_collapsed = int(np.count_nonzero(~keep))
    _, first = np.unique(np.sort(fc, axis=1), axis=0, return_index=True)
    unique_mask = np.zeros(len(fc), dtype=bool)
    unique_mask[first] = True
    n_dup = int(np.count_nonzero(keep & ~unique_mask))
    keep &= unique_mask
    if not np.all(keep):
        mesh = trimesh.Trimesh(mesh.vertices, fc[keep], process=False, validate=False)
        mesh.remove_unreferenced_vertices()
        if n_collapsed:
            repairs.append(f"dropped {n_collapsed} faces with a repeated corner (zero area)")
        if n_dup:
            repairs.append(f"dropped {n_dup} duplicate faces")
    if len(mesh.faces) == 0:
        raise InputError(source, "empty mesh: no face with three distinct corners",
                         "re-export the bone surface")

    # -- zero-area faces with three distinct but collinear corners (slivers) -------------------
    tri = mesh.vertices[mesh.faces]
    area2 = np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    scale = float(np.linalg.norm(np.ptp(mesh.vertices, axis=0)))
    flat = area2 <= ZERO_AREA_REL * scale**2
    if np.all(flat):
        raise InputError(source, f"degenerate mesh: all {len(flat)} faces have zero area "
                         "(collinear corners)", "re-export the bone surface")
    if np.any(flat):
        mesh = trimesh.Trimesh(mesh.vertices, mesh.faces[~flat], process=False, validate=False)
        mesh.remove_unreferenced_vertices()
        repairs.append(f"dropped {int(flat.sum())} zero-area faces (collinear corners)")

    # -- manifold edges ------------------------------------------------------------------------
    edges = np.sort(mesh.edges, axis=1)
    _, counts = np.unique(edges, axis=0, return_counts=True)
    n_nonmanifold = int(np.count_nonzero(counts > 2))
    if n_nonmanifold:
        raise InputError(source, f"non-manifold mesh: {n_nonmanifold} edges are shared by more "
                         "than two faces; this cannot be repaired safely",
                         "clean the surface in the segmentation software (e.g. MeshLab: "
                         "'Repair non manifold edges') and re-export")

    # -- winding and normals ---------------------------------------------------------------------
    before = mesh.faces.copy()
    trimesh.repair.fix_winding(mesh)
    if not mesh.is_winding_consistent:
        raise InputError(source, "the face winding cannot be made consistent (non-orientable "
                         "surface)", "re-export a clean, orientable surface")
    if mesh.is_watertight:
        trimesh.repair.fix_inversion(mesh, multibody=True)
    n_flipped = int(np.count_nonzero(np.any(mesh.faces != before, axis=1)))
    if n_flipped:
        repairs.append(f"reversed the winding of {n_flipped} faces (consistent, outward normals)")

    mesh = trimesh.Trimesh(np.array(mesh.vertices), np.array(mesh.faces), process=False,
                           validate=False)
    report = _report(mesh, source, repairs)
    if check_units:
        report.units_check = units_check(report.bbox_diagonal_mm, bone=bone, source=source)
    return mesh, report


def units_check(diagonal: float, *, bone: str | None, source: str | Path | None = None
                ) -> dict[str, Any]:
    """Check that a bounding-box diagonal is plausible for a bone in millimetres.

    Parameters
    ----------
    diagonal : float
        Bounding-box diagonal in the file's units (assumed mm).
    bone : str or None
        Bone whose size range applies (:data:`PLAUSIBLE_DIAGONAL_MM`).
    source : str or Path or None
        File named in the error.

    Returns
    -------
    dict
        ``{"status": "ok", "bbox_diagonal_mm": diagonal, "plausible_range_mm": [lo, hi]}``.

    Raises
    ------
    InputError
        The size is outside the range; the message names the likely unit and the factor that
        brings the mesh into mm (e.g. 1000 for a 0.45-long femur in metres).
    """
    lo, hi, typical = PLAUSIBLE_DIAGONAL_MM.get(bone, PLAUSIBLE_DIAGONAL_MM[None])
    ok = {"status": "ok", "bbox_diagonal_mm": float(diagonal), "plausible_range_mm": [lo, hi]}
    if lo <= diagonal <= hi:
        return ok
    what = bone or "bone"
    candidates = [(abs(np.log(diagonal * k / typical)), k, unit) for k, unit in _UNIT_FACTORS
                  if diagonal > 0 and lo <= diagonal * k <= hi]
    candidates.sort()
    if candidates:
        guesses = " or ".join(f"{unit} (x{k:g} -> {diagonal * k:.0f} mm)"
                              for _, k, unit in candidates)
        best = candidates[0][1]
        fix = (f"rescale the mesh by {best:g} (e.g. trimesh mesh.apply_scale({best:g}) or "
               "MeshLab 'Transform: Scale') and save it in millimetres")
        problem = (f"bounding-box diagonal {diagonal:.4g} is implausible for a {what} in mm "
                   f"(expected {lo:g}-{hi:g} mm); the file looks like it is in {guesses}")
    else:
        fix = "check the export units and that the file holds only this bone"
        problem = (f"bounding-box diagonal {diagonal:.4g} is implausible for a {what} in mm "
                   f"(expected {lo:g}-{hi:g} mm)")
    raise InputError(source, problem, fix)


def read_canonical_surface(path: Path, bone: str) -> Surface:
    """A canonical mesh written by ``kneepipe import`` (``import/<s>/<bone>.ply``) as a
    :class:`~kneepipe.geometry.mesh.Surface` (its own mesh frame, mm).

    Parameters
    ----------
    path : Path
        ``import/<s>/<bone>.ply``.
    bone : str
        ``femur``, ``tibia`` or ``patella`` (named in errors).

    Returns
    -------
    Surface
        Vertices (n, 3) float (mm) and faces (m, 3) int64, as written (not processed).

    Raises
    ------
    InputError
        The file is missing or cannot be read.
    """
    if not path.is_file():
        raise InputError(path, f"canonical {bone} mesh is missing", "run `kneepipe import` first")
    try:
        mesh = trimesh.load(path, process=False, force="mesh")
        return Surface(np.asarray(mesh.vertices, float), np.asarray(mesh.faces, np.int64))
    except (ValueError, TypeError, OSError) as exc:
        raise InputError(
            path, f"cannot read the {bone} mesh: {exc}", "re-run `kneepipe import`"
        ) from exc


def write_mesh(path: str | Path, mesh: trimesh.Trimesh) -> Path:
    """Write a mesh atomically as binary little-endian PLY (vertices float64 mm, faces int32).

    Parameters
    ----------
    path : str or Path
        Destination (``.ply``).
    mesh : trimesh.Trimesh
        Mesh to write; only vertices and faces are stored.

    Returns
    -------
    Path
        ``path``.
    """
    path = Path(path)
    v = np.ascontiguousarray(mesh.vertices, dtype="<f8")
    f = np.ascontiguousarray(mesh.faces, dtype="<i4")
    header = (
        "ply\nformat binary_little_endian 1.0\ncomment kneepipe canonical mesh, units mm\n"
        f"element vertex {len(v)}\nproperty double x\nproperty double y\nproperty double z\n"
        f"element face {len(f)}\nproperty list uchar int vertex_indices\nend_header\n"
    ).encode("ascii")
    face_rec = np.empty(len(f), dtype=[("n", "u1"), ("idx", "<i4", (3,))])
    face_rec["n"] = 3
    face_rec["idx"] = f
    with atomic_path(path) as tmp:
        tmp.write_bytes(header + v.tobytes() + face_rec.tobytes())
    return path


# ------------------------------------------------------------------------------------------
# internals
# ------------------------------------------------------------------------------------------
def _report(mesh: trimesh.Trimesh, source: Path, repairs: list[str]) -> MeshReport:
    lo = mesh.vertices.min(axis=0)
    hi = mesh.vertices.max(axis=0)
    watertight = bool(mesh.is_watertight)
    n_comp = len(trimesh.graph.connected_components(mesh.face_adjacency,
                                                     nodes=np.arange(len(mesh.faces))))
    return MeshReport(
        source=source.name,
        n_vertices=len(mesh.vertices),
        n_faces=len(mesh.faces),
        n_components=n_comp,
        watertight=watertight,
        volume_mm3=float(mesh.volume) if watertight else None,
        bbox_min_mm=[float(x) for x in lo],
        bbox_max_mm=[float(x) for x in hi],
        bbox_diagonal_mm=float(np.linalg.norm(hi - lo)),
        units_check={"status": "not checked"},
        repairs=list(repairs),
    )


def _parse(path: Path, fmt: str, data: bytes) -> tuple[NDArray, NDArray]:
    """Parse file bytes into (vertices, faces) arrays; any failure becomes an InputError."""
    if len(data) == 0:
        raise InputError(path, "empty file (0 bytes)", "re-export the bone surface")
    if fmt == "stl":
        _check_stl(path, data)
    elif fmt in ("obj", "off"):
        _check_text(path, data, fmt.upper())
    try:
        loaded = trimesh.load(io.BytesIO(data), file_type=fmt, process=False, force="mesh")
    except InputError:
        raise
    except Exception as exc:  # trimesh raises many kinds on garbage; all mean "unreadable"
        raise InputError(path, f"cannot parse as {fmt.upper()} ({type(exc).__name__}: "
                         f"{str(exc)[:120]}); the file is corrupt, truncated or not a "
                         f"{fmt.upper()} mesh", "re-export the bone surface") from None
    vertices = getattr(loaded, "vertices", None)
    faces = getattr(loaded, "faces", None)
    if vertices is None or faces is None or len(faces) == 0:
        raise InputError(path, "empty mesh: the file holds no triangles",
                         "re-export the bone surface (a point cloud is not enough)")
    return np.asarray(vertices), np.asarray(faces)


def _check_stl(path: Path, data: bytes) -> None:
    """Tell a binary STL from an ASCII one and refuse truncated files."""
    if len(data) >= 84:
        (n_tri,) = struct.unpack("<I", data[80:84])
        expected = 84 + 50 * n_tri
        if len(data) == expected:
            return  # binary and complete
        looks_ascii = data.lstrip()[:5].lower() == b"solid" and b"facet" in data[:4096]
        if not looks_ascii:
            raise InputError(path, f"truncated or corrupt binary STL: the header declares {n_tri} "
                             f"triangles ({expected} bytes) but the file has {len(data)} bytes",
                             "re-export the mesh (the copy may be incomplete)")
    _check_text(path, data, "ASCII STL")
    if not data.lstrip()[:5].lower() == b"solid":
        raise InputError(path, "not an STL file (neither a binary STL nor text starting with "
                         "'solid')", "re-export the bone surface as STL")


def _check_text(path: Path, data: bytes, what: str) -> None:
    try:
        data.decode("utf-8")
    except UnicodeDecodeError:
        raise InputError(path, f"not a {what} file: the content is not text",
                         f"re-export the bone surface as {what}") from None


def decimated(mesh: trimesh.Trimesh, max_faces: int) -> tuple[trimesh.Trimesh, str | None]:
    """The mesh reduced to at most ``max_faces`` triangles, and a note saying so (or None).

    Quadric-error decimation (``trimesh.Trimesh.simplify_quadric_decimation``, the
    fast-simplification library). A result that is no longer watertight when the input was, or
    that lost more than 0.5 % of the volume, is not used (the note says so).

    Parameters
    ----------
    mesh : trimesh.Trimesh
        The mesh (mm).
    max_faces : int
        Face budget; 0 or less keeps the mesh.

    Returns
    -------
    mesh : trimesh.Trimesh
        The decimated mesh, or ``mesh`` itself when it is within budget or decimation is refused.
    note : str or None
        What was done (``import_report.json``); None when the mesh was within budget.
    """
    n = len(mesh.faces)
    if max_faces <= 0 or n <= max_faces:
        return mesh, None
    out = mesh.simplify_quadric_decimation(face_count=int(max_faces))
    out = trimesh.Trimesh(np.asarray(out.vertices), np.asarray(out.faces), process=False)
    if mesh.is_watertight and (
        not out.is_watertight or abs(out.volume - mesh.volume) > 0.005 * abs(mesh.volume)
    ):
        return mesh, (
            f"kept all {n} faces: decimating to {max_faces} would open the surface or change "
            "its volume by more than 0.5 % (import.max_faces)"
        )
    return out, f"decimated {n} -> {len(out.faces)} faces (quadric error; import.max_faces)"
