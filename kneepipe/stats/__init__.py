"""Evaluation statistics of the paper (Dzialo et al. 2019; DESIGN.md "Statistics").

Pure functions: tidy kinematics DataFrame in, long DataFrame out; no file I/O, no rounding
(``tables`` rounds, for the report only). pingouin is imported only in :mod:`.anova`.

- :mod:`.agreement`: ``rmse`` (Table 1), ``mean_difference`` (Table 2), ``predictive``
  (Table 3), ``descriptives`` (Supplementary Tables 2-8)
- :mod:`.anova`: ``normality`` (Shapiro-Wilk), ``rm_anova`` (Mauchly, Greenhouse-Geisser,
  Huynh-Feldt)
- :mod:`.posthoc`: ``pairwise_bonferroni``, ``bonferroni_from_summary`` (SPSS, Supp. Table 9)
- :mod:`.tables`: paper-layout tables and their Markdown / LaTeX text
"""

from .agreement import (
    PAPER_MODELS,
    PF_MEASURES,
    adjusted_r2,
    descriptives,
    mean_difference,
    paired_differences,
    predictive,
    r_category,
    rmse,
)
from .anova import normality, rm_anova
from .posthoc import bonferroni_from_summary, pairwise_bonferroni

__all__ = [
    "PAPER_MODELS",
    "PF_MEASURES",
    "adjusted_r2",
    "bonferroni_from_summary",
    "descriptives",
    "mean_difference",
    "normality",
    "paired_differences",
    "pairwise_bonferroni",
    "predictive",
    "r_category",
    "rm_anova",
    "rmse",
]
