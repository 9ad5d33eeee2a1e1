"""Harmonic balance whose truncation follows the orbit (issue 12, 'a silent wrong answer').

Independent references: the dense two-channel HB system (residual, Jacobian product), the
original Magnus monodromy, and a 64-harmonic balance started from each returned point.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from qcar_jax.steady._continuation import continuation
from qcar_jax.steady._floquet import magnus_monodromy
from qcar_jax.steady._harmonic_balance import (
    HarmonicBalance,
    hb_ops,
    hb_solve,
    hb_system,
    reduced_system,
    tire_jacobian,
)
from qcar_jax.steady._harmonics import pad_harmonics
from qcar_jax.steady._magnus import monodromy
from qcar_jax.steady._scaled import linear_guess, scaled_point, to_vec

H, N = 8, 32


@pytest.fixture(scope="module")
def point(passenger):
    p = scaled_point(passenger, 60.0, 0.01)
    c = jax.random.normal(jax.random.PRNGKey(1), (2 * (2 * H + 1),)) * 0.3
    return p, c


def test_tire_jacobian_is_the_collocation_product():
    d = jnp.asarray(np.random.default_rng(0).normal(size=N))
    T, Tp, _ = hb_ops(H, N)
    # the same discrete sums regrouped: equal to rounding (entries O(1))
    np.testing.assert_allclose(tire_jacobian(d, H, N), Tp @ (d[:, None] * T), atol=1e-14)


def test_reduced_balance_is_the_full_balance(point):
    p, c = point
    n = 2 * H + 1
    residual, jacobian, _ = hb_system(p, H, N)
    rres, rjac, u2_of = reduced_system(p, H, N)
    c = c.at[n:].set(u2_of(c[:n]))
    R = residual(c, p.omega)
    scale = float(jnp.max(jnp.abs(jacobian(c, p.omega))))  # residuals ~ stiffness x O(1)
    # sprung-mass rows solved by u2_of, tire rows equal the reduced residual (rounding)
    assert float(jnp.max(jnp.abs(R[n:]))) < 1e-13 * scale
    assert float(jnp.max(jnp.abs(R[:n] - rres(c[:n])))) < 1e-13 * scale
    # the reduced Jacobian is the Schur complement of the full one
    J = jacobian(c, p.omega)
    S = J[:n, :n] - J[:n, n:] @ jnp.linalg.solve(J[n:, n:], J[n:, :n])
    np.testing.assert_allclose(rjac(c[:n]), S, atol=1e-12 * scale)


@pytest.mark.slow
@pytest.mark.parametrize("order", [4, 6])
def test_fast_magnus_equals_magnus(point, order):
    p, c = point
    # same algorithm, products regrouped: rounding only (entries O(1..100))
    np.testing.assert_allclose(
        monodromy(p, c, H, 32, order), magnus_monodromy(p, c, H, 32, order), atol=1e-11
    )


def test_magnus_orders_against_scipy_variational_equation(point):
    """The balanced variational equation Phi' = A(tau) Phi along u1 = T c over one period,
    integrated by SciPy DOP853 at rtol 1e-13 (independent): both Magnus methods converge
    to it at their order (error ratios 2^4 = 16 and 2^6 = 64 per halved step), and the
    default (order 6, 32 steps) is within 1e-8 of it, relative to the largest entry."""
    from scipy.integrate import solve_ivp

    from qcar_jax.steady._floquet import first_order_matrix

    p, c = point
    n = 2 * H + 1
    k = np.arange(1, H + 1)
    c1 = np.asarray(c[:n])
    sig = float(np.sqrt(p.kap / p.m1) / p.omega)
    S = np.array([1.0, 1.0, sig, sig])
    A_of = jax.jit(lambda u: first_order_matrix(p, u))

    def rhs(tau, y):
        u = c1[0] + c1[1 : H + 1] @ np.cos(k * tau) + c1[H + 1 :] @ np.sin(k * tau)
        A = np.asarray(A_of(u)) * (S[None, :] / S[:, None])
        return (A @ y.reshape(4, 4)).ravel()

    ref = solve_ivp(rhs, (0.0, 2 * np.pi), np.eye(4).ravel(), "DOP853", rtol=1e-13, atol=1e-13)
    Phi = ref.y[:, -1].reshape(4, 4)
    scale = np.max(np.abs(Phi))
    err = {
        (q, m): np.max(np.abs(np.asarray(monodromy(p, c, H, m, q)) - Phi)) / scale
        for q, m in [(4, 16), (4, 32), (6, 32), (6, 64)]
    }
    assert 10.0 < err[4, 16] / err[4, 32] < 25.0, err
    assert 40.0 < err[6, 32] / err[6, 64] < 100.0, err
    assert err[6, 32] < 1e-8 and err[6, 32] < 0.01 * err[4, 32], err


@pytest.mark.slow
def test_continuation_through_the_body_folds_converged_or_flagged(passenger):
    """c2 = 50, z0 = 0.01, omega 7.3 -> 7.9 through both body-mode folds (7.48, 7.56
    rad/s): the 16-harmonic branch of before was off by up to 2 z0 near 7.48-7.51 rad/s
    (this test fails on it); now every point marked converged is an orbit of a
    64-harmonic balance started from it (first 16 harmonics within 1e-8 z0)."""
    car = passenger.replace(c2=50.0)
    z0 = 0.01
    b = continuation(car, z0, 7.3, 7.9, harmonics=16, ds=0.2, ds_max=0.5)
    assert len(b.folds) == 2
    assert b.converged.shape == b.omega.shape == b.harmonics_used.shape
    assert b.harmonics_used.max() > 16  # the resonant 9th harmonic needs more
    assert np.all(b.tail[b.converged] <= HarmonicBalance().tail_tol)
    hb64 = HarmonicBalance(harmonics=64, max_harmonics=64)

    @jax.jit
    @jax.vmap
    def move(h, w):
        p = scaled_point(car, w, z0)
        c0 = to_vec(pad_harmonics(h, 64), p.scale)
        c, ok, _, _, _ = hb_solve(p, c0, 64, hb64)
        v, v0 = c.reshape(2, -1), c0.reshape(2, -1)
        low = np.r_[0:17, 65:81]  # mean, c_1..c_16, s_1..s_16
        return jnp.max(jnp.abs(v[:, low] - v0[:, low])), ok

    d, ok = (np.asarray(a) for a in move(b.harmonics, jnp.asarray(b.omega)))
    conv = b.converged
    assert conv.sum() >= 0.9 * len(conv)
    assert np.all(ok[conv])
    # 1e-8 z0: the corrector tolerance is 1e-9 and the 64-harmonic tail ~1e-11
    assert d[conv].max() < 1e-8, d[conv].max()
    assert np.all(np.isnan(b.max_floquet[~conv]))


@pytest.mark.slow  # two small programs to compile (~20 s on 2 loaded cores)
def test_presolve_start_gives_the_same_orbit(passenger):
    """`HarmonicBalance(presolve=...)` (docs/sweeps.md, "Performance") only changes the
    Newton start: the converged 8-harmonic orbit from a 4-harmonic presolve equals the one
    from the linear start to 1e-12 z0 (both converge to the Newton tolerance 1e-12 on the
    same balance), with the same flags, over both resonances, and the presolved start
    leaves at most 2 Newton steps and fewer in all than the linear start (2-3 each with
    the quadratic stop of `hb_newton`)."""
    om = jnp.linspace(3.0, 140.0, 8)
    plain = HarmonicBalance(harmonics=8, max_harmonics=8)
    pre = HarmonicBalance(harmonics=8, max_harmonics=8, presolve=4)

    def run(m, presolve):
        @jax.jit
        @jax.vmap
        def f(w):
            p = scaled_point(passenger, w, 0.01)
            c0 = to_vec(linear_guess(passenger, w, 0.01, harmonics=8), p.scale)
            return m.solve_level(passenger, w, 0.01, c0, 3, presolve=presolve)

        return f(om)

    (ra, ca, _), (rb, cb, _) = run(plain, False), run(pre, True)
    assert np.all(np.asarray(ra.converged)) and np.all(np.asarray(rb.converged))
    np.testing.assert_allclose(np.asarray(cb), np.asarray(ca), rtol=0, atol=1e-12)
    np.testing.assert_array_equal(np.asarray(rb.stability.stable), np.asarray(ra.stability.stable))
    it_a, it_b = np.asarray(ra.stats.iterations), np.asarray(rb.stats.iterations)
    assert np.max(it_b) <= 2 and np.sum(it_b) < np.sum(it_a), (it_a, it_b)


@pytest.mark.slow  # the staged sweep program and a plain vmapped one (~15 s)
def test_staged_newton_equals_one_uninterrupted_run(passenger):
    """`exact_sweep` runs Newton in stages (`NEWTON_PASSES`: every point 2 iterations, the
    rest in sub-batches): on the lightly damped car (c2 = 50) through the body-mode folds,
    where points need 2 to 40 iterations, every point's coefficients, flags and iteration
    count equal those of one uninterrupted Newton run per point (a plain vmap of
    `solve_level` from the same linear start) to rounding: 1e-14 of the largest
    coefficient (the two are different programs that XLA fuses differently, and next to
    the folds Newton's Jacobian, of condition ~1e2, carries their last-bit differences
    into the solution: below 1e-16 when both took XLA's default options, up to 1.5e-15
    on coefficients of 0.14 with the sweep compiled at the package's options)."""
    from qcar_jax.steady._sweep import NEWTON_PASSES, exact_sweep

    car = passenger.replace(c2=50.0)
    om = np.linspace(6.0, 9.5, 64)
    hb = HarmonicBalance(max_harmonics=16)  # no escalation: the first level alone
    r = exact_sweep(car, om, 0.01, harmonics=16, method=hb, guess_order=1)

    @jax.jit
    @jax.vmap
    def plain(w):
        p = scaled_point(car, w, 0.01)
        c0 = to_vec(linear_guess(car, w, 0.01, harmonics=16), p.scale)
        return hb.solve_level(car, w, 0.01, c0, 16)[0]

    ref = plain(jnp.asarray(om))
    it = np.asarray(ref.stats.iterations)
    assert it.max() > NEWTON_PASSES[0] and np.sum(it > NEWTON_PASSES[0]) > 8  # staged
    np.testing.assert_array_equal(np.asarray(r.stats.iterations), it)
    np.testing.assert_array_equal(np.asarray(r.converged), np.asarray(ref.converged))
    np.testing.assert_array_equal(np.asarray(r.escaped), np.asarray(ref.escaped))
    conv = np.asarray(ref.converged)
    assert conv.sum() > 32
    pairs = [(r.harmonics.cos, ref.harmonics.cos), (r.harmonics.sin, ref.harmonics.sin)]
    scale = max(float(np.abs(np.asarray(b)[conv]).max()) for _, b in pairs)
    for a, b in pairs:
        np.testing.assert_allclose(
            np.asarray(a)[conv], np.asarray(b)[conv], rtol=0, atol=1e-14 * scale
        )
    np.testing.assert_allclose(
        np.asarray(r.max_floquet)[conv], np.asarray(ref.max_floquet)[conv], rtol=1e-13
    )
