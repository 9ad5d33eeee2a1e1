"""Fleet fits: many vehicles' logs fitted in one vmapped, device-sharded call.

Each vehicle has its own parameters (and start); its logs are padded to a
common length (padding has weight 0, and the spline of z is built on the real
samples only, so padding changes nothing) and stacked into one batched
`Problem`. The built-in Levenberg-Marquardt (`qcar_jax.identify._lm.lm_solve`, the
same pure step as the single-vehicle fit's host loop) runs as one ``lax.while_loop`` under
``jax.vmap``, inside ``jax.shard_map`` over a 1-D mesh of this process's
devices (the batch is padded to a multiple of the device count), so each device
runs its own shard's loop independently. On one CPU this is plain vmap.
`fit_fleet_distributed`: the vehicles shared among the processes of a
``jax.distributed`` run, every process getting every result (docs/distributed.md).
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Sequence

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh
from jax.sharding import PartitionSpec as Ps

from .._distributed import gather_objects, share
from .._errors import QcarInputError
from ..model._car import QuarterCar
from ._lm import lm_solve
from ._logs import Log
from ._problem import (
    FIT_NAMES,
    auto_substeps,
    build_problem,
    evaluate,
    parse_fit_names,
    residuals_and_jacobian,
    start_car,
)
from ._result import FitResult, make_result
from ._uncertainty import apply_bias_correction, fit_uncertainty


def pad_log(log: Log, n: int) -> Log:
    """``log`` padded to ``n`` samples (weight 0; times continue at the last
    interval, z and channels hold their last values) and stripped of its
    static name/vehicle, so that logs of different vehicles stack."""
    m = log.n_samples
    if n < m:
        raise ValueError("cannot pad to fewer samples")
    k = n - m
    t = np.asarray(log.t)
    dt = t[-1] - t[-2]
    tp = np.concatenate([t, t[-1] + dt * np.arange(1, k + 1)])
    edge = lambda a: np.concatenate([np.asarray(a), np.repeat(np.asarray(a)[-1:], k, axis=0)])
    return Log(
        t=jnp.asarray(tp),
        z=jnp.asarray(edge(log.z)),
        y=jnp.asarray(edge(log.y)),
        weight=jnp.asarray(np.concatenate([np.asarray(log.weight), np.zeros(k)])),
        sigma=log.sigma,
        sigma_z=log.sigma_z,
        channels=log.channels,
        name="",
        vehicle=None,
    )


def _stack(trees):
    return jax.tree.map(lambda *x: jnp.stack(x), *trees)


@eqx.filter_jit
def _fleet_solve(u0, prob, max_steps, xtol, ftol):
    devices = np.array(jax.local_devices())  # all devices with one process
    mesh = Mesh(devices, ("v",))
    dyn, static = eqx.partition(prob, eqx.is_array)

    def local(u, d):
        p = eqx.combine(d, static)

        def one(uu, pp):
            rj = lambda v: residuals_and_jacobian(v, pp)
            return lm_solve(uu, rj, max_steps, xtol, ftol)

        return jax.vmap(one)(u, p)

    st = jax.shard_map(
        local, mesh=mesh, in_specs=(Ps("v"), Ps("v")), out_specs=Ps("v"), check_vma=False
    )(u0, dyn)
    return st


def _vehicle_starts(cars, per_vehicle, init):
    nv = len(per_vehicle)
    if nv == 0:
        raise QcarInputError("no vehicles to fit")
    if isinstance(cars, QuarterCar) and np.ndim(cars.k1) == 0:
        cars = [cars] * nv
    cars = list(cars)
    if len(cars) != nv:
        raise QcarInputError(f"{len(cars)} vehicles given for {nv} sets of logs")
    inits = init if isinstance(init, Sequence) and not isinstance(init, str) else [init] * nv
    if len(inits) != nv:
        raise QcarInputError(f"{len(inits)} start values given for {nv} vehicles")
    return [start_car(c, i) for c, i in zip(cars, inits, strict=True)]


def _check_log_layout(per_vehicle) -> int:
    nlog = {len(v) for v in per_vehicle}
    if len(nlog) != 1:
        raise QcarInputError("every vehicle of a fleet needs the same number of logs")
    nlog = nlog.pop()
    for j in range(nlog):
        chans = {v[j].channels for v in per_vehicle}
        if len(chans) != 1:
            raise QcarInputError(
                f"log {j} of the fleet's vehicles has different channels: "
                + "; ".join(",".join(c) for c in sorted(chans))
            )
    return nlog


def _vehicle_problems(starts, per_vehicle, roads, nlog, fit, options, substeps):
    """One `Problem` per vehicle on logs padded to the fleet's common lengths."""
    roads = [None] * len(starts) if roads is None else list(roads)
    sub = substeps or max(auto_substeps(s, v) for s, v in zip(starts, per_vehicle, strict=True))
    nmax = [max(v[j].n_samples for v in per_vehicle) for j in range(nlog)]
    probs = []
    for s, v, rd in zip(starts, per_vehicle, roads, strict=True):
        padded = [pad_log(lg, nmax[j]) for j, lg in enumerate(v)]
        p = build_problem(s, padded, fit=fit, roads=rd, substeps=sub, **options)
        # the real lengths (the spline of z ends there) and the cutoff
        p = dataclasses.replace(
            p,
            n_valid=tuple(jnp.asarray(lg.n_samples) for lg in v),
            cutoff=tuple(jnp.asarray(nmax[j]) for j in range(nlog)),
        )
        probs.append(p)
    return probs


