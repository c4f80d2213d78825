"""Does a predicted axis uncertainty warn about the axes that miss 2 deg / 1 mm? (issue 19, 3)

Usage: ``python tests/benchmarks/bench_axis_uncertainty.py STUDY.yaml [--subjects N]
[--cache DIR] [--calibrate S001-S050] [--p-warn 0.2] [--method A+B] [--compute-only]``. The
study must be a finished synthetic run (``register/``, ``trochlea/*/fits.json`` and each
subject's ``truth/``); nothing of it is written unless ``--cache`` is left at its default,
``<output>/.bench-axis-uncertainty``. Subjects without a cache entry are computed (about 9 s
of CPU each); ``--compute-only`` only fills the cache.

Per subject (cached, one pickle each), for the EFC and FFC axes:

1. **Nominal.** The trochlea stage's selection at the registered poses
   (:func:`kneepipe.trochlea.select_surfaces` with the stage's settings; without the tibia and
   the hinge union, which neither axis uses: the groove plane still comes from every pose)
   and its facet fits (:func:`kneepipe.trochlea.axes.fit_facet`, the stage's options). The
   centres are checked against the run's ``fits.json`` (printed: the largest difference).
2. **(A) registration -> axes.** The patella's relative pose at the extension and at the
   flexion pose is turned by +/- 1 SD about each femur axis through the patella's vertex
   centroid (:func:`kneepipe.trochlea.uncertainty.sigma_point_poses`, the register JSON's
   patella ``rotation_sd_deg``, the femur's added in quadrature), the selection re-run and the
   four facets refitted: 6 runs, both poses perturbed in the same run (the EFC facets depend
   on the extension pose, the FFC facets on the flexion pose; they share only the groove
   plane). The translations (``translation_sd_mm`` 0.1-0.2 mm) are left out: on S001 all 12
   sigma points gave SDs 1-5 % above the 6 rotations, at twice the cost.
3. **(B) fit with correlated residuals** of the four facets
   (:func:`kneepipe.trochlea.uncertainty.facet_centre_covariance`), from the kept patches,
   and the fit's own (independent-residual) covariance, ``fit-iid``.

Methods: ``today`` (the run's warnings on the axis's facets and the registration flags at the
calibration poses, counted as ``bench_trochlea.py --study-fits`` counts them), ``fit-iid``,
``B``, ``A``, ``A+B`` (covariances added), each alone and OR ``today``. Calibrated on the
``--calibrate`` subjects only (default S001-S050), every figure printed for them and for the
held-out rest: ``k_A``, the factor of the registration SDs, from the realised patella rotation
errors at EOS_0 and EOS_90 (median realised / (SD x the median of chi_3), the isotropic
sigma-point model's median angle), and ``k_B``, the factor of (B), that makes the median
realised / predicted error of A+B one. A warning is issued when the predicted probability of
missing 2 deg / 1 mm (:func:`kneepipe.trochlea.uncertainty.miss_probability`) exceeds
``--p-warn``; the sweep over thresholds is printed too.

A miss is a direction error > 2 deg or a worst facet-centre error > 1 mm
(:func:`bench_trochlea.axis_errors`, against ``truth/trochlea.json``); gross is > 5 deg or
> 5 mm; ``silent (line)`` counts the misses of 2 deg / 1 mm of LINE error (the truth's centres
to the axis line, :func:`bench_trochlea.line_error`: what a model rotating about the axis
sees) that are not warned, of all such misses. The ratios are realised / predicted RMS error
(direction; worst centre) and the rank correlation is Spearman's between predicted and
realised error in tolerance units
(``max(direction / 2 deg, centre / 1 mm)``). The hinge and TF axes are not covered: their
poses' SDs are 0.1 deg (tibia) or every pose is involved (hinge), and their misses are few.
"""

from __future__ import annotations

import argparse
import json
import pickle
import sys
import time
import warnings
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(REPO))

import kneepipe  # noqa: E402, F401  (before numpy: pins the floating-point kernels)

