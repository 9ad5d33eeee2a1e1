"""`qcar normal-form`: the modal form of the vehicle as JSON.

Options only: this module imports no JAX (``qcar normal-form --help`` answers at once);
the work is in `_run_normal_form`."""

from __future__ import annotations

from ._common import add_output_args, add_vehicle_args, deferred


def register(sub) -> None:
    p = sub.add_parser(
        "normal-form",
        help="modal (normal) form about the equilibrium or x = 0, as JSON",
        description=(
            "Modal form q = P y of the quarter car, q = x - x_ref, about the static "
            "equilibrium (default) or about x = 0 (the paper's expansion, gravity as forcing). "
            "Modal equation i: y_i'' + omega_i^2 y_i + sum_j D_ij y_j' = quadratic_i . "
            "(y1^2, y1 y2, y2^2) + forcing.z_i z + forcing.zdot_i z' + forcing.zddot_i z'' + "
            "forcing.gravity_i. omega in rad/s, SI units throughout."
        ),
    )
    p.add_argument(
        "--about",
        choices=("equilibrium", "origin"),
        default="equilibrium",
        help="expansion point (default: equilibrium)",
    )
    add_vehicle_args(p)
    add_output_args(p)
    p.set_defaults(func=deferred("_run_normal_form"))
