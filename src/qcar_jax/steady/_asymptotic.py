"""Closed-form periodic steady state for z = z0 cos(omega t): a regular expansion in z0.

About the true static equilibrium (docs/model.md), xi = x - xs obeys

    M xi'' + C xi' + K xi + mu1 xi1^2 e1 = f(t),   f = (-k2 z - c2 z' - m1 z'', k2 z + c2 z').

With damping of order one the periodic steady state is a power series
xi = sum_{n>=1} xi^(n), xi^(n) = O(z0^n), each order a finite Fourier sum
xi^(n)(t) = sum_{|k|<=n} X^(n)_k e^{i k omega t} (X_-k = conj X_k), found by ONE recursion:

    order 1:  X^(1)_1 = Z(omega)^-1 f_hat z0/2                  (the linear response; the
              wheel's inertial forcing m1 omega^2 z0 is kept, erratum 2)
    order n:  S^(n)_k = sum_{a+b=n} sum_j X1^(a)_j X1^(b)_{k-j}   (the quadratic term)
              X^(n)_k = -mu1 S^(n)_k Z(k omega)^-1 e1,   k = 0..n, k = n mod 2

with the complex dynamic stiffness Z(w) = K - w^2 M + i w C (Z(0)^-1 e1 = (1, 1)/kappa).
Order 2 is a mean shift and a second harmonic, order 3 corrects harmonic 1 and adds
harmonic 3, and so on; truncation at order N leaves an O(z0^(N+1)) error.

``about="origin"`` is the paper's expansion: about x = 0 with the tire stiffness k1 and
gravity -(m1 g, m2 g) counted as an O(eps) force alongside z (so order 1 also holds the
linear static deflection -W/k1, and every order has all harmonics 0..n). Its result is
reported relative to the TRUE equilibrium xs, like the default, so the two compare
directly; it converges to the wrong answer (it mis-states the tire's tangent stiffness).

Everything is closed form in complex arithmetic, elementwise over any batch shape of
omega and z0, jittable, vmappable (over cars too) and differentiable in every parameter,
omega and z0. The order N and ``about`` are static.
"""

from __future__ import annotations

import functools

import equinox as eqx
import jax
import jax.numpy as jnp

from .._checks import warn_if_float32
from .._errors import QcarInputError
from ..model._car import QuarterCar
from ..model._equations import harmonic_forcing, require_equilibrium
from ..model._linear import check_about, dynamic_stiffness, tire_stiffness
from ..model._normal_form import build_normal_form
from ._harmonics import ChannelHarmonics, Harmonics, pad_harmonics
from ._method import AbstractSteadyStateMethod
from ._multiple_scales import resonance_parameters
from ._result import RESULTS, Expansion, SteadyState, where_result

__all__ = [
    "AsymptoticSteadyState",
    "ChannelHarmonics",
    "ClosedForm",
    "asymptotic_steady_state",
    "asymptotic_sweep",
    "series_terms",
]

#: default validity thresholds (see `ClosedForm`)
DEFAULT_TOL = 0.1
DEFAULT_ESCAPE_TOL = 0.5
DEFAULT_RESONANCE_TOL = 0.1


#: the closed form's result type: the one `SteadyState` (old name kept). Its closed-form
#: diagnostics are ``r.expansion`` (`Expansion`): ``order``, ``about``, ``tire_force``
#: (dynamic tire load F_t(t) - (m1+m2) g [N], harmonics 0..N, mean exactly 0 about the
#: equilibrium), ``truncation_ratio``, ``escape_margin``, ``resonance_ratio``, each also a
#: property of the result; ``valid`` = ``converged``: all finite, truncation_ratio <= tol,
#: no tire tension, escape_margin >= escape_tol, max resonance_ratio <= resonance_tol.
AsymptoticSteadyState = SteadyState