# isort: split
import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402

from kneepipe.config import load_config  # noqa: E402
from kneepipe.geometry.transforms import relative_transform  # noqa: E402
from kneepipe.io.artefacts import read_registered_pose  # noqa: E402
from kneepipe.io.meshes import read_canonical_surface  # noqa: E402
from kneepipe.paths import StudyPaths  # noqa: E402
from kneepipe.stages import trochlea as stage  # noqa: E402
from kneepipe.trochlea import axes as ax  # noqa: E402
from kneepipe.trochlea import selection as sel  # noqa: E402
from kneepipe.trochlea import uncertainty as unc  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))
# isort: split
import bench_trochlea as bt  # noqa: E402

SIGMA_AXES = ("efc", "ffc")
SIGMA_SURFACES = tuple(f"{a}_{side}" for a in SIGMA_AXES for side in ("medial", "lateral"))
#: Sigma points run: the 6 rotations (+/- about x, y, z) of :func:`sigma_point_poses`. The
#: translations (its last 6) moved the EFC/FFC centres by a tenth of what the rotations did
#: (patella translation SDs 0.1-0.2 mm against 1.4-2 deg of rotation) at twice the cost.
N_SIGMA = 6


# --------------------------------------------------------------------------------------------
# per subject: nominal patches, sigma-point centres
# --------------------------------------------------------------------------------------------
def _select_kwargs(st, lm, ext, flex) -> dict:
    ml = lm["lateral_epicondyle"] - lm["medial_epicondyle"]
    return dict(
        extension_pose=ext,
        flexion_pose=flex,
        ml_dir=ml / np.linalg.norm(ml),
        gap_margin_mm=st.gap_margin_mm,
        facing_angle_deg=st.facing_angle_deg,
        min_points=st.min_points,
        margin_steps_mm=st.margin_steps_mm,
        min_area_mm2=st.min_patch_area_mm2,
        dense_spacing_mm=st.dense_spacing_mm,
        ml_midpoint=0.5 * (lm["medial_epicondyle"] + lm["lateral_epicondyle"]),
        tf_window_deg=st.tf_window_deg,
        side_gap_search_mm=st.side_gap_search_mm,
        notch_search_mm=st.notch_search_mm,
    )


def _fit(femur, selection, name, ml, st, *, diagnostics: bool):
    pts, nrm, _ = stage.fit_points(femur, selection)
    opts = dict(
        robust=st.robust,
        min_points=st.min_points,
        axis_sd_warn_deg=st.axis_sd_warn_deg,
        **ax.fit_policy(name, st.facet_rule),
    )
    if not diagnostics:
        opts["free_diagnostics"] = False
    return pts, nrm, opts, ax.fit_facet(pts, nrm, ml, **opts)


def _sds(doc: dict, bone: str) -> tuple[float, float]:
    u = doc["bones"][bone].get("uncertainty") or {}
    return float(u.get("rotation_sd_deg", np.nan)), float(u.get("translation_sd_mm", np.nan))


