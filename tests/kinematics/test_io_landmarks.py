"""Landmark readers (JSON, CSV, Slicer .fcsv and .mrk.json) and the canonical writer."""

from __future__ import annotations

import json
import tempfile
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from numpy.testing import assert_allclose

from kneepipe.errors import InputError
from kneepipe.io.landmarks import read_landmark_file, read_landmarks, write_landmarks

SUFFIXES = (".json", ".csv", ".fcsv", ".mrk.json")


def _write(tmp_path: Path, name: str, text: str | bytes) -> Path:
    p = tmp_path / name
    if isinstance(text, bytes):
        p.write_bytes(text)
    else:
        p.write_text(text, encoding="utf-8")
    return p


def test_json_points_and_patches(tmp_path) -> None:
    doc = {
        "units": "mm",
        "landmarks": {
            "femur": {"medial_epicondyle": [1, 2, 3], "hip_centre": [[0, 0, 0], [2, 4, 6]]},
            "patella": {"superior": [0.5, 1.5, -2.5]},
        },
    }
    lm = read_landmarks(_write(tmp_path, "lm.json", json.dumps(doc)))
    assert_allclose(lm["femur"]["medial_epicondyle"], [1, 2, 3])
    assert_allclose(lm["femur"]["hip_centre"], [1, 2, 3])
    assert set(lm) == {"femur", "patella"}


def test_json_unknown_name_did_you_mean(tmp_path) -> None:
    doc = {"landmarks": {"femur": {"medial_epicondile": [1, 2, 3]}}}
    p = _write(tmp_path, "lm.json", json.dumps(doc))
    with pytest.raises(InputError) as exc:
        read_landmarks(p)
    msg = str(exc.value)
    assert "lm.json" in msg and "medial_epicondile" in msg
    assert "did you mean 'medial_epicondyle'" in msg and "hip_centre" in msg
    with pytest.raises(InputError, match=r"unknown bone 'femr'.*did you mean 'femur'"):
        read_landmarks(_write(tmp_path, "b.json", '{"landmarks": {"femr": {}}}'))


@pytest.mark.parametrize(
    ("text", "match"),
    [
        ('{"units": "cm", "landmarks": {}}', "units"),
        ('{"landmarks": {"femur": {"hip_centre": [1, 2]}}}', r"\[x, y, z\]"),
        ('{"landmarks": {"femur": {"hip_centre": [1, 2, true]}}}', "number"),
        ('{"landmarks": {"femur": {"hip_centre": [1, 2, 1e999]}}}', "non-finite"),
        ('{"landmarks": {"femur": {"hip_centre": []}}}', r"\[x, y, z\]"),
        ("[1, 2]", "top level"),
        ('{"landmark": {}}', "landmarks"),
        ("{not json", "invalid JSON"),
        ('{"landmarks": {"femur": {"hip_centre": [1, 2, 3]}}, "source": {"femur": '
         '{"hip_centre": "guess"}}}', "source"),
    ],
)  # fmt: skip
def test_json_bad_inputs(tmp_path, text, match) -> None:
    with pytest.raises(InputError, match=match):
        read_landmarks(_write(tmp_path, "lm.json", text))


def test_csv_reader_with_patch(tmp_path) -> None:
    text = (
        "bone,name,x_mm,y_mm,z_mm,comment\n"
        "tibia,tuberosity,1,2,3,first\n"
        "tibia,tuberosity,3,2,1,second\n"
        "femur,hip_centre,-1.5,400,2e1,\n"
        "\n"
    )
    lm = read_landmarks(_write(tmp_path, "lm.csv", text))
    assert_allclose(lm["tibia"]["tuberosity"], [2, 2, 2])
    assert_allclose(lm["femur"]["hip_centre"], [-1.5, 400, 20])


