"""`qcar sweep`: steady-state frequency sweep for z = z0 cos(omega t), to CSV.

Options only: this module imports no JAX (``qcar sweep --help`` answers at once);
the work is in `_run_sweep`."""

from __future__ import annotations

from ._common import add_output_args, add_vehicle_args, deferred

METHODS = ("asymptotic", "exact", "both")
EXACT_METHODS = ("harmonic-balance", "shooting")


def register(sub) -> None:
    p = sub.add_parser(
        "sweep",
        help="periodic steady state over a grid of forcing frequencies, to CSV",
        description=(
            "Periodic steady state for the ground input z = z0 cos(omega t) over a grid of "
            "frequencies, by the closed-form asymptotic expansion and/or exactly (harmonic "
            "balance with Floquet stability, or Diffrax shooting). CSV columns: omega [rad/s], "
            "then for x1 (tire elongation) and x2 (sprung mass), measured from the static "
            "equilibrium [m]: _mean, _c1, _s1, ..., _cH, _sH, so that x(t) - xs = mean + "
            "sum_k (c_k cos k omega t + s_k sin k omega t); then flags: valid (asymptotic), "
            "converged, stable, max_floquet (exact), tire_tension (both), escaped (exact). "
            "With --method both, each method's columns carry the prefix asym_ / exact_."
        ),
    )
    p.add_argument("--z0", type=str, default="0.01", help="ground amplitude z0 [m] (default 0.01)")
    g = p.add_mutually_exclusive_group()
    g.add_argument(
        "--omega",
        metavar="START:STOP:N",
        default=None,
        help="frequency grid: N points from START to STOP [rad/s, or Hz with --hz]",
    )
    g.add_argument(
        "--omega-file",
        metavar="FILE",
        default=None,
        help="frequencies, one value a line [rad/s, or Hz with --hz]",
    )
    p.add_argument("--log", action="store_true", help="log-spaced grid for --omega")
    p.add_argument("--hz", action="store_true", help="read the grid in Hz (f = omega / 2 pi)")
    p.add_argument(
        "--method",
        choices=METHODS,
        default="exact",
        help="asymptotic (closed form), exact, or both (default exact)",
    )
    p.add_argument(
        "--order", type=str, default="3", help="order N of the asymptotic expansion (default 3)"
    )
    p.add_argument(
        "--harmonics", type=str, default="3", help="harmonics H written per channel (default 3)"
    )
    p.add_argument(
        "--exact-method",
        choices=EXACT_METHODS,
        default=None,
        help="algorithm of the exact steady state (default harmonic-balance, and shooting "
        "with --contact unilateral, the one that keeps 1e-8 z0 through flight phases; "
        "shooting = Newton on the one-period map, slower)",
    )
    p.add_argument(
        "--chunk-size",
        type=str,
        default="2048",
        help="points per compiled batch (memory bound; default 2048)",
    )
    p.add_argument(
        "--plot",
        metavar="FILE.png",
        default=None,
        help="also draw the first-harmonic amplitudes against frequency",
    )
    add_continuation_args(p)
    add_vehicle_args(p)
    add_output_args(p)
    p.set_defaults(func=deferred("_run_sweep"))


def add_continuation_args(p) -> None:
    """The options of ``--continuation`` (its own group in the help)."""
    c = p.add_argument_group(
        "continuation",
        "--continuation follows the exact (harmonic-balance) orbit from START to STOP of "
        "--omega START:STOP by pseudo-arclength continuation, through folds, and writes the "
        "branch in its order: omega, the coefficients as above, max_floquet, stable, "
        "converged, harmonics_used, tail, fold (docs/formats.md). --plot draws stable parts "
        "solid, unstable dashed, folds circled.",
    )
    c.add_argument(
        "--continuation",
        action="store_true",
        help="continue the branch in omega instead of solving a grid",
    )
    c.add_argument(
        "--ds",
        type=str,
        default="0.5",
        help="first arclength step (in rad/s and z0-scaled coefficients; default 0.5)",
    )
    c.add_argument("--ds-max", type=str, default="2.0", help="largest step (default 2.0)")
    c.add_argument(
        "--max-points", type=str, default="2000", help="most branch points (default 2000)"
    )
