"""Figure: MT length and velocity of the four muscles per model over the trial."""

from __future__ import annotations

import pandas as pd

from .simulate import MUSCLES

_TITLES = {
    "psoas": "psoas",
    "semimem": "semimembranosus",
    "rect_fem": "rectus femoris",
    "med_gas": "medial gastrocnemius",
}
_STYLE = {
    "MB": ("black", "-"),
    "HF": ("tab:blue", "-"),
    "KF": ("tab:orange", "-"),
    "HKF": ("tab:green", "-"),
    "KF-D": ("tab:red", "--"),
    "KF-S": ("tab:purple", ":"),
    "KF-C": ("tab:brown", "-."),
}


def mt_curves_figure(mt: pd.DataFrame, side: str, title: str, foot_strikes_s=()):
    """Normalised MT length (top row) and velocity (bottom row) per muscle, one line per model.

    Parameters
    ----------
    mt : DataFrame
        The tidy MT table (model, side, muscle, time_s, length_norm, velocity_norm_per_s).
    side : str
        ``r`` or ``l``.
    title : str
    foot_strikes_s : sequence of float, optional
        Times of this side's foot strikes (from the ground reaction forces), drawn as dotted
        lines: a gait cycle runs from one to the next.

    Returns
    -------
    matplotlib.figure.Figure
        2 x len(MUSCLES) panels: x time (s), y length / rest length and rest lengths / s.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(2, len(MUSCLES), figsize=(15, 6.5), sharex=True)
    d = mt[mt.side == side]
    for j, muscle in enumerate(MUSCLES):
        for model, g in d[d.muscle == muscle].groupby("model", sort=False):
            colour, ls = _STYLE.get(model, ("grey", "-"))
            axes[0, j].plot(g.time_s, g.length_norm, ls, color=colour, lw=1.3, label=model)
            axes[1, j].plot(g.time_s, g.velocity_norm_per_s, ls, color=colour, lw=1.3)
        axes[0, j].set_title(f"{_TITLES[muscle]} ({side})")
        axes[1, j].set_xlabel("time (s)")
        axes[1, j].axhline(0.0, color="0.8", lw=0.8, zorder=0)
        for t in foot_strikes_s:
            for ax in axes[:, j]:
                ax.axvline(t, color="0.5", lw=0.8, ls=":", zorder=0)
    axes[0, 0].set_ylabel("MT length / rest length")
    axes[1, 0].set_ylabel("MT velocity (rest lengths / s)")
    axes[0, 0].legend(fontsize=8, ncol=2, frameon=False)
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    return fig
