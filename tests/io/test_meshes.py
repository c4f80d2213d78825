"""kneepipe.io.meshes: every format, safe repairs, every rejection, garbage never crashes."""

from __future__ import annotations

import struct
from pathlib import Path

import numpy as np
import pytest
import trimesh
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from kneepipe.errors import InputError
from kneepipe.io.meshes import mesh_from_arrays, read_mesh, units_check, write_mesh

SPHERE = trimesh.creation.icosphere(subdivisions=2, radius=25.0)  # patella-sized, mm


def _write(path: Path, mesh: trimesh.Trimesh, file_type: str | None = None) -> Path:
    data = mesh.export(file_type=file_type or path.suffix[1:])
    path.write_bytes(data.encode() if isinstance(data, str) else data)
    return path


@pytest.mark.parametrize(
    ("name", "file_type"),
    [("b.stl", "stl"), ("a.stl", "stl_ascii"), ("m.ply", "ply"), ("m.obj", "obj"),
     ("m.off", "off")],
)
def test_every_format_reads_the_same_sphere(tmp_path: Path, name: str, file_type: str) -> None:
    path = _write(tmp_path / name, SPHERE, file_type)
    _mesh, rep = read_mesh(path, bone="patella")
    assert rep.n_vertices == 162 and rep.n_faces == 320
    assert rep.watertight and rep.n_components == 1
    # icosphere volume is below the sphere's; same mesh in every format
    assert rep.volume_mm3 == pytest.approx(SPHERE.volume, rel=1e-5)
    np.testing.assert_allclose(rep.bbox_min_mm, [-25, -25, -25], atol=1e-4)
    assert rep.units_check["status"] == "ok"
    assert rep.source == name
    if name.endswith(".stl"):  # STL is a triangle soup: its corners get merged
        assert any("merged" in r for r in rep.repairs)
    else:
        assert rep.repairs == []


def test_ascii_ply_reads(tmp_path: Path) -> None:
    data = trimesh.exchange.ply.export_ply(SPHERE, encoding="ascii")
    (tmp_path / "a.ply").write_bytes(data)
    _, rep = read_mesh(tmp_path / "a.ply")
    assert rep.n_faces == 320


def test_coordinates_kept_in_file_frame(tmp_path: Path) -> None:
    moved = SPHERE.copy()
    moved.apply_translation([100.0, -40.0, 7.5])
    mesh, _ = read_mesh(_write(tmp_path / "m.ply", moved))
    np.testing.assert_allclose(mesh.vertices, moved.vertices)  # no recentring, no scaling


def test_inverted_mesh_is_turned_outward(tmp_path: Path) -> None:
    inv = trimesh.Trimesh(SPHERE.vertices, SPHERE.faces[:, ::-1], process=False)
    _mesh, rep = read_mesh(_write(tmp_path / "i.ply", inv))
    assert rep.volume_mm3 > 0
    assert any("winding" in r for r in rep.repairs)


def test_inconsistent_winding_is_fixed(tmp_path: Path) -> None:
    faces = SPHERE.faces.copy()
    faces[::7] = faces[::7, ::-1]
    mesh, rep = read_mesh(_write(tmp_path / "w.ply", trimesh.Trimesh(SPHERE.vertices, faces,
                                                                     process=False)))
    assert mesh.is_winding_consistent and rep.volume_mm3 == pytest.approx(SPHERE.volume)
    assert any("winding" in r for r in rep.repairs)


def test_duplicate_and_collapsed_faces_dropped() -> None:
    faces = np.vstack([SPHERE.faces, SPHERE.faces[:3], [[0, 0, 1]]])
    _mesh, rep = mesh_from_arrays(SPHERE.vertices, faces, source="x.ply")
    assert rep.n_faces == 320
    assert any("duplicate faces" in r for r in rep.repairs)
    assert any("repeated corner" in r for r in rep.repairs)


def test_open_surface_is_accepted_without_volume() -> None:
    keep = SPHERE.vertices[SPHERE.faces].mean(axis=1)[:, 2] < 20.0  # cut off the top cap
    _mesh, rep = mesh_from_arrays(SPHERE.vertices, SPHERE.faces[keep], source="cut.ply")
    assert not rep.watertight and rep.volume_mm3 is None