def compute_subject(cfg, paths, subject: str, cache: Path) -> dict:
    """Nominal patches and fits, sigma-point centres and CPU seconds of one subject (cached)."""
    f = cache / f"{subject}.pkl"
    if f.is_file():
        return pickle.loads(f.read_bytes())
    st = cfg.trochlea
    ext, flex = stage._calibration_pair(cfg)
    femur = read_canonical_surface(paths.canonical_mesh(subject, "femur"), "femur")
    patella = read_canonical_surface(paths.canonical_mesh(subject, "patella"), "patella")
    lm = stage._femur_landmarks(paths.canonical_landmarks(subject))
    hinge_poses = stage._hinge_pose_names(cfg, paths, subject)
    poses = list(dict.fromkeys([*hinge_poses, ext, flex]))
    docs = {p: json.loads(paths.registered_pose(subject, p).read_text()) for p in poses}
    W = {p: read_registered_pose(paths.registered_pose(subject, p)).T_world_bone for p in poses}
    T_fp = {p: relative_transform(W[p]["femur"], W[p]["patella"]) for p in poses}
    T_ft = {p: relative_transform(W[p]["femur"], W[p]["tibia"]) for p in (ext, flex)}
    kw = _select_kwargs(st, lm, ext, flex)
    ml = kw["ml_dir"]
    out: dict = {
        "subject": subject,
        "ml_dir": ml,
        "patches": {},
        "centres": {},
        "sigma": {},
        "sd": {},
        "n_sigma": N_SIGMA,
    }
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        c0 = time.process_time()
        # the EFC and FFC patches do not depend on the tibia or the hinge union (the groove
        # plane comes from every pose's patella region): left out, for speed
        nominal = sel.select_surfaces(femur, patella, None, T_fp, T_ft, hinge_poses=[], **kw)
        for name in SIGMA_SURFACES:
            pts, nrm, opts, fit = _fit(femur, nominal[name], name, ml, st, diagnostics=False)
            out["patches"][name] = (pts, nrm, opts, fit)
            out["centres"][name] = np.asarray(fit.centre, float)
        out["cpu_nominal_s"] = time.process_time() - c0

        c_pat = patella.vertices.mean(axis=0)
        c_fem = femur.vertices.mean(axis=0)
        sigma_poses = {}
        for p in (ext, flex):
            rp, tp = _sds(docs[p], "patella")
            rf, tf = _sds(docs[p], "femur")
            rf, tf = np.nan_to_num(rf), np.nan_to_num(tf)
            lever = float(np.linalg.norm(T_fp[p][:3, :3] @ c_pat + T_fp[p][:3, 3] - c_fem))
            rot = float(np.hypot(rp, rf))
            trans = float(np.sqrt(tp**2 + tf**2 + (np.radians(rf) * lever) ** 2))
            out["sd"][p] = {
                "patella_rotation_deg": rp,
                "patella_translation_mm": tp,
                "rotation_deg": rot,
                "translation_mm": trans,
            }
            sigma_poses[p] = (
                None
                if not np.isfinite(rot + trans)
                else unc.sigma_point_poses(T_fp[p], c_pat, rot, trans)
            )
        c0 = time.process_time()
        rows = []
        for i in range(N_SIGMA):
            T_i = dict(T_fp)
            for p in (ext, flex):
                if sigma_poses[p] is not None:
                    T_i[p] = sigma_poses[p][i]
            s_i = sel.select_surfaces(femur, patella, None, T_i, T_ft, hinge_poses=[], **kw)
            row = {}
            for name in SIGMA_SURFACES:
                try:
                    row[name] = np.asarray(
                        _fit(femur, s_i[name], name, ml, st, diagnostics=False)[3].centre
                    )
                except ValueError:
                    row[name] = np.full(3, np.nan)
            rows.append(row)
        out["cpu_sigma_s"] = time.process_time() - c0
        out["sigma"] = {
            a: np.array([np.r_[r[f"{a}_medial"], r[f"{a}_lateral"]] for r in rows])
            for a in SIGMA_AXES
        }
    cache.mkdir(parents=True, exist_ok=True)
    f.write_bytes(pickle.dumps(out))
    return out


def fit_covariances(data: dict, cache: Path) -> tuple[dict, float]:
    """(B) of every facet centre (:class:`FitCentreCovariance` by surface) and its CPU seconds,
    cached in ``<subject>.fitcov.pkl`` (delete it to recompute)."""
    f = cache / f"{data['subject']}.fitcov.pkl"
    if f.is_file():
        return pickle.loads(f.read_bytes())
    out, c0 = {}, time.process_time()
    for name, (pts, nrm, opts, fit) in data["patches"].items():
        out[name] = unc.facet_centre_covariance(
            pts,
            nrm,
            data["ml_dir"],
            fit,
            robust=bool(opts["robust"]),
            constrained_max_normal_tilt_deg=opts["constrained_max_normal_tilt_deg"],
            min_points=int(opts["min_points"]),
        )
    res = (out, time.process_time() - c0)
    f.write_bytes(pickle.dumps(res))
    return res


