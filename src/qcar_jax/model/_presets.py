"""Vehicle presets and parameter names: plain data, no JAX (``qcar presets`` reads them).

Values in SI units (see docs/model.md): masses [kg], stiffnesses [N/m], damping [N s/m],
mu1 [N/m^2], g [m/s^2].
"""

from __future__ import annotations

PARAM_NAMES = ("m1", "m2", "k1", "k2", "c2", "mu1", "g")
"""The seven parameters of a `QuarterCar`, in the order of every table and JSON object."""
DEFAULT_G = 9.81

PRESETS: dict[str, dict] = {
    "passenger": {
        "values": dict(m1=40.0, m2=300.0, k1=2.0e5, k2=2.0e4, c2=1500.0, mu1=1.0e6, g=DEFAULT_G),
        "source": (
            "qcar docs/formats.md reference car; m1, m2, k1, k2, c2 are the textbook "
            "mid-size passenger-car quarter (e.g. Rajamani, Vehicle Dynamics and "
            "Control, 2006, ch. 9 ranges); mu1 = 1e6 N/m^2 gives kappa/k1 = 0.82 (docs/model.md)"
        ),
    },
    "truck": {
        "values": dict(m1=500.0, m2=4500.0, k1=1.8e6, k2=4.0e5, c2=1.5e4, mu1=5.0e6, g=DEFAULT_G),
        "source": (
            "representative heavy-truck drive axle corner (one wheel station, twin tires "
            "lumped), values in the ranges of Cebon, Handbook of Vehicle-Road Interaction, "
            "1999; mu1 chosen for kappa/k1 = 0.83. Not a specific vehicle."
        ),
    },
    "nonlinear-tire": {
        "values": dict(m1=40.0, m2=300.0, k1=2.0e5, k2=2.0e4, c2=1500.0, mu1=2.5e6, g=DEFAULT_G),
        "source": (
            "the passenger car with a strongly softening tire (mu1 at 83 % of its "
            "equilibrium limit k1^2/(4W)); kappa/k1 = 0.41. Constructed to show the "
            "paper's expansion about x = 0 failing (wheel-hop frequency off by ~47 %)."
        ),
    },
}


def preset_table() -> list[dict]:
    """Presets as a list of {name, values, source} (for `qcar presets`)."""
    return [
        {"name": n, "values": dict(p["values"]), "source": p["source"]} for n, p in PRESETS.items()
    ]
