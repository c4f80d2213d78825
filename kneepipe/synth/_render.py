"""Shaded pictures of a synthetic subject (matplotlib Agg, painter's algorithm, Lambert shading)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import trimesh
from numpy.typing import NDArray

from kneepipe.io.atomic import atomic_path

FloatArray = NDArray[np.float64]
_COLOURS = {"femur": (0.93, 0.87, 0.72), "tibia": (0.80, 0.88, 0.93), "patella": (0.90, 0.76, 0.80)}


def _look(direction: FloatArray, up: FloatArray) -> FloatArray:
    """Rows = screen x, screen y, towards-viewer axes for a camera looking along ``direction``."""
    d = np.asarray(direction, dtype=float)
    d = d / np.linalg.norm(d)
    zs = -d
    xs = np.cross(up, zs)
    xs /= np.linalg.norm(xs)
    return np.stack([xs, np.cross(zs, xs), zs])


def _draw(ax, meshes: list[tuple[trimesh.Trimesh, tuple]], R: FloatArray) -> None:
    from matplotlib.collections import PolyCollection

    light = np.array([0.45, 0.65, 0.6])
    light /= np.linalg.norm(light)
    tris, cols = [], []
    for mesh, colour in meshes:
        tri = (mesh.vertices @ R.T)[mesh.faces]
        nrm = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
        nrm /= np.maximum(np.linalg.norm(nrm, axis=1, keepdims=True), 1e-12)
        vis = nrm[:, 2] > 0
        shade = 0.25 + 0.65 * np.clip(nrm @ light, 0, 1) + 0.1 * nrm[:, 2]
        tris.append(tri[vis])
        cols.append(np.clip(np.array(colour)[None, :] * shade[vis, None], 0, 1))
    tri, col = np.concatenate(tris), np.concatenate(cols)
    order = np.argsort(tri[:, :, 2].mean(axis=1))
    ax.add_collection(
        PolyCollection(
            tri[order][:, :, :2], facecolors=col[order], edgecolors=col[order], linewidths=0.15
        )
    )
    ax.set_aspect("equal")
    ax.autoscale()
    ax.axis("off")


def render_subject_picture(
    subject_dir: str | Path, out_png: str | Path, pose: str = "EOS_45"
) -> Path:
    """Render the three bones of a synthetic subject at one TRUE pose.

    Reads ``mri/<bone>.stl`` and ``truth/poses.json``; draws four panels: the lateral and frontal
    X-ray directions of the EOS cabin, an anterolateral oblique view, and the femur alone from
    distal (trochlear groove, notch, condyles).

    Parameters
    ----------
    subject_dir : str or Path
        A subject folder written by :func:`kneepipe.synth.generate_subject`.
    out_png : str or Path
        Output PNG (written atomically).
    pose : str
        Pose name in truth/poses.json.

    Returns
    -------
    Path
        ``out_png``.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    subject_dir = Path(subject_dir)
    poses = json.loads((subject_dir / "truth" / "poses.json").read_text(encoding="utf-8"))[pose]
    world = []
    femur_mri = None
    for bone in ("femur", "tibia", "patella"):
        m = trimesh.load(subject_dir / "mri" / f"{bone}.stl", force="mesh")
        if bone == "femur":
            femur_mri = m.copy()
        m.apply_transform(np.asarray(poses[bone]))
        world.append((m, _COLOURS[bone]))
    # femur alone, in its ACS, from distal
    lm = json.loads((subject_dir / "truth" / "landmarks.json").read_text(encoding="utf-8"))
    T_acs = np.asarray(lm["acs"]["femur"])
    femur_mri.apply_transform(np.linalg.inv(T_acs))
    views = [
        ("lateral X-ray direction (+y)", [(world, _look([0, 1, 0], [0, 0, 1]))]),
        ("frontal X-ray direction (+x)", [(world, _look([1, 0, 0], [0, 0, 1]))]),
        ("oblique", [(world, _look([0.8, 0.55, -0.25], [0, 0, 1]))]),
        (
            "femur from distal (anterior up)",
            [([(femur_mri, _COLOURS["femur"])], _look([-0.35, 1.0, 0.0], [1, 0.3, 0]))],
        ),
    ]
    fig, axs = plt.subplots(1, 4, figsize=(16, 5.2))
    for ax, (title, items) in zip(axs, views, strict=True):
        for meshes, R in items:
            _draw(ax, meshes, R)
        ax.set_title(title, fontsize=10)
    fig.suptitle(f"{subject_dir.name} at {pose} (synthetic, true pose)", fontsize=11)
    fig.tight_layout()
    out_png = Path(out_png)
    with atomic_path(out_png) as tmp:
        fig.savefig(tmp, dpi=90, metadata={"Software": None})
    plt.close(fig)
    return out_png