class ClosedForm(AbstractSteadyStateMethod):
    """The closed-form steady state: the regular expansion in z0 truncated at ``order`` N.

    ``about``: ``"equilibrium"`` (default, the true static equilibrium) or ``"origin"``
    (the paper's expansion about x = 0), both reported relative to the true equilibrium.
    ``tol``, ``escape_tol``, ``resonance_tol``: validity thresholds for
    ``truncation_ratio``, ``escape_margin`` and ``resonance_ratio`` (see `Expansion`); a
    point failing one is ``converged = valid = False`` with the `RESULTS` code of the
    first failing check. Closed form: elementwise over any batch shape of omega and z0,
    jitted, differentiable; it reports N harmonics (``harmonics`` pads or truncates).
    """

    order: int = eqx.field(static=True, default=3)
    about: str = eqx.field(static=True, default="equilibrium")
    tol: float = eqx.field(static=True, default=DEFAULT_TOL)
    escape_tol: float = eqx.field(static=True, default=DEFAULT_ESCAPE_TOL)
    resonance_tol: float = eqx.field(static=True, default=DEFAULT_RESONANCE_TOL)

    def steady_state(self, car, omega, z0, *, harmonics=None, guess=None, guess_order=1):
        r = _steady_state_jit(
            car,
            omega,
            z0,
            self.tol,
            self.escape_tol,
            self.resonance_tol,
            order=self.order,
            about=self.about,
        )
        if harmonics is None:
            return r
        return eqx.tree_at(lambda t: t.harmonics, r, pad_harmonics(r.harmonics, int(harmonics)))


# ---------------------------------------------------------------------------
# the recursion over harmonics


def _support(n: int, about: str) -> tuple[int, ...]:
    """Harmonics k >= 0 present at order n."""
    if about == "equilibrium":
        return tuple(k for k in range(n + 1) if (n - k) % 2 == 0)
    return tuple(range(n + 1))


def _get(U: dict, j: int):
    """Coefficient j (any sign) of a one-sided dict (X_-j = conj X_j), or None."""
    if j >= 0:
        return U.get(j)
    v = U.get(-j)
    return None if v is None else jnp.conj(v)


def _convolve(U: dict, V: dict, ks) -> dict:
    """(u v)_k for k in ks of two real periodic signals given one-sided (k >= 0)."""
    out = {}
    js = sorted({j for j in U} | {-j for j in U})
    for k in ks:
        acc = None
        for j in js:
            u = _get(U, j)
            v = _get(V, k - j)
            if v is None:
                continue
            acc = u * v if acc is None else acc + u * v
        if acc is not None:
            out[k] = acc
    return out


def _safe_sqrt(x):
    pos = x > 0
    return jnp.where(pos, jnp.sqrt(jnp.where(pos, x, 1.0)), 0.0)


def _safe_div(a, b):
    nz = b != 0
    return jnp.where(nz, a / jnp.where(nz, b, 1.0), 0.0)


def _no_barrier(fn, *args):
    return fn(*args)


def _make_barrier(key):
    """A fusion barrier for XLA:CPU: ``barrier(fn, *args) == fn(*args)``, computed as a
    ``lax.cond`` whose two branches are both ``fn`` (so the value is exact whatever the
    predicate). XLA cannot fuse across it, so ``fn``'s outputs are materialised once
    instead of being recomputed inside every consumer, which XLA:CPU otherwise does and
    which made the closed form ~3-10x slower. ``key`` is a scalar that XLA cannot
    constant-fold (taken from the input frequencies: with a constant predicate XLA would
    remove the conditional and the barrier with it)."""
    pred = jnp.asarray(key) > 0

    def barrier(fn, *args):
        return jax.lax.cond(pred, fn, fn, *args)

    return barrier


def _inv(z):
    """1/z for complex z as conj(z)/|z|^2 (XLA's complex division is ~2x slower)."""
    re, im = jnp.real(z), jnp.imag(z)
    return jax.lax.complex(re, -im) / (re * re + im * im)


