"""Ride metrics on a random road: comfort, working space, road holding, lift-off risk.

Six metrics (SI units, names fixed by docs/formats.md):

- ``rms_a2`` [m/s^2]: RMS sprung-mass (body) acceleration x2''.
- ``rms_a2_wk`` [m/s^2]: the same, ISO 2631-1 Wk weighted (`_weighting`).
- ``rms_travel`` [m]: RMS suspension working space, xb2 - xb1 from static equilibrium.
- ``rms_tire_load`` [N]: RMS dynamic tire load, tire force minus (m1+m2) g.
- ``rms_tire_load_rel`` [-]: the same divided by the static load (m1+m2) g.
- ``tension_fraction`` [-]: fraction of time the tire is in tension, x1 > 0 (it
  would lift off): the dynamic tire load exceeds the static load in unloading. (The
  airborne fraction of a unilateral tire, somewhat larger, is in `_liftoff`.)

Frequency domain (`road_metrics`): from `response_statistics`. RMS values are
the linear ones about the true equilibrium (their first nonlinear correction,
O(mu1), vanishes exactly; see `_spectral`). The tension probability uses the
second-order Volterra mean shift m and third cumulant k3 of the tire elongation
xi1, sigma its linear standard deviation and u = (-x1s - m)/sigma:

    P(xi1 > -x1s) = Phi_c(u - gamma (u^2 - 1)/6),   gamma = k3 / sigma^3

(first-order Edgeworth tail, written as a shift of the argument so that it
stays in [0, 1]; for mu1 = 0 it is the Gaussian tail Phi_c(|x1s|/sigma)).

Exact white-noise results for the linear car (`white_noise_metrics`), road
velocity white with two-sided intensity W (E[z'(t) z'(t+tau)] = W delta(tau)),
M = m1 + m2, k1 -> kappa for a nonlinear tire:

    sigma^2(x2'')    = W [c2^2 k1 + k2^2 M] / (2 c2 m2^2)
    sigma^2(travel)  = W M / (2 c2)
    sigma^2(F_tire)  = W [k1^2 m1 m2^2 + k1 (M^2 c2^2 - 2 M k2 m1 m2) + M^3 k2^2] / (2 c2 m2^2)

(the last derived from the fourth-order spectral integral I4; checked against
the Lyapunov solution in the tests).

Time domain (`simulated_metrics`): a Diffrax simulation of a road realisation,
metrics from the samples after a transient, with batch-means standard errors.
"""

from __future__ import annotations

import equinox as eqx
import jax.numpy as jnp
import numpy as np
from jax.scipy.special import ndtr

from .._arrays import as_float_array
from .._errors import QcarInputError
from ..model._car import QuarterCar
from ..model._equations import require_equilibrium
from ..model._roads import RoadSpectrum
from ._spectral import ResponseStatistics, response_statistics
from ._weighting import wk_filter_samples

METRIC_NAMES = (
    "rms_a2",
    "rms_a2_wk",
    "rms_travel",
    "rms_tire_load",
    "rms_tire_load_rel",
    "tension_fraction",
)


class Metrics(eqx.Module):
    """The six ride metrics (see module docstring for definitions and units)."""

    rms_a2: jnp.ndarray
    rms_a2_wk: jnp.ndarray
    rms_travel: jnp.ndarray
    rms_tire_load: jnp.ndarray
    rms_tire_load_rel: jnp.ndarray
    tension_fraction: jnp.ndarray

    def to_dict(self) -> dict[str, float]:
        """{name: float} (unbatched)."""
        return {k: float(np.asarray(getattr(self, k))) for k in METRIC_NAMES}

    def __getitem__(self, name: str):
        if name not in METRIC_NAMES:
            raise KeyError(name)
        return getattr(self, name)


def edgeworth_level(threshold, sigma, mean=0.0, cum3=0.0):
    """(w, dw/du) of the first-order Edgeworth tail P(X > threshold) = Phi_c(w) for X with
    mean, std ``sigma`` and third cumulant ``cum3``: w = u - gamma (u^2-1)/6,
    u = (threshold - mean)/sigma, gamma = cum3 / sigma^3."""
    u = (threshold - mean) / sigma
    gamma = cum3 / sigma**3
    return u - gamma * (u**2 - 1.0) / 6.0, 1.0 - gamma * u / 3.0


def tension_probability(threshold, sigma, mean=0.0, cum3=0.0):
    """P(X > threshold) for X with mean, std ``sigma`` and third cumulant ``cum3``:
    first-order Edgeworth tail Phi_c(w) (`edgeworth_level`)."""
    return ndtr(-edgeworth_level(threshold, sigma, mean, cum3)[0])


#: the variables `liftoff_probability` can take the tail in
LIFTOFF_VARIABLES = ("elongation", "load")


