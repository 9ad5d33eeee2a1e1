"""The normal form of a vehicle as the docs/formats.md ``qcar normal-form`` JSON document."""

from __future__ import annotations

from ..model._car import QuarterCar
from ..model._normal_form import EIGENVECTOR_SCALING, normal_form
from ..steady._multiple_scales import backbone


def normal_form_dict(car: QuarterCar, about: str = "equilibrium") -> dict:
    """The docs/formats.md normal-form JSON object for ``car`` expanded about ``about``
    (``"equilibrium"`` or ``"origin"``): ``params``, ``about``, ``static`` {x1, x2 [m],
    kappa [N/m]}, ``omega`` [rad/s], ``A``, ``P``, ``P_inv``, ``eigenvector_scaling``,
    ``modal_damping``, ``quadratic``, ``forcing`` {z, zdot, zddot, gravity},
    ``backbone`` [kappa_1, kappa_2] [rad/s/m^2], ``escape`` {saddle_x1 [m], well_depth [J]}.
    Values are arrays or floats; `qcar_jax._io.write_json` turns them into JSON."""
    nf = normal_form(car, about)
    saddle, depth = car.escape()
    return {
        "params": car.to_dict(),
        "about": about,
        "static": {"x1": nf.static[0], "x2": nf.static[1], "kappa": nf.static[2]},
        "omega": nf.omega,
        "A": nf.A,
        "P": nf.P,
        "P_inv": nf.P_inv,
        "eigenvector_scaling": EIGENVECTOR_SCALING,
        "modal_damping": nf.modal_damping,
        "quadratic": nf.quadratic,
        "forcing": {
            "z": nf.forcing_z,
            "zdot": nf.forcing_zdot,
            "zddot": nf.forcing_zddot,
            "gravity": nf.gravity,
        },
        "backbone": backbone(car, about),
        "escape": {"saddle_x1": saddle, "well_depth": depth},
    }
