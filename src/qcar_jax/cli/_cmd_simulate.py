"""`qcar simulate`: exact time-domain simulation to CSV."""

from __future__ import annotations

from .._errors import QcarInputError
from .._io import write_csv
from ..report import plot_simulation, simulation_table, simulation_warnings
from ..transient._simulate import simulate
from ._common import (
    add_output_args,
    add_vehicle_args,
    check_output_path,
    finite_float,
    road_from_args,
    vehicle_from_args,
    warn,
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
            "positive), suspension_deflection [m] (zero at rest)."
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
    p.add_argument("--plot", metavar="FILE.png", default=None, help="also draw the channels")
    add_vehicle_args(p)
    add_output_args(p)
    p.set_defaults(func=run)


def solver_by_name(name: str):
    import diffrax

    return {
        "tsit5": diffrax.Tsit5,
        "dopri5": diffrax.Dopri5,
        "dopri8": diffrax.Dopri8,
        "kvaerno5": diffrax.Kvaerno5,
    }[name]()


def run(args) -> None:
    import diffrax

    car = vehicle_from_args(args)
    road = road_from_args(args)
    if not args.t1 > 0:
        raise QcarInputError(f"--t1 {args.t1} must be positive")
    if not args.dt > 0:
        raise QcarInputError(f"--dt {args.dt} must be positive")
    if args.t1 / args.dt > 5e7:
        raise QcarInputError(f"--t1/--dt = {args.t1 / args.dt:.3g} samples is too many (max 5e7)")
    for name in ("rtol", "atol"):
        if not getattr(args, name) > 0:
            raise QcarInputError(f"--{name} {getattr(args, name)} must be positive")
    if args.max_steps < 1:
        raise QcarInputError(f"--max-steps {args.max_steps} must be >= 1")
    check_output_path(args.out)
    check_output_path(args.plot, "--plot")
    dur = road.duration()
    if type(road).__name__ == "Sampled" and args.t1 > dur * (1 + 1e-12):
        raise QcarInputError(f"--t1 {args.t1} is beyond the end of the road file (t = {dur:g} s)")
    sim = simulate(
        car,
        road,
        args.t1,
        dt=args.dt,
        solver=solver_by_name(args.solver),
        rtol=args.rtol,
        atol=args.atol,
        max_steps=args.max_steps,
        throw=False,
    )
    if sim.result == diffrax.RESULTS.max_steps_reached:
        raise QcarInputError(
            f"the solver needed more than --max-steps {args.max_steps} steps before t1 = "
            f"{args.t1}; raise --max-steps or loosen --rtol/--atol"
        )
    if not bool(sim.ok):
        raise QcarInputError(f"the solver failed: {diffrax.RESULTS[sim.result]}")
    header, cols = simulation_table(sim)
    for w in simulation_warnings(car, sim):
        warn(w)
    write_csv(args.out, header, cols)
    if args.plot:
        plot_simulation(cols, args.plot, static=car.static_equilibrium())