def liftoff_probability(
    st: ResponseStatistics, *, nonlinear: bool = True, variable: str = "elongation"
):
    """Probability that the tire loses contact, P(F_dyn < -W) [-], on a random road.

    F_dyn = F_t - W = -(kappa xi1 + mu1 xi1^2) is the dynamic tire load (W = (m1+m2) g):
    contact is lost when it unloads the tire fully, the same event as x1 > 0, i.e.
    xi1 > -x1s. To first order in mu1 (second-order Volterra, `_spectral`) the tail is the
    first-order Edgeworth form of `tension_probability`, taken in ``variable``:

    - ``"elongation"`` (default): in xi1, with its mean shift -mu1 sigma^2/kappa and third
      cumulant k3 (the ``tension_fraction`` metric's formula);
    - ``"load"``: in the unloading -F_dyn: mean 0 exactly, standard deviation kappa sigma
      (its O(mu1) correction vanishes), third cumulant kappa^3 k3 + 6 mu1 kappa^2 sigma^4
      (the second term: the quadratic tire law acting on the Gaussian xi1).

    The two agree to O(mu1^2). Checked against the *bilateral* simulation (docs/tuning.md):
    on a class D road at a few per cent the elongation form is within the simulation's
    standard error, the load form ~10 % high and the Gaussian (``nonlinear=False``) ~20 %
    low. A unilateral tire is airborne ~9 % longer than this (nothing pulls the wheel back
    in flight): its airborne fraction, the road-holding constraint of `tune`
    (``max_liftoff_probability``), is `_liftoff.airborne_fraction`, built on this tail.
    """
    if variable not in LIFTOFF_VARIABLES:
        raise QcarInputError(f"unknown variable {variable!r}; use elongation or load")
    sig = jnp.sqrt(st.var_x1)
    if not nonlinear:
        return tension_probability(st.threshold, sig)
    if variable == "elongation":
        return tension_probability(st.threshold, sig, st.mean_x1, st.cum3_x1)
    k3 = st.kappa**3 * st.cum3_x1 + 6.0 * st.mu1 * st.kappa**2 * st.var_x1**2
    return tension_probability(st.static_load, st.kappa * sig, 0.0, k3)


def metrics_from_statistics(st: ResponseStatistics) -> Metrics:
    """`Metrics` from `ResponseStatistics` (see module docstring)."""
    sig = jnp.sqrt(st.var_x1)
    load = st.kappa * sig
    return Metrics(
        rms_a2=jnp.sqrt(st.var_a2),
        rms_a2_wk=jnp.sqrt(st.var_a2_wk),
        rms_travel=jnp.sqrt(st.var_travel),
        rms_tire_load=load,
        rms_tire_load_rel=load / st.static_load,
        tension_fraction=tension_probability(st.threshold, sig, st.mean_x1, st.cum3_x1),
    )


@eqx.filter_jit
def road_metrics(
    car: QuarterCar,
    spectrum: RoadSpectrum,
    *,
    method: str = "band",
    nonlinear: bool = True,
    wk: bool = True,
    nodes: int = 256,
    skew_nodes: int = 128,
) -> Metrics:
    """Frequency-domain ride metrics of ``car`` on ``spectrum``.

    ``method="band"``: the ISO band by quadrature; ``"white"``: unbounded white
    road velocity, exact (Lyapunov). ``nonlinear``: second-order (mu1) mean shift
    and skewness in the tension fraction. ``wk=False`` skips the Wk-weighted
    acceleration (NaN). Pure, jit/vmap/grad-able in ``car`` and ``spectrum``; jitted
    (one compiled program per set of options: an eager call would compile each of its
    ~160 operations on its own, ~5 s).
    """
    return metrics_from_statistics(
        response_statistics(
            car,
            spectrum,
            method=method,
            nonlinear=nonlinear,
            wk=wk,
            nodes=nodes,
            skew_nodes=skew_nodes,
        )
    )


def white_noise_metrics(car: QuarterCar, intensity) -> Metrics:
    """Closed-form metrics of the *linearised* car (tangent stiffness kappa for k1)
    under white road velocity of two-sided intensity ``intensity`` W [m^2/s].

    ``rms_a2_wk`` is NaN (no closed form); the tension fraction is the Gaussian
    tail Phi_c(|x1s| / sigma_xi1)."""
    x1s, _, kap = require_equilibrium(car)  # the entry-point check
    m1, m2, k2, c2 = car.m1, car.m2, car.k2, car.c2
    M = m1 + m2
    W = as_float_array(intensity)
    var_a = W * (c2**2 * kap + k2**2 * M) / (2 * c2 * m2**2)
    var_d = W * M / (2 * c2)
    var_f = (
        W
        * (kap**2 * m1 * m2**2 + kap * (M**2 * c2**2 - 2 * M * k2 * m1 * m2) + M**3 * k2**2)
        / (2 * c2 * m2**2)
    )
    load = jnp.sqrt(var_f)
    return Metrics(
        rms_a2=jnp.sqrt(var_a),
        rms_a2_wk=jnp.full_like(var_a, jnp.nan),
        rms_travel=jnp.sqrt(var_d),
        rms_tire_load=load,
        rms_tire_load_rel=load / car.weight,
        tension_fraction=ndtr(x1s * kap / load),
    )


