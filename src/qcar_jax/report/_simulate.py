"""A simulation as the docs/formats.md ``qcar simulate`` CSV table and its warnings."""

from __future__ import annotations

import numpy as np

from ..model._car import QuarterCar
from ..transient._simulate import SIMULATE_COLUMNS, Simulation


def simulation_table(sim: Simulation) -> tuple[tuple[str, ...], dict[str, np.ndarray]]:
    """(header, columns) of the ``qcar simulate`` CSV: `SIMULATE_COLUMNS` (t [s], z, x1,
    x2 [m], v1, v2 [m/s], a1, a2 [m/s^2], tire_force [N], suspension_deflection [m]) as
    NumPy arrays, truncated at an escape."""
    return SIMULATE_COLUMNS, sim.columns()


def simulation_warnings(car: QuarterCar, sim: Simulation) -> list[str]:
    """The warnings (text) a simulation's flags call for: an escape from the tire's
    potential well (time [s], saddle x1 [m]) and tire tension (x1 > 0, % of samples)."""
    lines = []
    if bool(sim.escaped):
        saddle, _ = car.escape()
        lines.append(
            f"the tire escaped its potential well at t = {float(sim.t_escape):.6g} s (x1 passed "
            f"the saddle at {float(saddle):.6g} m); the output stops there"
        )
    if bool(sim.tension):
        lines.append(
            f"the tire is in tension (x1 > 0, pulling on the road) for "
            f"{100 * float(sim.tension_fraction):.3g} % of the samples; a real tire would lift off"
        )
    return lines
