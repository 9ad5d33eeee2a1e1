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

**After the touchdown** the unilateral wheel is not the bilateral one: it differs by the
response of the car in contact (wheel compliance G(s), `frequency_responses`) to the
tension the bilateral tire exerted in flight, delta = G * (k1 g_u) on [0, T_flight]
(exact for the linearised car: a sum over the four contact poles p_j with residues r_j,
delta(t) = Re sum_j r_j e^{p_j t} int e^{-p_j s} k1 g_u(s) ds once the flight is over).
Later lift-offs are upcrossings of the shifted process: Rice's conditional intensity of an
upcrossing at lag t given the upcrossing (u, eta) at 0 (the Gaussian pair (xi1, xi1') at
t conditioned on (u, eta)), with the conditional mean shifted by (delta, delta') and 0 in
flight, against the same without the shift (the bilateral second-order product density),
integrated over t and over eta (Rayleigh), gives the change Delta in the expected number
of later lift-offs per lift-off (negative: the wheel that flew comes down harder and
lifts off less often one wheel-hop period later). Each lift-off changing the later ones by
Delta, the stationary rate is

    nu_lift = nu_Rice / (1 - Delta)

(Delta ~ -1 % on class D roads; the flight swallowing later upcrossings is part of it).

Checked against simulation (docs/tuning.md; four 1000 s road realisations with located
switches at rtol 1e-9): the tension probability to 0.2 %, the mean flight 0.6 % long, the
lift-off rate 0.6 % high (Rice's alone: 1.7 %), the airborne fraction 1.2 % high (without
the touchdown term: 2.3 %) for the tuned passenger car on class D. Across cars and roads
(docs/tuning.md, "Across cars and roads") the lift-off rate stays within 3.5 %, but the
mean-path flight is 6-15 % short for a linear tire or stiffer damping, so the airborne
fraction is then up to 17 % low. Validate a design by simulation.

Grids: R, R' by Gauss-Legendre in ln f on the band (``nodes``); tau on ``tau_nodes``
uniform steps up to 4 ballistic flight times 2 E[eta] m1/W; h_w in closed form
(`wheel_impulse_response`); the convolution and E[T] by the trapezoidal rule. Delta:
eta on `ETA_NODES` Gauss-Legendre nodes up to 7 sqrt(lambda2); the lag t by the
trapezoidal rule on two uniform segments, `AFTER_NODES[0]` up to 4 / (the wheel-hop
pair's decay rate) and `AFTER_NODES[1]` on from there to 5 / (the slowest pole's decay
rate) more.
Pure, jit/vmap/grad-able in the car and the spectrum.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .._checks import check
from ..model._car import QuarterCar
from ..model._equations import require_equilibrium
from ..model._linear import frequency_responses
from ..model._roads import RoadSpectrum
from ._metrics import edgeworth_level
from ._spectral import ResponseStatistics, compliance_residues, log_nodes, response_statistics

#: the tau grid spans this many ballistic flight times 2 E[eta] m1 / W
TAU_SPAN = 4.0
#: Gauss-Legendre nodes in the lift-off gap velocity eta (on [0, 7 sqrt(lambda2)]) of
#: the touchdown term Delta
ETA_NODES = 24
#: the entry-point check's message where the model's assumptions fail
OUTSIDE_MODEL = (
    "the lift-off model does not apply here: a predicted airborne fraction outside [0, 1) "
    "or a touchdown term outside (-1, 0.5) (e.g. a nearly undamped suspension, c2 -> 0, "
    "whose perturbations never decay); simulate the unilateral tire instead "
    "(simulate with contact='unilateral')"
)
#: trapezoidal nodes of the lag after a lift-off: up to 4 wheel-hop decay times, then
#: 5 decay times of the slowest pole
AFTER_NODES = (400, 200)


class FlightStatistics(eqx.Module):
    """Predicted contact-loss statistics of a unilateral tire on a random road (SI).

    ``airborne_fraction`` [-] = ``liftoff_rate`` [1/s] x ``mean_flight`` [s];
    ``liftoff_rate`` = ``upcrossing_rate / (1 - touchdown_change)``: Rice's upcrossing
    rate of the bilateral tire [1/s] and the change [-] in the expected number of later
    lift-offs per lift-off (the touchdown term); ``tension_probability`` [-]: the
    bilateral P(x1 > 0) (`_metrics.liftoff_probability`, elongation form);
    ``gap_velocity_rms`` sqrt(lambda2) [m/s] (rms of x1'); ``mean_excursion`` [s]: the
    mean-path bilateral excursion (same approximation as ``mean_flight``), to be compared
    with the exact ``tension_probability / upcrossing_rate``.
    """

    airborne_fraction: jnp.ndarray
    liftoff_rate: jnp.ndarray
    upcrossing_rate: jnp.ndarray
    touchdown_change: jnp.ndarray
    mean_flight: jnp.ndarray
    tension_probability: jnp.ndarray
    gap_velocity_rms: jnp.ndarray
    mean_excursion: jnp.ndarray

    @property
    def excursion_ratio(self):
        """Mean-path bilateral excursion / its exact mean P(x1 > 0)/nu (1 if exact)."""
        return self.mean_excursion * self.upcrossing_rate / self.tension_probability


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


def _lag_sums(S, om, t0, h, n: int, block: int = 16):
    """R, R', R'' at the lags t0 + h k, k = 0..n-1, of the autocovariance
    R(t) = sum_j S_j cos(om_j t): by angle addition over t = (t0 + h block m) + h l,
    l < block, so the cosines and sines are taken on n/block + block lags instead of n
    (two matrix products per sum; exact to rounding)."""
    rows = -(-n // block)
    big = om[None, :] * (t0 + h * block * jnp.arange(rows))[:, None]
    small = om[None, :] * (h * jnp.arange(block))[:, None]
    cb, sb, cs, ss = jnp.cos(big), jnp.sin(big), jnp.cos(small), jnp.sin(small)

    def cos_sum(w):
        return ((cb * w) @ cs.T - (sb * w) @ ss.T).reshape(-1)[:n]

    def sin_sum(w):
        return ((sb * w) @ cs.T + (cb * w) @ ss.T).reshape(-1)[:n]

    return cos_sum(S), -sin_sum(S * om), -cos_sum(S * om**2)


def _lags(S, om, t_hop, t_end, n: tuple[int, int]):
    """Trapezoidal nodes and weights on (0, t_end] (``n[0]`` uniform steps up to t_hop,
    ``n[1]`` from there on; the node at 0 is left out: no upcrossing follows at once) and
    R, R', R'' there (`_lag_sums`)."""
    ha, hb = t_hop / n[0], (t_end - t_hop) / n[1]
    t = jnp.concatenate([ha * jnp.arange(1, n[0] + 1), t_hop + hb * jnp.arange(1, n[1] + 1)])
    w = jnp.concatenate([jnp.full(n[0], ha), jnp.full(n[1], hb)])
    w = w.at[n[0] - 1].set(0.5 * (ha + hb)).at[-1].multiply(0.5)
    sums = [
        jnp.concatenate(p)
        for p in zip(
            _lag_sums(S, om, ha, ha, n[0]), _lag_sums(S, om, t_hop + hb, hb, n[1]), strict=True
        )
    ]
    return t, w, *sums


def _touchdown_change(car, kappa, S, om, lam0, lam2, ue, au, bu, dt, eta_nodes, after_nodes):
    """Delta: the change in the expected number of later lift-offs per lift-off, the
    unilateral wheel against the bilateral one (module docstring, "After the
    touchdown"). ``au, bu`` the mean-path flight gap on the tau grid of step ``dt``."""
    n_tau = au.shape[0] - 1
    tau = dt * jnp.arange(n_tau + 1)
    xg, wg = np.polynomial.legendre.leggauss(eta_nodes)
    top = 7.0 * jnp.sqrt(lam2)
    eta = 0.5 * (xg + 1.0) * top
    w_eta = 0.5 * wg * top * eta / lam2 * jnp.exp(-(eta**2) / (2.0 * lam2))
    gap = eta[:, None] * au[None, :] + bu[None, :]
    # the flight on the mean path: until the gap first returns to 0
    down = gap[:, 1:] <= 0
    i_end = jnp.where(jnp.any(down, axis=1), jnp.argmax(down, axis=1) + 1, n_tau)
    t_end = dt * i_end
    force = car.k1 * jnp.where(jnp.arange(n_tau + 1)[None, :] < i_end[:, None], gap, 0.0)
    # delta(t) = Re sum_j r_j e^{p_j t} F_j, F_j = int e^{-p_j s} k1 g_u(s) ds (the flight)
    p, _, r = compliance_residues(car, kappa)
    w_tau = jnp.full(n_tau + 1, dt).at[0].multiply(0.5).at[-1].multiply(0.5)
    F = (force * w_tau) @ jnp.exp(-p[None, :] * tau[:, None])
    # lags: the wheel-hop pair's decay (the pole of largest modulus), then the slowest
    decay = -p.real
    t_hop = jnp.maximum(4.0 / decay[jnp.argmax(jnp.abs(p))], 2.0 * tau[-1])
    t, wt, R, R1, R2 = _lags(S, om, t_hop, t_hop + 5.0 / jnp.min(decay), after_nodes)
    E = jnp.exp(p[None, :] * t[:, None])
    delta, ddelta = ((r * F) @ E.T).real, ((r * p * F) @ E.T).real
    m = ue * R / lam0 - eta[:, None] * R1 / lam2
    md = ue * R1 / lam0 - eta[:, None] * R2 / lam2
    c11 = lam0 - R**2 / lam0 - R1**2 / lam2
    c12 = -R * R1 / lam0 - R1 * R2 / lam2
    c22 = jnp.maximum(lam2 - R1**2 / lam0 - R2**2 / lam2 - c12**2 / c11, 1e-300)

    def intensity(m, md):  # Rice: p(u) E[(xi')^+ | xi = u] under the Gaussian conditional
        mu = md + c12 / c11 * (ue - m)
        sd = jnp.sqrt(c22)
        ey = sd * jax.scipy.stats.norm.pdf(mu / sd) + mu * jax.scipy.special.ndtr(mu / sd)
        return jnp.exp(-((ue - m) ** 2) / (2.0 * c11)) / jnp.sqrt(2.0 * jnp.pi * c11) * ey

    after = jnp.where(t[None, :] < t_end[:, None], 0.0, intensity(m + delta, md + ddelta))
    return w_eta @ ((after - intensity(m, md)) @ wt)


@eqx.filter_jit  # one compiled program per call signature, also when called eagerly
def flight_statistics(
    car: QuarterCar,
    spectrum: RoadSpectrum,
    st: ResponseStatistics | None = None,
    *,
    nonlinear: bool = True,
    nodes: int = 256,
    tau_nodes: int = 200,
    touchdown: bool = True,
) -> FlightStatistics:
    """Lift-off rate, mean flight and airborne fraction of ``car`` with a unilateral tire
    on ``spectrum`` (module docstring; docs/tuning.md). ``st``: the car's
    `response_statistics` if already computed (its mean shift and third cumulant enter
    with ``nonlinear``); the correlation shape R(tau) always comes from the band.
    ``touchdown=False`` leaves out the touchdown term (lift-off rate = Rice's)."""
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
    R, dR, _ = _lag_sums(S, om, 0.0, dt, tau_nodes + 1)
    a = -dR / lam2
    ue = sig * w / wp
    b = ue * (R / lam0 - 1.0)
    conv = car.k1 * _convolution_matrix(car, dt, tau_nodes)
    au, bu = a + conv @ a, b + conv @ b
    flight = _mean_duration(au, bu, lam2, dt)
    excursion = _mean_duration(a, b, lam2, dt)
    tension = jax.scipy.special.ndtr(-w)
    change = jnp.zeros_like(rate)
    if touchdown:
        change = _touchdown_change(
            car, kappa, S, om, lam0, lam2, ue, au, bu, dt, ETA_NODES, AFTER_NODES
        )
    lift = rate / (1.0 - change)
    air = lift * flight
    valid = jnp.isfinite(air) & (air >= 0) & (air < 1) & (change > -1) & (change < 0.5)
    return FlightStatistics(
        airborne_fraction=check(air, ~valid, OUTSIDE_MODEL),
        liftoff_rate=lift,
        upcrossing_rate=rate,
        touchdown_change=change,
        mean_flight=flight,
        tension_probability=tension,
        gap_velocity_rms=jnp.sqrt(lam2),
        mean_excursion=excursion,
    )


def airborne_fraction(car: QuarterCar, spectrum: RoadSpectrum, st=None, **kw):
    """Predicted fraction of time [-] a unilateral tire is off the road on ``spectrum``:
    `flight_statistics` ``.airborne_fraction`` (keywords passed on)."""
    return flight_statistics(car, spectrum, st, **kw).airborne_fraction
