"""`qcar normal-form`: the modal form of the vehicle as JSON."""

from __future__ import annotations

from .._io import write_json
from ._common import add_output_args, add_vehicle_args, vehicle_from_args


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
    p.set_defaults(func=run)


def normal_form_dict(car, about: str) -> dict:
    """The FORMATS.md normal-form JSON object for ``car``."""
    from ..model._normal_form import EIGENVECTOR_SCALING, normal_form

    nf = normal_form(car, about)
    saddle, depth = car.escape()
    out = {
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
    }
    try:
        from ..steady._multiple_scales import backbone
    except ImportError:  # closed-form module not present
        pass
    else:
        out["backbone"] = backbone(car, about)
    out["escape"] = {"saddle_x1": saddle, "well_depth": depth}
    return out


def run(args) -> None:
    car = vehicle_from_args(args)
    write_json(args.out, normal_form_dict(car, args.about))
