"""`qcar tune`: gradient-based suspension tuning on an ISO 8608 road, to JSON."""

from __future__ import annotations

import time

from .._errors import QcarInputError
from .._io import write_json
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
    add_vehicle_args(p)
    add_output_args(p)
    p.set_defaults(func=run)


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
    import numpy as np
    import optax

    from .._progress import Progress
    from ..model._roads import ISO8608, parse_road
    from ..ride._metrics import METRIC_NAMES, simulated_metrics
    from ..ride._spectral import RoadSpectrum
    from ..ride._tuning import (
        make_problem,
        pareto_front,
        parse_objective,
        raise_if_infeasible,
        sensitivities,
        tune,
    )

    t_start = time.perf_counter()
    car = vehicle_from_args(args)
    if not args.road.strip().lower().startswith("iso8608:"):
        raise QcarInputError(
            f"--road {args.road!r}: qcar tune needs an ISO 8608 road, e.g. iso8608:class=C,speed=20"
        )
    road = parse_road(args.road)
    assert isinstance(road, ISO8608)
    spectrum = RoadSpectrum.from_road(road)
    weight = parse_objective(args.objective)
    names = tuple(s.strip() for s in args.tune.split(",") if s.strip())
    bounds = parse_bounds(args.bounds)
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
    check_output_path(args.out)
    if args.plot:
        check_output_path(args.plot)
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
    solve_kw = dict(optimizer=opt, inner=args.inner, outer=args.outer)
    scales = tuple(float(x) for x in np.asarray(problem.scales))
    warnings: list[str] = []
    n_pareto = args.pareto or (21 if args.plot else 0)
    stages = 2 + (n_pareto > 0) + (args.validate_t1 > 0) + args.sensitivities
    with Progress(stages, "qcar tune", quiet=args.quiet) as prog:
        prog.message("initial design metrics")
        from ..ride._metrics import road_metrics

        m_init = road_metrics(car, spectrum, method=args.method, nonlinear=not args.linear)
        prog.update(1)
        prog.message("tuning (augmented Lagrangian + KKT polish)")
        res = tune(car, spectrum, objective=weight, scales=scales, throw=False, **kw, **solve_kw)
        raise_if_infeasible(res, problem)
        prog.update(1)
        if not bool(res.converged):
            warnings.append(
                "the KKT polish did not converge; the optimum is the augmented-Lagrangian "
                f"point (KKT residual {float(res.kkt_residual):.3g})"
            )
        pareto = []
        if n_pareto:
            prog.message(f"Pareto front ({n_pareto} weights, one vmapped solve)")
            ws = np.linspace(0.0, 1.0, n_pareto)
            front = pareto_front(car, spectrum, ws, scales=scales, **kw, **solve_kw)
            sat = np.asarray(front.satisfied).reshape(n_pareto, -1)
            conv = np.asarray(front.converged)
            for i, wi in enumerate(ws):
                ci = _index(front.car, i)
                pareto.append(
                    {
                        "weight": float(wi),
                        "params": ci.to_dict(),
                        "metrics": _metrics_dict(_index(front.metrics, i)),
                        "objective": float(front.objective[i]),
                        "satisfied": bool(np.all(sat[i])),
                        "converged": bool(conv[i]),
                    }
                )
            bad = [p["weight"] for p in pareto if not p["satisfied"]]
            if bad:
                warnings.append(
                    f"Pareto points with weight {', '.join(f'{b:g}' for b in bad)} violate a "
                    "constraint (infeasible there)"
                )
            prog.update(1)
        validated = None
        validated_se = None
        if args.validate_t1 > 0:
            prog.message(f"validating by simulation ({args.validate_t1:g} s of road)")
            batches = max(2, min(10, int((args.validate_t1 - 5.0) // 5.0)))
            est, se, _ = simulated_metrics(res.car, road, args.validate_t1, batches=batches)
            validated = _metrics_dict(est)
            validated_se = _metrics_dict(se)
            opt_m = _metrics_dict(res.metrics)
            off = [
                k
                for k in METRIC_NAMES
                if k != "tension_fraction"
                and abs(validated[k] - opt_m[k]) > 4 * validated_se[k] + 1e-3 * abs(opt_m[k])
            ]
            if off:
                warnings.append(
                    "simulated and frequency-domain metrics differ by more than 4 standard "
                    f"errors for {', '.join(off)} (strong nonlinearity or short record)"
                )
            if validated["tension_fraction"] > 0:
                warnings.append(
                    f"in the simulation the tire is in tension (x1 > 0) "
                    f"{100 * validated['tension_fraction']:.3g} % of the time: a real tire "
                    "would lift off"
                )
            prog.update(1)
        sens = None
        if args.sensitivities:
            prog.message("sensitivities (implicit function theorem)")
            sens = sensitivities(res, problem)
            prog.update(1)
    constraints = {
        c: {
            "limit": float(res.constraint_limits[i]),
            "value": float(res.constraint_values[i]),
            "satisfied": bool(res.satisfied[i]),
        }
        for i, c in enumerate(res.constraint_names)
    }
    bounds_out = {}
    nm = len(res.constraint_names)
    lam = np.asarray(res.multipliers)
    act = np.asarray(res.active)
    from ..ride._tuning import _bound

    for i, n in enumerate(res.names):
        lo, hi = _bound(problem, i, "lo"), _bound(problem, i, "hi")
        bounds_out[n] = {
            "lo": lo,
            "hi": hi,
            "active": "hi" if act[nm + i] else ("lo" if act[nm + len(res.names) + i] else None),
        }
    for i, c in enumerate(res.constraint_names):
        constraints[c]["multiplier"] = float(lam[i])
    out = {
        "road": {
            "spec": args.road,
            "gd0": float(spectrum.gd0),
            "speed": float(spectrum.speed),
            "band_hz": [float(x) for x in spectrum.band_hz()],
            "white_velocity_intensity": float(spectrum.white_velocity_intensity()),
            "method": args.method,
        },
        "objective": {
            "spec": args.objective,
            "weight": weight,
            "comfort_metric": problem.comfort,
            "scales": {problem.comfort: scales[0], "rms_tire_load": scales[1]},
            "value": float(res.objective),
        },
        "tuned": list(res.names),
        "initial": {"params": car.to_dict(), "metrics": _metrics_dict(m_init)},
        "optimum": {
            "params": res.car.to_dict(),
            "metrics": _metrics_dict(res.metrics),
            "converged": bool(res.converged),
            "kkt_residual": float(res.kkt_residual),
        },
        "constraints": constraints,
        "bounds": bounds_out,
        "validated": validated,
        "validated_stderr": validated_se,
        "pareto": pareto,
        "seconds": time.perf_counter() - t_start,
        "warnings": warnings,
    }
    if sens is not None:
        out["sensitivities"] = sens
    for w in warnings:
        warn(w)
    write_json(args.out, out)
    if args.plot:
        plot_tuning(out, args.plot)


def _index(tree, i):
    import jax

    return jax.tree_util.tree_map(lambda x: x[i], tree)


def _metrics_dict(m) -> dict[str, float]:
    return m.to_dict()


def plot_tuning(out: dict, path: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from .._io import save_figure

    cm = out["objective"]["comfort_metric"]
    fig, ax = plt.subplots(figsize=(7, 5))
    pts = out["pareto"]
    if pts:
        x = [p["metrics"]["rms_tire_load"] for p in pts]
        y = [p["metrics"][cm] for p in pts]
        c = [p["weight"] for p in pts]
        ax.plot(x, y, "-", color="0.6", lw=1)
        sc = ax.scatter(x, y, c=c, cmap="viridis", s=18, zorder=3)
        fig.colorbar(sc, ax=ax, label="comfort weight W")
    ini, opt = out["initial"]["metrics"], out["optimum"]["metrics"]
    ax.plot(ini["rms_tire_load"], ini[cm], "s", color="tab:red", label="initial design", ms=8)
    ax.plot(
        opt["rms_tire_load"],
        opt[cm],
        "*",
        color="tab:orange",
        ms=14,
        mec="k",
        label="optimum",
        zorder=4,
    )
    if out["validated"]:
        v, se = out["validated"], out["validated_stderr"]
        ax.errorbar(
            v["rms_tire_load"],
            v[cm],
            xerr=2 * se["rms_tire_load"],
            yerr=2 * se[cm],
            fmt="o",
            mfc="none",
            color="k",
            label="optimum, simulated (±2 s.e.)",
        )
    ax.set_xlabel("RMS dynamic tire load [N]")
    ax.set_ylabel(f"{cm} [m/s²]")
    cons = ", ".join(f"{k} ≤ {v['limit']:.3g}" for k, v in out["constraints"].items())
    ax.set_title(f"qcar tune: {out['road']['spec']}" + (f"\n{cons}" if cons else ""), fontsize=10)
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    save_figure(fig, path)
    plt.close(fig)
