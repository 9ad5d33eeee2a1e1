"""Light damping near a resonance: second-order multiple scales for each mode.

Modal equations (`qcar_jax.normal_form`, q = x - x_ref = P y):

    y_i'' + omega_i^2 y_i + sum_k D_ik y_k' = G_i1 y1^2 + G_i2 y1 y2 + G_i3 y2^2 + f_i(t).

Near omega_j (mode j), with the amplitude a = O(eps), damping and detuning O(eps^2) and
forcing O(eps^3), the method of multiple scales (or Lindstedt-Poincare for the free
problem) gives, at second order:

- order eps^2: the square of y_j = a cos(theta) drives BOTH modal equations (erratum 6),
  y_i^(2) = G_i(jj) a^2/2 [1/omega_i^2 + cos(2 theta)/(omega_i^2 - 4 omega_j^2)];
- order eps^3: the resonant part of d(quadratic_j)/dy_i . y_i^(2) in equation j is
  R_j a^3 cos(theta), R_j = sum_i c_ji G_i(jj)/2 [1/omega_i^2 + 1/(2 (omega_i^2 - 4 omega_j^2))],
  with c_jj = 2 G_j(jj) and c_ji = G_j(12) (i != j): the mean shift and second harmonic of
  both modes couple back;
- backbone: omega_NL = omega_j + kappa'_j a^2, kappa'_j = -R_j / (2 omega_j) (modal
  amplitude), i.e. omega_NL = omega_j + kappa_j A^2 with A = |P_1j| a the first-harmonic
  tire-deflection amplitude carried by mode j, kappa_j = kappa'_j / P_1j^2 [rad/s/m^2];
- frequency-response equation (sigma = omega - omega_j, mu_j = D_jj/2, F_j = |P_1j| |f_j| /
  (2 omega_j) with f_j the complex modal forcing amplitude at omega_j):

      (sigma - kappa_j A^2)^2 A^2 + mu_j^2 A^2 = F_j^2,

  a cubic in u = A^2 with one or three positive roots (the middle one unstable); its
  folds (saddle-nodes) bound the hysteresis band and give the jumps.

For the single oscillator x'' + omega0^2 x + alpha x^2 = 0 (G = -alpha, no other mode)
R = 5 alpha^2/(6 omega0^2) and omega = omega0 - 5 alpha^2 a^2/(12 omega0^3), the classical
result. The off-diagonal (non-proportional) modal damping enters at higher order and is
neglected, as is the non-resonant mode's own forced response.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp

from ..model._car import QuarterCar
from ..model._normal_form import NormalForm, normal_form

#: r = F^2 |kappa| / (2 mu^3) above which the response curve folds (cusp value 4/(3 sqrt 3))
CUSP_R = 4.0 / (3.0 * 3.0**0.5)


def modal_backbone(omega, quadratic):
    """Backbone coefficients in modal amplitude: omega_NL,j = omega_j + kappa'_j a_j^2.

    Args:
        omega: (2,) linear modal frequencies [rad/s].
        quadratic: (2, 3) right-hand-side coefficients G of (y1^2, y1 y2, y2^2) in modal
            equations 1 and 2 [1/(m s^2)].

    Returns (2,) kappa' [rad/s/m^2] (a the modal amplitude of mode j). With only one mode
    present (zero coupling) this is -5 G^2/(12 omega^3), the classical result.
    """
    G = quadratic
    out = []
    for j in (0, 1):
        col = 0 if j == 0 else 2  # coefficient of y_j^2
        gjj = G[:, col]  # G_i(jj), i = 0, 1
        # d quadratic_j / d y_i at y = a cos(theta) e_j, per unit a cos(theta)
        c = jnp.stack([2.0 * G[j, 0], G[j, 1]]) if j == 0 else jnp.stack([G[j, 1], 2.0 * G[j, 2]])
        wi2 = omega**2
        wj2 = omega[j] ** 2
        R = jnp.sum(c * gjj * 0.5 * (1.0 / wi2 + 0.5 / (wi2 - 4.0 * wj2)))
        out.append(-R / (2.0 * omega[j]))
    return jnp.stack(out)


def backbone(car: QuarterCar, about: str = "equilibrium"):
    """Backbone coefficients kappa_j, shape (2,) [rad/s/m^2], mode 1 (body) then 2 (wheel).

    omega_NL,j(A) = omega_j + kappa_j A^2, A the first-harmonic tire-deflection amplitude
    carried by mode j (docs/formats.md ``backbone``), undamped, including the coupling through
    the other mode. ``about="origin"`` gives the paper's expansion about x = 0 (k1 as tire
    stiffness, gravity ignored), for comparison. Jittable, differentiable.
    """
    nf = normal_form(car, about)
    kp = modal_backbone(nf.omega, nf.quadratic)
    return kp / nf.P[0] ** 2


class ResonanceParameters(eqx.Module):
    """Per-mode constants of the frequency-response equation (each (2,), mode 1 then 2).

    ``omega`` [rad/s] linear modal frequencies; ``kappa`` backbone coefficients
    [rad/s/m^2]; ``mu`` = D_jj/2 modal damping rates [1/s]; ``forcing`` F_j/z0 =
    |P_1j f_j|/(2 omega_j z0) [1/s], the tire-deflection forcing per unit road amplitude
    evaluated at omega_j; ``tire_share`` |P_1j| (tire deflection per unit modal amplitude).
    """

    omega: jnp.ndarray
    kappa: jnp.ndarray
    mu: jnp.ndarray
    forcing: jnp.ndarray
    tire_share: jnp.ndarray


def resonance_parameters(
    car: QuarterCar, about: str = "equilibrium", *, nf: NormalForm | None = None
) -> ResonanceParameters:
    """The constants of `frequency_response` / `fold_points` for both modes.

    ``nf``: the car's `NormalForm` about ``about`` if already computed (then ``car`` is
    not read again and no check is repeated).
    """
    if nf is None:
        nf = normal_form(car, about)
    w = nf.omega
    kp = modal_backbone(w, nf.quadratic)
    p1 = jnp.abs(nf.P[0])
    fj = nf.forcing_z + 1j * w * nf.forcing_zdot - w**2 * nf.forcing_zddot
    return ResonanceParameters(
        omega=w,
        kappa=kp / nf.P[0] ** 2,
        mu=0.5 * jnp.diagonal(nf.modal_damping),
        forcing=p1 * jnp.abs(fj) / (2.0 * w),
        tire_share=p1,
    )


def _mode_constants(car, z0, mode, about):
    if mode not in (1, 2):
        raise ValueError(f"mode must be 1 or 2, got {mode!r}")
    rp = resonance_parameters(car, about)
    j = mode - 1
    F = rp.forcing[j] * jnp.abs(jnp.asarray(z0, dtype=float))
    return rp.omega[j], rp.kappa[j], rp.mu[j], F


def backbone_frequency(car: QuarterCar, A, *, mode: int, about: str = "equilibrium"):
    """omega_NL = omega_j + kappa_j A^2 [rad/s] for tire-deflection amplitude A [m]."""
    w, k, _, _ = _mode_constants(car, 0.0, mode, about)
    return w + k * jnp.asarray(A, dtype=float) ** 2


def response_curve(car: QuarterCar, A, z0, *, mode: int, about: str = "equilibrium"):
    """Both branches of the frequency-response equation, solved for the frequency.

    For a tire-deflection amplitude ``A`` [m] (any shape) and road amplitude ``z0`` [m],
    returns ``(omega_minus, omega_plus)`` [rad/s] = omega_j + kappa_j A^2 -/+
    sqrt(F^2/A^2 - mu^2); NaN where A exceeds the peak amplitude F/mu.
    """
    w, k, mu, F = _mode_constants(car, z0, mode, about)
    A = jnp.asarray(A, dtype=float)
    d2 = (F / A) ** 2 - mu**2
    ok = d2 >= 0
    d = jnp.sqrt(jnp.where(ok, d2, 1.0))
    nan = jnp.nan
    c = w + k * A**2
    return jnp.where(ok, c - d, nan), jnp.where(ok, c + d, nan)


def _real_cubic_roots(a2, a1, a0):
    """Real roots of u^3 + a2 u^2 + a1 u + a0 (three, ascending; NaN for absent ones)."""
    a2, a1, a0 = jnp.broadcast_arrays(a2, a1, a0)
    p = a1 - a2**2 / 3.0
    q = 2.0 * a2**3 / 27.0 - a2 * a1 / 3.0 + a0
    disc = (q / 2.0) ** 2 + (p / 3.0) ** 3  # < 0: three real roots
    three = disc < 0
    # trigonometric branch (p < 0 there)
    pm = jnp.where(three, p, -1.0)
    r = 2.0 * jnp.sqrt(-pm / 3.0)
    arg = jnp.clip(jnp.where(three, 3.0 * q / (pm * r), 0.0), -1.0, 1.0)
    phi = jnp.arccos(arg) / 3.0
    t = r[..., None] * jnp.cos(phi[..., None] - 2.0 * jnp.pi * jnp.arange(3) / 3.0)
    # Cardano branch
    sq = jnp.sqrt(jnp.where(three, 0.0, disc))
    t1 = jnp.cbrt(-q / 2.0 + sq) + jnp.cbrt(-q / 2.0 - sq)
    nan = jnp.full_like(t1, jnp.nan)
    t_single = jnp.stack([t1, nan, nan], axis=-1)
    t = jnp.where(three[..., None], t, t_single)
    u = t - a2[..., None] / 3.0
    # two Newton polishes (the closed form loses digits near double roots)
    for _ in range(2):
        f = ((u + a2[..., None]) * u + a1[..., None]) * u + a0[..., None]
        fp = (3.0 * u + 2.0 * a2[..., None]) * u + a1[..., None]
        step = jnp.where(jnp.abs(fp) > 0, f / jnp.where(fp == 0, 1.0, fp), 0.0)
        u = u - jnp.where(jnp.isfinite(step), step, 0.0)
    return jnp.sort(u, axis=-1)  # NaN sort last


def frequency_response(car: QuarterCar, omega, z0, *, mode: int, about: str = "equilibrium"):
    """Steady-state amplitudes near resonance of ``mode`` from the frequency-response equation.

    Args:
        omega: excitation frequency [rad/s], any shape.
        z0: road amplitude [m].
        mode: 1 (body bounce) or 2 (wheel hop).

    Returns ``(A, stable)``: ``A`` shape ``omega.shape + (3,)``, the first-harmonic
    tire-deflection amplitudes [m] of the branches at omega, ascending, NaN where fewer
    than three exist; ``stable`` (bool, same shape): False for the middle (saddle) branch
    of a three-root band and for NaN entries.
    """
    w, k, mu, F = _mode_constants(car, z0, mode, about)
    sigma = jnp.asarray(omega, dtype=float) - w
    # kappa^2 u^3 - 2 sigma kappa u^2 + (sigma^2 + mu^2) u - F^2 = 0 ; linear when kappa = 0
    ks = jnp.where(k == 0, 1.0, k)
    u = _real_cubic_roots(-2.0 * sigma / ks, (sigma**2 + mu**2) / ks**2, -(F**2) / ks**2)
    u_lin = F**2 / (sigma**2 + mu**2)
    nan = jnp.full_like(sigma, jnp.nan)
    u = jnp.where(k == 0, jnp.stack([u_lin, nan, nan], axis=-1), u)
    u = jnp.where(u > 0, u, jnp.nan)
    u = jnp.sort(u, axis=-1)
    A = jnp.sqrt(u)
    n = jnp.sum(jnp.isfinite(A), axis=-1, keepdims=True)
    idx = jnp.arange(3)
    stable = jnp.isfinite(A) & ~((n == 3) & (idx == 1))
    return A, stable


class FoldPoints(eqx.Module):
    """Saddle-node (fold) points of one mode's frequency-response curve.

    Index 0 = the *upper* fold (end of the large-amplitude branch), index 1 = the *lower*
    fold (end of the small-amplitude branch). ``omega`` (2,) [rad/s], ``amplitude`` (2,)
    tire-deflection amplitude A [m] at the fold, ``jump_to`` (2,) the amplitude of the
    branch the response jumps to there. ``omega_up``/``omega_down`` [rad/s]: where a slow
    upward/downward frequency sweep jumps. ``exists``: the forcing exceeds the cusp value
    (otherwise every field but ``exists``/``r`` is NaN). ``r`` = F^2 |kappa| / (2 mu^3),
    folds iff r > 4/(3 sqrt 3).
    """

    omega: jnp.ndarray
    amplitude: jnp.ndarray
    jump_to: jnp.ndarray
    omega_up: jnp.ndarray
    omega_down: jnp.ndarray
    exists: jnp.ndarray
    r: jnp.ndarray


def _fold_t(r):
    """The two roots t_b > t_c > t_a of 2 log cosh t - t = log r (r > CUSP_R)."""
    tc = jnp.arctanh(0.5)
    logr = jnp.log(r)
    h = lambda t: 2.0 * jnp.logaddexp(t, -t) - 2.0 * jnp.log(2.0) - t - logr

    def bisect(lo, hi, increasing):
        def body(_, lh):
            lo, hi = lh
            mid = 0.5 * (lo + hi)
            pos = h(mid) > 0
            go_hi = pos if increasing else ~pos
            return jnp.where(go_hi, lo, mid), jnp.where(go_hi, mid, hi)

        lo, hi = jax.lax.fori_loop(0, 80, body, (lo, hi))
        return 0.5 * (lo + hi)

    rs = jax.lax.stop_gradient(r)
    l4 = jnp.log(4.0 * jnp.maximum(rs, CUSP_R))
    tb = jax.lax.stop_gradient(bisect(tc, l4 + 1.0, True))
    ta = jax.lax.stop_gradient(bisect(-l4 / 3.0 - 1.0, tc, False))
    # Newton polish carries the derivative (implicit function theorem)
    for _ in range(2):
        tb = tb - h(tb) / (2.0 * jnp.tanh(tb) - 1.0)
        ta = ta - h(ta) / (2.0 * jnp.tanh(ta) - 1.0)
    return tb, ta


def fold_points(car: QuarterCar, z0, *, mode: int, about: str = "equilibrium") -> FoldPoints:
    """Fold (jump) points of the frequency-response equation of ``mode`` at road amplitude z0.

    Along the fold curve of (sigma - kappa u)^2 u + mu^2 u = F^2 (u = A^2), parametrised by
    t: |kappa| u = mu cosh t, sigma = sign(kappa) mu (2 cosh t - sinh t), F^2 |kappa| /
    (2 mu^3) = cosh^2 t e^{-t}; the jump lands on the third root u' = 2 sigma/kappa - 2 u.
    """
    w, k, mu, F = _mode_constants(car, z0, mode, about)
    ak = jnp.abs(k)
    r = F**2 * ak / (2.0 * mu**3)
    exists = r > CUSP_R
    rr = jnp.where(exists, r, 2.0)
    tb, ta = _fold_t(rr)
    t = jnp.stack([tb, ta])
    sgn = jnp.sign(k)
    aks = jnp.where(ak == 0, 1.0, ak)
    u = mu * jnp.cosh(t) / aks
    sigma = sgn * mu * (2.0 * jnp.cosh(t) - jnp.sinh(t))
    u_other = 2.0 * sigma / jnp.where(k == 0, 1.0, k) - 2.0 * u
    nan = jnp.nan
    om = jnp.where(exists, w + sigma, nan)
    A = jnp.where(exists, jnp.sqrt(u), nan)
    Aj = jnp.where(exists, jnp.sqrt(jnp.maximum(u_other, 0.0)), nan)
    # hardening (kappa > 0): an up-sweep rides the upper branch to its end (index 0)
    up = jnp.where(k > 0, om[0], om[1])
    down = jnp.where(k > 0, om[1], om[0])
    return FoldPoints(
        omega=om, amplitude=A, jump_to=Aj, omega_up=up, omega_down=down, exists=exists, r=r
    )