# --------------------------------------------------------------------------------------------
# analysis
# --------------------------------------------------------------------------------------------
#: Median of the chi distribution with 3 degrees of freedom: the median angle of an isotropic
#: 3-D rotation error whose per-axis SD is 1.
CHI3_MEDIAN = 1.5382


def registration_errors(paths, subject: str, poses: list[str], cache: Path) -> dict:
    """Realised patella rotation error (deg) in the femur at ``poses`` (cached)."""
    f = cache / f"{subject}.pose-errors.json"
    if f.is_file():
        return json.loads(f.read_text())
    err = bt.relative_pose_errors(paths, subject, poses)
    out = {p: e[0] for p, e in err.items()}
    f.write_text(json.dumps(out))
    return out


def today_warned(fits: dict, axis: str) -> bool:
    """The run's own warning on an axis, counted as bench_trochlea ``--study-fits`` does."""
    return any(w.startswith(f"{axis}_") for w in fits.get("warnings", [])) or any(
        bool(fits["surfaces"][f"{axis}_{side}"].get("warnings")) for side in ("medial", "lateral")
    )


p_miss = unc.miss_probability


def subject_rows(cfg, paths, subject: str, cache: Path) -> list[dict]:
    data = compute_subject(cfg, paths, subject, cache)
    fitcov, cpu_b = fit_covariances(data, cache)
    fits = json.loads(paths.trochlea_fits(subject).read_text())
    truth = json.loads((paths.inputs(subject).truth_dir / "trochlea.json").read_text())["axes"]
    flagged = bool(bt.registration_flags(cfg, paths, subject))
    ext, flex = stage._calibration_pair(cfg)
    pose_of = {"efc": ext, "ffc": flex}
    rot_err = registration_errors(paths, subject, [ext, flex], cache)
    rows = []
    for a in SIGMA_AXES:
        axis = fits["axes"][a]
        m, lat = data["centres"][f"{a}_medial"], data["centres"][f"{a}_lateral"]
        drift = max(
            float(np.abs(m - axis["medial_centre"]).max()),
            float(np.abs(lat - axis["lateral_centre"]).max()),
        )
        d, c = bt.axis_errors(axis, truth[a])
        C_A = unc.covariance_from_sigma_points(data["sigma"][a])
        fb = {k: (fitcov[f"{a}_medial"], fitcov[f"{a}_lateral"]) for k in ("m",)}["m"]
        zero = np.zeros((3, 3))
        C_B = np.block([[fb[0].correlated, zero], [zero, fb[1].correlated]])
        C_I = np.block([[fb[0].independent, zero], [zero, fb[1].independent]])
        sd_p = data["sd"][pose_of[a]]
        rows.append(
            dict(
                subject=subject,
                axis=a,
                dir=d,
                centre=c,
                line=bt.line_error(axis, truth[a]),
                today=today_warned(fits, a),
                flagged=flagged,
                drift_mm=drift,
                C_A=C_A,
                C_B=C_B,
                C_I=C_I,
                m=m,
                l=lat,
                rot_sd=sd_p["patella_rotation_deg"],
                rot_err=rot_err[pose_of[a]],
                n_eff=min(fb[0].n_effective, fb[1].n_effective),
                cpu_sigma=data["cpu_sigma_s"],
                cpu_b=cpu_b,
                cpu_nominal=data["cpu_nominal_s"],
            )
        )
    return rows


def predicted(df: pd.DataFrame, method: str, k: tuple) -> list[unc.AxisErrorSD]:
    """Predicted errors of each row under ``method`` with the factors ``k = (k_A, k_B)``;
    ``k_B`` a number or ``{axis: number}``."""
    k_A, k_Bs = k
    out = []
    for r in df.itertuples():
        k_B = k_Bs[r.axis] if isinstance(k_Bs, dict) else k_Bs
        C = {
            "fit-iid": r.C_I,
            "B": k_B**2 * r.C_B,
            "A": k_A**2 * r.C_A,
            "A+B": k_A**2 * r.C_A + k_B**2 * r.C_B,
        }[method]
        out.append(unc.axis_error_sd(r.m, r.l, C))
    return out


