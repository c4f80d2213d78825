"""Normalised RMS differences between knee models over the crank cycle (pure pandas).

As the companion paper defines them (section 2.1): for every output, the RMS over the crank
cycle of (model - reference), the reference being the contact knee; muscle forces normalised by
the reference's maximum force of that muscle, joint reaction force components by the
reference's maximum absolute value of that component, moment arms and MT lengths by the
reference's maximum absolute value, excitations (0..1) not normalised. All models share the
cadence and the mesh, so their mesh points are at the same crank angles and no resampling is
needed (the paper fitted cubic splines because its simulations' time points differed); the
last mesh point (360 deg, the first one again) is left out of the mean.

The paper's muscles are single actuators; gait2392 splits some (:data:`PAPER_MUSCLES`): a group's
force is the sum of its muscles' forces, its excitation their mean.
"""

from __future__ import annotations

import numpy as np
import pandas as pd

#: The paper's Table 1 muscles -> gait2392 muscles (right leg).
PAPER_MUSCLES = {
    "GMAX": ("glut_max1_r", "glut_max2_r", "glut_max3_r"),
    "GMED": ("glut_med1_r", "glut_med2_r", "glut_med3_r"),
    "IL": ("iliacus_r",),
    "VASL": ("vas_lat_r",),
    "BFLH": ("bifemlh_r",),
    "SEMT": ("semiten_r",),
    "BFSH": ("bifemsh_r",),
    "TA": ("tib_ant_r",),
    "MGAS": ("med_gas_r",),
    "SOL": ("soleus_r",),
}


def paper_outputs(table: pd.DataFrame) -> pd.DataFrame:
    """The compared outputs of one solution, one row per mesh point of the cycle.

    Parameters
    ----------
    table : DataFrame
        :attr:`kneepipe.pedal.solve.PedalSolution.table` (with the joint-reaction and
        quadriceps columns of :mod:`kneepipe.pedal.solve`).

    Returns
    -------
    DataFrame
        ``crank_deg`` and columns ``(kind, name)`` flattened as ``"<kind>:<name>"`` with kind
        ``excitation`` or ``force`` (per :data:`PAPER_MUSCLES` group present), ``jrf`` (every
        ``jrf_*`` column, N), ``moment_arm`` and ``mt_length`` (every ``quad_*`` column, m).
    """
    out = {"crank_deg": table["crank_deg"].to_numpy()}
    for group, names in PAPER_MUSCLES.items():
        present = [n for n in names if f"{n}/force" in table.columns]
        if not present:
            continue
        out[f"force:{group}"] = table[[f"{n}/force" for n in present]].sum(axis=1).to_numpy()
        out[f"excitation:{group}"] = (
            table[[f"{n}/excitation" for n in present]].mean(axis=1).to_numpy()
        )
    for c in table.columns:
        if c.startswith("jrf_"):
            out[f"jrf:{c[4:]}"] = table[c].to_numpy()
        elif c.startswith("quad_ma_"):
            out[f"moment_arm:{c[8:]}"] = table[c].to_numpy()
        elif c.startswith("quad_mt_"):
            out[f"mt_length:{c[8:]}"] = table[c].to_numpy()
    return pd.DataFrame(out)


def normalised_rms(
    reference: pd.DataFrame, other: pd.DataFrame, *, drop_last: bool = True
) -> pd.DataFrame:
    """Normalised RMS difference of every output of ``other`` against ``reference``.

    Parameters
    ----------
    reference, other : DataFrame
        :func:`paper_outputs` of two solutions on the same crank angles.
    drop_last : bool
        Leave out the last row (360 deg repeats 0 deg).

    Returns
    -------
    DataFrame
        One row per output: ``kind``, ``name``, ``rms`` (in the output's unit), ``normaliser``
        (the reference's peak: max force for muscle forces, max |value| otherwise; 1 for
        excitations) and ``rms_percent`` (``100 rms / normaliser``).

    Raises
    ------
    ValueError
        If the two are not on the same crank angles.
    """
    a = reference.iloc[:-1] if drop_last else reference
    b = other.iloc[:-1] if drop_last else other
    if len(a) != len(b) or not np.allclose(a["crank_deg"], b["crank_deg"], atol=1e-9):
        raise ValueError("the two solutions are not on the same crank angles")
    rows = []
    for col in a.columns:
        if col == "crank_deg" or col not in b.columns:
            continue
        kind, name = col.split(":", 1)
        diff = b[col].to_numpy() - a[col].to_numpy()
        rms = float(np.sqrt(np.mean(diff**2)))
        if kind == "excitation":
            norm = 1.0
        elif kind == "force":
            norm = float(np.max(a[col]))
        else:
            norm = float(np.max(np.abs(a[col])))
        pct = 100.0 * rms / norm if norm > 0 else float("nan")
        rows.append(
            {"kind": kind, "name": name, "rms": rms, "normaliser": norm, "rms_percent": pct}
        )
    return pd.DataFrame(rows)