def _vehicle_result(st, i, prob, log_names, seconds, steps, z_noise, bias_correction):
    u = np.asarray(st.u[i])
    r, J = evaluate(u, prob)
    unc = fit_uncertainty(u, prob, z_noise=z_noise, rj=(r, J))
    warnings = []
    u, r, J, unc, bias = apply_bias_correction(
        u, prob, r, J, unc, bias_correction and z_noise, warnings
    )
    warnings = list(unc["warnings"]) + warnings
    conv = bool(st.converged[i])
    if not conv:
        warnings.append(f"the optimizer did not converge in {steps} steps")
    return make_result(
        u,
        prob,
        r,
        unc,
        conv,
        int(st.iteration[i]),
        seconds,
        warnings,
        "lm (fleet)",
        log_names,
        bias,
    )


def fit_fleet(
    cars: QuarterCar | Sequence[QuarterCar],
    logs: Sequence[Log | Sequence[Log]],
    *,
    fit: Sequence[str] | str = FIT_NAMES,
    init=None,
    steps: int = 100,
    roads=None,
    fit_initial_state: bool = False,
    fit_offsets: bool = False,
    substeps: int | None = None,
    z_noise: bool = True,
    xtol: float = 1e-10,
    ftol: float = 1e-13,
    names: Sequence[str] | None = None,
    bias_correction: bool = True,
) -> list[FitResult]:
    """Fit each vehicle of a fleet to its own logs, all in one batched call.

    Args:
        cars: one `QuarterCar` per vehicle (known masses, g and the start), or
            one for all.
        logs: per vehicle, a `Log` or a list of logs; every vehicle must have
            the same number of logs with the same channels, position by
            position (lengths may differ).
        init: start values {name: value} for all vehicles, or one mapping per
            vehicle.
        roads: per vehicle, None or a list of `Road` (one per log) -- the
            roads' structure must be the same for every vehicle.
        names: vehicle labels for messages.
        Other options as in `qcar_jax.fit` (built-in LM only).

    Returns one `FitResult` per vehicle (the same numbers as fitting each
    vehicle alone with ``continuation=False``).
    """
    t0 = time.perf_counter()
    fit = parse_fit_names(fit)
    per_vehicle = [[lg] if isinstance(lg, Log) else list(lg) for lg in logs]
    starts = _vehicle_starts(cars, per_vehicle, init)
    nlog = _check_log_layout(per_vehicle)
    options = dict(fit_initial_state=fit_initial_state, fit_offsets=fit_offsets)
    probs = _vehicle_problems(starts, per_vehicle, roads, nlog, fit, options, substeps)
    nv = len(probs)
    nd = len(jax.local_devices())
    nb = -(-nv // nd) * nd
    batch = _stack(probs + [probs[-1]] * (nb - nv))
    u0 = jnp.zeros((nb, probs[0].n_unknowns))
    st = _fleet_solve(u0, batch, int(steps), xtol, ftol)
    seconds = time.perf_counter() - t0
    return [
        _vehicle_result(
            st,
            i,
            probs[i],
            [lg.name for lg in per_vehicle[i]],
            seconds,
            steps,
            z_noise,
            bias_correction,
        )
        for i in range(nv)
    ]


def fit_fleet_distributed(
    cars: QuarterCar | Sequence[QuarterCar],
    logs: Sequence[Log | Sequence[Log]],
    *,
    init=None,
    roads=None,
    names: Sequence[str] | None = None,
    **options,
) -> list[FitResult]:
    """`fit_fleet` with the vehicles shared among the processes of a
    ``jax.distributed`` run (`qcar_jax._distributed.initialize_distributed`): each process fits
    its contiguous block of vehicles (`qcar_jax._distributed.share`) on its own
    devices, and every process returns all the `FitResult` objects, in vehicle
    order (gathered by pickling: for trusted peers). Every process must call it
    with the same arguments (the same logs: each reads all, fits its own); the
    arguments are those of `fit_fleet`, per-vehicle sequences (``cars``, ``init``,
    ``roads``, ``names``) cut to each process's block. With one process this is
    `fit_fleet`."""
    nv = len(logs)
    start, stop, _ = share(nv)
    pick = lambda x: x[start:stop] if isinstance(x, Sequence) and not isinstance(x, str) else x
    if isinstance(cars, QuarterCar) and np.ndim(cars.k1) == 0:
        cars = [cars] * nv
    init = init if isinstance(init, Sequence) and not isinstance(init, str) else [init] * nv
    mine: list = []
    if stop > start:
        mine = fit_fleet(
            pick(list(cars)),
            list(logs)[start:stop],
            init=pick(list(init)),
            roads=None if roads is None else pick(list(roads)),
            names=None if names is None else pick(list(names)),
            **options,
        )
    return gather_objects(mine)