def static_sag(car: QuarterCar):
    """Static deflection of the suspension spring, m2 g / k2 [m]: how far the body
    sinks on its spring from the spring's free length under its own weight. The same
    as g / omega_b^2 with omega_b = sqrt(k2/m2) the body-on-spring bounce frequency, so
    a limit on it is a lower limit on that frequency (0.25 m: 1.0 Hz)."""
    return car.m2 * car.g / car.k2


def comfort_optimal_damping(car: QuarterCar):
    """c2 minimising RMS body acceleration for white road velocity at fixed k2
    (linear car): c2* = k2 sqrt((m1 + m2)/kappa) [N s/m]."""
    kap = require_equilibrium(car)[2]
    return car.k2 * jnp.sqrt((car.m1 + car.m2) / kap)


# ---------------------------------------------------------------------------
# time domain
# ---------------------------------------------------------------------------


def metrics_from_samples(
    car: QuarterCar, a2, travel, tire_force, x1, dt, *, skip: int = 0, batches: int = 10
):
    """Metrics (and batch-means standard errors) from uniformly sampled channels.

    ``a2`` body acceleration [m/s^2], ``travel`` working space [m], ``tire_force``
    total tire load [N], ``x1`` tire elongation [m], sample interval ``dt`` [s].
    The first ``skip`` samples are a transient: dropped after the Wk filter (so
    the FFT filter's wrap-around falls inside them). The rest is cut into
    ``batches`` equal batches; the standard error of a mean square is the spread
    of the batch mean squares / sqrt(batches), propagated to the RMS as
    se / (2 rms). Returns ``(Metrics, Metrics)``: estimates and standard errors.
    """
    a2 = np.asarray(a2, dtype=float)
    awk = np.asarray(wk_filter_samples(a2, dt))
    W = float(np.asarray(car.weight))
    chans = {
        "rms_a2": a2,
        "rms_a2_wk": awk,
        "rms_travel": np.asarray(travel, dtype=float),
        "rms_tire_load": np.asarray(tire_force, dtype=float) - W,
    }
    n = (len(a2) - skip) // batches
    if n < 2:
        raise QcarInputError(
            f"record too short for {batches} batches after the transient ({len(a2) - skip} samples)"
        )
    est, se = {}, {}
    for k, v in chans.items():
        v = v[skip : skip + n * batches]
        ms = np.mean(v**2)
        bm = np.mean((v**2).reshape(batches, n), axis=1)
        est[k] = np.sqrt(ms)
        se[k] = np.std(bm, ddof=1) / np.sqrt(batches) / (2 * np.sqrt(ms))
    est["rms_tire_load_rel"] = est["rms_tire_load"] / W
    se["rms_tire_load_rel"] = se["rms_tire_load"] / W
    ten = (np.asarray(x1, dtype=float)[skip : skip + n * batches] > 0).astype(float)
    est["tension_fraction"] = ten.mean()
    se["tension_fraction"] = np.std(ten.reshape(batches, n).mean(axis=1), ddof=1) / np.sqrt(batches)
    return Metrics(**{k: jnp.asarray(est[k]) for k in METRIC_NAMES}), Metrics(
        **{k: jnp.asarray(se[k]) for k in METRIC_NAMES}
    )


def simulated_metrics(
    car: QuarterCar,
    road,
    t1: float,
    *,
    dt: float = 2e-3,
    t_transient: float = 5.0,
    batches: int = 10,
    rtol: float = 1e-6,
    atol: float = 1e-9,
    max_steps: int = 2**20,
):
    """Metrics of a Diffrax simulation (`qcar_jax.simulate`) of ``road`` up to ``t1`` [s].

    Starts at rest in static equilibrium; the first ``t_transient`` seconds are
    discarded; batch-means standard errors over ``batches`` batches (choose
    batches longer than the response's correlation time, and for a sum of
    sinusoids longer than 1/(line spacing) for honest errors). Returns
    ``(Metrics, Metrics, Simulation)``. Raises `QcarInputError` if the tire
    escapes its potential well or the solver fails.
    """
    if not (t1 > t_transient >= 0):
        raise QcarInputError(f"need t1 = {t1} > t_transient = {t_transient} >= 0")
    import diffrax

    from ..transient._simulate import simulate  # Diffrax, loaded on first use

    sim = simulate(car, road, t1, dt=dt, rtol=rtol, atol=atol, max_steps=max_steps, throw=False)
    if bool(sim.escaped):
        raise QcarInputError(
            f"the tire escaped its potential well at t = {float(sim.t_escape):.4g} s in the "
            "validation simulation: the road is too rough for this tire (mu1)"
        )
    if not bool(sim.ok):
        raise QcarInputError(f"validation simulation failed: {diffrax.RESULTS[sim.result]}")
    skip = int(round(t_transient / dt))
    est, se = metrics_from_samples(
        car,
        sim.a2,
        sim.suspension_deflection,
        sim.tire_force,
        sim.x1,
        dt,
        skip=skip,
        batches=batches,
    )
    return est, se, sim
