"""A simulation as the docs/formats.md ``qcar simulate`` CSV table, its warnings and its
contact summary."""

from __future__ import annotations

import numpy as np

from ..model._car import QuarterCar
from ..model._equations import LIFT_OFF_HINT
from ..transient._simulate import Simulation


def simulation_table(sim: Simulation) -> tuple[tuple[str, ...], dict[str, np.ndarray]]:
    """(header, columns) of the ``qcar simulate`` CSV: `SIMULATE_COLUMNS` (t [s], z, x1,
    x2 [m], v1, v2 [m/s], a1, a2 [m/s^2], tire_force [N], suspension_deflection [m]) as
    NumPy arrays, truncated at an escape; with unilateral contact a last column
    ``contact`` (1 in contact, 0 airborne)."""
    return sim.column_names, sim.columns()


def simulation_warnings(car: QuarterCar, sim: Simulation) -> list[str]:
    """The warnings (text) a simulation's flags call for: an escape from the tire's
    potential well (time [s], saddle x1 [m]), tire tension (bilateral model: x1 > 0, % of
    samples, with `LIFT_OFF_HINT`) and a cut at the contact-switch limit (unilateral)."""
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
            f"{100 * float(sim.tension_fraction):.3g} % of the samples; {LIFT_OFF_HINT}"
        )
    if bool(sim.switches_exhausted):
        lines.append(
            f"more than {len(np.asarray(sim.t_switch))} lift-offs and touchdowns: the output "
            f"stops at the next one, t = {float(np.asarray(sim.t)[int(sim.n_valid) - 1]):.6g} s"
        )
    return lines


def contact_summary(sim: Simulation) -> dict:
    """The contact summary of a unilateral simulation as a JSON-ready dict:
    ``airborne_fraction`` [-], ``flights``, ``longest_flight_s`` [s], ``largest_gap_m`` [m],
    ``peak_touchdown_load_N`` [N], ``switches`` (see `Simulation`)."""
    return {
        "airborne_fraction": float(sim.airborne_fraction),
        "flights": int(sim.n_flights),
        "longest_flight_s": float(sim.longest_flight),
        "largest_gap_m": float(sim.largest_gap),
        "peak_touchdown_load_N": float(sim.peak_touchdown_load),
        "switches": int(sim.n_switches),
    }


def contact_summary_line(sim: Simulation) -> str:
    """One line of text summarising a unilateral simulation's contact (`contact_summary`)."""
    s = contact_summary(sim)
    if s["flights"] == 0:
        return "contact: the wheel never left the road"
    return (
        f"contact: {s['flights']} flight(s), airborne {100 * s['airborne_fraction']:.4g} % of "
        f"the time, longest flight {s['longest_flight_s']:.6g} s, largest gap "
        f"{1e3 * s['largest_gap_m']:.4g} mm, peak touchdown load "
        f"{s['peak_touchdown_load_N']:.6g} N"
    )


def simulation_summary(car: QuarterCar, sim: Simulation) -> dict:
    """The ``qcar simulate --summary`` JSON document: ``contact`` (the model), ``samples``
    (rows of the CSV), ``escaped``, ``t_escape`` [s] (null if none), ``tension_fraction``
    (bilateral: the fraction of samples with x1 > 0) and, for unilateral contact, the
    fields of `contact_summary`."""
    doc = {
        "contact": car.contact,
        "samples": int(sim.n_valid),
        "escaped": bool(sim.escaped),
        "t_escape": float(sim.t_escape) if bool(sim.escaped) else None,
        "tension_fraction": float(sim.tension_fraction),
    }
    if car.contact == "unilateral":
        doc.update(contact_summary(sim))
    return doc
