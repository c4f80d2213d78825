"""Do the registration flags catch the wrong results? (printed, not a test; issue 19 item 2)

Usage::

    python tests/benchmarks/bench_registration_qc.py [STUDY.yaml] [--list]

Default study: the committed sample (configs/sample-study.yaml). The study must be synthetic
(``kneepipe synth``: every subject has ``truth/``) and its ``register`` and ``predict`` stages
must have run (``kneepipe run STUDY``); nothing is rerun here. The 100-subject cohort of the
issue: ``kneepipe synth --subjects 100 --seed 11 DIR && kneepipe run DIR/study.yaml``.

Per bone-pose: the error of the registered pose against ``truth/poses.json`` (mTRE over the
canonical mesh's vertices, mm; rotation angle, deg) and whether ``register`` flagged it (and
why). A gross failure is mTRE > 5 mm or rotation > 10 deg. Printed: gross failures flagged and
unflagged; flags on bone-poses that are not gross failures (the cost of the flags), per reason.

Per EOS-measured PF measure (``predict/kinematics.csv``, source EOS, against
``truth/kinematics.csv``): errors larger than 5 deg / 3 mm, counted flagged (the femur or the
patella of that pose flagged) or not. (The issue allows ``max(3 SD, 5 deg / 3 mm)`` with SD the
measure's predicted SD; the fixed floor alone counts at least as many misses.)
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(REPO))

import kneepipe  # noqa: E402, F401  (before numpy: pins the floating-point kernels)

# isort: split
import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402
import trimesh  # noqa: E402

from kneepipe.config import BONES, load_config  # noqa: E402
from kneepipe.io.artefacts import read_registered_pose_file  # noqa: E402
from kneepipe.io.tables import read_kinematics  # noqa: E402
from kneepipe.paths import StudyPaths  # noqa: E402
from kneepipe.registration.ambiguity import pose_distance  # noqa: E402

GROSS_MM, GROSS_DEG = 5.0, 10.0
PF = ["ml", "ap", "si", "flexion", "rotation", "tilt"]
PF_FLOOR = {"ml": 3.0, "ap": 3.0, "si": 3.0, "flexion": 5.0, "rotation": 5.0, "tilt": 5.0}


def _category(reason: str) -> str:
    for key in (
        "ambiguous",
        "interpenetrates",
        "from the femur",
        "TF flexion",
        "rms",
        "not converged",
        "missing",
    ):
        if key in reason:
            return key
    return "other"


def bone_pose_table(cfg, paths: StudyPaths) -> pd.DataFrame:
    rows = []
    for s in cfg.subject_ids():
        truth_file = paths.inputs(s).truth_dir / "poses.json"
        if not truth_file.is_file():
            sys.exit(f"{truth_file} missing: a synthetic study is needed")
        truth = json.loads(truth_file.read_text())
        if not any(paths.registered_pose(s, p).is_file() for p in cfg.active_poses):
            print(f"{s}: not registered (its import or register unit failed): left out")
            continue
        verts = {
            b: np.asarray(trimesh.load(paths.canonical_mesh(s, b), process=False).vertices)
            for b in BONES
        }
        for pose in cfg.active_poses:
            f = paths.registered_pose(s, pose)
            if not f.is_file():
                continue
            doc = read_registered_pose_file(f).document()
            for bone, e in doc["bones"].items():
                rot, mtre = pose_distance(
                    verts[bone], np.asarray(truth[pose][bone]), np.asarray(e["T_world_bone"])
                )
                c = e.get("competitor") or {}
                rows.append(
                    dict(
                        subject=s,
                        pose=pose,
                        bone=bone,
                        mtre_mm=mtre,
                        rotation_deg=rot,
                        flagged=bool(e["flagged"]),
                        reasons="; ".join(e["flag_reasons"]),
                        z=c.get("z", np.nan),
                    )
                )
    df = pd.DataFrame(rows)
    df["gross"] = (df.mtre_mm > GROSS_MM) | (df.rotation_deg > GROSS_DEG)
    return df


def pf_table(cfg, paths: StudyPaths, bones: pd.DataFrame) -> pd.DataFrame:
    kin = read_kinematics(paths.kinematics)
    kin = kin[(kin.source == "EOS") & kin.measure.isin(PF)]
    truth = pd.concat(
        [pd.read_csv(paths.inputs(s).truth_dir / "kinematics.csv") for s in kin.subject.unique()]
    )
    both = kin.merge(
        truth[["subject", "pose", "measure", "value"]],
        on=["subject", "pose", "measure"],
        suffixes=("", "_truth"),
    )
    both["error"] = both.value - both.value_truth
    flag = bones.pivot_table(
        index=["subject", "pose"], columns="bone", values="flagged", aggfunc="first"
    )
    both["flagged"] = [
        bool(flag.loc[(s, p)].get("femur", False) or flag.loc[(s, p)].get("patella", False))
        for s, p in zip(both.subject, both.pose, strict=True)
    ]
    both["limit"] = both.measure.map(PF_FLOOR)
    both["large"] = both.error.abs() > both.limit
    return both


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("study", nargs="?", default=str(REPO / "configs" / "sample-study.yaml"))
    ap.add_argument("--list", action="store_true", help="list every gross failure and PF miss")
    args = ap.parse_args()
    cfg = load_config(args.study)
    paths = StudyPaths.from_config(cfg)
    df = bone_pose_table(cfg, paths)
    print(f"Registration QC on {cfg.study}: {df.subject.nunique()} subjects, {len(df)} bone-poses")
    print(
        f"{'bone':8s} {'n':>5s} {'gross':>6s} {'unflagged':>10s} {'flagged non-gross':>18s}"
        f" {'median err mm/deg':>18s}"
    )
    for bone, g in [*df.groupby("bone"), ("all", df)]:
        ng = g[~g.gross]
        print(
            f"{bone:8s} {len(g):5d} {int(g.gross.sum()):6d} {int((g.gross & ~g.flagged).sum()):10d}"
            f" {int(ng.flagged.sum()):8d} ({100 * ng.flagged.mean():4.1f} %)"
            f" {g.mtre_mm.median():8.2f} / {g.rotation_deg.median():5.2f}"
        )
    cats = df[df.flagged].reasons.str.split("; ").explode().map(_category)
    print(
        "flag reasons (bone-poses may have several):",
        ", ".join(f"{k} {v}" for k, v in cats.value_counts().items()) or "none",
    )
    gross = df[df.gross]
    good = df[~df.gross]
    print(f"gross failures flagged: {int(gross.flagged.sum())} of {len(gross)}")
    print(
        f"FIGURE: registration gross failures (> {GROSS_MM:g} mm or > {GROSS_DEG:g} deg) "
        f"unflagged, {cfg.study} | {int((~gross.flagged).sum())} of {len(gross)} "
        f"({len(df)} bone-poses)"
    )
    print(
        f"FIGURE: flags on bone-poses that are not gross failures, {cfg.study} | "
        f"{int(good.flagged.sum())} of {len(good)} ({100 * good.flagged.mean():.1f} %)"
    )
    if args.list and len(gross):
        print(gross.to_string(index=False))
    if paths.kinematics.is_file():
        pf = pf_table(cfg, paths, df)
        large = pf[pf.large]
        print(
            f"EOS PF measures off the truth by more than 5 deg / 3 mm: {len(large)} of {len(pf)}, "
            f"unflagged {int((~large.flagged).sum())}"
        )
        for m in PF:
            e = pf[pf.measure == m].error.abs()
            missed = int((~large[large.measure == m].flagged).sum())
            print(
                f"  {m:9s} median |error| {e.median():6.2f}  p95 {e.quantile(0.95):6.2f}  "
                f"max {e.max():6.2f}  unflagged large {missed}"
            )
        if args.list and len(large):
            print(
                large[
                    ["subject", "pose", "measure", "value", "value_truth", "error", "flagged"]
                ].to_string(index=False)
            )


if __name__ == "__main__":
    main()
