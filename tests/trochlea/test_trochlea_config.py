"""The trochlea section of study.yaml: the selection settings, their checks and where they go."""

from __future__ import annotations

import inspect

import numpy as np
import pytest
import yaml

from kneepipe.config import TrochleaSettings, config_from_dict, load_config
from kneepipe.errors import ConfigError
from kneepipe.stages import trochlea as stage
from kneepipe.trochlea import area, contact, dense, split, window
from kneepipe.trochlea.selection import select_surfaces

BASE = {"study": "t", "subjects": {"root": "."}, "output": "out"}

#: config field -> the pure code's default (the synthetic truth uses these)
PURE_DEFAULTS = {
    "facing_angle_deg": contact.FACING_ANGLE_DEG,
    "side_gap_search_mm": contact.SIDE_GAP_SEARCH_MM,
    "min_patch_area_mm2": area.MIN_PATCH_AREA_MM2,
    "margin_steps_mm": area.MARGIN_STEPS_MM,
    "notch_search_mm": split.NOTCH_SEARCH_MM,
    "tf_window_deg": window.TF_WINDOW_DEG,
    "dense_spacing_mm": dense.DENSE_SPACING_MM,
}


def test_config_defaults_are_the_pure_codes_defaults():
    # the stage with a default config selects as the pure functions do with their defaults,
    # which is what the synthetic truth calls: the two must not drift apart
    settings = TrochleaSettings()
    for field, default in PURE_DEFAULTS.items():
        assert getattr(settings, field) == default, field
    params = inspect.signature(select_surfaces).parameters
    for field in ("facing_angle_deg", "side_gap_search_mm", "notch_search_mm", "tf_window_deg"):
        assert params[field].default == getattr(settings, field), field


def test_bad_selection_settings_name_the_file_and_the_key(tmp_path):
    path = tmp_path / "study.yaml"
    bad = {
        "facing_angle_deg": 120,
        "margin_steps_mm": [4.0, -1.0],
        "dense_spacing_mm": 0,
        "tf_window_deg": "30",
        "min_patch_area_mm2": -5.0,
        "notch_search_mm": 0.0,
        "side_gap_search_mm": -1,
    }
    path.write_text(yaml.safe_dump({**BASE, "trochlea": bad}))
    with pytest.raises(ConfigError) as info:
        load_config(path, check_files=False)
    got = sorted(info.value.problems)
    want = sorted(
        f"{path}: trochlea.{m}"
        for m in (
            "facing_angle_deg: expected an angle 0 < angle <= 90 (deg), got 120",
            "margin_steps_mm[1]: expected a list of positive margins (mm), got -1.0",
            "dense_spacing_mm: expected a positive number, got 0",
            "tf_window_deg: expected a number, got str '30'",
            "min_patch_area_mm2: expected a number >= 0.0, got -5.0",
            "notch_search_mm: expected a positive number, got 0.0",
            "side_gap_search_mm: expected a number >= 0.0, got -1",
        )
    )
    assert got == want
    path.write_text(yaml.safe_dump({**BASE, "trochlea": {"margin_step_mm": [4.0]}}))
    with pytest.raises(ConfigError) as info:
        load_config(path, check_files=False)
    assert info.value.problems == [
        f"{path}: trochlea.margin_step_mm: unknown key (did you mean 'margin_steps_mm'?)"
    ]


class _Called(Exception):
    pass


def test_every_selection_setting_reaches_select_surfaces(monkeypatch):
    chosen = {
        "gap_margin_mm": 1.5,
        "facing_angle_deg": 45.0,
        "side_gap_search_mm": 5.0,
        "min_patch_area_mm2": 80.0,
        "margin_steps_mm": [3.0, 5.0],
        "notch_search_mm": 9.0,
        "tf_window_deg": 25.0,
        "dense_spacing_mm": 0.75,
        "min_points": 12,
    }
    cfg = config_from_dict({**BASE, "trochlea": chosen}, check_files=False)
    seen = {}

    def record(*args, **kwargs):
        seen.update(kwargs)
        raise _Called

    monkeypatch.setattr(stage, "select_surfaces", record)
    lm = {"medial_epicondyle": np.zeros(3), "lateral_epicondyle": np.array([0.0, 0.0, 80.0])}
    with pytest.raises(_Called):
        stage.select_and_fit(
            None, None, None, {}, {}, lm, extension_pose="A", flexion_pose="B",
            hinge_poses=["A", "B"], settings=cfg.trochlea,
        )  # fmt: skip
    renamed = {"min_patch_area_mm2": "min_area_mm2"}
    for field, value in chosen.items():
        want = tuple(value) if isinstance(value, list) else value
        assert seen[renamed.get(field, field)] == want, field
    np.testing.assert_allclose(seen["ml_dir"], [0.0, 0.0, 1.0])
    np.testing.assert_allclose(seen["ml_midpoint"], [0.0, 0.0, 40.0])


def test_a_selection_setting_is_in_the_stage_cache_key():
    a = config_from_dict(BASE, check_files=False)
    b = config_from_dict({**BASE, "trochlea": {"tf_window_deg": 25.0}}, check_files=False)
    assert stage.settings(a).hash() != stage.settings(b).hash()
    assert stage.settings(b).trochlea.tf_window_deg == 25.0
