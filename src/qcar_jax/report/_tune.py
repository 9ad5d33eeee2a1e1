"""Tuning results as the docs/formats.md ``qcar tune`` JSON document.

Metrics in SI units as in `Metrics`: rms_a2, rms_a2_wk [m/s^2], rms_travel [m],
rms_tire_load [N], rms_tire_load_rel, tension_fraction [-].
"""

from __future__ import annotations

import jax
import numpy as np

from ..model._car import QuarterCar
from ..ride._metrics import METRIC_NAMES, Metrics
from ..ride._spectral import RoadSpectrum
from ..ride._tuning import TuningResult, bound_value


def metrics_dict(m: Metrics) -> dict[str, float]:
    """{metric name: float} of unbatched `Metrics`."""
    return m.to_dict()


def index_tree(tree, i: int):
    """Element ``i`` along the leading (batch) axis of every leaf of a PyTree."""
    return jax.tree_util.tree_map(lambda x: x[i], tree)


def pareto_points(front: TuningResult, weights) -> list[dict]:
    """The ``pareto`` list of the tune document for a batched `TuningResult` of
    `pareto_front`: per comfort weight {weight, params, metrics, objective, satisfied
    (every metric constraint), converged}."""
    n = len(weights)
    sat = np.asarray(front.satisfied).reshape(n, -1)
    conv = np.asarray(front.converged)
    return [
        {
            "weight": float(wi),
            "params": index_tree(front.car, i).to_dict(),
            "metrics": metrics_dict(index_tree(front.metrics, i)),
            "objective": float(front.objective[i]),
            "satisfied": bool(np.all(sat[i])),
            "converged": bool(conv[i]),
        }
        for i, wi in enumerate(weights)
    ]


def tune_warnings(
    res: TuningResult,
    pareto: list[dict],
    validated: dict | None = None,
    validated_stderr: dict | None = None,
) -> list[str]:
    """The warnings (text) of a tuning run: an unconverged KKT polish, infeasible Pareto
    points (``pareto`` as of `pareto_points`), and, given the simulated metrics of the
    optimum with their standard errors, metrics that differ from the frequency-domain ones
    by more than 4 standard errors (+ 0.1 %), and tire tension in the simulation."""
    warnings = []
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
            f"{100 * validated['tension_fraction']:.3g} % of the time: a real tire "
            "would lift off"
        )
    return warnings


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
) -> dict:
    """The ``qcar tune`` JSON object: road, objective (spec, comfort weight, comfort
    metric, normalising scales, value), tuned names, initial and optimum {params,
    metrics}, constraints, bounds, validated metrics by simulation (None if not run) with
    their standard errors, the Pareto points, ``seconds`` (wall time [s]), warnings
    (`tune_warnings`) and, if computed, sensitivities. ``car``: the initial design;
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
        "warnings": tune_warnings(res, pareto, validated, validated_stderr),
    }
    if sensitivities is not None:
        out["sensitivities"] = sensitivities
    return out