def test_write_mesh_round_trips(tmp_path: Path) -> None:
    out = write_mesh(tmp_path / "sub" / "femur.ply", SPHERE)
    mesh, rep = read_mesh(out)
    np.testing.assert_array_equal(mesh.vertices, SPHERE.vertices)  # float64, exact
    np.testing.assert_array_equal(mesh.faces, SPHERE.faces)
    assert rep.repairs == []
    assert not list((tmp_path / "sub").glob(".*tmp*"))


# ---- rejections ---------------------------------------------------------------------------
def test_metres_femur_gives_factor(tmp_path: Path) -> None:
    femur_m = trimesh.creation.box(extents=[0.08, 0.45, 0.08])  # a 0.45-long femur, metres
    with pytest.raises(InputError, match=r"metres.*x1000") as err:
        read_mesh(_write(tmp_path / "femur.stl", femur_m), bone="femur")
    assert "rescale the mesh by 1000" in err.value.fix
    assert err.value.path == tmp_path / "femur.stl"


def test_inches_femur_gives_factor() -> None:
    femur_in = trimesh.creation.box(extents=[3.0, 17.7, 3.0])  # 450 mm femur in inches
    with pytest.raises(InputError, match=r"inches \(x25.4"):
        mesh_from_arrays(femur_in.vertices, femur_in.faces, source="femur.obj", bone="femur")


def test_units_check_ranges() -> None:
    assert units_check(150.0, bone="femur")["status"] == "ok"
    with pytest.raises(InputError, match="metres"):
        units_check(0.06, bone="patella")
    with pytest.raises(InputError, match="implausible"):
        units_check(1e7, bone="tibia")


def test_empty_files(tmp_path: Path) -> None:
    for name in ("e.stl", "e.ply", "e.obj", "e.off"):
        (tmp_path / name).write_bytes(b"")
        with pytest.raises(InputError, match="empty"):
            read_mesh(tmp_path / name)
    (tmp_path / "v.obj").write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\n")  # vertices, no faces
    with pytest.raises(InputError, match="empty"):
        read_mesh(tmp_path / "v.obj")


def test_truncated_binary_stl(tmp_path: Path) -> None:
    data = SPHERE.export(file_type="stl")
    (tmp_path / "t.stl").write_bytes(data[:-37])
    with pytest.raises(InputError, match="truncated"):
        read_mesh(tmp_path / "t.stl")


