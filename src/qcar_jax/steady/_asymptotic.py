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

Everything is closed form, elementwise over any batch shape of omega and z0, jittable,
vmappable (over cars too) and differentiable in every parameter, omega and z0. The order N
and ``about`` are static, and so is what is computed besides the harmonics (``diagnostics``,
``tire_force``, ``liftoff``). Orders 2 and 3 about the equilibrium (the sweep table's) run a
real-arithmetic form of the recursion (`unit_terms3`, equal to the complex one to
rounding); every other case the complex recursion (`series_terms`).

Lift-off onset (`liftoff_amplitude`): the series is a polynomial in z0, so the amplitude at
which its tire first leaves the road, x1s + max_t xi1(t; z0) = 0, follows by a few Newton
steps on z0 (``liftoff_z0`` of the `Expansion`).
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
    "liftoff_amplitude",
    "series_terms",
    "series_terms3",
    "terms_to_series",
    "unit_terms3",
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
    ``liftoff`` (static, default False): also the lift-off amplitude ``liftoff_z0`` of
    each omega (`liftoff_amplitude`: the z0 at which the series' tire first leaves the
    road, about the equilibrium only).
    """

    order: int = eqx.field(static=True, default=3)
    about: str = eqx.field(static=True, default="equilibrium")
    tol: float = eqx.field(static=True, default=DEFAULT_TOL)
    escape_tol: float = eqx.field(static=True, default=DEFAULT_ESCAPE_TOL)
    resonance_tol: float = eqx.field(static=True, default=DEFAULT_RESONANCE_TOL)
    liftoff: bool = eqx.field(static=True, default=False)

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
            outputs=(True, True, bool(self.liftoff)),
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


def _cmul(a, b):
    """(re, im) of the product of two complex numbers given as (re, im) pairs."""
    return a[0] * b[0] - a[1] * b[1], a[0] * b[1] + a[1] * b[0]


def _reciprocal_dets(car, omega, kt):
    """(re, im) of 1/det Z(k omega) for k = 1, 2, 3, in real arithmetic with ONE division.

    det Z(w) = (kt + k2 - m1 w^2)(k2 - m2 w^2) - k2^2 + i w c2 (kt - (m1 + m2) w^2)
    (the c2^2 w^2 terms cancel exactly); 1/d_k = conj(d_k) |d_j|^2 |d_l|^2 / prod |d|^2.
    """
    M = car.m1 + car.m2
    dets = []
    for k in (1, 2, 3):
        w = k * omega
        w2 = w * w
        dets.append(
            (
                (kt + car.k2 - car.m1 * w2) * (car.k2 - car.m2 * w2) - car.k2 * car.k2,
                w * car.c2 * (kt - M * w2),
            )
        )
    n = [d[0] * d[0] + d[1] * d[1] for d in dets]
    inv = 1.0 / (n[0] * n[1] * n[2])
    scale = (n[1] * n[2] * inv, n[0] * n[2] * inv, n[0] * n[1] * inv)
    return tuple(v for d, s in zip(dets, scale, strict=True) for v in (d[0] * s, -d[1] * s))


def _compliance(car, k, omega, rk):
    """Z(k omega)^-1 e1 = (Z22, k2 + i k omega c2)/det as two (re, im) pairs, given
    ``rk`` = (re, im) of 1/det Z(k omega)."""
    w = k * omega
    q = w * car.c2
    return _cmul((car.k2 - car.m2 * w * w, q), rk), _cmul((car.k2, q), rk)


def _order1(car, omega, kt, r):
    """Order 1 at unit road amplitude: x1 = w^2 (M b - m1 m2 w^2)/(2 det), x2 = kt b/(2 det)
    with b = k2 + i w c2 (the wheel's inertial forcing kept), as (re, im) pairs."""
    M = car.m1 + car.m2
    w2 = omega * omega
    q = omega * car.c2
    x1 = _cmul((0.5 * w2 * (M * car.k2 - car.m1 * car.m2 * w2), 0.5 * w2 * M * q), r[0:2])
    x2 = _cmul((0.5 * kt * car.k2, 0.5 * kt * q), r[0:2])
    return x1, x2


def _order2(car, omega, kt, r, x1):
    """Order 2 at unit amplitude: X0 (mean, both channels, real) and X21, X22 (k = 2)."""
    mu = car.mu1
    X0 = -mu * 2.0 * (x1[0] * x1[0] + x1[1] * x1[1]) / kt
    f2 = (-mu * (x1[0] * x1[0] - x1[1] * x1[1]), -mu * 2.0 * x1[0] * x1[1])
    g1, g2 = _compliance(car, 2, omega, r[2:4])
    return X0, _cmul(f2, g1), _cmul(f2, g2)


def _order3(car, omega, r, x1, X0, X21):
    """Order 3 at unit amplitude: Y1, Y2 (k = 1) and X31, X32 (k = 3)."""
    S31, S33 = _squares3(x1, X0, X21)
    f1 = (-car.mu1 * S31[0], -car.mu1 * S31[1])
    f3 = (-car.mu1 * S33[0], -car.mu1 * S33[1])
    g1, g2 = _compliance(car, 1, omega, r[0:2])
    h1, h2 = _compliance(car, 3, omega, r[4:6])
    return _cmul(f1, g1), _cmul(f1, g2), _cmul(f3, h1), _cmul(f3, h2)


def _squares3(x1, X0, X21):
    """The order-3 parts of x1^2: S_1 = 2 (x1 X0 + conj(x1) X21), S_3 = 2 x1 X21."""
    S31 = (
        2.0 * (x1[0] * X0 + x1[0] * X21[0] + x1[1] * X21[1]),
        2.0 * (x1[1] * X0 + x1[0] * X21[1] - x1[1] * X21[0]),
    )
    S33 = (2.0 * (x1[0] * X21[0] - x1[1] * X21[1]), 2.0 * (x1[0] * X21[1] + x1[1] * X21[0]))
    return S31, S33


def unit_terms3(car, omega, kt, *, barrier=None):
    """The order-1..3 terms at UNIT road amplitude (z0 = 1) about the equilibrium, in real
    arithmetic, as (re, im) pairs: ``(x1, x2, X0, X21, X22, Y1, Y2, X31, X32)`` (x: order
    1, k = 1; X0 real: order 2, k = 0, both channels; X2j: order 2, k = 2; Yj: order 3,
    k = 1; X3j: order 3, k = 3; j the channel). Those of z0 are z0^n times them. Each
    order is one stage (``barrier``: materialised once, see `_make_barrier`)."""
    B = barrier or _no_barrier
    r = B(functools.partial(_reciprocal_dets, car), omega, kt)
    x1, x2 = B(functools.partial(_order1, car), omega, kt, r)
    X0, X21, X22 = B(functools.partial(_order2, car), omega, kt, r, x1)
    Y1, Y2, X31, X32 = B(functools.partial(_order3, car), omega, r, x1, X0, X21)
    return x1, x2, X0, X21, X22, Y1, Y2, X31, X32


def terms_to_series(t, z0):
    """``(X1, X2, S)`` as `series_terms` returns them (orders 1..3) from `unit_terms3`'s
    ``t`` at road amplitude ``z0``."""
    x1, x2, X0, X21, X22, Y1, Y2, X31, X32 = t
    z2, z3 = z0 * z0, z0 * z0 * z0
    S31, S33 = _squares3(x1, X0, X21)

    def c(p, s):
        return jax.lax.complex(s * p[0], s * p[1])

    S2 = (x1[0] * x1[0] - x1[1] * x1[1], 2.0 * x1[0] * x1[1])
    S0 = 2.0 * (x1[0] * x1[0] + x1[1] * x1[1])
    X1 = [{1: c(x1, z0)}, {0: z2 * X0, 2: c(X21, z2)}, {1: c(Y1, z3), 3: c(X31, z3)}]
    X2 = [{1: c(x2, z0)}, {0: z2 * X0, 2: c(X22, z2)}, {1: c(Y2, z3), 3: c(X32, z3)}]
    S = [{}, {0: z2 * S0, 2: c(S2, z2)}, {1: c(S31, z3), 3: c(S33, z3)}]
    return X1, X2, S


def series_terms3(car, omega, z0, kt, *, barrier=None):
    """`series_terms` for orders 1..3 about the equilibrium in real arithmetic (the same
    values to rounding, several times faster on CPU): ``(X1, X2, S)``. ``kt``: the
    equilibrium's tangent tire stiffness (pure: no check here)."""
    omega, z0 = jnp.broadcast_arrays(jnp.asarray(omega, dtype=float), jnp.asarray(z0, dtype=float))
    return terms_to_series(unit_terms3(car, omega, kt, barrier=barrier), z0)


def _select_stack(cols, shape):
    """``cols`` (arrays of the batch shape, row-major over the trailing axes of ``shape``)
    stacked into ``shape`` = batch + trailing axes by a chain of selects on iotas, each
    column broadcast over the trailing axes. XLA:CPU emits one loop nest whose inner
    loops run over the trailing axes; every column is invariant there, so the shared
    terms are computed once per point (hoisted) and the whole stack is ONE fusion,
    where a ``jnp.stack`` of the columns would be one concatenation branch (and one
    recomputation of the shared terms) per column."""
    nb = len(shape) - 2
    ia = jax.lax.broadcasted_iota(jnp.int32, shape, nb)
    ib = jax.lax.broadcasted_iota(jnp.int32, shape, nb + 1)
    width = shape[-1]
    dims = tuple(range(nb))

    def bc(v):
        return jax.lax.broadcast_in_dim(jnp.broadcast_to(v, shape[:nb]), shape, dims)

    out = bc(cols[-1])
    for idx in range(len(cols) - 2, -1, -1):
        a, b = divmod(idx, width)
        out = jax.lax.select((ia == a) & (ib == b), bc(cols[idx]), out)
    return out


def harmonics3_fused(car, omega, z0, kt, order: int = 3) -> Harmonics:
    """`Harmonics` of orders 1..``order`` (2 or 3) about the equilibrium, the harmonics
    alone, as three fused loops (mean, cos, sin; `_select_stack`) over the real-arithmetic
    terms of `unit_terms3`: the same values as the staged path to rounding. The fast path
    of ``diagnostics=False, tire_force=False`` (about the equilibrium, orders 2 and 3)."""
    x1, x2, X0, X21, X22, Y1, Y2, X31, X32 = unit_terms3(car, omega, kt)
    z2 = z0 * z0
    z3 = z2 * z0
    t1, t2, t3 = 2.0 * z0, 2.0 * z2, 2.0 * z3
    cos, sin = [], []
    for x, X2, Y, X3 in ((x1, X21, Y1, X31), (x2, X22, Y2, X32)):
        if order >= 3:
            cos += [t1 * x[0] + t3 * Y[0], t2 * X2[0], t3 * X3[0]]
            sin += [-(t1 * x[1] + t3 * Y[1]), -t2 * X2[1], -t3 * X3[1]]
        else:
            cos += [t1 * x[0], t2 * X2[0]]
            sin += [-t1 * x[1], -t2 * X2[1]]
    shape = omega.shape + (2, order)
    mean = z2 * X0  # the mean shift moves both masses equally (Z(0)^-1 e1 = (1, 1)/kappa)
    return Harmonics(
        mean=jax.lax.broadcast_in_dim(mean, omega.shape + (2,), tuple(range(omega.ndim))),
        cos=_select_stack(cos, shape),
        sin=_select_stack(sin, shape),
    )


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


def _assemble_harmonics(N, about, shape, static, X1, X2):
    """`Harmonics` (mean, cos, sin) of xi1, xi2 to order N, relative to the equilibrium."""
    x1s, x2s, _ = static
    m1, c1, s1 = _to_real(_accumulate(X1, N), N, shape)
    m2, c2, s2 = _to_real(_accumulate(X2, N), N, shape)
    if about == "origin":  # report relative to the true equilibrium
        m1 = m1 - x1s
        m2 = m2 - x2s
    return Harmonics(
        mean=jnp.stack([m1, m2], axis=-1),
        cos=jnp.stack([c1, c2], axis=-2),
        sin=jnp.stack([s1, s2], axis=-2),
    )


def _assemble_tire(car, N, about, shape, kt, X1, S):
    """Dynamic tire load F_t - (m1+m2) g [N] as `ChannelHarmonics`, truncated at order N."""
    A1 = _accumulate(X1, N)
    sq = _accumulate(S, N)  # x1^2 (order >= 2 part), from the expansion point
    tf = {k: -kt * v for k, v in A1.items()}
    for k, v in sq.items():
        tf[k] = tf.get(k, 0.0) - car.mu1 * v
    tm, tc, ts = _to_real(tf, N, shape)
    if about == "origin":
        tm = tm - car.weight  # x = 0 is the unloaded tire: subtract the static load
    else:
        # order by order kappa X0 + mu1 S0 = 0 (X0 = -mu1 S0/kappa): the mean is exactly
        # zero, and computing it would only return the rounding of that cancellation
        tm = jnp.zeros(shape)
    return ChannelHarmonics(tm, tc, ts)


#: Newton steps of `liftoff_amplitude` (from the linear estimate; quadratic convergence)
LIFTOFF_NEWTON = 6


def liftoff_amplitude(x1s, per_order, iterations: int = LIFTOFF_NEWTON):
    """The road amplitude z0 > 0 [m] at which the series' tire first leaves the road.

    ``per_order``: for n = 1..N the real harmonics (mean, cos, sin) of the order-n term of
    xi1 at z0 = 1 (so xi1(t; z0) = sum_n z0^n h_n(t), a polynomial in z0). Solves
    x1s + max_t xi1(t; z0) = 0 (the maximum by `_extremes`) by Newton's method from the
    linear estimate -x1s / |h_1|; NaN where it does not converge to a positive root
    (|residual| <= 1e-9 |x1s|). Elementwise, differentiable.
    """

    def peak(z):
        zn, mean, cos, sin = z, 0.0, 0.0, 0.0
        for i, (m, c, s) in enumerate(per_order):
            if i:
                zn = zn * z
            mean, cos, sin = mean + zn * m, cos + zn[..., None] * c, sin + zn[..., None] * s
        return x1s + _extremes(mean, cos, sin)[0]

    _, c1, s1 = per_order[0]
    z = _safe_div(-x1s, jnp.hypot(c1[..., 0], s1[..., 0]))

    def newton(_, z):
        f, df = jax.jvp(peak, (z,), (jnp.ones_like(z),))
        return z - _safe_div(f, df)

    z = jax.lax.fori_loop(0, iterations, newton, z)
    ok = jnp.isfinite(z) & (z > 0) & (jnp.abs(peak(z)) <= 1e-9 * jnp.abs(x1s))
    return jnp.where(ok, z, jnp.nan)


def _diagnostics(N, nf, rp, X1, X2, omega):
    """(truncation_ratio, resonance_ratio) of the series terms X1, X2."""
    norms = [_order_norm(X1[n], X2[n]) for n in (0, max(N, 2) - 1)]
    ratio = _safe_div(norms[1], norms[0])
    # resonance nearness: backbone shift at this amplitude vs distance to the damped pole
    Y = nf.P_inv[:, 0] * X1[0][1][..., None] + nf.P_inv[:, 1] * X2[0][1][..., None]
    A_mode2 = 4.0 * (jnp.real(Y) ** 2 + jnp.imag(Y) ** 2) * nf.P[0] ** 2
    dist = jnp.hypot(omega[..., None] - rp.omega, rp.mu)
    return ratio, jnp.abs(rp.kappa) * A_mode2 / dist


def _verdict(car, static, tols, x1h, x2h, ratio, res_ratio, extremes):
    """(x1_max, x1_min, tension, escape_margin, valid, result code) of the closed form;
    ``extremes``: (max, min) of xi1 over the period (`_extremes`)."""
    tol, escape_tol, resonance_tol = tols
    x1s, _, kap = static
    m1, c1, s1 = x1h
    xi_max, xi_min = extremes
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


#: what the closed form computes (`ClosedForm` options): (diagnostics, tire_force, liftoff)
ALL_OUTPUTS = (True, True, False)


def is_fused(order: int, about: str, outputs) -> bool:
    """The harmonics alone of orders 2, 3 about the equilibrium: `harmonics3_fused`."""
    return about == "equilibrium" and order in (2, 3) and not any(outputs)


def _harmonics_only(car, omega, z0, N, about, kt):
    """The `SteadyState` of `harmonics3_fused` (no flags, no diagnostics: None)."""
    harm = harmonics3_fused(car, omega, z0, kt, N)
    flags = dict.fromkeys(("converged", "tire_tension", "escaped", "x1_min", "x1_max", "result"))
    expansion = Expansion(
        order=N,
        about=about,
        tire_force=None,
        truncation_ratio=None,
        escape_margin=None,
        resonance_ratio=None,
        liftoff_z0=None,
    )
    return SteadyState(omega=omega, z0=z0, harmonics=harm, expansion=expansion, **flags)


def _series(car, omega, z0, N, about, static, barrier, unit):
    """``(source, get, unit_x1)``: ``get(source)`` = (X1, X2, S), the series terms (called
    inside each stage, so that the real-arithmetic `unit_terms3` of orders 2, 3 about the
    equilibrium are what stages read); ``unit_x1`` (with ``unit``, else None): X1 at
    z0 = 1. Elsewhere the complex recursion `series_terms`."""
    if about == "equilibrium" and N in (2, 3):
        t = unit_terms3(car, omega, static[2], barrier=barrier)
        unit_x1 = terms_to_series(t, jnp.ones_like(z0))[0] if unit else None
        return (t, z0), lambda src: terms_to_series(*src), unit_x1
    terms = series_terms(car, omega, z0, max(N, 2), about, barrier=barrier, kappa=static[2])
    unit_x1 = None
    if unit:
        one = jnp.ones_like(z0)
        unit_x1 = series_terms(car, omega, one, N, about, barrier=barrier, kappa=static[2])[0]
    return terms, lambda src: src, unit_x1


def _steady_state(
    car,
    omega,
    z0,
    order,
    about,
    tol,
    escape_tol,
    resonance_tol,
    static,
    barrier=None,
    outputs=ALL_OUTPUTS,
    fuse=True,
):
    """The closed form at given ``static`` = (x1s, x2s, kappa) (checked by the caller);
    ``outputs`` = (diagnostics, tire_force, liftoff): what to compute (static); ``fuse``
    False keeps the staged path where `harmonics3_fused` applies (the benchmark's
    reference of before)."""
    warn_if_float32(car.k1, omega)
    diagnostics, want_tire, want_liftoff = outputs
    want_liftoff = want_liftoff and about == "equilibrium"
    B = barrier or _no_barrier
    omega, z0 = jnp.broadcast_arrays(jnp.asarray(omega, dtype=float), jnp.asarray(z0, dtype=float))
    N = order
    if fuse and is_fused(order, about, outputs):
        return _harmonics_only(car, omega, z0, N, about, static[2])
    src, get, X1u = _series(car, omega, z0, N, about, static, barrier, want_liftoff)
    kt = tire_stiffness(car, about, static[2])

    def harmonics(src):
        X1, X2, _ = get(src)
        return _assemble_harmonics(N, about, omega.shape, static, X1, X2)

    def tire_load(src):
        X1, _, S = get(src)
        return _assemble_tire(car, N, about, omega.shape, kt, X1, S)

    harm = B(harmonics, src)
    tire = B(tire_load, src) if want_tire else None
    liftoff = None
    if want_liftoff:
        per_order = [_to_real(D, N, omega.shape) for D in X1u[:N]]
        liftoff = B(functools.partial(liftoff_amplitude, static[0]), per_order)
    flags = dict.fromkeys(("converged", "tire_tension", "escaped", "x1_min", "x1_max", "result"))
    ratio = margin = res_ratio = None
    if diagnostics:
        nf = build_normal_form(car, about, static)
        rp = resonance_parameters(car, about, nf=nf)
        ratio, res_ratio = B(lambda src, om: _diagnostics(N, nf, rp, *get(src)[:2], om), src, omega)
        x1h = (harm.mean[..., 0], harm.cos[..., 0, :], harm.sin[..., 0, :])
        x2h = (harm.mean[..., 1], harm.cos[..., 1, :], harm.sin[..., 1, :])
        verdict = functools.partial(_verdict, car, static, (tol, escape_tol, resonance_tol))
        ext = B(_extremes, *x1h)
        x1_max, x1_min, tension, margin, valid, code = B(verdict, x1h, x2h, ratio, res_ratio, ext)
        flags = dict(
            converged=valid,
            tire_tension=tension,
            escaped=margin < 0.0,
            x1_min=x1_min,
            x1_max=x1_max,
            result=code,
        )
    expansion = Expansion(
        order=N,
        about=about,
        tire_force=tire,
        truncation_ratio=ratio,
        escape_margin=margin,
        resonance_ratio=res_ratio,
        liftoff_z0=liftoff,
    )
    return SteadyState(omega=omega, z0=z0, harmonics=harm, expansion=expansion, **flags)


@functools.partial(jax.jit, static_argnames=("order", "about", "outputs"))
def _steady_state_jit(
    car, omega, z0, tol, escape_tol, resonance_tol, *, order, about, outputs=ALL_OUTPUTS
):
    _check_args(order, about)
    static = require_equilibrium(car)  # the one check of the call
    return _steady_state(
        car, omega, z0, order, about, tol, escape_tol, resonance_tol, static, outputs=outputs
    )


def closed_form_start(car, omega, z0, *, order: int, diagnostics: bool):
    """The order-``order`` closed form about the equilibrium at default tolerances, without
    the entry-point check: the start of an exact solve inside a larger program, whose
    caller has validated ``car`` on the host (`validate`). No host callback, so the
    program stays cacheable in any ``EQX_ON_ERROR`` mode."""
    tols = (DEFAULT_TOL, DEFAULT_ESCAPE_TOL, DEFAULT_RESONANCE_TOL)
    static = car.static_equilibrium()
    outputs = (bool(diagnostics), False, False)
    return _steady_state(car, omega, z0, order, "equilibrium", *tols, static, outputs=outputs)


#: points per chunk of `asymptotic_sweep` (intermediates stay in cache)
SWEEP_CHUNK = 16384


@functools.partial(jax.jit, static_argnames=("order", "about", "chunk", "outputs", "fuse"))
def _sweep_jit(
    car,
    omegas,
    z0,
    tol,
    escape_tol,
    resonance_tol,
    *,
    order,
    about,
    chunk,
    outputs=ALL_OUTPUTS,
    fuse=True,
):
    n = omegas.shape[0]
    z0 = jnp.broadcast_to(jnp.asarray(z0, dtype=float), omegas.shape)
    barrier = _make_barrier(omegas[0])
    _check_args(order, about)
    static = require_equilibrium(car)  # the one check of the call, outside the chunk loop

    def run(om, zz):
        tols = (tol, escape_tol, resonance_tol)
        return _steady_state(car, om, zz, order, about, *tols, static, barrier, outputs, fuse)

    if n <= chunk or (fuse and is_fused(order, about, outputs)):  # fused: no intermediates to chunk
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
    diagnostics: bool = True,
    tire_force: bool = True,
    liftoff: bool = False,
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
        diagnostics, tire_force, liftoff: what to compute besides the harmonics (static;
            see `ClosedForm`): the validity diagnostics and flags, the dynamic tire load,
            the lift-off amplitude ``liftoff_z0``. What is not asked for is None.

    Pure and jitted (``order``/``about`` static); vmappable over omega, z0 and cars, and
    differentiable in every parameter, omega and z0. For many frequencies prefer
    `asymptotic_sweep` (same values, several times faster on CPU). The same as
    ``steady_state(car, omega, z0, method=ClosedForm(order, about, ...))``; returns a
    `SteadyState` with ``expansion`` diagnostics.
    """
    outputs = (bool(diagnostics), bool(tire_force), bool(liftoff))
    return _steady_state_jit(
        car, omega, z0, tol, escape_tol, resonance_tol, order=order, about=about, outputs=outputs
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
    diagnostics: bool = True,
    tire_force: bool = True,
    liftoff: bool = False,
) -> AsymptoticSteadyState:
    """`asymptotic_steady_state` over a 1-D array of frequencies ``omegas`` [rad/s] (jitted).

    The result's fields carry a leading batch axis of len(omegas). ``z0`` [m] is a scalar
    or an array of the same length. Evaluated in chunks of `SWEEP_CHUNK` points as one
    vectorised program (orders 2 and 3 about the equilibrium in real arithmetic), with
    fusion barriers between its stages; equal to vmapping the scalar function to rounding.
    ``diagnostics``, ``tire_force``, ``liftoff`` as in `asymptotic_steady_state`: the
    harmonics alone (``diagnostics=False, tire_force=False``, orders 2 and 3 about the
    equilibrium) run as one fused program (`harmonics3_fused`, no chunks), measured at
    3.4-3.6x the time of `qcar_jax.linear_response` on the same grid (docs/asymptotic.md).
    Differentiable like `asymptotic_steady_state`.
    """
    omegas = jnp.asarray(omegas, dtype=float)
    if omegas.ndim != 1:
        raise QcarInputError(f"omegas must be a 1-D array, got shape {omegas.shape}")
    return _sweep_jit(
        car,
        omegas,
        z0,
        tol,
        escape_tol,
        resonance_tol,
        order=order,
        about=about,
        chunk=SWEEP_CHUNK,
        outputs=(bool(diagnostics), bool(tire_force), bool(liftoff)),
    )
