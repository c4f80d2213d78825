"""Which input makes a model calibration fail: the registered poses, the fitted axes, or the model?

Usage: ``python tests/benchmarks/bench_calibration_sources.py [STUDY.yaml]`` (default: the
committed sample, configs/sample-study.yaml; any synthetic study with ``truth/`` folders, e.g.
``make tables``' build/cohort10/study.yaml or a ``kneepipe synth --subjects 100`` cohort). Runs
``kneepipe run`` first (cached), then calibrates every model of every subject four times, with
the pipeline's own inputs and with the synthetic truth swapped in:

========================  =========================================  ==========================
column                    relative poses (femur frame)               trochlear / condylar axes
========================  =========================================  ==========================
``pipeline``              registered (register/<s>/<pose>.json)      fitted (trochlea fits.json)
``true axes``             registered                                 truth/trochlea.json
``true poses``            truth/poses.json                           fitted
``truth``                 truth/poses.json                           truth/trochlea.json
========================  =========================================  ==========================

A subject that fails with ``truth`` fails because of the model and the anatomy (e.g. a rigid
tendon nearly tangent to the patella's circle), not because of kneepipe's registration or
trochlea stages. Landmarks are the stage's (the synthetic inputs are exact by default). Truth
poses are of the MRI meshes, which are the canonical meshes for a right knee; left knees
(mirrored at import) are skipped.
"""

from __future__ import annotations

import dataclasses
import json
import sys
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(REPO))

from kneepipe.geometry.transforms import invert_transform  # noqa: E402
from kneepipe.models import build_models  # noqa: E402
from kneepipe.stages import calibrate  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_truth_errors import run_study  # noqa: E402

COLUMNS = ("pipeline", "true axes", "true poses", "truth")


def truth_inputs(truth_dir: Path, poses: tuple[str, ...]) -> tuple[np.ndarray, np.ndarray, dict]:
    """True T_femur_tibia, T_femur_patella (k, 4, 4) and axes {name: (medial, lateral)} (mm)."""
    doc = json.loads((truth_dir / "poses.json").read_text())
    ft, fp = [], []
    for p in poses:
        inv = invert_transform(np.asarray(doc[p]["femur"], dtype=float))
        ft.append(inv @ np.asarray(doc[p]["tibia"], dtype=float))
        fp.append(inv @ np.asarray(doc[p]["patella"], dtype=float))
    axes_doc = json.loads((truth_dir / "trochlea.json").read_text())["axes"]
    axes = {
        k: (np.asarray(v["medial_centre"], float), np.asarray(v["lateral_centre"], float))
        for k, v in axes_doc.items()
    }
    return np.stack(ft), np.stack(fp), axes


def outcome(cfg, data) -> str:
    try:
        build_models(cfg.models.ids, data, moving_axis_offset=cfg.models.moving_axis_offset)
    except Exception as exc:  # a model's calibration error, reported not raised
        return f"FAIL ({type(exc).__name__}: {str(exc).split('.')[0][:70]})"
    return "ok"


def main() -> None:
    cfg, paths = run_study(sys.argv)
    subjects = sorted(p.name for p in Path(cfg.subjects.root).iterdir() if p.is_dir())
    counts = dict.fromkeys(COLUMNS, 0)
    rows = []
    for s in subjects:
        inputs = paths.inputs(s)
        side = (inputs.folder / "subject.yaml").read_text() if inputs.folder.is_dir() else ""
        if "left" in side or not (inputs.truth_dir / "poses.json").is_file():
            continue
        try:
            data, _ = calibrate.calibration_data(cfg, paths, s)
        except Exception as exc:  # no registration or fits for this subject
            print(f"{s}: pipeline inputs unusable ({exc})")
            continue
        T_ft, T_fp, axes = truth_inputs(inputs.truth_dir, data.pose_names)
        T_facs, T_tacs = data.T_femur_acs, data.T_tibia_acs
        true_poses = {
            "T_femur_tibia": T_ft,
            "T_femur_patella": T_fp,
            "tf_flexion_deg": calibrate.tf_flexion_deg(T_ft, T_facs, T_tacs),
        }
        variants = {
            "pipeline": data,
            "true axes": dataclasses.replace(data, axes=axes),
            "true poses": dataclasses.replace(data, **true_poses),
            "truth": dataclasses.replace(data, axes=axes, **true_poses),
        }
        res = {k: outcome(cfg, v) for k, v in variants.items()}
        for k, v in res.items():
            counts[k] += v == "ok"
        rows.append((s, res))
        if any(v != "ok" for v in res.values()):
            print(f"{s}: " + " | ".join(f"{k}: {v}" for k, v in res.items()))
    n = len(rows)
    print(
        f"calibration of all models ({', '.join(cfg.models.ids)}) succeeded for: "
        + ", ".join(f"{k} {counts[k]}/{n}" for k in COLUMNS)
    )


if __name__ == "__main__":
    main()
