"""Tuning results as the docs/formats.md ``qcar tune`` JSON document.

Metrics in SI units as in `Metrics`: rms_a2, rms_a2_wk [m/s^2], rms_travel [m],
rms_tire_load [N], rms_tire_load_rel, tension_fraction [-].
"""

from __future__ import annotations

import jax
import numpy as np

from ..model._car import QuarterCar
from ..model._equations import LIFT_OFF_HINT
from ..ride._metrics import METRIC_NAMES, Metrics
from ..ride._spectral import RoadSpectrum
from ..ride._tuning import UNITS, TuningResult, active_names, bound_value, bound_warnings


def metrics_dict(m: Metrics) -> dict[str, float]:
    """{metric name: float} of unbatched `Metrics`."""
    return m.to_dict()


def index_tree(tree, i: int):
    """Element ``i`` along the leading (batch) axis of every leaf of a PyTree."""
    return jax.tree_util.tree_map(lambda x: x[i], tree)


def pareto_points(front: TuningResult, weights, problem=None) -> list[dict]:
    """The ``pareto`` list of the tune document for a batched `TuningResult` of
    `pareto_front`: per comfort weight {weight, params, metrics, objective, satisfied
    (every metric constraint), converged} and, given the tuning ``problem``
    (`make_problem`), ``active``: the active constraints and bounds (`active_names`)."""
    n = len(weights)
    sat = np.asarray(front.satisfied).reshape(n, -1)
    conv = np.asarray(front.converged)
    act = np.asarray(front.active).reshape(n, -1)
    points = []
    for i, wi in enumerate(weights):
        point = {
            "weight": float(wi),
            "params": index_tree(front.car, i).to_dict(),
            "metrics": metrics_dict(index_tree(front.metrics, i)),
            "objective": float(front.objective[i]),
            "satisfied": bool(np.all(sat[i])),
            "converged": bool(conv[i]),
        }
        if problem is not None:
            point["active"] = active_names(act[i], problem)
        points.append(point)
    return points


def collapse_warning(run: dict) -> str:
    """The warning (text) for one collapsed run of Pareto points (`pareto_collapse`)."""
    design = ", ".join(f"{n} = {v:.6g} {UNITS[n]}" for n, v in run["params"].items())
    why = ", ".join(run["active"]) or "nothing"
    tail = (
        " (as many active as tuned parameters: the design is pinned to that corner and "
        "the weight cannot move it)"
        if run["vertex"]
        else ""
    )
    w0, w1 = run["weights"]
    return (
        f"the Pareto front collapses to one design over weights {w0:g} to {w1:g} (points "
        f"{run['first']} to {run['last']}): {design}; active there: {why}{tail}"
    )


def tune_warnings(
    res: TuningResult,
    pareto: list[dict],
    validated: dict | None = None,
    validated_stderr: dict | None = None,
    *,
    problem=None,
    collapse: list[dict] = (),
) -> list[str]:
    """The warnings (text) of a tuning run: given the ``problem`` (`make_problem`), an
    optimum on a bound (`bound_warnings`); an unconverged KKT polish, infeasible Pareto
    points (``pareto`` as of `pareto_points`), runs of Pareto points that are one design
    (``collapse``, `pareto_collapse`), and, given the simulated metrics of the optimum
    with their standard errors, metrics that differ from the frequency-domain ones by
    more than 4 standard errors (+ 0.1 %), and tire tension in the simulation."""
    warnings = [] if problem is None else bound_warnings(res, problem)
    if not bool(res.converged):
        warnings.append(
            "the KKT polish did not converge; the optimum is the augmented-Lagrangian "
            f"point (KKT residual {float(res.kkt_residual):.3g})"
        )
    bad = [p["weight"] for p in pareto if not p["satisfied"]]
    if bad:
        warnings.append(
            f"Pareto points with weight {', '.join(f'{b:g}' for b in bad)} violate a "
            "constraint (infeasible there)"
        )
    warnings.extend(collapse_warning(run) for run in collapse)
    if validated is None:
        return warnings
    opt_m = metrics_dict(res.metrics)
    off = [
        k
        for k in METRIC_NAMES
        if k != "tension_fraction"
        and abs(validated[k] - opt_m[k]) > 4 * validated_stderr[k] + 1e-3 * abs(opt_m[k])
    ]
    if off:
        warnings.append(
            "simulated and frequency-domain metrics differ by more than 4 standard "
            f"errors for {', '.join(off)} (strong nonlinearity or short record)"
        )
    if validated["tension_fraction"] > 0:
        warnings.append(
            f"in the simulation the tire is in tension (x1 > 0) "
            f"{100 * validated['tension_fraction']:.3g} % of the time: {LIFT_OFF_HINT}"
        )
    return warnings


