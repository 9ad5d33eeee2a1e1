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

**Flight duration** (Slepian model, first crossing). What decides a flight is the car
near x1 = 0, where the tire's tangent stiffness is k1 (stiffer than kappa at the
equilibrium for mu1 > 0). So the flight is computed on the car linearised at lift-off:
xi1 Gaussian with the PSD of tire stiffness k1 on the band (autocovariance R, lambda0 =
R(0), lambda2 = -R''(0)) at the level u_L = sqrt(lambda0) w (the Gaussian level with the
tension probability Phi_c(w) above; u_L = u for mu1 = 0). At an upcrossing with gap
velocity eta (Rayleigh, scale sqrt(lambda2)), the bilateral gap g_b = xi1 - u_L is
Gaussian with mean eta a + b, a = -R'/lambda2, b = u_L (R/lambda0 - 1), and covariance
C(s, t) = R(s - t) - R(s) R(t)/lambda0 - R'(s) R'(t)/lambda2. The unilateral gap
follows from the bilateral one on the same road exactly: the two wheels differ only by
the force the bilateral tire exerts in tension, k1 x1 pulling down, applied to the car in
flight (no tire: wheel and body on the suspension, a linear system with the
wheel-displacement impulse response h_w):

    g_u(tau) = g_b(tau) + int_0^tau h_w(tau - s) k1 g_b(s) ds,