def test_truncated_ply(tmp_path: Path) -> None:
    data = SPHERE.export(file_type="ply")
    (tmp_path / "t.ply").write_bytes(data[: len(data) // 2])
    with pytest.raises(InputError, match="cannot parse"):
        read_mesh(tmp_path / "t.ply")


def test_nan_coordinates(tmp_path: Path) -> None:
    v = SPHERE.vertices.copy()
    v[5] = np.nan
    (tmp_path / "n.obj").write_text(
        "".join(f"v {a} {b} {c}\n" for a, b, c in v)
        + "".join(f"f {a + 1} {b + 1} {c + 1}\n" for a, b, c in SPHERE.faces))
    with pytest.raises(InputError, match="NaN"):
        read_mesh(tmp_path / "n.obj")
    v[5] = np.inf
    with pytest.raises(InputError, match="NaN or infinite"):
        mesh_from_arrays(v, SPHERE.faces, source="n.ply")


def test_non_manifold_rejected(tmp_path: Path) -> None:
    # a fin: a third triangle on an edge of the closed sphere
    a, b = SPHERE.faces[0, :2]
    v = np.vstack([SPHERE.vertices, [[60.0, 60.0, 60.0]]])
    f = np.vstack([SPHERE.faces, [[a, b, len(v) - 1]]])
    path = _write(tmp_path / "nm.ply", trimesh.Trimesh(v, f, process=False))
    with pytest.raises(InputError, match="non-manifold") as err:
        read_mesh(path)
    assert err.value.fix


def test_non_orientable_rejected() -> None:
    # Moebius strip
    n = 12
    t = np.linspace(0, 2 * np.pi, n, endpoint=False)
    ring = np.c_[40 * np.cos(t), 40 * np.sin(t), np.zeros(n)]
    w = np.c_[np.cos(t / 2) * np.cos(t), np.cos(t / 2) * np.sin(t), np.sin(t / 2)] * 10
    v = np.vstack([ring + w, ring - w])
    faces = []
    for i in range(n):
        j = (i + 1) % n
        a, b = i, n + i
        c, d = (j, n + j) if j else (n + j, j)  # the half twist when closing the strip
        faces += [[a, b, c], [b, d, c]]
    with pytest.raises(InputError, match=r"non-orientable|non-manifold"):
        mesh_from_arrays(v, np.array(faces), source="moebius.ply", check_units=False)


def test_face_index_out_of_range() -> None:
    with pytest.raises(InputError, match="out of range"):
        mesh_from_arrays(SPHERE.vertices, SPHERE.faces + 1, source="x.ply")


def test_unsupported_suffix_and_missing_file(tmp_path: Path) -> None:
    with pytest.raises(InputError, match="unsupported"):
        read_mesh(tmp_path / "m.vtk")
    with pytest.raises(InputError, match="cannot read"):
        read_mesh(tmp_path / "missing.stl")


def test_binary_stl_header_lies(tmp_path: Path) -> None:
    data = bytearray(SPHERE.export(file_type="stl"))
    data[80:84] = struct.pack("<I", 10**9)
    (tmp_path / "h.stl").write_bytes(bytes(data))
    with pytest.raises(InputError, match="truncated or corrupt"):
        read_mesh(tmp_path / "h.stl")


@pytest.mark.real
def test_real_knee_in_metres_is_refused_then_reads_in_mm(real_knee: Path) -> None:
    path = real_knee / "femur_bone.stl"
    with pytest.raises(InputError, match="metres"):
        read_mesh(path, bone="femur")
    raw = trimesh.load(path, process=False)
    _mesh, rep = mesh_from_arrays(raw.vertices * 1000.0, raw.faces, source=path, bone="femur")
    assert rep.watertight and rep.n_vertices == 32015
    assert rep.volume_mm3 == pytest.approx(178.0e3, rel=0.01)  # README: 178.0 cm^3


# ---- garbage --------------------------------------------------------------------------------
_HEADERS = [b"", b"solid x\n", b"ply\nformat ascii 1.0\n", b"OFF\n", b"v 1 2 3\nf 1 2 3\n",
            b"ply\nformat binary_little_endian 1.0\nelement vertex 3\nproperty float x\n"]


@pytest.mark.parametrize("suffix", [".stl", ".ply", ".obj", ".off"])
@settings(max_examples=60, deadline=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(head=st.sampled_from(_HEADERS), body=st.binary(max_size=400))
def test_garbage_raises_input_error(tmp_path: Path, suffix: str, head: bytes, body: bytes
                                    ) -> None:
    path = tmp_path / f"g{suffix}"
    path.write_bytes(head + body)
    try:
        read_mesh(path)
    except InputError:
        pass


def _collinear_strip(n: int, offset: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """``n`` zero-area faces whose three distinct corners lie on one line."""
    V = np.c_[np.arange(n + 2.0), np.zeros(n + 2), np.zeros(n + 2)]
    F = np.c_[np.arange(n), np.arange(n) + 1, np.arange(n) + 2] + offset
    return V, F


def test_a_mesh_of_zero_area_faces_is_refused(tmp_path: Path) -> None:
    V, F = _collinear_strip(2000)
    path = tmp_path / "femur.ply"
    trimesh.Trimesh(V, F, process=False).export(path)
    with pytest.raises(InputError, match="all 2000 faces have zero area"):
        read_mesh(path, bone="femur")


def test_zero_area_faces_beside_a_surface_are_dropped_with_a_report(tmp_path: Path) -> None:
    ball = trimesh.creation.icosphere(subdivisions=3, radius=20.0)
    V, F = _collinear_strip(2000, offset=len(ball.vertices))
    path = tmp_path / "femur.ply"
    trimesh.Trimesh(
        np.vstack([ball.vertices, V]), np.vstack([ball.faces, F]), process=False
    ).export(path)
    mesh, rep = read_mesh(path, bone="femur")
    assert len(mesh.faces) == len(ball.faces) and rep.watertight
    assert "dropped 2000 zero-area faces (collinear corners)" in rep.repairs


def test_a_dense_surface_is_decimated_to_max_faces_keeping_its_shape() -> None:
    from kneepipe.io.meshes import decimated

    ball = trimesh.creation.icosphere(subdivisions=6, radius=25.0)  # 81920 faces
    out, note = decimated(ball, 20_000)
    assert len(out.faces) <= 20_000 and out.is_watertight
    assert out.volume == pytest.approx(ball.volume, rel=0.005)
    assert f"decimated {len(ball.faces)} -> {len(out.faces)} faces" in note
    same, none = decimated(ball, 0)
    assert same is ball and none is None
