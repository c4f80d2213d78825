"""kneepipe: knee imaging data to joint-model evaluation tables (Dzialo et al. 2019)."""

from .numerics import pin_at_import

# first, before anything imports NumPy: one floating-point code path on every x86-64 CPU
pin_at_import()

__version__ = "0.1.0"