def _units(df: pd.DataFrame) -> np.ndarray:
    """Realised error in units of the tolerance: max(direction / 2 deg, centre / 1 mm)."""
    return np.maximum(df.dir.to_numpy() / 2.0, df.centre.to_numpy() / 1.0)


def calibrate_k_B(cal: pd.DataFrame, k_A: float) -> float:
    """The factor of (B) that makes the median realised / predicted error (tolerance units)
    of A+B equal 1 on the calibration subjects (EFC and FFC pooled)."""
    real = _units(cal)
    best = (np.inf, 1.0)
    for k_B in np.geomspace(0.02, 3.0, 60):
        pred = np.array([s.ratio() for s in predicted(cal, "A+B", (k_A, k_B))])
        gap = abs(np.log(np.median(real / pred)))
        if gap < best[0]:
            best = (gap, float(k_B))
    return best[1]


def method_table(df: pd.DataFrame, k: tuple[float, float], p_warn: float) -> pd.DataFrame:
    """One row per axis and method: misses, warned, false alarms, gross, ratios."""
    rows = []
    for a, g in df.groupby("axis", sort=False):
        miss = ((g.dir > 2.0) | (g.centre > 1.0)).to_numpy()
        miss_line = ((g.dir > 2.0) | (g.line > 1.0)).to_numpy()
        gross = ((g.dir > 5.0) | (g.centre > 5.0)).to_numpy()
        today = (g.today | g.flagged).to_numpy()
        methods = {"today": (today, None)}
        for meth in ("fit-iid", "B", "A", "A+B"):
            sds = predicted(g, meth, k)
            warn = np.array([p_miss(s) > p_warn for s in sds])
            methods[meth] = (warn, sds)
            methods[f"{meth} | today"] = (warn | today, sds)
        for meth, (warn, sds) in methods.items():
            r = {
                "axis": a,
                "method": meth,
                "n": len(g),
                "miss": int(miss.sum()),
                "miss warned": int((miss & warn).sum()),
                "silent": int((miss & ~warn).sum()),
                "silent (line)": f"{int((miss_line & ~warn).sum())}/{int(miss_line.sum())}",
                "false alarm": f"{int((~miss & warn).sum())} "
                f"({(~miss & warn).sum() / max((~miss).sum(), 1):.0%})",
                "gross warned": f"{int((gross & warn).sum())}/{int(gross.sum())}",
            }
            if sds is not None:
                rd = g.dir.to_numpy() / np.array([s.direction_deg for s in sds])
                rc = g.centre.to_numpy() / np.array([s.centre_mm for s in sds])
                r["dir ratio med/p90"] = f"{np.median(rd):.2f} / {np.quantile(rd, 0.9):.2f}"
                r["centre ratio med/p90"] = f"{np.median(rc):.2f} / {np.quantile(rc, 0.9):.2f}"
                u = np.array([x.ratio() for x in sds])
                r["rank corr"] = round(
                    float(pd.Series(u).corr(pd.Series(_units(g)), method="spearman")), 2
                )
            rows.append(r)
    return pd.DataFrame(rows).set_index(["axis", "method"])


def threshold_table(df: pd.DataFrame, k: tuple[float, float], method: str) -> pd.DataFrame:
    rows = []
    for p_warn in (0.05, 0.1, 0.2, 0.3, 0.5):
        for a, g in df.groupby("axis", sort=False):
            miss = ((g.dir > 2.0) | (g.centre > 1.0)).to_numpy()
            warn = np.array([p_miss(s) > p_warn for s in predicted(g, method, k)])
            today = (g.today | g.flagged).to_numpy()
            rows.append(
                {
                    "p_warn": p_warn,
                    "axis": a,
                    "miss": int(miss.sum()),
                    "warned": int((miss & warn).sum()),
                    "warned | today": int((miss & (warn | today)).sum()),
                    "false alarms": int((~miss & warn).sum()),
                    "false | today": int((~miss & (warn | today)).sum()),
                    "good": int((~miss).sum()),
                }
            )
    return pd.DataFrame(rows).set_index(["p_warn", "axis"])