@pytest.mark.parametrize(
    ("text", "match"),
    [
        ("", "empty"),
        ("bone,name,x,y,z\n", "missing columns"),
        ("bone,name,x_mm,y_mm,z_mm\nfemur,hip,1,2,3\n", "did you mean 'hip_centre'"),
        ("bone,name,x_mm,y_mm,z_mm\nfemur,hip_centre,1,two,3\n", "line 2"),
        ("bone,name,x_mm,y_mm,z_mm\nfemur,hip_centre,1,2\n", "columns"),
    ],
)
def test_csv_bad_inputs(tmp_path, text, match) -> None:
    with pytest.raises(InputError, match=match):
        read_landmarks(_write(tmp_path, "lm.csv", text))


FCSV = """# Markups fiducial file version = 4.13
# CoordinateSystem = {cs}
# columns = id,x,y,z,ow,ox,oy,oz,vis,sel,lock,label,desc,associatedNodeID
0,-19.9,13.9,29.4,0,0,0,1,1,1,0,femur.medial_epicondyle,,
1,-7.4,-76.9,17.5,0,0,0,1,1,1,0,lateral_epicondyle,,
2,10,20,30,0,0,0,1,1,1,0,tuberosity,,
3,12,22,32,0,0,0,1,1,1,0,tibia.tuberosity,,
"""


@pytest.mark.parametrize(("cs", "sign"), [("RAS", 1), ("0", 1), ("LPS", -1), ("1", -1)])
def test_fcsv_reader_and_coordinate_systems(tmp_path, cs, sign) -> None:
    lm = read_landmarks(_write(tmp_path, "lm.fcsv", FCSV.format(cs=cs)))
    assert_allclose(lm["femur"]["medial_epicondyle"], [sign * -19.9, sign * 13.9, 29.4])
    assert_allclose(lm["femur"]["lateral_epicondyle"], [sign * -7.4, sign * -76.9, 17.5])
    assert_allclose(lm["tibia"]["tuberosity"], [sign * 11, sign * 21, 31])  # a 2-point patch


def test_fcsv_bad_label(tmp_path) -> None:
    text = FCSV.format(cs="RAS").replace("tibia.tuberosity", "F-1")
    with pytest.raises(InputError, match=r"line 7.*'F-1'"):
        read_landmarks(_write(tmp_path, "lm.fcsv", text))
    with pytest.raises(InputError, match="coordinate system"):
        read_landmarks(_write(tmp_path, "lm.fcsv", FCSV.format(cs="XYZ")))


def test_mrk_json_reader(tmp_path) -> None:
    doc = {
        "@schema": "https://raw.githubusercontent.com/slicer/slicer/master/Modules/Loadable/"
        "Markups/Resources/Schema/markups-schema-v1.0.0.json#",
        "markups": [
            {
                "type": "Fiducial",
                "coordinateSystem": "LPS",
                "controlPoints": [
                    {"label": "patella.superior", "position": [1.0, 2.0, 3.0]},
                    {"label": "inferior", "position": [4.0, 5.0, 6.0]},
                ],
            },
            {
                "type": "Fiducial",
                "coordinateSystem": "RAS",
                "controlPoints": [{"label": "hip_centre", "position": [7.0, 8.0, 9.0]}],
            },
        ],
    }
    lm = read_landmarks(_write(tmp_path, "lm.mrk.json", json.dumps(doc)))
    assert_allclose(lm["patella"]["superior"], [-1, -2, 3])
    assert_allclose(lm["patella"]["inferior"], [-4, -5, 6])
    assert_allclose(lm["femur"]["hip_centre"], [7, 8, 9])
    doc["markups"][0]["controlPoints"][0]["label"] = "patella.superiour"
    with pytest.raises(InputError, match="did you mean 'superior'"):
        read_landmarks(_write(tmp_path, "bad.mrk.json", json.dumps(doc)))


