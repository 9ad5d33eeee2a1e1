"""The airborne fraction of a unilateral tire on a random road, from frequency-domain
statistics (no simulation): lift-off rate times mean flight duration.

A real tire cannot pull: the wheel leaves the road when the tire elongation x1 rises
through 0 (xi1 = x1 - x1s through u = -x1s) and flies until the gap x1 closes again. The
fraction of time airborne is

    P_air = nu_lift * E[T_flight].

**Lift-off rate** (Rice's formula). Before a lift-off the unilateral and bilateral
models coincide, so the lift-off rate is the upcrossing rate of xi1 through u. With the
O(mu1) statistics of `_spectral` (mean shift m, third cumulant k3, sigma^2 = var xi1),
the first-order Edgeworth tail P(xi1 > u) = Phi_c(w) with w = v - gamma (v^2 - 1)/6,
v = (u - m)/sigma, gamma = k3/sigma^3 (`_metrics.tension_probability`) is a translation
model: w(xi1) is standard Gaussian. Its upcrossing rate of level w is Rice's, so

    nu_lift = phi(w) w'(v) sqrt(lambda2) / (sqrt(2 pi) sigma),   w' = 1 - gamma v / 3,

lambda2 = var(xi1') = int (2 pi f)^2 S(f) df (S the one-sided PSD of xi1 on the road's
band; xi1' = vb1 - z' carries the road velocity, white on the band, so lambda2 needs the
band's upper edge: there is no unbounded-white form).

**Flight duration** (Slepian model). At an upcrossing at t0 with gap velocity eta = x1'(t0)
(Rayleigh distributed with scale sqrt(lambda2), exactly, for a Gaussian process), the
conditional mean of the *bilateral* gap is

    g_b(tau) = eta a(tau) + b(tau),   a = -R'(tau)/lambda2,   b = u_e (R(tau)/R(0) - 1),

R the autocovariance of xi1 and u_e = sigma w / w' the level of the translation model in
metres (= u for mu1 = 0). The unilateral gap follows from the bilateral one on the same
road exactly: the two wheels differ only by the tire force the bilateral tire exerts in
tension, k1 x1 + mu1 x1^2 pulling down, applied to the car in flight (no tire: wheel and
body on the suspension, a linear system with wheel-displacement impulse response h_w):

    g_u(tau) = g_b(tau) + int_0^tau h_w(tau - s) k1 g_b(s) ds

(mu1 x1^2 is dropped: at mm gaps it is < 1 % of k1 x1). It is linear in eta again,
g_u = eta a_u(tau) + b_u(tau), so the flight on the mean path outlasts tau iff
eta > H(tau) = max_{s <= tau} (-b_u(s)/a_u(s)) (infinite once a_u <= 0), and

    E[T_flight] = int_0^inf P(eta > H(tau)) dtau = int_0^inf exp(-H(tau)^2 / (2 lambda2)) dtau.

The same formula with (a, b) gives the bilateral excursion, whose exact mean is
P(xi1 > u)/nu (`FlightStatistics.excursion_ratio` compares them).

Checked against simulation (docs/tuning.md): the mean flight within the simulation's
standard error, the lift-off rate 3-6 % high: after the first touchdown the unilateral
contact phases are not the bilateral process (upcrossings swallowed by a flight account for
only ~0.4 % of it, by Rice's second-order product density).

Grids: R, R' by Gauss-Legendre in ln f on the band (``nodes``); tau on ``tau_nodes``
uniform steps up to 4 ballistic flight times 2 E[eta] m1/W; h_w in closed form
(`wheel_impulse_response`); the convolution and E[T] by the trapezoidal rule.
Pure, jit/vmap/grad-able in the car and the spectrum.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp

from ..model._car import QuarterCar
from ..model._equations import require_equilibrium
from ..model._linear import frequency_responses
from ..model._roads import RoadSpectrum
from ._metrics import edgeworth_level
from ._spectral import ResponseStatistics, log_nodes, response_statistics

#: the tau grid spans this many ballistic flight times 2 E[eta] m1 / W
TAU_SPAN = 4.0


class FlightStatistics(eqx.Module):
    """Predicted contact-loss statistics of a unilateral tire on a random road (SI).

    ``airborne_fraction`` [-] = ``liftoff_rate`` [1/s] x ``mean_flight`` [s];
    ``tension_probability`` [-]: the bilateral P(x1 > 0) (`_metrics.liftoff_probability`,
    elongation form); ``gap_velocity_rms`` sqrt(lambda2) [m/s] (rms of x1');
    ``mean_excursion`` [s]: the mean-path bilateral excursion (same approximation as
    ``mean_flight``), to be compared with the exact ``tension_probability / liftoff_rate``.
    """

    airborne_fraction: jnp.ndarray
    liftoff_rate: jnp.ndarray
    mean_flight: jnp.ndarray
    tension_probability: jnp.ndarray
    gap_velocity_rms: jnp.ndarray
    mean_excursion: jnp.ndarray

    @property
    def excursion_ratio(self):
        """Mean-path bilateral excursion / its exact mean P(x1 > 0)/nu (1 if exact)."""
        return self.mean_excursion * self.liftoff_rate / self.tension_probability


def _edgeworth_level(st: ResponseStatistics, nonlinear: bool):
    """(w, w', sigma) of the translation model: P(xi1 > u) = Phi_c(w), w' = dw/dv
    (`edgeworth_level` of the elongation; Gaussian about 0 without ``nonlinear``)."""
    sig = jnp.sqrt(st.var_x1)
    if not nonlinear:
        return st.threshold / sig, jnp.ones_like(sig), sig
    return *edgeworth_level(st.threshold, sig, st.mean_x1, st.cum3_x1), sig


def wheel_impulse_response(car: QuarterCar, tau):
    """Wheel displacement [m/(N s)] at lag ``tau`` >= 0 [s] after a unit impulse on the
    wheel of the car in flight (no tire: wheel and body on the suspension), exactly:
    the centre of mass drifts at 1/M, the suspension deflection r = x2 - xb1 rings as a
    damped oscillator of the reduced mass mu = m1 m2 / M from r'(0) = -1/m1, so

        h_w = tau / M + (m2 / (M m1)) exp(-c2 tau / (2 mu)) sin(wd tau) / wd,

    wd = sqrt(k2/mu - (c2/(2 mu))^2) (imaginary when overdamped: sinh, same formula)."""
    m1, m2, k2, c2 = car.m1, car.m2, car.k2, car.c2
    M = m1 + m2
    mu = m1 * m2 / M
    zw = c2 / (2 * mu)
    wd = jnp.sqrt((k2 / mu - zw**2).astype(complex))
    wd = jnp.where(jnp.abs(wd) > 1e-9 * jnp.sqrt(k2 / mu), wd, 1e-9 * jnp.sqrt(k2 / mu))
    ring = (jnp.sin(wd * tau) / wd).real
    return tau / M + m2 / (M * m1) * jnp.exp(-zw * tau) * ring


def _mean_duration(a, b, lam2, dt):
    """int_0^inf exp(-H^2/(2 lam2)) dtau, H the running max of -b/a (inf where a <= 0)."""
    pos = a > 0
    h = jnp.where(pos, -b / jnp.where(pos, a, 1.0), jnp.inf)
    h = jnp.maximum(h.at[0].set(0.0), 0.0)
    surv = jnp.exp(-(jax.lax.cummax(h) ** 2) / (2.0 * lam2))
    return 0.5 * jnp.sum(surv[1:] + surv[:-1]) * dt


def _convolution_matrix(car: QuarterCar, dt, n: int):
    """Trapezoidal matrix of (h_w * f)(tau_i) = int_0^tau_i h_w(tau_i - s) f(s) ds on the
    grid tau_i = i dt, i = 0..n."""
    i = jnp.arange(n + 1)
    lag = (i[:, None] - i[None, :]).astype(float)
    T = jnp.where(lag >= 0, wheel_impulse_response(car, dt * jnp.maximum(lag, 0.0)), 0.0) * dt
    return T.at[:, 0].multiply(0.5).at[i, i].multiply(0.5)


def flight_statistics(
    car: QuarterCar,
    spectrum: RoadSpectrum,
    st: ResponseStatistics | None = None,
    *,
    nonlinear: bool = True,
    nodes: int = 256,
    tau_nodes: int = 200,
) -> FlightStatistics:
    """Lift-off rate, mean flight and airborne fraction of ``car`` with a unilateral tire
    on ``spectrum`` (module docstring; docs/tuning.md). ``st``: the car's
    `response_statistics` if already computed (its mean shift and third cumulant enter
    with ``nonlinear``); the correlation shape R(tau) always comes from the band."""
    kappa = require_equilibrium(car)[2]  # the entry-point check
    if st is None:
        st = response_statistics(car, spectrum, nonlinear=nonlinear, wk=False)
    w, wp, sig = _edgeworth_level(st, nonlinear)
    W = spectrum.white_velocity_intensity()
    fa, fb = spectrum.band_hz()
    f, wq = log_nodes(fa, fb, nodes)
    om = 2 * jnp.pi * f
    S = 2 * W * jnp.abs(frequency_responses(car, 1j * om, kappa)[2]) ** 2 * wq
    lam0, lam2 = jnp.sum(S), jnp.sum(S * om**2)
    rate = jnp.exp(-0.5 * w**2) * wp * jnp.sqrt(lam2) / (2 * jnp.pi * sig)
    # tau grid: TAU_SPAN ballistic flights 2 E[eta] / (W/m1), E[eta] = sqrt(pi lam2 / 2)
    tau_max = TAU_SPAN * 2.0 * jnp.sqrt(jnp.pi * lam2 / 2.0) * car.m1 / car.weight
    dt = tau_max / tau_nodes
    tau = dt * jnp.arange(tau_nodes + 1)
    ph = om[None, :] * tau[:, None]
    R = jnp.sum(S * jnp.cos(ph), axis=1)
    dR = -jnp.sum(S * om * jnp.sin(ph), axis=1)
    a = -dR / lam2
    b = (sig * w / wp) * (R / lam0 - 1.0)
    conv = car.k1 * _convolution_matrix(car, dt, tau_nodes)
    flight = _mean_duration(a + conv @ a, b + conv @ b, lam2, dt)
    excursion = _mean_duration(a, b, lam2, dt)
    tension = jax.scipy.special.ndtr(-w)
    return FlightStatistics(
        airborne_fraction=rate * flight,
        liftoff_rate=rate,
        mean_flight=flight,
        tension_probability=tension,
        gap_velocity_rms=jnp.sqrt(lam2),
        mean_excursion=excursion,
    )


def airborne_fraction(car: QuarterCar, spectrum: RoadSpectrum, st=None, **kw):
    """Predicted fraction of time [-] a unilateral tire is off the road on ``spectrum``:
    `flight_statistics` ``.airborne_fraction`` (keywords passed on)."""
    return flight_statistics(car, spectrum, st, **kw).airborne_fraction
