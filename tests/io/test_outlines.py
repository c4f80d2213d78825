"""kneepipe.io.outlines: CSV, JSON, PNG/TIFF masks -> checked, resampled detector-mm polylines."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from PIL import Image

from kneepipe.errors import InputError
from kneepipe.io.outlines import (
    mask_sidecar_path,
    outline_from_mask,
    read_outline,
    resample_polyline,
)

T = np.linspace(0.0, 2 * np.pi, 60, endpoint=False)
ELLIPSE = np.c_[30.0 * np.cos(T) + 12.0, 18.0 * np.sin(T) - 250.0]  # mm
ARC = ELLIPSE[:35]  # an open stretch


def _csv(path: Path, rows: list[str]) -> Path:
    path.write_text("\n".join(rows) + "\n")
    return path


# ---- CSV ------------------------------------------------------------------------------------
def test_csv_mm_closed(tmp_path: Path) -> None:
    p = _csv(tmp_path / "frontal_femur.csv",
             ["u_mm,v_mm,closed"] + [f"{u},{v},true" for u, v in ELLIPSE])
    o = read_outline(p)
    assert o.closed and o.units == "mm" and len(o.polylines_mm) == 1
    np.testing.assert_allclose(o.polylines_mm[0], ELLIPSE)


def test_csv_px_with_pieces_and_pixel_column(tmp_path: Path) -> None:
    rows = ["# traced in pixels", "polyline,u_px,v_px,pixel_mm"]
    rows += [f"a,{u / 0.2},{v / 0.2},0.2" for u, v in ARC[:15]]
    rows += [f"b,{u / 0.2},{v / 0.2},0.2" for u, v in ELLIPSE[40:55]]
    o = read_outline(_csv(tmp_path / "lateral_tibia.csv", rows), default_pixel_mm=9.9)
    assert not o.closed and o.pixel_mm == 0.2 and len(o.polylines_mm) == 2
    np.testing.assert_allclose(o.polylines_mm[0], ARC[:15], atol=1e-9)
    np.testing.assert_allclose(o.polylines_mm[1], ELLIPSE[40:55], atol=1e-9)


def test_csv_px_uses_study_pixel(tmp_path: Path) -> None:
    rows = ["U_PX , V_PX"] + [f"{u},{v}" for u, v in ARC]
    o = read_outline(_csv(tmp_path / "f.csv", rows), default_pixel_mm=0.5)
    np.testing.assert_allclose(o.polylines_mm[0], ARC * 0.5)
    with pytest.raises(InputError, match="no pixel size"):
        read_outline(tmp_path / "f.csv")


@pytest.mark.parametrize(
    ("rows", "match"),
    [
        (["x,y", "1,2"], "no coordinate columns"),
        (["u_mm,v_mm", "1,abc"], "not numbers"),
        (["u_mm,v_mm", "1,2,3"], "fields"),
        (["u_mm,v_mm,closed", "1,2,true", "3,4,false"], "mixes"),
        (["u_mm,v_mm,closed", "1,2,maybe"], "closed must be"),
        (["u_mm,v_mm"], "no points"),
    ],
)
def test_csv_malformed(tmp_path: Path, rows: list[str], match: str) -> None:
    with pytest.raises(InputError, match=match):
        read_outline(_csv(tmp_path / "o.csv", rows))


# ---- JSON -----------------------------------------------------------------------------------
def _json(path: Path, **doc) -> Path:
    path.write_text(json.dumps(doc))
    return path


def test_json_mm_contract_schema(tmp_path: Path) -> None:
    p = _json(tmp_path / "frontal_patella.json", view="frontal", bone="patella", pose="EOS_0",
              units="mm", frame="detector_isocentre", closed=False,
              polylines=[ARC[:20].tolist(), ARC[22:].tolist()])
    o = read_outline(p, view="frontal", bone="patella", pose="EOS_0")
    assert [len(q) for q in o.polylines_mm] == [20, 13]


def test_json_px(tmp_path: Path) -> None:
    p = _json(tmp_path / "o.json", units="px", pixel_mm=0.25, closed=True,
              polylines=[(ELLIPSE / 0.25).tolist()])
    o = read_outline(p)
    np.testing.assert_allclose(o.polylines_mm[0], ELLIPSE, atol=1e-9)


@pytest.mark.parametrize(
    ("doc", "match"),
    [
        ({"units": "inch", "polylines": [ARC.tolist()]}, "units"),
        ({"polylines": []}, "polylines"),
        ({"polylines": [[[1, 2, 3]] * 12]}, "number pairs"),
        ({"polylines": [[["a", "b"]] * 12]}, "number pairs"),
        ({"closed": "yes", "polylines": [ARC.tolist()]}, "closed"),
        ({"frame": "image", "polylines": [ARC.tolist()]}, "frame"),
        ({"bone": "tibia", "polylines": [ARC.tolist()]}, "says bone"),
        ({"units": "px", "pixel_mm": -1, "polylines": [ARC.tolist()]}, "positive"),
    ],
)
def test_json_malformed(tmp_path: Path, doc: dict, match: str) -> None:
    with pytest.raises(InputError, match=match):
        read_outline(_json(tmp_path / "frontal_femur.json", **doc), bone="femur")


def test_json_not_json(tmp_path: Path) -> None:
    (tmp_path / "o.json").write_text("{not json")
    with pytest.raises(InputError, match="not valid JSON"):
        read_outline(tmp_path / "o.json")
    (tmp_path / "o.json").write_text("[1, 2]")
    with pytest.raises(InputError, match="JSON object"):
        read_outline(tmp_path / "o.json")


# ---- checks ---------------------------------------------------------------------------------
def test_fewer_than_ten_points(tmp_path: Path) -> None:
    p = _csv(tmp_path / "o.csv", ["u_mm,v_mm"] + [f"{u},{v}" for u, v in ARC[:9]])
    with pytest.raises(InputError, match="only 9 distinct points"):
        read_outline(p)
    # duplicated points do not count twice
    rows = ["u_mm,v_mm"] + [f"{u},{v}" for u, v in np.repeat(ARC[:6], 2, axis=0)]
    with pytest.raises(InputError, match="only 6"):
        read_outline(_csv(tmp_path / "d.csv", rows))


def test_self_intersection(tmp_path: Path) -> None:
    t = np.linspace(0, 2 * np.pi, 40, endpoint=False)
    figure8 = np.c_[20 * np.sin(t), 10 * np.sin(2 * t)]
    p = _json(tmp_path / "o.json", closed=True, polylines=[figure8.tolist()])
    with pytest.raises(InputError, match="crosses or touches itself"):
        read_outline(p)
    # an open zig-zag crossing itself
    zz = np.r_[np.c_[np.linspace(0, 10, 8), np.zeros(8)], np.c_[[5, 5, 5, 5], [-3, -1, 1, 3]]]
    with pytest.raises(InputError, match="crosses"):
        read_outline(_json(tmp_path / "z.json", polylines=[zz.tolist()]))


def test_nan_point(tmp_path: Path) -> None:
    rows = ["u_mm,v_mm"] + [f"{u},{v}" for u, v in ARC] + ["nan,1.0"]
    with pytest.raises(InputError, match="NaN"):
        read_outline(_csv(tmp_path / "o.csv", rows))


def test_closed_repeated_end_point_dropped(tmp_path: Path) -> None:
    loop = np.vstack([ELLIPSE, ELLIPSE[:1]])
    o = read_outline(_json(tmp_path / "o.json", closed=True, polylines=[loop.tolist()]))
    assert len(o.polylines_mm[0]) == len(ELLIPSE)


# ---- resampling -----------------------------------------------------------------------------
def test_resample_open_uniform_and_keeps_ends() -> None:
    r = resample_polyline(ARC, 0.5, closed=False)
    seg = np.linalg.norm(np.diff(r, axis=0), axis=1)
    np.testing.assert_allclose(r[[0, -1]], ARC[[0, -1]])
    # chord of a densely sampled polyline: spacing within 1 % of the target
    assert seg.max() <= 0.5 * 1.01 and seg.min() >= 0.5 * 0.97


def test_resample_closed_does_not_repeat_start() -> None:
    r = resample_polyline(ELLIPSE, 1.0, closed=True)
    closing = np.linalg.norm(r[0] - r[-1])
    seg = np.linalg.norm(np.diff(np.vstack([r, r[:1]]), axis=0), axis=1)
    assert closing > 0.5 and np.ptp(seg) < 0.05
    np.testing.assert_allclose(r[0], ELLIPSE[0])


def test_read_outline_resamples(tmp_path: Path) -> None:
    p = _json(tmp_path / "o.json", closed=True, polylines=[ELLIPSE.tolist()])
    o = read_outline(p, spacing_mm=0.5)
    perimeter = np.linalg.norm(np.diff(np.vstack([ELLIPSE, ELLIPSE[:1]]), axis=0), axis=1).sum()
    assert len(o.polylines_mm[0]) == round(perimeter / 0.5)


# ---- masks ----------------------------------------------------------------------------------
def _disc_mask(n_rows=120, n_cols=160, row=50.0, col=70.0, r=25.0) -> np.ndarray:
    rr, cc = np.mgrid[0:n_rows, 0:n_cols]
    return (rr - row) ** 2 + (cc - col) ** 2 <= r**2


@pytest.mark.parametrize("suffix", [".png", ".tif", ".tiff"])
def test_mask_with_sidecar(tmp_path: Path, suffix: str) -> None:
    path = tmp_path / f"frontal_femur{suffix}"
    Image.fromarray(_disc_mask().astype(np.uint8) * 255).save(path)
    mask_sidecar_path(path).write_text(json.dumps({"pixel_mm": 0.2, "c0": 10.0, "r0": 100.0}))
    assert mask_sidecar_path(path).name == "frontal_femur.mask.json"
    o = read_outline(path, default_pixel_mm=5.0, spacing_mm=0.5)
    assert o.closed and o.units == "mask" and o.pixel_mm == 0.2 and o.notes == []
    pts = o.polylines_mm[0]
    # u = (col - c0) px, v = (r0 - row) px: centre (70, 50) -> (12, 10) mm, radius 5 mm
    np.testing.assert_allclose(pts.mean(axis=0), [12.0, 10.0], atol=0.05)
    assert abs(np.linalg.norm(pts - [12.0, 10.0], axis=1).mean() - 5.0) < 0.15


def test_mask_pixel_centre_convention() -> None:
    """One bright pixel row segment: the level-0.5 boundary lies half a pixel outside centres."""
    mask = np.zeros((9, 30), bool)
    mask[4, 5:25] = True  # columns 5..24 on row 4
    (pts,), _ = outline_from_mask(mask, pixel_mm=1.0, c0=0.0, r0=0.0)
    assert pts[:, 0].min() == pytest.approx(4.5) and pts[:, 0].max() == pytest.approx(24.5)
    assert pts[:, 1].min() == pytest.approx(-4.5) and pts[:, 1].max() == pytest.approx(-3.5)


def test_mask_defaults_and_specks(tmp_path: Path) -> None:
    m = _disc_mask()
    m[5, 5] = True  # a speck
    ring = _disc_mask(r=10.0)
    m[ring] = False  # a hole: filled, the outline is the outer boundary only
    path = tmp_path / "lateral_patella.png"
    Image.fromarray(m.astype(np.uint8)).convert("RGB").save(path)  # colour file, values 0/1
    o = read_outline(path, default_pixel_mm=0.5, mask_pixel_mm=0.25)
    assert o.pixel_mm == 0.25 and len(o.polylines_mm) == 1
    assert any("image centre" in n for n in o.notes) and any("speck" in n for n in o.notes)
    centre = [(70 - 79.5) * 0.25, (59.5 - 50) * 0.25]
    np.testing.assert_allclose(o.polylines_mm[0].mean(axis=0), centre, atol=0.05)


@pytest.mark.parametrize(
    ("image", "match"),
    [
        (np.zeros((20, 20), np.uint8), "no bone pixels"),
        (np.full((20, 20), 255, np.uint8), "no background"),
        (np.arange(400, dtype=np.uint8).reshape(20, 20), "not a binary mask"),
    ],
)
def test_mask_bad_content(tmp_path: Path, image: np.ndarray, match: str) -> None:
    Image.fromarray(image).save(tmp_path / "m.png")
    with pytest.raises(InputError, match=match):
        read_outline(tmp_path / "m.png", default_pixel_mm=0.2)


def test_mask_tiny_region_has_too_few_points(tmp_path: Path) -> None:
    m = np.zeros((20, 20), np.uint8)
    m[10, 10] = 1
    Image.fromarray(m).save(tmp_path / "m.png")
    with pytest.raises(InputError, match="distinct points"):
        read_outline(tmp_path / "m.png", default_pixel_mm=0.2)


def test_mask_bad_sidecar(tmp_path: Path) -> None:
    Image.fromarray(_disc_mask().astype(np.uint8)).save(tmp_path / "m.png")
    (tmp_path / "m.mask.json").write_text('{"pixel_mm": 0.2, "c0": "left"}')
    with pytest.raises(InputError, match="c0 must be a number") as err:
        read_outline(tmp_path / "m.png")
    assert err.value.path == tmp_path / "m.mask.json"


def test_truncated_png(tmp_path: Path) -> None:
    Image.fromarray(_disc_mask().astype(np.uint8) * 255).save(tmp_path / "full.png")
    data = (tmp_path / "full.png").read_bytes()
    (tmp_path / "m.png").write_bytes(data[: len(data) // 2])
    with pytest.raises(InputError, match="cannot read the image"):
        read_outline(tmp_path / "m.png", default_pixel_mm=0.2)


def test_unsupported_suffix(tmp_path: Path) -> None:
    with pytest.raises(InputError, match="unsupported"):
        read_outline(tmp_path / "o.bmp")


# ---- garbage --------------------------------------------------------------------------------
_PNG = b"\x89PNG\r\n\x1a\n"
_TIF = b"II*\x00"


@pytest.mark.parametrize("suffix", [".csv", ".json", ".png", ".tif"])
@settings(max_examples=60, deadline=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(head=st.sampled_from([b"", b"u_mm,v_mm\n", b'{"polylines": [[[', _PNG, _TIF]),
       body=st.binary(max_size=300))
def test_garbage_raises_input_error(tmp_path: Path, suffix: str, head: bytes, body: bytes
                                    ) -> None:
    path = tmp_path / f"o{suffix}"
    path.write_bytes(head + body)
    try:
        read_outline(path, default_pixel_mm=0.2, spacing_mm=0.5)
    except InputError:
        pass


@settings(max_examples=60, deadline=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(points=st.lists(st.tuples(st.floats(allow_nan=True, allow_infinity=True),
                                 st.floats(allow_nan=True, allow_infinity=True)), max_size=30),
       closed=st.booleans())
def test_garbage_json_values_raise_input_error(tmp_path: Path, points: list, closed: bool
                                               ) -> None:
    path = tmp_path / "o.json"
    path.write_text(json.dumps({"closed": closed, "polylines": [points]}))
    try:
        read_outline(path, spacing_mm=0.5)
    except InputError:
        pass