def liftoff_dict(
    res: TuningResult, validated: dict | None, validated_stderr: dict | None, contact
) -> dict:
    """The ``liftoff`` entry: the predicted probability that the tire is off the road at
    the optimum (``predicted``: the airborne fraction of a unilateral tire,
    `ride._liftoff.airborne_fraction`) beside the fraction of time the validation
    simulation had x1 > 0 (``simulated``, with its batch-means ``simulated_stderr``; None
    without a simulation) and the ``contact`` model it ran with (``"unilateral"``: the
    airborne fraction; ``"bilateral"``, the fallback: the tension fraction, which is
    ~9 % below the airborne fraction on a class D road, docs/tuning.md)."""
    sim = None if validated is None else validated["tension_fraction"]
    se = None if validated_stderr is None else validated_stderr["tension_fraction"]
    return {
        "predicted": float(res.liftoff_probability),
        "simulated": sim,
        "simulated_stderr": se,
        "contact": contact,
    }


def liftoff_warning(liftoff: dict | None) -> list[str]:
    """A warning where the simulated airborne (x1 > 0) fraction and the predicted one
    differ by more than 4 standard errors (+ 1e-4)."""
    if not liftoff or liftoff["simulated"] is None:
        return []
    p, s, se = liftoff["predicted"], liftoff["simulated"], liftoff["simulated_stderr"]
    if abs(s - p) <= 4 * se + 1e-4:
        return []
    return [
        f"the simulated {liftoff['contact']} x1 > 0 fraction {s:.4g} differs from the "
        f"predicted airborne fraction {p:.4g} by more than 4 standard errors ({se:.2g})"
    ]


def constraints_dict(res: TuningResult) -> dict:
    """{constraint name: {limit, value, satisfied, multiplier}} of a `TuningResult`."""
    lam = np.asarray(res.multipliers)
    return {
        c: {
            "limit": float(res.constraint_limits[i]),
            "value": float(res.constraint_values[i]),
            "satisfied": bool(res.satisfied[i]),
            "multiplier": float(lam[i]),
        }
        for i, c in enumerate(res.constraint_names)
    }


def bounds_dict(res: TuningResult, problem) -> dict:
    """{tuned name: {lo, hi [SI], active: "hi", "lo" or None}} of a `TuningResult` of
    the tuning problem ``problem`` (`make_problem`)."""
    nm, nt = len(res.constraint_names), len(res.names)
    act = np.asarray(res.active)
    return {
        n: {
            "lo": bound_value(problem, i, "lo"),
            "hi": bound_value(problem, i, "hi"),
            "active": "hi" if act[nm + i] else ("lo" if act[nm + nt + i] else None),
        }
        for i, n in enumerate(res.names)
    }


def road_dict(spec: str, spectrum: RoadSpectrum, method: str) -> dict:
    """The ``road`` entry: the spec text, gd0 [m^3], speed [m/s], band [Hz], the white
    road-velocity intensity and the frequency-domain ``method`` (band or white)."""
    return {
        "spec": spec,
        "gd0": float(spectrum.gd0),
        "speed": float(spectrum.speed),
        "band_hz": [float(x) for x in spectrum.band_hz()],
        "white_velocity_intensity": float(spectrum.white_velocity_intensity()),
        "method": method,
    }


def tune_document(
    car: QuarterCar,
    spectrum: RoadSpectrum,
    problem,
    res: TuningResult,
    *,
    road_spec: str,
    method: str,
    objective_spec: str,
    weight,
    initial_metrics: Metrics,
    pareto: list[dict],
    validated: dict | None,
    validated_stderr: dict | None,
    sensitivities: dict | None,
    seconds: float,
    pareto_collapse: list[dict] = (),
    liftoff: dict | None = None,
) -> dict:
    """The ``qcar tune`` JSON object: road, objective (spec, comfort weight, comfort
    metric, normalising scales, value), tuned names, initial and optimum {params,
    metrics}, constraints, bounds, validated metrics by simulation (None if not run) with
    their standard errors, the Pareto points, ``seconds`` (wall time [s]), warnings
    (`tune_warnings`), the runs of Pareto points that are one design (``pareto_collapse``,
    of `pareto_collapse`), ``liftoff`` (`liftoff_dict`: predicted vs simulated lift-off)
    and, if computed, sensitivities. ``car``: the initial design;
    ``problem``: `make_problem` of the run; ``res``: the `tune` result."""
    scales = tuple(float(x) for x in np.asarray(problem.scales))
    out = {
        "road": road_dict(road_spec, spectrum, method),
        "objective": {
            "spec": objective_spec,
            "weight": weight,
            "comfort_metric": problem.comfort,
            "scales": {problem.comfort: scales[0], "rms_tire_load": scales[1]},
            "value": float(res.objective),
        },
        "tuned": list(res.names),
        "initial": {"params": car.to_dict(), "metrics": metrics_dict(initial_metrics)},
        "optimum": {
            "params": res.car.to_dict(),
            "metrics": metrics_dict(res.metrics),
            "converged": bool(res.converged),
            "kkt_residual": float(res.kkt_residual),
        },
        "constraints": constraints_dict(res),
        "bounds": bounds_dict(res, problem),
        "validated": validated,
        "validated_stderr": validated_stderr,
        "pareto": pareto,
        "seconds": seconds,
        "warnings": tune_warnings(
            res, pareto, validated, validated_stderr, problem=problem, collapse=pareto_collapse
        ),
        "pareto_collapse": list(pareto_collapse),
        "liftoff": liftoff,
    }
    out["warnings"].extend(liftoff_warning(liftoff))
    if sensitivities is not None:
        out["sensitivities"] = sensitivities
    return out