Gaussian again, with its mean and covariance (and those of g_u') by the trapezoidal
convolution matrices. The flight ends at the first downcrossing of g_u through 0:
P(T > tau | eta) = max(0, 1 - int_0^tau nu_d(s | eta) ds) with nu_d Rice's downcrossing
intensity of the conditioned Gaussian g_u (the first-crossing approximation), and

    E[T_flight] = int_0^inf E_eta[P(T > tau | eta)] dtau.

The same with g_b gives the bilateral excursion, whose exact mean is P(xi1 > u)/nu
(`FlightStatistics.excursion_ratio` compares them: within 1 % on class D, where the
conditional mean path alone is 10 % short).

**After the touchdown** the unilateral wheel is not the bilateral one: it differs by the
response of the car in contact (wheel compliance G(s), `frequency_responses`) to the
tension the bilateral tire exerted in flight. On the car linearised at lift-off, the
mean tension of the flights still airborne at tau is k1 E[g_u | g_u > 0] S(tau | eta)
(the Gaussian's conditional mean above 0), and its causal response is a sum over the
four contact poles p_j with residues r_j,
delta(t) = Re sum_j r_j e^{p_j t} int_0^t e^{-p_j s} k1 E[g_u | g_u > 0] S ds.
Later lift-offs are upcrossings of the shifted process: Rice's conditional intensity of an
upcrossing at lag t given the upcrossing (u, eta) at 0 (the Gaussian pair (xi1, xi1') at
t conditioned on (u, eta)), with the conditional mean shifted by (delta, delta'),
counted only once the wheel is down (weight 1 - S(t | eta)), against the same
without the shift (the bilateral second-order product density), integrated over t (the
wheel-hop ring-down) and over eta (Rayleigh), gives the change Delta in the expected number
of later lift-offs per lift-off (negative: the wheel that flew comes down harder and
lifts off less often one wheel-hop period later). Each lift-off changing the later ones by
Delta, the stationary rate is

    nu_lift = nu_Rice / (1 - Delta)

(Delta ~ -3 % on class D roads; the flight swallowing later upcrossings is part of it).
Two earlier forms fell short: delta from the conditional mean path of the car
linearised at equilibrium, cut at that path's end, gave Delta about half the simulated
one on class D. Integrating the lags over the slowest pole's decay as well made the
mean-field delta unstable for stiff, lightly damped suspensions. For the very lightest
damping (body-mode damping ratio below about 0.04, e.g. k2 >= 7.5e4 N/m with c2 <= 400
N s/m on the passenger car, class D at 20 m/s) Delta still falls below -1, and the
entry-point check says the model does not apply.

Checked against simulation (docs/tuning.md, "Across cars and roads": seven cars and
roads, eight 255 s road realisations each, located switches at rtol 1e-9): the airborne
fraction within 3.2 % (within 0.4 % on class D at c2 = 778 N s/m), the mean flight
within 2.2 %, the lift-off rate within 4 % (ISO D and E, mu1 from 0 to the preset's, c2
778 and 1500 N s/m). At twice the preset's mu1 the first-order tension probability
itself is 36 % high.

Grids: R, R' by Gauss-Legendre in ln f on the band (``nodes``); tau on ``tau_nodes``
uniform steps up to 4 ballistic flight times 2 E[eta] m1/W; h_w in closed form
(`wheel_impulse_response`, `wheel_impulse_velocity`); the convolutions, the crossing
intensity's integral and E[T] by the trapezoidal rule (tuned design: 400 steps move the
airborne fraction by +0.06 %, 800 by -0.2 %); eta on `ETA_NODES` Gauss-Legendre nodes up to
7 sqrt(lambda2), in the flight and in Delta; the lag t of Delta by the
trapezoidal rule on two uniform segments, `AFTER_NODES[0]` up to 4 / (the wheel-hop
pair's decay rate) (at least two tau spans) and `AFTER_NODES[1]` on from there to 2 / (that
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
#: 2 more
AFTER_NODES = (400, 200)


class FlightStatistics(eqx.Module):
    """Predicted contact-loss statistics of a unilateral tire on a random road (SI).

    ``airborne_fraction`` [-] = ``liftoff_rate`` [1/s] x ``mean_flight`` [s];
    ``liftoff_rate`` = ``upcrossing_rate / (1 - touchdown_change)``: Rice's upcrossing
    rate of the bilateral tire [1/s] and the change [-] in the expected number of later
    lift-offs per lift-off (the touchdown term); ``tension_probability`` [-]: the
    bilateral P(x1 > 0) (`_metrics.liftoff_probability`, elongation form);
    ``gap_velocity_rms`` sqrt(lambda2) [m/s] (rms of x1' of the car linearised at
    lift-off); ``mean_flight`` [s] the first-crossing flight of that car;
    ``mean_excursion`` [s]: its bilateral excursion (same approximation), to be compared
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
        """First-crossing bilateral excursion / its exact mean P(x1 > 0)/nu (1 if exact)."""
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
    M, amp, zw, wd = _flight_oscillator(car)
    return tau / M + amp * jnp.exp(-zw * tau) * (jnp.sin(wd * tau) / wd).real


def wheel_impulse_velocity(car: QuarterCar, tau):
    """d/dtau of `wheel_impulse_response` [m/(N s^2)] (1/m1 at tau = 0), exactly."""
    M, amp, zw, wd = _flight_oscillator(car)
    ring = (jnp.cos(wd * tau) - zw * jnp.sin(wd * tau) / wd).real
    return 1.0 / M + amp * jnp.exp(-zw * tau) * ring


def _flight_oscillator(car: QuarterCar):
    """(M, m2 / (M m1), c2 / (2 mu), wd) of `wheel_impulse_response` (wd complex, kept off
    0 at critical damping)."""
    m1, m2, k2, c2 = car.m1, car.m2, car.k2, car.c2
    M = m1 + m2
    mu = m1 * m2 / M
    zw = c2 / (2 * mu)
    wd = jnp.sqrt((k2 / mu - zw**2).astype(complex))
    wd = jnp.where(jnp.abs(wd) > 1e-9 * jnp.sqrt(k2 / mu), wd, 1e-9 * jnp.sqrt(k2 / mu))
    return M, m2 / (M * m1), zw, wd


def _convolution_matrix(car: QuarterCar, dt, n: int, kernel=wheel_impulse_response):
    """Trapezoidal matrix of (h * f)(tau_i) = int_0^tau_i h(tau_i - s) f(s) ds on the
    grid tau_i = i dt, i = 0..n (h = ``kernel``, the wheel impulse response)."""
    i = jnp.arange(n + 1)
    lag = (i[:, None] - i[None, :]).astype(float)
    T = jnp.where(lag >= 0, kernel(car, dt * jnp.maximum(lag, 0.0)), 0.0) * dt
    return T.at[:, 0].multiply(0.5).at[i, i].multiply(0.5)


def _toeplitz(v, odd: bool):
    """M[i, j] = f(tau_i - tau_j) from v[k] = f(k dt), f even (or odd with ``odd``)."""
    n = v.shape[0]
    k = jnp.arange(n)[:, None] - jnp.arange(n)[None, :]
    m = v[jnp.abs(k)]
    return jnp.where(k < 0, -m, m) if odd else m


def _first_crossing(lags, lam0, lam2, ue, eta, A, B1, dt):
    """Survival S(tau | eta) (len(eta), n + 1) and mean and sd of the gap Y = A g_b on
    the tau grid (sd 0 where the conditioning still pins it), from Rice's downcrossing
    intensity of the Gaussian Y conditioned on the lift-off (xi1 = ue, xi1' = eta) at 0:
    S = max(0, 1 - its integral) (the first-crossing approximation). ``lags`` = (R, R',
    R'') at k dt; ``A``, ``B1``: Y = A g_b, Y' = g_b' + B1 g_b (both None: the
    bilateral gap itself, A = I, B1 = 0, without the matrix products)."""
    R, R1, R2 = lags
    C = _toeplitz(R, False) - jnp.outer(R, R) / lam0 - jnp.outer(R1, R1) / lam2
    Cd = _toeplitz(R1, True) - jnp.outer(R1, R) / lam0 - jnp.outer(R2, R1) / lam2
    Cdd = -_toeplitz(R2, False) - jnp.outer(R1, R1) / lam0 - jnp.outer(R2, R2) / lam2
    a, b = -R1 / lam2, ue * (R / lam0 - 1.0)
    ad, bd = -R2 / lam2, ue * R1 / lam0
    if A is None:
        vY, cYd, vd = jnp.diag(C), jnp.diag(Cd), jnp.diag(Cdd)
        mean, dmean = (a, b), (ad, bd)
    else:
        AC, BC = A @ C, B1 @ C
        vY = jnp.sum(AC * A, axis=1)
        cYd = jnp.sum(A * Cd, axis=1) + jnp.sum(AC * B1, axis=1)
        vd = jnp.diag(Cdd) + 2.0 * jnp.sum(B1 * Cd, axis=1) + jnp.sum(BC * B1, axis=1)
        mean, dmean = (A @ a, A @ b), (ad + B1 @ a, bd + B1 @ b)
    # where the gap is still pinned by the conditioning (tau -> 0, and rounding), no
    # crossing; the safe values keep the gradients finite there
    ok = vY > 1e-20 * lam0
    vY = jnp.where(ok, vY, lam0)
    vc = vd - cYd**2 / vY
    ok_c = ok & (vc > 1e-20 * lam2)
    m = eta[:, None] * mean[0] + mean[1]
    md = eta[:, None] * dmean[0] + dmean[1]
    sY = jnp.sqrt(vY)
    sc = jnp.sqrt(jnp.where(ok_c, vc, lam2))
    mu = md - cYd / vY * m
    down = sc * jax.scipy.stats.norm.pdf(mu / sc) - mu * jax.scipy.special.ndtr(-mu / sc)
    nu = jax.scipy.stats.norm.pdf(m / sY) / sY * down
    nu = jnp.where(ok_c, nu, 0.0).at[:, 0].set(0.0)  # none at the lift-off itself
    return jnp.maximum(0.0, 1.0 - _cumulative_trapezoid(nu, dt)), m, jnp.where(ok, sY, 0.0)


def _cumulative_trapezoid(y, dt):
    """int_0^tau_k y along axis 1 (step ``dt``) by the trapezoidal rule, 0 at k = 0."""
    steps = jnp.cumsum(0.5 * (y[:, 1:] + y[:, :-1]) * dt, axis=1)
    return jnp.concatenate([jnp.zeros_like(y[:, :1]), steps], axis=1)


def _duration(surv, w_eta, dt):
    """E[T] = sum_eta w_eta int S(tau | eta) dtau (trapezoidal)."""
    return w_eta @ (0.5 * jnp.sum(surv[:, 1:] + surv[:, :-1], axis=1) * dt)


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


def _touchdown_change(car, kappa, S, om, lam0, lam2, ue, force, surv, eta, w_eta, dt, after):
    """Delta: the change in the expected number of later lift-offs per lift-off, the
    unilateral wheel against the bilateral one (module docstring, "After the
    touchdown"), for the car of tire stiffness ``kappa`` (PSD x weights ``S`` at ``om``,
    level ``ue``). ``force`` (len(eta), n + 1): the mean tension of the flights still
    airborne on the tau grid of step ``dt``; ``surv`` their survival there; ``after``
    the lag nodes (`AFTER_NODES`)."""
    n_tau = force.shape[1] - 1
    tau = dt * jnp.arange(n_tau + 1)
    p, _, r = compliance_residues(car, kappa)
    # delta(t) = Re sum_j r_j e^{p_j t} F_j(t), F_j(t) = int_0^t e^{-p_j s} force(s) ds:
    # the causal response of the car in contact (G's residues r_j at its poles p_j)
    cum = _cumulative_trapezoid(
        force[:, :, None] * jnp.exp(-p[None, None, :] * tau[None, :, None]), dt
    )
    # lags: the wheel-hop ring-down (the decay of the pole of largest modulus)
    hop = -p.real[jnp.argmax(jnp.abs(p))]
    t_hop = jnp.maximum(4.0 / hop, 2.0 * tau[-1])
    t, wt, R, R1, R2 = _lags(S, om, t_hop, t_hop + 2.0 / hop, after)

    def at_lags(c):  # F_j(t) by linear interpolation (constant once the flights are over)
        return jnp.interp(t, tau, c.real) + 1j * jnp.interp(t, tau, c.imag)

    Ft = jax.vmap(jax.vmap(at_lags, in_axes=1, out_axes=1))(cum)  # (eta, lags, poles)
    E = jnp.exp(p[None, :] * t[:, None])
    delta = jnp.einsum("j,etj,tj->et", r, Ft, E).real
    ddelta = jnp.einsum("j,etj,tj->et", r * p, Ft, E).real  # sum_j r_j = 0: no force term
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

    # later lift-offs only once the wheel is down: weight 1 - S(t | eta)
    landed = 1.0 - jax.vmap(lambda sv: jnp.interp(t, tau, sv))(surv)  # held after tau_n
    return w_eta @ ((landed * intensity(m + delta, md + ddelta) - intensity(m, md)) @ wt)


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
    the tension probability and the lift-off rate with ``nonlinear``); the flight and the
    touchdown term come from the car linearised at lift-off (tire stiffness k1).
    ``touchdown=False`` leaves out the touchdown term (lift-off rate = Rice's)."""
    kappa = require_equilibrium(car)[2]  # the entry-point check
    if st is None:
        st = response_statistics(car, spectrum, nonlinear=nonlinear, wk=False)
    w, wp, sig = _edgeworth_level(st, nonlinear)
    W = spectrum.white_velocity_intensity()
    fa, fb = spectrum.band_hz()
    f, wq = log_nodes(fa, fb, nodes)
    om = 2 * jnp.pi * f

    def psd(k):  # one-sided PSD of xi1 x quadrature weights, tire stiffness k
        return 2 * W * jnp.abs(frequency_responses(car, 1j * om, k)[2]) ** 2 * wq

    # Rice's rate of the translation model (the car linearised at equilibrium)
    S_eq = psd(kappa)
    rate = jnp.exp(-0.5 * w**2) * wp * jnp.sqrt(jnp.sum(S_eq * om**2)) / (2 * jnp.pi * sig)
    # the car linearised at lift-off (x1 = 0: tire stiffness k1), Gaussian at level w
    kl = car.k1 * jnp.ones_like(kappa)
    S = psd(kl)
    lam0, lam2 = jnp.sum(S), jnp.sum(S * om**2)
    ue = jnp.sqrt(lam0) * w
    # tau grid: TAU_SPAN ballistic flights 2 E[eta] / (W/m1), E[eta] = sqrt(pi lam2 / 2)
    tau_max = TAU_SPAN * 2.0 * jnp.sqrt(jnp.pi * lam2 / 2.0) * car.m1 / car.weight
    dt = tau_max / tau_nodes
    lags = _lag_sums(S, om, 0.0, dt, tau_nodes + 1)
    xg, wg = np.polynomial.legendre.leggauss(ETA_NODES)
    top = 7.0 * jnp.sqrt(lam2)
    eta = 0.5 * (xg + 1.0) * top
    w_eta = 0.5 * wg * top * eta / lam2 * jnp.exp(-(eta**2) / (2.0 * lam2))
    # the unilateral gap g_u = g_b + h_w * (k1 g_b) (the bilateral tire's pull removed)
    K = car.k1 * _convolution_matrix(car, dt, tau_nodes)
    K1 = car.k1 * _convolution_matrix(car, dt, tau_nodes, wheel_impulse_velocity)
    eye = jnp.eye(tau_nodes + 1)
    surv, m, sY = _first_crossing(lags, lam0, lam2, ue, eta, eye + K, K1, dt)
    flight = _duration(surv, w_eta, dt)
    surv_b, _, _ = _first_crossing(lags, lam0, lam2, ue, eta, None, None, dt)
    excursion = _duration(surv_b, w_eta, dt)
    tension = jax.scipy.special.ndtr(-w)
    change = jnp.zeros_like(rate)
    if touchdown:
        # the mean tension of the flights still airborne: k1 E[g_u | g_u > 0] S
        # (sY = 0 where the gap is still pinned by the conditioning: there it is m > 0)
        pinned = sY <= 0
        z = m / jnp.where(pinned, 1.0, sY)
        mills = jnp.exp(jax.scipy.stats.norm.logpdf(z) - jax.scipy.special.log_ndtr(z))
        mean_in_flight = jnp.where(pinned, jnp.maximum(m, 0.0), m + sY * mills)
        force = car.k1 * mean_in_flight * surv
        change = _touchdown_change(
            car, kl, S, om, lam0, lam2, ue, force, surv, eta, w_eta, dt, AFTER_NODES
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