def _products(X1prev, *, n: int, ks):
    """The order-n part S^(n) of x1^2 from the lower orders X1prev (one-sided dicts)."""
    Sn: dict = {}
    for a in range(1, n // 2 + 1):
        bb = n - a
        part = _convolve(X1prev[a - 1], X1prev[bb - 1], ks)
        fac = 1.0 if a == bb else 2.0
        for k, v in part.items():
            v = jnp.real(v) if k == 0 else v
            Sn[k] = fac * v if k not in Sn else Sn[k] + fac * v
    return Sn


def _solve_order(mu1, Sn, comp):
    """X^(n)_k = -mu1 S^(n)_k Z(k omega)^-1 e1 for both channels."""
    X1n, X2n = {}, {}
    for k, sk in Sn.items():
        g1, g2 = comp[k]
        force = -mu1 * sk
        X1n[k] = force * g1
        X2n[k] = force * g2
    return X1n, X2n


def series_terms(
    car: QuarterCar,
    omega,
    z0,
    n_orders: int,
    about: str = "equilibrium",
    *,
    barrier=None,
    kappa=None,
):
    """The terms of the expansion, order by order (building block; not jitted).

    Returns ``(X1, X2, S)``: lists over orders n = 1..n_orders of dicts {k: array}
    holding the two-sided Fourier coefficients X_k (k >= 0, complex; k = 0 real) such
    that xi^(n)(t) = sum_k X_k e^{i k omega t} with X_-k = conj X_k, of x1 and x2 measured
    from the expansion point (the equilibrium, or x = 0 for ``about="origin"``), and S[n-1]
    those of the order-n part of x1^2 (S[0] = {}). ``kappa``: the equilibrium's tangent
    tire stiffness if already computed (pure: no check here).
    """
    B = barrier or _no_barrier
    kt = tire_stiffness(car, about, kappa)
    omega = jnp.asarray(omega, dtype=float)
    z0 = jnp.asarray(z0, dtype=float)
    omega, z0 = jnp.broadcast_arrays(omega, z0)

    def inverses(omega):
        # 1/det Z(k omega), the only divisions of the recursion
        return [_inv(dynamic_stiffness(car, k * omega, kt)[3]) for k in range(1, n_orders + 1)]

    invs = B(inverses, omega)

    def linear(omega, z0, invs):
        # Z(k omega)^-1 e1 = (Z22, -Z12)/det for every harmonic needed
        comp = {}
        for k in range(1, n_orders + 1):
            z11, z12, z22, _ = dynamic_stiffness(car, k * omega, kt)
            comp[k] = (z22 * invs[k - 1], -z12 * invs[k - 1])
            if k == 1:
                z11_1 = z11
        # order 1: Z^-1 f z0/2, f = (-k2 - i w c2 + m1 w^2, k2 + i w c2) (erratum 2 kept)
        f1, b = harmonic_forcing(car, omega)  # b = f2 = -Z12
        half = 0.5 * z0
        f1 = f1 * half
        f2 = b * half
        x1 = comp[1][0] * f1 + comp[1][1] * f2  # (Z22 f1 + b f2)/det
        x2 = (b * f1 + z11_1 * f2) * invs[0]
        return comp, x1, x2

    comp, x1_1, x2_1 = B(linear, omega, z0, invs)
    comp[0] = (1.0 / kt, 1.0 / kt)  # Z(0)^-1 e1 = (1, 1)/kt exactly
    X1 = [{1: x1_1}]
    X2 = [{1: x2_1}]
    if about == "origin":  # gravity -(m1 g, m2 g) at order 1: the linear static deflection
        zero = jnp.zeros_like(omega)
        X1[0][0] = zero - car.weight / car.k1
        X2[0][0] = zero - car.weight / car.k1 - car.m2 * car.g / car.k2
    S = [{}]
    for n in range(2, n_orders + 1):
        ks = _support(n, about)

        Sn = B(functools.partial(_products, n=n, ks=ks), list(X1))
        X1n, X2n = B(functools.partial(_solve_order, car.mu1), Sn, {k: comp[k] for k in Sn})
        X1.append(X1n)
        X2.append(X2n)
        S.append(Sn)
    return X1, X2, S


def _to_real(D: dict, N: int, shape):
    """(mean, cos (..., N), sin (..., N)) of a one-sided coefficient dict."""
    zero = jnp.zeros(shape)
    mean = jnp.real(D[0]) if 0 in D else zero
    cs, ss = [], []
    for k in range(1, N + 1):
        v = D.get(k)
        cs.append(2.0 * jnp.real(v) if v is not None else zero)
        ss.append(-2.0 * jnp.imag(v) if v is not None else zero)
    return mean, jnp.stack(cs, axis=-1), jnp.stack(ss, axis=-1)


def _accumulate(terms: list, N: int) -> dict:
    out: dict = {}
    for D in terms[:N]:
        for k, v in D.items():
            out[k] = v if k not in out else out[k] + v
    return out


def _order_norm(D1: dict, D2: dict):
    ss = 0.0
    for D in (D1, D2):
        for k, v in D.items():
            a2 = jnp.real(v) ** 2 + jnp.imag(v) ** 2
            ss = ss + (a2 if k == 0 else 2.0 * a2)
    return _safe_sqrt(ss)


def _extremes(mean, cos, sin):
    """(max, min) over a period of mean + sum_k (c_k cos k th + s_k sin k th).

    Each from the extreme th0 of harmonic 1 (and th0 + pi), corrected by one Newton step
    on the phase in value form: f(th0) - f'(th0)^2 / (2 f''(th0)). The error is of third
    order in the size of the higher harmonics relative to the first, i.e. negligible
    wherever the series holds. The harmonics at th0 + pi follow from those at th0 by the
    parity (-1)^k, so both extremes cost one evaluation and no transcendental function.
    """
    a1, b1 = cos[..., 0], sin[..., 0]
    amp2 = a1 * a1 + b1 * b1
    nz = amp2 > 0
    inv = jnp.where(nz, jax.lax.rsqrt(jnp.where(nz, amp2, 1.0)), 0.0)
    c = jnp.where(nz, a1 * inv, 1.0)
    s = b1 * inv
    f = [0.0, 0.0]
    d1 = [0.0, 0.0]
    d2 = [0.0, 0.0]
    ck, sk = c, s
    for k in range(1, cos.shape[-1] + 1):
        if k > 1:
            ck, sk = ck * c - sk * s, sk * c + ck * s
        a, b = cos[..., k - 1], sin[..., k - 1]
        v = a * ck + b * sk
        w = k * (b * ck - a * sk)
        par = 1.0 if k % 2 == 0 else -1.0  # th0 + pi
        for i, sg in enumerate((1.0, par)):
            f[i] = f[i] + sg * v
            d1[i] = d1[i] + sg * w
            d2[i] = d2[i] - sg * (k * k) * v
    out = []
    for i, sign in enumerate((1.0, -1.0)):
        fi, g1, g2 = sign * f[i], sign * d1[i], sign * d2[i]
        ok = g2 < 0  # a maximum of sign * f
        corr = jnp.where(ok, g1 * g1 / (-2.0 * jnp.where(ok, g2, -1.0)), 0.0)
        out.append(mean + sign * (fi + corr))
    return out[0], out[1]


def _check_args(order, about) -> None:
    if not isinstance(order, int) or isinstance(order, bool) or order < 1:
        raise QcarInputError(f"order = {order!r} must be an integer >= 1")
    check_about(about)


def _assemble(car, N, about, shape, static, kt, X1, X2, S):
    """Real harmonics (mean, cos, sin) of xi1, xi2 and the dynamic tire load, order N."""
    x1s, x2s, _ = static
    A1 = _accumulate(X1, N)
    A2 = _accumulate(X2, N)
    m1, c1, s1 = _to_real(A1, N, shape)
    m2, c2, s2 = _to_real(A2, N, shape)
    if about == "origin":  # report relative to the true equilibrium
        m1 = m1 - x1s
        m2 = m2 - x2s
    # dynamic tire load, truncated consistently at order N
    sq = _accumulate(S, N)  # x1^2 (order >= 2 part), from the expansion point
    tf = {k: -kt * v for k, v in A1.items()}
    for k, v in sq.items():
        tf[k] = tf.get(k, 0.0) - car.mu1 * v
    tm, tc, ts = _to_real(tf, N, shape)
    if about == "origin":
        tm = tm - car.weight  # x = 0 is the unloaded tire: subtract the static load
    return (m1, c1, s1), (m2, c2, s2), (tm, tc, ts)


def _diagnostics(N, nf, rp, X1, X2, omega):
    """(truncation_ratio, resonance_ratio) of the series terms X1, X2."""
    norms = [_order_norm(X1[n], X2[n]) for n in (0, max(N, 2) - 1)]
    ratio = _safe_div(norms[1], norms[0])
    # resonance nearness: backbone shift at this amplitude vs distance to the damped pole
    Y = nf.P_inv[:, 0] * X1[0][1][..., None] + nf.P_inv[:, 1] * X2[0][1][..., None]
    A_mode2 = 4.0 * (jnp.real(Y) ** 2 + jnp.imag(Y) ** 2) * nf.P[0] ** 2
    dist = jnp.hypot(omega[..., None] - rp.omega, rp.mu)
    return ratio, jnp.abs(rp.kappa) * A_mode2 / dist


def _verdict(car, static, tols, x1h, x2h, ratio, res_ratio):
    """(x1_max, x1_min, tension, escape_margin, valid, result code) of the closed form."""
    tol, escape_tol, resonance_tol = tols
    x1s, _, kap = static
    m1, c1, s1 = x1h
    xi_max, xi_min = _extremes(m1, c1, s1)
    tension = x1s + xi_max > 0
    mu = car.mu1
    excursion = jnp.maximum(jnp.maximum(-mu * xi_min, -mu * xi_max), 0.0)
    escape_margin = 1.0 - excursion / kap
    finite = jnp.isfinite(m1) & jnp.isfinite(x2h[0])
    for a in (c1, s1, x2h[1], x2h[2]):
        finite = finite & jnp.all(jnp.isfinite(a), axis=-1)
    near_escape = escape_margin < escape_tol
    truncated = ratio > tol
    valid = (
        finite
        & (ratio <= tol)
        & ~tension
        & (escape_margin >= escape_tol)
        & (jnp.max(res_ratio, axis=-1) <= resonance_tol)
    )
    # the first failing check (RESULTS' documented order)
    code = where_result(truncated, RESULTS.truncation, RESULTS.near_resonance)
    code = where_result(tension, RESULTS.tire_tension, code)
    code = where_result(near_escape, RESULTS.near_escape, code)
    code = where_result(finite, code, RESULTS.not_finite)
    code = where_result(valid, RESULTS.successful, code)
    return x1s + xi_max, x1s + xi_min, tension, escape_margin, valid, code


def _steady_state(
    car, omega, z0, order, about, tol, escape_tol, resonance_tol, static, barrier=None
):
    """The closed form at given ``static`` = (x1s, x2s, kappa) (checked by the caller)."""
    warn_if_float32(car.k1, omega)
    B = barrier or _no_barrier
    omega = jnp.asarray(omega, dtype=float)
    z0 = jnp.asarray(z0, dtype=float)
    omega, z0 = jnp.broadcast_arrays(omega, z0)
    N = order
    n_terms = max(N, 2)  # order 2 is the truncation estimate when N = 1
    X1, X2, S = series_terms(car, omega, z0, n_terms, about, barrier=barrier, kappa=static[2])
    kt = tire_stiffness(car, about, static[2])
    nf = build_normal_form(car, about, static)
    rp = resonance_parameters(car, about, nf=nf)
    assemble = functools.partial(_assemble, car, N, about, omega.shape, static, kt)
    x1h, x2h, tire = B(assemble, X1, X2, S)
    ratio, res_ratio = B(functools.partial(_diagnostics, N, nf, rp), X1, X2, omega)
    verdict = functools.partial(_verdict, car, static, (tol, escape_tol, resonance_tol))
    x1_max, x1_min, tension, margin, valid, code = B(verdict, x1h, x2h, ratio, res_ratio)
    (m1, c1, s1), (m2, c2, s2) = x1h, x2h
    harm = Harmonics(
        mean=jnp.stack([m1, m2], axis=-1),
        cos=jnp.stack([c1, c2], axis=-2),
        sin=jnp.stack([s1, s2], axis=-2),
    )
    expansion = Expansion(
        order=N,
        about=about,
        tire_force=ChannelHarmonics(*tire),
        truncation_ratio=ratio,
        escape_margin=margin,
        resonance_ratio=res_ratio,
    )
    return SteadyState(
        omega=omega,
        z0=z0,
        harmonics=harm,
        converged=valid,
        tire_tension=tension,
        escaped=margin < 0.0,
        x1_min=x1_min,
        x1_max=x1_max,
        result=code,
        expansion=expansion,
    )


@functools.partial(jax.jit, static_argnames=("order", "about"))
def _steady_state_jit(car, omega, z0, tol, escape_tol, resonance_tol, *, order, about):
    _check_args(order, about)
    static = require_equilibrium(car)  # the one check of the call
    return _steady_state(car, omega, z0, order, about, tol, escape_tol, resonance_tol, static)


#: points per chunk of `asymptotic_sweep` (intermediates stay in cache)
SWEEP_CHUNK = 2048


@functools.partial(jax.jit, static_argnames=("order", "about", "chunk"))
def _sweep_jit(car, omegas, z0, tol, escape_tol, resonance_tol, *, order, about, chunk):
    n = omegas.shape[0]
    z0 = jnp.broadcast_to(jnp.asarray(z0, dtype=float), omegas.shape)
    barrier = _make_barrier(omegas[0])
    _check_args(order, about)
    static = require_equilibrium(car)  # the one check of the call, outside the chunk loop

    def run(om, zz):
        return _steady_state(
            car, om, zz, order, about, tol, escape_tol, resonance_tol, static, barrier=barrier
        )

    if n <= chunk:
        return run(omegas, z0)
    # a chunk size dividing n avoids padding (and copying every output to drop the pad)
    divisors = [d for d in range(chunk // 2, 2 * chunk + 1) if n % d == 0]
    if divisors:
        chunk = min(divisors, key=lambda d: abs(d - chunk))
    n_chunks = -(-n // chunk)
    pad = n_chunks * chunk - n
    # pad with a copy of the last frequency (finite, harmless), dropped afterwards
    om = jnp.concatenate([omegas, jnp.broadcast_to(omegas[-1:], (pad,))])
    zz = jnp.concatenate([z0, jnp.broadcast_to(z0[-1:], (pad,))])
    out = jax.lax.map(
        lambda a: run(a[0], a[1]), (om.reshape(n_chunks, chunk), zz.reshape(n_chunks, chunk))
    )
    out = jax.tree.map(lambda a: a.reshape((n_chunks * chunk,) + a.shape[2:]), out)
    if pad:
        out = jax.tree.map(lambda a: a[:n], out)
    return eqx.tree_at(lambda r: (r.omega, r.z0), out, (omegas, z0))


def asymptotic_steady_state(
    car: QuarterCar,
    omega,
    z0,
    *,
    order: int = 3,
    about: str = "equilibrium",
    tol=DEFAULT_TOL,
    escape_tol=DEFAULT_ESCAPE_TOL,
    resonance_tol=DEFAULT_RESONANCE_TOL,
) -> AsymptoticSteadyState:
    """Closed-form periodic steady state for the road z = z0 cos(omega t), to order N.

    Args:
        car: vehicle parameters.
        omega: excitation frequency [rad/s] (scalar; any shape broadcasts elementwise).
        z0: road amplitude [m].
        order: truncation order N >= 1 (static); error O(z0^(N+1)).
        about: ``"equilibrium"`` (default, the true static equilibrium) or ``"origin"``
            (the paper's expansion about x = 0, gravity as an O(eps) force), both reported
            relative to the true equilibrium.
        tol, escape_tol, resonance_tol: validity thresholds for ``truncation_ratio``,
            ``escape_margin`` and ``resonance_ratio`` (see `ClosedForm`).

    Pure and jitted (``order``/``about`` static); vmappable over omega, z0 and cars, and
    differentiable in every parameter, omega and z0. For many frequencies prefer
    `asymptotic_sweep` (same values, several times faster on CPU). The same as
    ``steady_state(car, omega, z0, method=ClosedForm(order, about, ...))``; returns a
    `SteadyState` with ``expansion`` diagnostics.
    """
    return _steady_state_jit(
        car, omega, z0, tol, escape_tol, resonance_tol, order=order, about=about
    )


def asymptotic_sweep(
    car: QuarterCar,
    omegas,
    z0,
    *,
    order: int = 3,
    about: str = "equilibrium",
    tol=DEFAULT_TOL,
    escape_tol=DEFAULT_ESCAPE_TOL,
    resonance_tol=DEFAULT_RESONANCE_TOL,
) -> AsymptoticSteadyState:
    """`asymptotic_steady_state` over a 1-D array of frequencies ``omegas`` [rad/s] (jitted).

    The result's fields carry a leading batch axis of len(omegas). ``z0`` [m] is a scalar
    or an array of the same length. Evaluated in chunks of `SWEEP_CHUNK` points as one
    vectorised complex-arithmetic program; equal to vmapping the scalar function.
    Differentiable like `asymptotic_steady_state`.
    """
    omegas = jnp.asarray(omegas, dtype=float)
    if omegas.ndim != 1:
        raise QcarInputError(f"omegas must be a 1-D array, got shape {omegas.shape}")
    return _sweep_jit(
        car, omegas, z0, tol, escape_tol, resonance_tol, order=order, about=about, chunk=SWEEP_CHUNK
    )