def test_other_errors(tmp_path) -> None:
    with pytest.raises(InputError, match="unsupported"):
        read_landmarks(_write(tmp_path, "lm.txt", "x"))
    with pytest.raises(InputError, match="cannot read"):
        read_landmarks(tmp_path / "missing.json")
    with pytest.raises(InputError, match="UTF-8"):
        read_landmarks(_write(tmp_path, "lm.csv", b"\xff\xfe\xfa"))


def test_write_read_round_trip(tmp_path) -> None:
    lms = {
        "femur": {
            "hip_centre": np.array([1.0, 2.0, 3.0]),
            "medial_epicondyle": [[0, 0, 0], [2, 0, 0]],
        },
        "tibia": {"tuberosity": np.array([4.0, 5.0, 6.0])},
    }
    src = {"femur": {"hip_centre": "auto", "medial_epicondyle": "file"},
           "tibia": {"tuberosity": "file"}}  # fmt: skip
    p = write_landmarks(tmp_path / "out" / "landmarks.json", lms, src)
    doc = json.loads(p.read_text())
    assert doc["units"] == "mm" and doc["source"]["femur"]["hip_centre"] == "auto"
    assert list(doc["landmarks"]["femur"]) == ["medial_epicondyle", "hip_centre"]  # canonical order
    lm, sources = read_landmark_file(p)
    assert_allclose(lm["femur"]["medial_epicondyle"], [1, 0, 0])
    assert sources == src
    with pytest.raises(ValueError, match="source"):
        write_landmarks(tmp_path / "x.json", lms, {"femur": {"hip_centre": "auto"}})
    with pytest.raises(ValueError, match="unknown"):
        write_landmarks(tmp_path / "x.json", {"femur": {"apex": [0, 0, 0]}}, {})
    assert not (tmp_path / "x.json").exists()


# --------------------------------------------------------------------------------------------
# Garbage must raise InputError, never another exception
# --------------------------------------------------------------------------------------------
_TMP = Path(tempfile.mkdtemp(prefix="kneepipe-lm-fuzz-"))


def _only_input_error(data: bytes, suffix: str) -> None:
    p = _TMP / f"fuzz{suffix}"
    p.write_bytes(data)
    try:
        out = read_landmarks(p)
    except InputError:
        return
    assert isinstance(out, dict)  # a valid (e.g. empty) file


@pytest.mark.parametrize("suffix", SUFFIXES)
@settings(max_examples=100, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(data=st.binary(max_size=400))
def test_garbage_bytes_raise_input_error(suffix, data) -> None:
    _only_input_error(data, suffix)


_JSONISH = st.recursive(
    st.none() | st.booleans() | st.floats() | st.integers() | st.text(max_size=8),
    lambda kids: (
        st.lists(kids, max_size=4) | st.dictionaries(st.text(max_size=12), kids, max_size=4)
    ),
    max_leaves=20,
)


@pytest.mark.parametrize("suffix", [".json", ".mrk.json"])
@settings(max_examples=80, deadline=None)
@given(
    doc=st.fixed_dictionaries(
        {},
        optional={
            "landmarks": st.dictionaries(st.sampled_from(["femur", "tibia", "x"]), _JSONISH),
            "markups": st.lists(
                st.fixed_dictionaries(
                    {}, optional={"coordinateSystem": _JSONISH, "controlPoints": _JSONISH}
                ),
                max_size=3,
            ),
            "units": _JSONISH,
            "source": _JSONISH,
        },
    )
)
def test_structured_garbage_raises_input_error(suffix, doc) -> None:
    _only_input_error(json.dumps(doc).encode(), suffix)


@settings(max_examples=60, deadline=None)
@given(
    text=st.text(
        alphabet=st.sampled_from(list('bone,name,x_mm,y_mm,z_mm\n"#femurhip_centre0123.e-= LPS')),
        max_size=200,
    )
)
def test_text_garbage_csv_fcsv(text) -> None:
    for suffix in (".csv", ".fcsv"):
        _only_input_error(("bone,name,x_mm,y_mm,z_mm\n" + text).encode(), suffix)
        _only_input_error(text.encode(), suffix)
