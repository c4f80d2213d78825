"""Recumbent pedaling with three knee models on OpenSim (companion paper 001; docs/pedal.md)."""