def _range(spec: str) -> tuple[str, str]:
    lo, _, hi = spec.partition("-")
    return lo, hi or lo


def main(argv: list[str]) -> int:
    study, cfg, paths, cache, subjects, value = _study(argv)
    cal_lo, cal_hi = _range(value("--calibrate", "S001-S050"))
    p_warn = float(value("--p-warn", "0.2"))
    method = value("--method", "A+B")
    have = [s for s in subjects if (cache / f"{s}.pkl").is_file() or "--compute" in argv]
    rows = [r for s in have for r in subject_rows(cfg, paths, s, cache)]
    df = pd.DataFrame(rows)
    df["cal"] = (df.subject >= cal_lo) & (df.subject <= cal_hi)
    pd.set_option("display.width", 250)
    pd.set_option("display.max_columns", 30)
    cal, held = df[df.cal], df[~df.cal]
    print(
        f"== {study}: {df.subject.nunique()} subjects with a cache ({cal.subject.nunique()} "
        f"calibration {cal_lo}-{cal_hi}: {', '.join(sorted(cal.subject.unique())[:1])}..; "
        f"{held.subject.nunique()} held out); nominal centres vs fits.json: largest "
        f"difference {df.drift_mm.max():.2g} mm"
    )
    # k_A: realised patella rotation error / predicted SD at the axes' poses, calibration only
    one = cal.drop_duplicates(["subject", "axis"])
    ratio = (one.rot_err / one.rot_sd).to_numpy()
    k_A = float(np.median(ratio) / CHI3_MEDIAN)
    print(
        f"registration SD factor k_A = median(realised patella rotation error / rotation_sd_deg)"
        f" / {CHI3_MEDIAN} (median of chi_3) = {np.median(ratio):.2f} / {CHI3_MEDIAN} = "
        f"{k_A:.2f} (calibration subjects, {len(one)} patella poses at EOS_0 and EOS_90)"
    )
    real = _units(cal)
    a_only = np.array([x.ratio() for x in predicted(cal, "A", (1.0, 1.0))])
    print(
        f"  (k_A from the calibration axes' errors instead, median realised / predicted of A "
        f"alone = 1: {np.median(real / a_only):.2f})"
    )
    per_axis = "--k-B-per-axis" in argv
    if per_axis:
        k_B = {a: calibrate_k_B(cal[cal.axis == a], k_A) for a in SIGMA_AXES}
        shown = ", ".join(f"{a} {v:.2f}" for a, v in k_B.items())
    else:
        k_B = calibrate_k_B(cal, k_A)
        shown = f"{k_B:.2f}"
    k = (k_A, k_B)
    print(
        f"fit factor k_B = {shown}: median realised / predicted error of A+B = 1 on the "
        "calibration subjects (tolerance units, max(direction / 2 deg, centre / 1 mm); "
        + ("per axis)" if per_axis else "EFC and FFC pooled)")
    )
    held_ratio = (held.rot_err / held.rot_sd).to_numpy()
    if len(held_ratio):
        print(
            f"  held out: median ratio {np.median(held_ratio):.2f} (k would be "
            f"{np.median(held_ratio) / CHI3_MEDIAN:.2f})"
        )
    print(
        "CPU seconds per subject (this machine, shared): sigma points (A, 6 rotation runs, "
        f"EFC and FFC together) mean {df.drop_duplicates('subject').cpu_sigma.mean():.1f}, "
        f"median {df.drop_duplicates('subject').cpu_sigma.median():.1f}; fit covariance (B, 4 "
        f"facets) mean {df.drop_duplicates('subject').cpu_b.mean():.2f}; the nominal selection "
        f"+ fits of the two axes {df.drop_duplicates('subject').cpu_nominal.mean():.1f}"
    )
    for name, part in (("CALIBRATION", cal), ("HELD OUT", held)):
        if part.empty:
            continue
        print(
            f"\n-- {name} ({part.subject.nunique()} subjects): warn when P(miss 2 deg / 1 mm) > "
            f"{p_warn:g} under the predicted errors; ratios = realised / predicted RMS"
        )
        print(method_table(part, k, p_warn).to_string())
        print(f"\n   threshold sweep, method {method}:")
        print(threshold_table(part, k, method).to_string())
        sds = predicted(part, method, k)
        p = np.array([p_miss(x) for x in sds])
        miss = ((part.dir > 2.0) | (part.centre > 1.0)).to_numpy()
        silent = miss & (p <= p_warn) & ~(part.today | part.flagged).to_numpy()
        print(f"   misses that neither {method} (P > {p_warn:g}) nor today warns about:")
        for r, x, q in zip(
            part[silent].itertuples(), np.array(sds)[silent], p[silent], strict=True
        ):
            print(
                f"     {r.subject} {r.axis}: realised {r.dir:.1f} deg / {r.centre:.1f} mm "
                f"(line {r.line:.1f}); predicted {x.direction_deg:.1f} deg / "
                f"{x.centre_mm:.1f} mm, P(miss) {q:.2f}"
            )
    return 0


