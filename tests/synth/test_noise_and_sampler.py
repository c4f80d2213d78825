"""Noise model statistics, the kinematics sampler, and the N = 200 cohort check (slow)."""

from __future__ import annotations

import numpy as np
import pytest
import shapely

from kneepipe.synth import kinematics
from kneepipe.synth.imaging import NoiseModel, noisy_outline


def _long_contour() -> list[np.ndarray]:
    """A closed, bone-like (wavy) contour ~2.4 m long at 0.5 mm spacing."""
    t = np.linspace(0, 2 * np.pi, 4800, endpoint=False)
    r = 380.0 + 12.0 * np.sin(5 * t)
    return [np.stack([r * np.cos(t), r * np.sin(t)], axis=-1)]


@pytest.mark.parametrize(
    "noise",
    [
        NoiseModel(),
        NoiseModel(white_sd_mm=0.4, correlated_sd_mm=0.0, pixel_mm=0.0),
        NoiseModel(white_sd_mm=0.0, correlated_sd_mm=0.5, correlation_mm=5.0, pixel_mm=0.0),
        NoiseModel(white_sd_mm=0.0, correlated_sd_mm=0.0, pixel_mm=0.5),
    ],
)
def test_realised_rms_matches_configuration(noise: NoiseModel) -> None:
    rng = np.random.default_rng(3)
    out, stats = noisy_outline(rng, _long_contour(), True, [], noise)
    assert len(out) == 1 and stats["missing_mm"] == 0
    assert stats["rms_mm"] == pytest.approx(noise.expected_rms_mm, rel=0.2)


def test_default_noise_is_about_a_third_of_a_millimetre() -> None:
    assert 0.3 <= NoiseModel().expected_rms_mm <= 0.5


def test_missing_stretches_only_where_bones_overlap() -> None:
    rng = np.random.default_rng(4)
    line = [np.stack([np.linspace(0, 100, 201), np.zeros(201)], axis=-1)]
    other = shapely.box(40, -5, 70, 5)  # another bone's silhouette over part of the line
    noise = NoiseModel(p_missing_overlap=1.0, missing_mm=(10.0, 10.0))
    out, stats = noisy_outline(rng, line, False, [other], noise)
    assert len(out) == 2
    assert stats["missing_mm"] == pytest.approx(10.0, abs=0.6)
    gap_lo, gap_hi = out[0][-1, 0], out[1][0, 0]
    assert 39.0 <= gap_lo and gap_hi <= 71.0


def test_tf_flexion_jitter_and_order() -> None:
    rng = np.random.default_rng(0)
    th = np.array([kinematics.sample_tf_flexion(rng)[:5] for _ in range(300)])
    assert np.all(np.diff(th, axis=1) > 0)
    dev = th - np.array(kinematics.NOMINAL_FLEXION_DEG)
    assert np.all(np.abs(dev.mean(axis=0) - [3, 0, 0, 0, 0]) < 1.0)
    assert np.all(dev.std(axis=0) < 5.0)


def test_pf_deviations_are_nonlinear_in_flexion() -> None:
    """Per-subject PF curves are not linear between 0 and 90 deg (so no moving axis fits them)."""
    rng = np.random.default_rng(1)
    th = np.array([0.0, 20.0, 45.0, 60.0, 90.0])
    resid = []
    for _ in range(200):
        pf = kinematics.sample_pf_targets(rng, th)
        lin = pf[0] + (pf[4] - pf[0]) * (th[:, None] / 90.0)
        resid.append(np.abs(pf[1:4] - lin[1:4]).mean(axis=0))
    assert np.all(np.mean(resid, axis=0) > 1.0)


@pytest.mark.slow
def test_cohort_pf_distribution_against_supplementary_table_2() -> None:
    """N = 60 subjects: the SEATED PF measures (what the truth holds, in the femoral-axis
    reading the sampler uses, kneepipe.synth.kinematics) against Dzialo 2019 Supp. Table 2:
    cohort mean within the paper's mean +/- 1 SD and cohort SD within a factor 2 of the paper's.

    N = 60 (was 200, which cost five minutes of the suite): the standard error of a cell mean is
    then 0.13 of the sample SD and that of an SD about 9 %, well inside the tolerances (on
    this seed the largest cell is 0.73 paper SD off the paper's mean, the SD ratios 0.73-1.39).
    Coarse meshes (6000-face femur) keep each subject near a second; seating (cartilage gap and
    patellar tendon) and the rejection of infeasible draws are the generator's own
    (:func:`kneepipe.synth.sample_seated_pf`). Every cell is asserted: AP and SI at
    EOS_20..EOS_90 are the anatomy's answer (gap + tendon), not sampled from the table.
    """
    from kneepipe.synth import sample_seated_pf

    seated, rejected = [], 0
    for child in np.random.SeedSequence(2026).spawn(60):
        pf, attempts = sample_seated_pf(np.random.default_rng(child), target_faces=6000)
        seated.append(pf[:5])
        rejected += attempts - 1
    x = np.array(seated)  # (60, 5, 6)
    mean, sd = x.mean(axis=0), x.std(axis=0, ddof=1)
    pm, psd = kinematics.PAPER_PF_MEAN, kinematics.PAPER_PF_SD
    ok_mean = np.abs(mean - pm) <= psd
    ok_sd = (sd >= psd / 2) & (sd <= psd * 2)
    msg = f"mean\n{np.round(mean, 2)}\nsd\n{np.round(sd, 2)}\nrejected draws {rejected}"
    print(msg)
    assert np.all(ok_mean), msg
    assert np.all(ok_sd), msg
