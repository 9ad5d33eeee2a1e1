"""`qcar tune`: gradient-based suspension tuning on an ISO 8608 road, to JSON.

Options only: this module imports no JAX (``qcar tune --help`` answers at once);
the work is in `_run_tune`."""

from __future__ import annotations

from ..ride._defaults import DEFAULT_MAX_STATIC_SAG
from ._common import add_output_args, add_vehicle_args, deferred, finite_float


def register(sub) -> None:
    p = sub.add_parser(
        "tune",
        help="tune k2, c2 (or k1, mu1) for comfort / road holding on an ISO 8608 road, to JSON",
        description=(
            "Minimise a comfort / road-holding objective over suspension parameters on an "
            "ISO 8608 random road, subject to an RMS working-space limit, a tire-tension "
            "limit, a lift-off probability limit and bounds (frequency-domain metrics "
            "linearised about the true equilibrium with second-order tire-nonlinearity "
            "corrections; augmented "
            "Lagrangian with optax, then a Newton polish of the KKT conditions). The "
            "optimum is validated by a Diffrax simulation of the road realisation. "
            "Metrics: rms_a2 [m/s^2], rms_a2_wk [m/s^2] (ISO 2631-1 Wk), rms_travel [m], "
            "rms_tire_load [N], rms_tire_load_rel [-], tension_fraction [-]."
        ),
    )
    _add_problem_options(p)
    _add_solver_options(p)
    _add_check_options(p)
    add_vehicle_args(p)
    add_output_args(p)
    p.set_defaults(func=deferred("_run_tune"))


def _add_problem_options(p) -> None:
    """The road, the objective, the constraints, what is tuned within which bounds."""
    p.add_argument(
        "--road",
        default="iso8608:class=C,speed=20",
        metavar="SPEC",
        help="iso8608:class=A..H,speed=V[,seed=S,n_min=..,n_max=..,components=N] "
        "(default iso8608:class=C,speed=20)",
    )
    p.add_argument(
        "--objective",
        default="comfort",
        help="comfort | road-holding | weighted:W (W in [0,1], the comfort weight; "
        "each term normalised by its value at the initial design). Default comfort",
    )
    p.add_argument(
        "--weighting",
        choices=("wk", "none"),
        default="wk",
        help="comfort metric: wk = ISO 2631-1 Wk weighted (rms_a2_wk), none = rms_a2",
    )
    p.add_argument(
        "--max-travel",
        type=finite_float,
        default=None,
        metavar="M",
        help="limit on the RMS suspension working space rms_travel [m]",
    )
    p.add_argument(
        "--max-tension",
        type=finite_float,
        default=None,
        metavar="F",
        help="limit on the fraction of time the tire is in tension (x1 > 0)",
    )
    p.add_argument(
        "--max-liftoff",
        type=finite_float,
        default=None,
        metavar="P",
        help="road holding: limit on the predicted airborne fraction, the fraction of time "
        "the wheel is off the road (lift-off rate by Rice's formula with the mu1 "
        "corrections, times the mean flight of the unilateral tire; docs/tuning.md); the "
        "optimum is then validated by a simulation with unilateral contact, which reports "
        "the measured airborne fraction beside the prediction",
    )
    p.add_argument(
        "--max-static-sag",
        type=limit_or_none,
        default=DEFAULT_MAX_STATIC_SAG,
        metavar="M|none",
        help="limit on the static sag m2 g / k2 [m] when k2 is tuned, i.e. a body bounce "
        f"frequency of at least sqrt(g/M)/(2 pi) (default {DEFAULT_MAX_STATIC_SAG:g}: "
        "1.0 Hz, the soft end of passenger cars); none: no limit",
    )
    p.add_argument(
        "--tune",
        default="k2,c2",
        help="comma-separated parameters to tune among k1,k2,c2,mu1 (default k2,c2)",
    )
    p.add_argument(
        "--bounds",
        default=None,
        metavar="NAME=LO:HI,...",
        help="bounds in SI units, e.g. k2=5e3:8e4,c2=300:6000 (default: start/5 to "
        "start*5; mu1: -k1^2/(4W) to 0.9 k1^2/(4W))",
    )


def _add_solver_options(p) -> None:
    """The Pareto front, the frequency-domain method, the optimizer."""
    p.add_argument(
        "--pareto",
        type=int,
        default=0,
        metavar="N",
        help="also compute an N-point comfort/road-holding Pareto front (weights "
        "0..1, one vmapped solve)",
    )
    p.add_argument(
        "--method",
        choices=("band", "white"),
        default="band",
        help="frequency-domain evaluation: band = the ISO band by quadrature "
        "(default), white = unbounded white road velocity (exact Lyapunov)",
    )
    p.add_argument(
        "--linear",
        action="store_true",
        help="drop the second-order (mu1) corrections of the tension fraction",
    )
    p.add_argument("--outer", type=int, default=20, help="augmented-Lagrangian updates (20)")
    p.add_argument("--inner", type=int, default=60, help="optimizer steps per update (60)")
    p.add_argument(
        "--learning-rate",
        type=finite_float,
        default=0.05,
        help="Adam learning rate on log-parameters (default 0.05)",
    )


def _add_check_options(p) -> None:
    """Validation by simulation, sensitivities, the plot."""
    p.add_argument(
        "--validate-t1",
        type=finite_float,
        default=60.0,
        metavar="T",
        help="simulated seconds for the validation by simulation (0: skip; default 60)",
    )
    p.add_argument(
        "--sensitivities",
        action="store_true",
        help="add d(optimum)/d(vehicle parameter) by implicit differentiation",
    )
    p.add_argument(
        "--plot",
        metavar="FILE.png",
        default=None,
        help="draw the Pareto front (21 points if --pareto is not given) and optimum",
    )


def limit_or_none(text: str) -> float | None:
    """A finite number, or None for ``none`` (argparse type)."""
    return None if text.strip().lower() == "none" else finite_float(text)
