"""Defaults of the ride layer that the command line shows in ``--help`` (plain numbers, no JAX)."""

DEFAULT_MAX_STATIC_SAG = 0.25
"""Default limit on the static sag m2 g / k2 [m]: body bounce frequency >= 1.0 Hz
(passenger cars: 1-1.5 Hz, 0.1-0.25 m static deflection; docs/tuning.md)."""
