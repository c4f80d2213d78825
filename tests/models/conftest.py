"""Fixtures of the model tests: synthetic physiological subjects (kneepipe.models.synthetic)."""

from __future__ import annotations

import numpy as np
import pytest

from kneepipe.models import build_models
from kneepipe.models.synthetic import synthetic_subject

PAPER_IDS = ("hinge-hinge", "hinge-ma", "ma-hinge", "ma-ma", "int-hinge", "int-ma")
GRID = np.arange(-10.0, 121.0, 1.0)


@pytest.fixture(params=[0, 1, 2, 3, 4, 5, 6, 7])
def subject(request):
    """(data, truth) of one synthetic subject; several seeds."""
    return synthetic_subject(request.param, subject=f"SYN{request.param}")


@pytest.fixture
def models(subject):
    data, _ = subject
    return build_models(PAPER_IDS, data)
