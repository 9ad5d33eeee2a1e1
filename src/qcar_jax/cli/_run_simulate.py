"""`qcar simulate`: exact time-domain simulation to CSV.

The work; the options are in `_cmd_simulate`."""

from __future__ import annotations

import sys

import diffrax

from .._errors import QcarInputError
from .._io import write_csv, write_json
from ..report import plot_simulation, simulation_table, simulation_warnings
from ..report._simulate import contact_summary_line, simulation_summary
from ..transient._simulate import simulate
from ._common import warn
from ._inputs import road_from_args, vehicle_from_args
from ._outputs import check_output_path


def solver_by_name(name: str):
    return {
        "tsit5": diffrax.Tsit5,
        "dopri5": diffrax.Dopri5,
        "dopri8": diffrax.Dopri8,
        "kvaerno5": diffrax.Kvaerno5,
    }[name]()


def run(args) -> None:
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
    if args.max_switches < 1:
        raise QcarInputError(f"--max-switches {args.max_switches} must be >= 1")
    check_output_path(args.out)
    check_output_path(args.plot, "--plot")
    check_output_path(args.summary, "--summary")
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
        max_switches=args.max_switches,
    )
    if bool(sim.switches_exhausted):
        raise QcarInputError(
            f"more than --max-switches {args.max_switches} lift-offs and touchdowns before "
            f"t1 = {args.t1}; raise --max-switches"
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
    if car.contact == "unilateral" and not args.quiet:
        sys.stderr.write(contact_summary_line(sim) + "\n")
    write_csv(args.out, header, cols)
    if args.summary:
        write_json(args.summary, simulation_summary(car, sim))
    if args.plot:
        plot_simulation(cols, args.plot, static=car.static_equilibrium())
