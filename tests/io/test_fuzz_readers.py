"""Fuzz the readers of user files (hypothesis): for any bytes and any malformed structure, a
reader returns or raises the documented InputError (naming the file), never anything else."""

from __future__ import annotations

import json
import tempfile
from pathlib import Path

from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from kneepipe.errors import InputError
from kneepipe.io.landmarks import read_landmark_file
from kneepipe.io.outlines import read_outline

FUZZ = settings(max_examples=150, deadline=None, suppress_health_check=list(HealthCheck))

json_values = st.recursive(
    st.none() | st.booleans() | st.integers() | st.floats(allow_nan=True) | st.text(max_size=8),
    lambda kids: (
        st.lists(kids, max_size=5) | st.dictionaries(st.text(max_size=12), kids, max_size=5)
    ),
    max_leaves=30,
)
bones = st.sampled_from(["femur", "tibia", "patella", "fibula", ""])
names = st.sampled_from(["medial_epicondyle", "hip_centre", "superior", "tuberosity", "x"])
landmark_docs = st.fixed_dictionaries(
    {
        "units": st.sampled_from(["mm", "m", "px", 3, None]),
        "landmarks": st.dictionaries(
            bones, st.dictionaries(names, json_values, max_size=3) | json_values, max_size=3
        )
        | json_values,
    }
)
outline_docs = st.fixed_dictionaries(
    {
        "units": st.sampled_from(["mm", "px", "cm", None]),
        "closed": json_values,
        "polylines": st.lists(
            st.lists(st.lists(st.floats(allow_nan=True), max_size=3), max_size=12), max_size=3
        )
        | json_values,
    },
    optional={"pixel_mm": json_values, "view": json_values, "bone": json_values},
)


def _read(reader, suffix: str, data: bytes, **kw) -> None:
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / f"frontal_femur{suffix}"
        path.write_bytes(data)
        try:
            reader(path, **kw)
        except InputError as exc:
            assert exc.path == path


@FUZZ
@given(doc=landmark_docs)
def test_landmark_json_of_any_structure(doc) -> None:
    _read(read_landmark_file, ".json", json.dumps(doc).encode())


@FUZZ
@given(
    data=st.binary(max_size=300), suffix=st.sampled_from([".json", ".csv", ".fcsv", ".mrk.json"])
)
def test_landmark_files_of_any_bytes(data: bytes, suffix: str) -> None:
    _read(read_landmark_file, suffix, data)


@FUZZ
@given(doc=outline_docs)
def test_outline_json_of_any_structure(doc) -> None:
    _read(read_outline, ".json", json.dumps(doc).encode(), default_pixel_mm=0.179, spacing_mm=0.5)


@FUZZ
@given(
    rows=st.lists(
        st.lists(st.one_of(st.floats(allow_nan=True), st.text(max_size=4)), max_size=4), max_size=20
    ),
    header=st.sampled_from(
        ["u_mm,v_mm", "u_px,v_px,pixel_mm", "u_mm,v_mm,polyline,closed", "x,y", ""]
    ),
)
def test_outline_csv_of_any_rows(rows, header: str) -> None:
    text = header + "\n" + "\n".join(",".join(str(x) for x in r) for r in rows)
    _read(read_outline, ".csv", text.encode(), default_pixel_mm=0.179, spacing_mm=0.5)
