"""Ground truth of a synthetic subject: poses, landmarks, kinematics, trochlear axes, noise.

Everything here is written under ``<subject>/truth/`` only; no pipeline stage reads it
(:class:`kneepipe.paths.SubjectInputs.all_files` excludes it from input hashing too).

Trochlear and condylar axes (``truth/trochlea.json``): :mod:`kneepipe.synth.trochlea_truth`
(the paper's contact-and-cylinder definition applied to the exact surfaces and poses, by code
the trochlea stage does not share); :func:`trochlea_truth`, :func:`dense_surface` and
:func:`project_to_surface` are re-exported from there.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from .trochlea_truth import (  # noqa: F401  (re-exported)
    CONTACT_AREA_MM2,
    DENSE_SPACING_MM,
    dense_surface,
    project_to_surface,
    trochlea_truth,
)

FloatArray = NDArray[np.float64]


def tidy_rows(
    subject: str,
    poses: list[str],
    tf_flexion_deg: FloatArray,
    pf: FloatArray,
    tf: FloatArray,
    pf_names: tuple[str, ...],
    tf_names: tuple[str, ...],
) -> str:
    """Tidy CSV text (header + rows): subject, source, pose, tf_flexion_deg, measure, value.

    Parameters
    ----------
    subject : str
        Subject id.
    poses : list of str
        Pose names (n).
    tf_flexion_deg : (n,) float
        TF flexion of each pose (deg).
    pf, tf : (n, 6) float
        PF and TF measures per pose, in the order of ``pf_names`` and ``tf_names`` (mm, deg).
    pf_names, tf_names : tuple of str
        Measure names (:data:`~kneepipe.kinematics.jcs.PF_MEASURES`, ``TF_MEASURES``).

    Returns
    -------
    str
        CSV text, source ``truth``, values with 6 decimals, one row per pose and measure.
    """
    lines = ["subject,source,pose,tf_flexion_deg,measure,value"]
    for i, pose in enumerate(poses):
        for names, vals in ((pf_names, pf[i]), (tf_names, tf[i])):
            for name, val in zip(names, vals, strict=True):
                lines.append(f"{subject},truth,{pose},{tf_flexion_deg[i]:.6f},{name},{val:.6f}")
    return "\n".join(lines) + "\n"


def jsonable(obj: object, ndigits: int = 6) -> object:
    """Nested dict/list of numpy values -> plain Python with floats rounded (deterministic text).

    Parameters
    ----------
    obj : object
        Dicts, lists, tuples, numpy arrays and scalars, nested.
    ndigits : int
        Decimals kept of each float.

    Returns
    -------
    object
        The same structure in dicts (keys as str), lists, floats (``-0.0`` written as ``0.0``),
        ints and bools; other values as they are.
    """
    if isinstance(obj, dict):
        return {str(k): jsonable(v, ndigits) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [jsonable(v, ndigits) for v in obj]
    if isinstance(obj, np.ndarray):
        return jsonable(obj.tolist(), ndigits)
    if isinstance(obj, (float, np.floating)):
        v = round(float(obj), ndigits)
        return 0.0 if v == 0 else v
    if isinstance(obj, (np.integer,)):
        return int(obj)
    if isinstance(obj, (np.bool_,)):
        return bool(obj)
    return obj
