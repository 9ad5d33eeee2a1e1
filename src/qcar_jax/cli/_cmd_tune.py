"""`qcar tune`: gradient-based suspension tuning on an ISO 8608 road, to JSON."""

from __future__ import annotations

import time

import numpy as np

from .._errors import QcarInputError
from .._io import write_json
from .._progress import Progress
from ..model._roads import ISO8608, parse_road
from ..report import metrics_dict, pareto_points, plot_tuning, tune_document
from ..ride._metrics import road_metrics, simulated_metrics
from ..ride._spectral import RoadSpectrum
from ..ride._tuning import (
    make_problem,
    pareto_front,
    parse_objective,
    raise_if_infeasible,
    sensitivities,
    tune,
)
from ._common import (
    add_output_args,
    add_vehicle_args,
    check_output_path,
    finite_float,
    vehicle_from_args,
    warn,
)


def register(sub) -> None:
    p = sub.add_parser(
        "tune",
        help="tune k2, c2 (or k1, mu1) for comfort / road holding on an ISO 8608 road, to JSON",
        description=(
            "Minimise a comfort / road-holding objective over suspension parameters on an "
            "ISO 8608 random road, subject to an RMS working-space limit, a tire-tension "
            "limit and bounds (frequency-domain metrics linearised about the true "
            "equilibrium with second-order tire-nonlinearity corrections; augmented "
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
    p.set_defaults(func=run)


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


def parse_bounds(text: str | None) -> dict[str, tuple[float, float]]:
    if not text:
        return {}
    out: dict[str, tuple[float, float]] = {}
    for item in filter(None, (s.strip() for s in text.split(","))):
        name, eq, rng = item.partition("=")
        lo, colon, hi = rng.partition(":")
        name = name.strip()
        if not eq or not colon or not name:
            raise QcarInputError(f"--bounds: {item!r} is not NAME=LO:HI")
        try:
            lo_f, hi_f = float(lo), float(hi)
        except ValueError:
            raise QcarInputError(f"--bounds: {item!r}: LO and HI must be numbers") from None
        if name in out:
            raise QcarInputError(f"--bounds: {name} given twice")
        out[name] = (lo_f, hi_f)
    return out


def run(args) -> None:
    import optax

    t_start = time.perf_counter()
    car = vehicle_from_args(args)
    road, spectrum = _road_from_args(args)
    weight = parse_objective(args.objective)
    names = tuple(s.strip() for s in args.tune.split(",") if s.strip())
    bounds = parse_bounds(args.bounds)
    _check_solver_args(args)
    check_output_path(args.out)
    check_output_path(args.plot, "--plot")
    kw = dict(
        weighting=args.weighting,
        tune=names,
        max_travel=args.max_travel,
        max_tension=args.max_tension,
        bounds=bounds,
        method=args.method,
        nonlinear=not args.linear,
    )
    problem = make_problem(car, spectrum, **kw)  # validates everything before any solve
    opt = None if args.learning_rate == 0.05 else optax.adam(args.learning_rate)
    kw.update(optimizer=opt, inner=args.inner, outer=args.outer)
    scales = tuple(float(x) for x in np.asarray(problem.scales))
    n_pareto = args.pareto or (21 if args.plot else 0)
    stages = 2 + (n_pareto > 0) + (args.validate_t1 > 0) + args.sensitivities
    with Progress(stages, "qcar tune", quiet=args.quiet) as prog:
        m_init, res = _solve(prog, args, car, spectrum, problem, weight, scales, kw)
        pareto = _pareto(prog, car, spectrum, n_pareto, scales, kw) if n_pareto else []
        validated, validated_se = _validate(prog, args, res, road)
        sens = _sensitivities(prog, res, problem) if args.sensitivities else None
    out = tune_document(
        car,
        spectrum,
        problem,
        res,
        road_spec=args.road,
        method=args.method,
        objective_spec=args.objective,
        weight=weight,
        initial_metrics=m_init,
        pareto=pareto,
        validated=validated,
        validated_stderr=validated_se,
        sensitivities=sens,
        seconds=time.perf_counter() - t_start,
    )
    for w in out["warnings"]:
        warn(w)
    write_json(args.out, out)
    if args.plot:
        plot_tuning(out, args.plot)


def _road_from_args(args):
    """The ISO 8608 road of --road and its `RoadSpectrum`."""
    if not args.road.strip().lower().startswith("iso8608:"):
        raise QcarInputError(
            f"--road {args.road!r}: qcar tune needs an ISO 8608 road, e.g. iso8608:class=C,speed=20"
        )
    road = parse_road(args.road)
    assert isinstance(road, ISO8608)
    return road, RoadSpectrum.from_road(road)


def _check_solver_args(args) -> None:
    """--pareto, --outer, --inner, --learning-rate and --validate-t1 in range."""
    if args.pareto < 0 or args.pareto == 1 or args.pareto > 1000:
        raise QcarInputError(f"--pareto {args.pareto}: give 0 (none) or 2..1000 points")
    for k in ("outer", "inner"):
        if getattr(args, k) < 1:
            raise QcarInputError(f"--{k} {getattr(args, k)} must be >= 1")
    if not args.learning_rate > 0:
        raise QcarInputError(f"--learning-rate {args.learning_rate} must be positive")
    if not args.validate_t1 >= 0:
        raise QcarInputError(f"--validate-t1 {args.validate_t1} must be >= 0")
    if 0 < args.validate_t1 <= 10:
        raise QcarInputError(
            f"--validate-t1 {args.validate_t1}: need more than 10 s (5 s transient + batches)"
        )


def _solve(prog, args, car, spectrum, problem, weight, scales, kw):
    """The initial design's metrics and the optimum (`tune`; infeasible -> error)."""
    prog.message("initial design metrics")
    m_init = road_metrics(car, spectrum, method=args.method, nonlinear=not args.linear)
    prog.update(1)
    prog.message("tuning (augmented Lagrangian + KKT polish)")
    res = tune(car, spectrum, objective=weight, scales=scales, throw=False, **kw)
    raise_if_infeasible(res, problem)
    prog.update(1)
    return m_init, res


def _pareto(prog, car, spectrum, n_pareto, scales, kw) -> list[dict]:
    """The Pareto points for n_pareto comfort weights 0..1 (one vmapped solve)."""

    prog.message(f"Pareto front ({n_pareto} weights, one vmapped solve)")
    ws = np.linspace(0.0, 1.0, n_pareto)
    front = pareto_front(car, spectrum, ws, scales=scales, **kw)
    pareto = pareto_points(front, ws)
    prog.update(1)
    return pareto


def _validate(prog, args, res, road):
    """Metrics of the optimum by simulation of the road and their standard errors
    (None, None with --validate-t1 0)."""
    if not args.validate_t1 > 0:
        return None, None
    prog.message(f"validating by simulation ({args.validate_t1:g} s of road)")
    batches = max(2, min(10, int((args.validate_t1 - 5.0) // 5.0)))
    est, se, _ = simulated_metrics(res.car, road, args.validate_t1, batches=batches)
    prog.update(1)
    return metrics_dict(est), metrics_dict(se)


def _sensitivities(prog, res, problem):
    """d(optimum)/d(vehicle parameter) by the implicit function theorem."""
    prog.message("sensitivities (implicit function theorem)")
    sens = sensitivities(res, problem)
    prog.update(1)
    return sens