def _parse(argv: list[str]) -> argparse.Namespace:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("study", type=Path, help="a study.yaml whose register and trochlea ran")
    ap.add_argument("--subjects", type=int, default=None, help="only the first N subjects")
    ap.add_argument("--cache", type=Path, default=None,
                    help="cache folder (default <output>/.bench-axis-uncertainty)")
    ap.add_argument("--calibrate", default="S001-S050", help="calibration subjects, FIRST-LAST")
    ap.add_argument("--p-warn", type=float, default=0.2, help="warn above this P(miss)")
    ap.add_argument("--method", default="A+B", help="A, B, A+B or fit-iid")
    ap.add_argument("--k-B-per-axis", action="store_true", help="one k_B per axis")
    ap.add_argument("--compute", action="store_true", help="compute subjects not in the cache")
    ap.add_argument("--compute-only", action="store_true", help="only fill the cache")
    return ap.parse_args(argv)


def _study(argv: list[str]):
    opts = _parse(argv)
    cfg = load_config(opts.study)
    paths = StudyPaths.from_config(cfg)
    cache = opts.cache or Path(cfg.output) / ".bench-axis-uncertainty"
    subjects = [s for s in cfg.subject_ids() if paths.trochlea_fits(s).is_file()]
    if opts.subjects is not None:
        subjects = subjects[: opts.subjects]
    names = {"--calibrate": opts.calibrate, "--p-warn": str(opts.p_warn), "--method": opts.method}

    def value(key: str, default: str | None) -> str | None:
        return names.get(key, default)

    return opts.study, cfg, paths, cache, subjects, value


def compute_only(argv: list[str]) -> int:
    """``--compute-only``: fill the cache (subject by subject, printing the CPU seconds)."""
    _, cfg, paths, cache, subjects, _ = _study(argv)
    for s in subjects:
        t0 = time.perf_counter()
        d = compute_subject(cfg, paths, s, cache)
        _, cpu_b = fit_covariances(d, cache)
        print(
            f"{s}: nominal {d['cpu_nominal_s']:.1f} s, sigma {d['cpu_sigma_s']:.1f} s, "
            f"fit covariance {cpu_b:.1f} s CPU; wall {time.perf_counter() - t0:.0f} s",
            flush=True,
        )
    return 0


if __name__ == "__main__":
    if "--compute-only" in sys.argv:
        sys.exit(compute_only(sys.argv[1:]))
    sys.exit(main(sys.argv[1:]))
