"""Random-road response statistics of the quarter car in the frequency domain.

Linearised about the true static equilibrium (tangent tire stiffness kappa,
`QuarterCar.static_equilibrium`), with the road *velocity* z' as input. State
x = (xi1, d, vb1, v2): xi1 = x1 - x1s tire elongation from equilibrium, d =
x2 - xb1 - (x2s - x1s) suspension extension from equilibrium (the working
space), vb1, v2 absolute wheel and body velocities:

    xi1' = vb1 - z'
    d'   = v2 - vb1
    m1 vb1' =  k2 d + c2 (v2 - vb1) - kappa xi1 - mu1 xi1^2
    m2 v2'  = -k2 d - c2 (v2 - vb1)

Road input spectrum (`RoadSpectrum`): ISO 8608 displacement PSD Gd(n) =
Gd(n0) (n/n0)^-2 (one-sided, n0 = 0.1 cycles/m) at speed v. In time, the road
velocity is then white inside the band [n_min v, n_max v] Hz, with one-sided
PSD 4 pi^2 Gd(n0) n0^2 v = 2 W, W = 2 pi^2 Gd(n0) n0^2 v its two-sided
intensity (E[z'(t) z'(t+tau)] = W delta(tau) for the unbounded band).

Two evaluations of the linear variances, same result type:

- ``method="white"``: unbounded white road velocity, exact, by one Lyapunov
  solve A P + P A^T + W B B^T = 0 (the Wk filter is appended to the state as 8
  more states); differentiable (a dense Kronecker solve).
- ``method="band"``: the actual ISO band, sigma_y^2 = 2 W int_{fa}^{fb}
  |H_y(i 2 pi f)|^2 df by composite Gauss-Legendre quadrature in ln f, with
  the closed-form frequency responses per unit road velocity (s = i 2 pi f,
  ks = k2 + c2 s, M = m1 + m2):

      det(s) = m1 m2 s^4 + M c2 s^3 + (M k2 + kappa m2) s^2 + kappa c2 s + kappa k2
      H_a2  = kappa ks s / det,  H_d = -kappa m2 s / det,
      H_xi1 = -s (m1 m2 s^2 + M ks) / det,  H_a2wk = Wk(s) H_a2.

Nonlinear correction (``nonlinear=True``): second-order Volterra expansion in
mu1 about the linear Gaussian response xi^(1). The quadratic tire term gives
xi^(2) = -mu1 g * (xi1^(1))^2 (g: wheel-force -> xi1 impulse response, G(s) =
(m2 s^2 + ks)/det, G(0) = 1/kappa). To first order in mu1, exactly:

- mean tire elongation shift  m = -mu1 sigma1^2 / kappa (and the body moves
  with it: the mean working space stays zero),
- every variance is unchanged (Cov(xi^(1), xi^(2)) involves Gaussian third
  moments, which vanish), including that of the total dynamic tire load
  -(kappa xi1 + mu1 xi1^2): corrections to RMS values start at O(mu1^2), which
  this module does not compute (the third-order kernel is needed);
- the third cumulant of xi1, k3 = -6 mu1 int_0^inf g(s) R(s)^2 ds (R the
  autocovariance of xi1^(1)), computed exactly for white input through a
  64-dimensional Kronecker-sum solve, and for the band through the double
  integral 1/2 int int S(f1) S(f2) Re[G(i2pi(f1+f2)) + G(i2pi(f1-f2))].

These enter the tension probability P(xi1 > -x1s) (see `_metrics`).
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .._errors import QcarInputError
from ..model._car import QuarterCar
from ..model._equations import require_equilibrium
from ..model._linear import car_state_space, characteristic_coefficients, frequency_responses
from ..model._roads import RoadSpectrum
from ._weighting import wk_state_space, wk_transfer

METHODS = ("band", "white")


class ResponseStatistics(eqx.Module):
    """Stationary random response statistics (SI units) about static equilibrium.

    ``var_a2`` [m^2/s^4] body acceleration, ``var_a2_wk`` the Wk-weighted one
    (NaN if not computed), ``var_travel`` [m^2] working space d, ``var_x1``
    [m^2] tire elongation xi1 (linear), ``mean_x1`` [m] second-order mean shift
    of xi1 (0 if linear), ``cum3_x1`` [m^3] third cumulant of xi1 to first order
    in mu1 (0 if linear), ``threshold`` [m] = -x1s > 0 (xi1 above it: tire in
    tension), ``kappa`` [N/m], ``mu1`` [N/m^2], ``static_load`` (m1+m2) g [N].
    """

    var_a2: jnp.ndarray
    var_a2_wk: jnp.ndarray
    var_travel: jnp.ndarray
    var_x1: jnp.ndarray
    mean_x1: jnp.ndarray
    cum3_x1: jnp.ndarray
    threshold: jnp.ndarray
    kappa: jnp.ndarray
    mu1: jnp.ndarray
    static_load: jnp.ndarray


# ---------------------------------------------------------------------------
# state space and frequency responses
# ---------------------------------------------------------------------------


def lyapunov(A, Q):
    """P solving A P + P A^T + Q = 0 (A Hurwitz), by a dense Kronecker solve."""
    n = A.shape[0]
    eye = jnp.eye(n, dtype=A.dtype)
    L = jnp.kron(eye, A) + jnp.kron(A, eye)
    p = jnp.linalg.solve(L, -Q.reshape(-1))
    P = p.reshape(n, n)
    return 0.5 * (P + P.T)


# ---------------------------------------------------------------------------
# quadrature
# ---------------------------------------------------------------------------


def _gl_unit(nodes: int, per_panel: int = 16):
    """Composite Gauss-Legendre nodes/weights on [0, 1] (NumPy, trace-time constants)."""
    if nodes % per_panel:
        raise ValueError(f"nodes = {nodes} must be a multiple of {per_panel}")
    panels = nodes // per_panel
    x, w = np.polynomial.legendre.leggauss(per_panel)
    x = (x + 1) / 2
    w = w / 2
    a = np.arange(panels)[:, None]
    return ((a + x[None, :]) / panels).ravel(), np.tile(w / panels, panels)


def log_nodes(fa, fb, nodes: int):
    """Frequencies f [Hz] and weights w with sum w h(f) ~ int_fa^fb h(f) df (GL in ln f)."""
    u, w = _gl_unit(nodes)
    la, lb = jnp.log(fa), jnp.log(fb)
    f = jnp.exp(la + (lb - la) * u)
    return f, (lb - la) * w * f


# ---------------------------------------------------------------------------
# exact inner integral of the band cumulant (partial fractions)
# ---------------------------------------------------------------------------


def car_poles(car: QuarterCar, kappa=None):
    """The four poles p_k of the linearised car (roots of det(s)), differentiable.

    Eigenvalues of the (gradient-stopped) state matrix, then two Newton steps
    on det(p) = 0 with the live coefficients, so that derivatives are exact
    (implicit function theorem) without differentiating an eigensolver.
    """
    if kappa is None:
        kappa = car.static_equilibrium()[2]
    A = car_state_space(car, kappa)[0]
    p = jnp.linalg.eigvals(jax.lax.stop_gradient(A)).astype(complex)
    a = characteristic_coefficients(car, kappa).astype(complex)
    da = a[:-1] * jnp.array([4.0, 3.0, 2.0, 1.0])
    for _ in range(2):
        p = p - jnp.polyval(a, p) / jnp.polyval(da, p)
    return p, a, da


def compliance_residues(car: QuarterCar, kappa):
    """(p, dp, g): the poles p_k of the linearised car (`car_poles`), det'(p_k), and the
    residues g_k = (m2 p^2 + c2 p + k2) / det'(p_k) of its wheel compliance G(s) (tire
    elongation per unit wheel force [m/N], `frequency_responses`): G(s) = sum g_k/(s - p_k),
    so its impulse response is sum g_k e^{p_k t}."""
    p, _, da = car_poles(car, kappa)
    dp = jnp.polyval(da, p)
    return p, dp, (car.m2 * p**2 + car.c2 * p + car.k2) / dp


def _inner_ridge_integral(car, kappa, w1, wa, wb):
    """For each w1: int_wa^wb Hx(iw) Hx(-iw) [Re G(i(w1+w)) + Re G(i(w1-w))] dw.

    Hx = xi1 per unit road velocity, G = xi1 per unit wheel force. Every factor
    is a sum of simple fractions over the car's poles, so the integrand is a sum
    of products of three simple fractions in w, integrated exactly: int dw /
    (w - q) = log(wb - q) - log(wa - q) (no pole lies on the real axis).
    """
    p, dp, g = compliance_residues(car, kappa)  # g: residues of G
    m1, m2, k2, c2 = car.m1, car.m2, car.k2, car.c2
    M = m1 + m2
    h = -(m1 * m2 * p**3 + M * c2 * p**2 + M * k2 * p) / dp  # residues of Hx
    # Hx(iw) = sum_k A_k/(w - al_k), Hx(-iw) = sum_l B_l/(w - be_l); their product
    # S(w) = |Hx(iw)|^2 = sum_q c_q/(w - pi_q) over the 8 poles pi = (al, be)
    al, A_ = -1j * p, -1j * h
    be, B_ = 1j * p, 1j * h
    c_al = A_ * jnp.sum(B_[None, :] / (al[:, None] - be[None, :]), axis=1)
    c_be = B_ * jnp.sum(A_[None, :] / (be[:, None] - al[None, :]), axis=1)
    pq = jnp.concatenate([al, be])
    cq = jnp.concatenate([c_al, c_be])
    # G(i(w1 + w)) = sum_j -i g_j/(w - (-w1 - i p_j)),
    # G(i(w1 - w)) = sum_j i g_j/(w - (w1 + i p_j));
    # S is real on the real axis, so the Re G terms are Re of the integrals of S G
    w1c = w1[:, None].astype(complex)
    dm = jnp.concatenate([-w1c - 1j * p, w1c + 1j * p], axis=1)  # (n, 8)
    E = jnp.concatenate([-1j * g, 1j * g])

    def L(q):
        return jnp.log(wb - q) - jnp.log(wa - q)

    Lq = L(pq)[None, :, None]
    Lm = L(dm)[:, None, :]
    diff = pq[None, :, None] - dm[:, None, :]
    tot = jnp.sum((cq[:, None] * E[None, :])[None] * (Lq - Lm) / diff, axis=(1, 2))
    return tot.real


# ---------------------------------------------------------------------------
# statistics
# ---------------------------------------------------------------------------


def _white_variances(state_space, W, *, wk: bool):
    """Linear variances (a2, a2 Wk, d, xi1) for unbounded white road velocity of
    two-sided intensity ``W`` [m^2/s], by Lyapunov solves, plus the state covariance
    P of (xi1, d, vb1, v2) (the Wk filter appended as 8 more states when ``wk``).
    ``state_space``: (A, B, B_force, C) from `car_state_space`."""
    A, B, _, C = state_space
    if wk:
        Af, Bw, Cf, _ = wk_state_space()
        nf = Af.shape[0]
        Aa = jnp.block([[A, jnp.zeros((4, nf))], [Bw @ C[:1], Af]])
        Ba = jnp.concatenate([B, jnp.zeros(nf)])
        Pa = lyapunov(Aa, W * jnp.outer(Ba, Ba))
        P = Pa[:4, :4]
        var_wk = (Cf @ Pa[4:, 4:] @ Cf.T)[0, 0]
    else:
        P = lyapunov(A, W * jnp.outer(B, B))
        var_wk = jnp.full_like(P[0, 0], jnp.nan)
    var = jnp.einsum("ij,jk,ik->i", C, P, C)
    return (var[0], var_wk, var[1], var[2]), P


def _white_skew_integral(state_space, P):
    """int_0^inf g(s) R(s)^2 ds for white road velocity [m^3/N]: g the wheel-force ->
    xi1 impulse response, R the autocovariance of xi1 (state covariance ``P``), exactly,
    by one 64-dimensional Kronecker-sum solve. ``state_space`` as in `_white_variances`."""
    A, _, Bf, C = state_space
    c = C[2]
    eye = jnp.eye(4, dtype=A.dtype)
    L3 = (
        jnp.kron(jnp.kron(A, eye), eye)
        + jnp.kron(jnp.kron(eye, A), eye)
        + jnp.kron(jnp.kron(eye, eye), A)
    )
    pc = P @ c
    rhs = jnp.kron(jnp.kron(Bf, pc), pc)
    ccc = jnp.kron(jnp.kron(c, c), c)
    return -ccc @ jnp.linalg.solve(L3, rhs)


def _band_variances(car: QuarterCar, kappa, W, fa, fb, *, wk: bool, nodes: int):
    """Linear variances (a2, a2 Wk, d, xi1) on the band [fa, fb] Hz of white road
    velocity (one-sided PSD 2 W), by ``nodes``-point Gauss-Legendre quadrature in ln f."""
    f, w = log_nodes(fa, fb, nodes)
    s = 2j * jnp.pi * f
    h_a2, h_d, h_x1, _ = frequency_responses(car, s, kappa)
    q = 2 * W * w
    var_a2 = jnp.sum(q * jnp.abs(h_a2) ** 2)
    var_d = jnp.sum(q * jnp.abs(h_d) ** 2)
    var_x1 = jnp.sum(q * jnp.abs(h_x1) ** 2)
    var_wk = (
        jnp.sum(q * jnp.abs(wk_transfer(s) * h_a2) ** 2) if wk else jnp.full_like(kappa, jnp.nan)
    )
    return var_a2, var_wk, var_d, var_x1


def _band_skew_integral(car: QuarterCar, kappa, W, fa, fb, *, skew_nodes: int):
    """int_0^inf g(s) R(s)^2 ds on the band [fa, fb] Hz [m^3/N]: the double integral
    1/2 int int S(f1) S(f2) [Re G(i2pi(f1+f2)) + Re G(i2pi(f1-f2))] df1 df2, outer by
    ``skew_nodes``-point quadrature in ln f, inner exact (`_inner_ridge_integral`)."""
    f1, w1 = log_nodes(fa, fb, skew_nodes)
    s1 = 2j * jnp.pi * f1
    hx1 = frequency_responses(car, s1, kappa)[2]
    S1 = 2 * W * jnp.abs(hx1) ** 2  # one-sided PSD of xi1 [m^2/Hz]
    inner = _inner_ridge_integral(car, kappa, 2 * jnp.pi * f1, 2 * jnp.pi * fa, 2 * jnp.pi * fb)
    # int g R^2 = 1/2 int int S(f1) S(f2) [Re G(+) + Re G(-)] df1 df2, df2 = dw/2pi
    return 0.5 * jnp.sum(w1 * S1 * inner) * 2 * W / (2 * jnp.pi)


@eqx.filter_jit  # one compiled program per call signature, also when called eagerly
def response_statistics(
    car: QuarterCar,
    spectrum: RoadSpectrum,
    *,
    method: str = "band",
    nonlinear: bool = True,
    wk: bool = True,
    nodes: int = 256,
    skew_nodes: int = 128,
) -> ResponseStatistics:
    """Linear variances plus the second-order (mu1) mean shift and third cumulant.

    Args:
        car: vehicle (may be traced; jit/vmap/grad friendly).
        spectrum: road spectrum.
        method: ``"band"`` (ISO band, quadrature with ``nodes`` GL nodes in ln f)
            or ``"white"`` (unbounded white road velocity, exact Lyapunov).
        nonlinear: add the O(mu1) mean shift and third cumulant of xi1.
        wk: also compute the ISO 2631-1 Wk-weighted acceleration variance.
        skew_nodes: GL nodes of the outer integral of the band cumulant (the inner
            one is exact, by partial fractions).
    """
    if method not in METHODS:
        raise QcarInputError(f"unknown frequency-domain method {method!r}; use band or white")
    x1s, _, kappa = require_equilibrium(car)  # the entry-point check
    W = spectrum.white_velocity_intensity()
    if method == "white":
        ss = car_state_space(car, kappa)
        (var_a2, var_wk, var_d, var_x1), P = _white_variances(ss, W, wk=wk)
        if nonlinear:
            int_gR2 = _white_skew_integral(ss, P)
    else:
        fa, fb = spectrum.band_hz()
        var_a2, var_wk, var_d, var_x1 = _band_variances(car, kappa, W, fa, fb, wk=wk, nodes=nodes)
        if nonlinear:
            int_gR2 = _band_skew_integral(car, kappa, W, fa, fb, skew_nodes=skew_nodes)
    if nonlinear:
        mean_x1 = -car.mu1 * var_x1 / kappa
        cum3 = -6.0 * car.mu1 * int_gR2
    else:
        mean_x1 = jnp.zeros_like(kappa)
        cum3 = jnp.zeros_like(kappa)
    return ResponseStatistics(
        var_a2=var_a2,
        var_a2_wk=var_wk,
        var_travel=var_d,
        var_x1=var_x1,
        mean_x1=mean_x1,
        cum3_x1=cum3,
        threshold=-x1s,
        kappa=kappa,
        mu1=car.mu1,
        static_load=car.weight,
    )
