"""`qcar tune`: gradient-based suspension tuning on an ISO 8608 road, to JSON.

The work; the options are in `_cmd_tune`."""

from __future__ import annotations

import time

import numpy as np
import optax

from .._errors import QcarInputError
from .._io import write_json
from .._progress import Progress
from ..model._roads import ISO8608, parse_road
from ..report import metrics_dict, pareto_points, plot_tuning, tune_document
from ..report._tune import liftoff_dict
from ..ride._metrics import road_metrics, simulated_metrics
from ..ride._spectral import RoadSpectrum
from ..ride._tuning import (
    make_problem,
    pareto_collapse,
    pareto_front,
    parse_objective,
    raise_if_infeasible,
    sensitivities,
    tune,
)
from ._common import warn
from ._inputs import vehicle_from_args
from ._outputs import check_output_path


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
        max_liftoff_probability=args.max_liftoff,
        max_static_sag=args.max_static_sag,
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
        pareto, collapse = (
            _pareto(prog, car, spectrum, problem, n_pareto, scales, kw) if n_pareto else ([], [])
        )
        validated, validated_se, contact = _validate(prog, args, res, road)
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
        liftoff=liftoff_dict(res, validated, validated_se, contact),
        sensitivities=sens,
        seconds=time.perf_counter() - t_start,
        pareto_collapse=collapse,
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


def _pareto(prog, car, spectrum, problem, n_pareto, scales, kw) -> tuple[list, list]:
    """The Pareto points for n_pareto comfort weights 0..1 (one vmapped solve) and the
    runs of them that are one design (`pareto_collapse`)."""

    prog.message(f"Pareto front ({n_pareto} weights, one vmapped solve)")
    ws = np.linspace(0.0, 1.0, n_pareto)
    front = pareto_front(car, spectrum, ws, scales=scales, **kw)
    pareto = pareto_points(front, ws, problem)
    collapse = pareto_collapse(front, problem)
    prog.update(1)
    return pareto, collapse


def _validate(prog, args, res, road):
    """Metrics of the optimum by simulation of the road, their standard errors and the
    contact model simulated (None, None, None with --validate-t1 0). With --max-liftoff
    (or a unilateral car) the simulation has unilateral contact, so that its x1 > 0
    fraction is the airborne fraction (the prediction's quantity); should that simulation
    fail, the bilateral one is used, with a warning (its tension fraction runs ~9 % below
    the airborne fraction on a class D road, docs/tuning.md)."""
    if not args.validate_t1 > 0:
        return None, None, None
    prog.message(f"validating by simulation ({args.validate_t1:g} s of road)")
    batches = max(2, min(10, int((args.validate_t1 - 5.0) // 5.0)))
    car = res.car
    if args.max_liftoff is not None and car.contact != "unilateral":
        try:
            car = car.with_contact("unilateral")
            est, se, _ = simulated_metrics(car, road, args.validate_t1, batches=batches)
        except QcarInputError as e:
            warn(f"the unilateral validation simulation failed ({e}); validating bilateral")
            car = res.car
            est, se, _ = simulated_metrics(car, road, args.validate_t1, batches=batches)
    else:
        est, se, _ = simulated_metrics(car, road, args.validate_t1, batches=batches)
    prog.update(1)
    return metrics_dict(est), metrics_dict(se), car.contact


def _sensitivities(prog, res, problem):
    """d(optimum)/d(vehicle parameter) by the implicit function theorem."""
    prog.message("sensitivities (implicit function theorem)")
    sens = sensitivities(res, problem)
    prog.update(1)
    return sens
