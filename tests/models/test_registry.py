"""Model registry: paper ids, JSON round-trip, plug-in of a new model type."""

from __future__ import annotations

import json

import numpy as np
import pytest
from conftest import GRID, PAPER_IDS

from kneepipe.models import (
    PF_MODELS,
    TF_MODELS,
    TFModel,
    build_model,
    model_from_dict,
    register_tf_model,
    split_model_id,
)
from kneepipe.models.base import KneeModel


def test_paper_models_registered():
    assert set(TF_MODELS) >= {"hinge", "ma", "int"}
    assert set(PF_MODELS) >= {"hinge", "ma"}
    for m in PAPER_IDS:
        split_model_id(m)


def test_unknown_model_id_names_the_known_ones():
    with pytest.raises(ValueError, match=r"known|expected"):
        split_model_id("screw-ma")


@pytest.mark.parametrize("model_id", PAPER_IDS)
def test_json_round_trip_gives_identical_poses(subject, models, model_id):
    km = models[model_id]
    tf = model_from_dict(json.loads(json.dumps(km.tf.to_dict())))
    pf = model_from_dict(json.loads(json.dumps(km.pf.to_dict())))
    again = KneeModel(tf, pf)
    for a, b in zip(km.pose(GRID), again.pose(GRID), strict=True):
        np.testing.assert_array_equal(a, b)


def test_new_tf_model_plugs_in(subject):
    data, _ = subject

    @register_tf_model("rigidtest")
    class RigidTF(TFModel):
        """A toy TF 'model' that keeps the EOS_0 pose (exercises the plug-in path only)."""

        def __init__(self, T):
            self.T = np.asarray(T, dtype=float)

        @classmethod
        def calibrate(cls, data, **options):
            return cls(data.T_femur_tibia[data.i_ext])

        def pose(self, tf_flexion_deg):
            n = np.atleast_1d(tf_flexion_deg).shape[0]
            return np.broadcast_to(self.T, (n, 4, 4)).copy()

        def params(self):
            return {"T": self.T.tolist()}

        @classmethod
        def from_params(cls, params):
            return cls(params["T"])

    try:
        km = build_model("rigidtest-ma", data)
        _, T_fp = km.pose(GRID[:5])
        assert T_fp.shape == (5, 4, 4)
        assert model_from_dict(km.tf.to_dict()).__class__ is RigidTF
    finally:
        TF_MODELS.pop("rigidtest")
