"""kneepipe: knee imaging data to joint-model evaluation tables (Dzialo et al. 2019)."""

__version__ = "0.1.0"
