"""Read the knee translation curves of an OpenSim model (for the ``delp`` TF model).

The user's own OpenSim model file is read at calibration time (study.yaml
``models.opensim_knee``); nothing of it is copied into kneepipe. Supported: a ``CustomJoint``
(default ``knee_r``) whose ``rotation1`` is the knee coordinate about (0, 0, 1) with a
``LinearFunction`` of slope 1, and whose ``translation1`` / ``translation2`` (axes x and y) are
``SimmSpline`` functions of the same coordinate (gait2392, gait2354 and their variants; research
/joint-models.md 4.1). Anything else is an :class:`~kneepipe.errors.InputError` naming the joint.
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np

from ..errors import InputError


def _numbers(text: str | None) -> list[float]:
    return [float(v) for v in (text or "").split()]


def _axis(joint: ET.Element, name: str, path: Path, joint_name: str) -> ET.Element:
    for ax in joint.iter("TransformAxis"):
        if ax.get("name") == name:
            return ax
    raise InputError(path, f"joint {joint_name} has no TransformAxis {name}", field=joint_name)


def read_knee_translation_splines(
    path: str | Path, joint: str = "knee_r"
) -> dict[str, tuple[list[float], list[float]]]:
    """The knee's tibia translation curves ``{"tx": (x, y), "ty": (x, y)}`` (rad, m).

    Parameters
    ----------
    path : str or Path
        An OpenSim ``.osim`` model file.
    joint : str
        The CustomJoint name.

    Returns
    -------
    dict of str to (list of float, list of float)
        ``"tx"`` and ``"ty"`` -> (knee angle knots in rad, tibia translation in m).

    Raises
    ------
    InputError
        Missing or unparsable file, joint absent, or a form other than the supported one.
    """
    path = Path(path)
    if not path.is_file():
        raise InputError(path, "OpenSim model file not found", "fix models.opensim_knee")
    try:
        root = ET.parse(path).getroot()
    except ET.ParseError as exc:
        raise InputError(path, f"not a readable OpenSim XML file ({exc})") from None
    found = [j for j in root.iter("CustomJoint") if j.get("name") == joint]
    if not found:
        raise InputError(path, f"no CustomJoint named {joint}", field=joint)
    j = found[0]
    rot = _axis(j, "rotation1", path, joint)
    coordinate = (rot.findtext("coordinates") or "").strip()
    slope = _numbers(rot.findtext("LinearFunction/coefficients"))
    if _numbers(rot.findtext("axis")) != [0.0, 0.0, 1.0] or slope[:2] != [1.0, 0.0]:
        raise InputError(path, f"{joint} rotation1 is not the knee coordinate about (0, 0, 1) "
                         "(LinearFunction 1 0): only the planar gait2392 form is supported",
                         field=joint)
    out = {}
    for key, name, axis in (("tx", "translation1", [1.0, 0.0, 0.0]),
                            ("ty", "translation2", [0.0, 1.0, 0.0])):
        ax = _axis(j, name, path, joint)
        spline = ax.find("SimmSpline")
        if (spline is None or _numbers(ax.findtext("axis")) != axis
                or (ax.findtext("coordinates") or "").strip() != coordinate):
            raise InputError(path, f"{joint} {name} is not a SimmSpline of {coordinate} along "
                             f"{axis}", field=joint)
        x, y = _numbers(spline.findtext("x")), _numbers(spline.findtext("y"))
        if len(x) < 2 or len(x) != len(y) or np.any(np.diff(x) <= 0):
            raise InputError(path, f"{joint} {name}: SimmSpline needs >= 2 increasing knots",
                             field=joint)
        out[key] = (x, y)
    return out
