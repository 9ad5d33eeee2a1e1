"""`qcar simulate`: exact time-domain simulation to CSV.

Options only: this module imports no JAX (``qcar simulate --help`` answers at once);
the work is in `_run_simulate`."""

from __future__ import annotations

from ._common import (
    add_output_args,
    add_vehicle_args,
    deferred,
    finite_float,
)


def register(sub) -> None:
    p = sub.add_parser(
        "simulate",
        help="integrate the exact equations of motion for a road input, to CSV",
        description=(
            "Integrate the exact nonlinear equations (Diffrax, adaptive steps) from static "
            "equilibrium at rest. CSV columns: t [s], z [m], x1 [m] tire elongation, x2 [m] "
            "sprung mass (both from the unstretched springs), v1, v2 [m/s] their derivatives, "
            "a1 [m/s^2] absolute wheel acceleration, a2 [m/s^2], tire_force [N] (compression "
            "positive), suspension_deflection [m] (zero at rest); with --contact unilateral "
            "a last column contact (1 in contact, 0 airborne), lift-offs and touchdowns "
            "located by root finding, and a contact summary on stderr."
        ),
    )
    p.add_argument(
        "--road",
        required=True,
        metavar="SPEC",
        help="ground input, e.g. harmonic:z0=0.01,omega=30 (see docs/formats.md)",
    )
    p.add_argument("--t1", type=finite_float, required=True, help="end time [s]")
    p.add_argument(
        "--dt", type=finite_float, default=1e-3, help="output interval [s] (default 0.001)"
    )
    p.add_argument(
        "--solver",
        choices=("tsit5", "dopri5", "dopri8", "kvaerno5"),
        default="tsit5",
        help="Diffrax solver (default tsit5)",
    )
    p.add_argument(
        "--rtol", type=finite_float, default=1e-8, help="relative tolerance (default 1e-8)"
    )
    p.add_argument(
        "--atol", type=finite_float, default=1e-10, help="absolute tolerance [m] (default 1e-10)"
    )
    p.add_argument(
        "--max-steps", type=int, default=2**18, help="solver step limit (default 262144)"
    )
    p.add_argument(
        "--max-switches",
        type=int,
        default=4096,
        help="--contact unilateral: limit on lift-offs plus touchdowns (default 4096); "
        "--max-steps then bounds each contact phase",
    )
    p.add_argument(
        "--summary",
        metavar="FILE.json",
        default=None,
        help="also write the flags and the contact summary (airborne fraction, flights, "
        "longest flight [s], largest gap [m], peak touchdown load [N]) as JSON",
    )
    p.add_argument("--plot", metavar="FILE.png", default=None, help="also draw the channels")
    add_vehicle_args(p)
    add_output_args(p)
    p.set_defaults(func=deferred("_run_simulate"))
