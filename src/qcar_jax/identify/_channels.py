"""The channels a measurement log may carry, their units and column aliases (plain data,
no JAX: ``qcar fit --help`` lists them). Definitions: docs/formats.md."""

CHANNELS = ("x1", "x2", "dx1", "dx2", "s", "a1", "a2", "tire_force", "v1", "v2")
"""Measured channels a log may carry, in the canonical order."""

COLUMN_ALIASES = {"suspension_deflection": "s"}
"""Column names read as another channel's (the ``qcar simulate`` CSV's names)."""

CHANNEL_UNITS = {
    "z": "m",
    "x1": "m",
    "x2": "m",
    "dx1": "m",
    "dx2": "m",
    "s": "m",
    "a1": "m/s^2",
    "a2": "m/s^2",
    "tire_force": "N",
    "v1": "m/s",
    "v2": "m/s",
}
