"""Exact periodic steady state: against an independent SciPy integration, the linear
theory, the closed form, the exact averaged identities, and batch behaviour.

All sweeps here use one compiled program (harmonics=8, chunks of 16 points) so the
file compiles the harmonic-balance sweep once and the shooting method once.
"""

import os
import subprocess
import sys
import textwrap

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.integrate import solve_ivp

import qcar_jax as qj
from qcar_jax import QuarterCar
from qcar_jax.steady._periodic import HarmonicBalance, Shooting, periodic_steady_state
from qcar_jax.steady._sweep import exact_sweep

H = 8
CHUNK = 16


def sweep(car, omegas, z0, **kw):
    return exact_sweep(car, omegas, z0, harmonics=H, chunk_size=CHUNK, **kw)


# ---------------------------------------------------------------------------
# independent reference: SciPy DOP853 on docs/model.md eq (3), paper coordinates
# ---------------------------------------------------------------------------


def _static(p):
    W = (p["m1"] + p["m2"]) * p["g"]
    x1s = -2 * W / (p["k1"] + np.sqrt(p["k1"] ** 2 - 4 * p["mu1"] * W))
    return x1s, x1s - p["m2"] * p["g"] / p["k2"]


def _rhs(p, om, z0, H_q=0):
    m1, m2, k1, k2, c2, mu1, g = (p[k] for k in ("m1", "m2", "k1", "k2", "c2", "mu1", "g"))
    x1s, x2s = _static(p)
    ks = np.arange(1, H_q + 1)

    def f(t, y):
        x1, x2, v1, v2 = y[:4]
        z, zd, zdd = z0 * np.cos(om * t), -z0 * om * np.sin(om * t), -z0 * om**2 * np.cos(om * t)
        fs = k2 * (x2 - x1 - z) + c2 * (v2 - v1 - zd)
        a1 = (fs - k1 * x1 - mu1 * x1**2 - m1 * g) / m1 - zdd
        a2 = (-fs - m2 * g) / m2
        out = [v1, v2, a1, a2]
        if H_q:
            xi = np.array([x1 - x1s, x2 - x2s])
            b = np.concatenate([[0.5], np.cos(ks * om * t), np.sin(ks * om * t)])
            out += list((xi[:, None] * b[None, :]).ravel() * om / np.pi)
        return out

    return f


def scipy_steady_state(car, om, z0, *, tol=1e-11, max_periods=3000, Hq=H):
    """Integrate from static equilibrium at rest, period by period (DOP853, rtol 1e-12),
    until the state repeats to ``tol * z0``; then the Fourier coefficients of xi over
    one more period by quadrature. Returns (mean (2,), cos (2, Hq), sin (2, Hq))."""
    p = car.to_dict()
    x1s, x2s = _static(p)
    T = 2 * np.pi / om
    y = np.array([x1s, x2s, 0.0, 0.0])
    f = _rhs(p, om, z0)
    scale = np.array([1, 1, 1 / om, 1 / om]) / z0
    t, n = 0.0, 0
    while True:
        sol = solve_ivp(
            f,
            (t, t + 10 * T),
            y,
            method="DOP853",
            rtol=1e-12,
            atol=1e-14,
            t_eval=[t + 9 * T, t + 10 * T],
        )
        y9, y10 = sol.y[:, 0], sol.y[:, 1]
        t, y, n = t + 10 * T, y10, n + 10
        if np.max(np.abs((y10 - y9) * scale)) < tol:
            break
        assert n < max_periods, "reference did not settle"
    fq = _rhs(p, om, z0, Hq)
    sol = solve_ivp(
        fq,
        (t, t + T),
        np.concatenate([y, np.zeros(2 * (2 * Hq + 1))]),
        method="DOP853",
        rtol=1e-12,
        atol=1e-14,
    )
    q = sol.y[4:, -1].reshape(2, 2 * Hq + 1)
    # phase: t is a whole number of periods, so cos(k om t) is the same as at 0
    return q[:, 0], q[:, 1 : Hq + 1], q[:, Hq + 1 :]


LIGHT = dict(c2=400.0)  # lightly damped (body-mode damping ratio ~0.08)

CASES = [  # (label, overrides, omega, z0)
    ("body resonance", {}, 7.7, 0.01),
    ("mid", {}, 30.0, 0.01),
    ("wheel hop", {}, 67.7, 0.01),
    ("light damping, wheel hop", LIGHT, 66.0, 0.003),
    ("light damping, body", LIGHT, 7.8, 0.003),
]


@pytest.fixture(scope="module")
def ref_results(passenger):
    cars = [passenger.replace(**o) for _, o, _, _ in CASES]
    batch = QuarterCar(
        *(
            np.array([float(getattr(c, k)) for c in cars])
            for k in ("m1", "m2", "k1", "k2", "c2", "mu1", "g")
        )
    )
    om = np.array([c[2] for c in CASES])
    z0 = np.array([c[3] for c in CASES])
    hb = sweep(batch, om, z0)
    sh = sweep(batch, om, z0, method=Shooting())
    return hb, sh, cars, z0


@pytest.fixture(scope="module")
def long_refs(ref_results):
    """SciPy from rest until the state repeats (up to 3000 periods per case, ~1 min)."""
    _, _, cars, z0 = ref_results
    om = [c[2] for c in CASES]
    return [scipy_steady_state(c, o, z) for c, o, z in zip(cars, om, z0, strict=True)]


@pytest.mark.parametrize("i", range(len(CASES)), ids=[c[0] for c in CASES])
def test_scipy_period_map_returns_to_the_orbit(ref_results, i):
    """One period of SciPy DOP853 (rtol 1e-12, eq (3) of docs/model.md) from the harmonic-
    balance orbit's state at t = 0 returns to it, and its Fourier quadrature over that period
    gives the reported coefficients: the orbit is a periodic orbit of the exact equations.
    (That it is the one reached from rest is the slow check below; its stability the
    Floquet tests.)"""
    hb, _, cars, z0 = ref_results
    _, _, om, _ = CASES[i]
    p = cars[i].to_dict()
    x1s, x2s = _static(p)
    y0 = np.asarray(hb.state0[i]) + [x1s, x2s, 0.0, 0.0]
    sol = solve_ivp(_rhs(p, om, z0[i], H), (0.0, 2 * np.pi / om),
                    np.concatenate([y0, np.zeros(2 * (2 * H + 1))]), method="DOP853",
                    rtol=1e-12, atol=1e-14)  # fmt: skip
    y1 = sol.y[:4, -1]
    scale = np.array([1, 1, 1 / om, 1 / om]) / z0[i]
    # periodicity to 1e-9 z0: the reference's own error is ~1e-11 z0 over one period
    assert np.max(np.abs((y1 - y0) * scale)) < 1e-9
    q = sol.y[4:, -1].reshape(2, 2 * H + 1)
    h = hb.harmonics
    err = max(np.max(np.abs(h.mean[i] - q[:, 0])), np.max(np.abs(h.cos[i] - q[:, 1 : H + 1])),
              np.max(np.abs(h.sin[i] - q[:, H + 1 :])))  # fmt: skip
    assert err < 1e-9 * z0[i], err / z0[i]


@pytest.mark.slow
@pytest.mark.parametrize("i", range(len(CASES)), ids=[c[0] for c in CASES])
@pytest.mark.parametrize("which", ["harmonic-balance", "shooting"])
def test_against_long_scipy_integration(ref_results, long_refs, i, which):
    hb, sh, _, z0 = ref_results
    refs = long_refs
    r = hb if which == "harmonic-balance" else sh
    assert r.converged[i] and not r.escaped[i]
    mean, cos, sin = refs[i]
    # accuracy target: 1e-9 z0 on every coefficient (the reference is good to ~1e-11 z0)
    err = max(
        np.max(np.abs(r.harmonics.mean[i] - mean)),
        np.max(np.abs(r.harmonics.cos[i] - cos)),
        np.max(np.abs(r.harmonics.sin[i] - sin)),
    )
    assert err < 1e-9 * z0[i], err / z0[i]


def test_methods_agree_floquet(ref_results):
    """Magnus monodromy along the HB orbit vs the Diffrax variational matrix."""
    hb, sh, _, _ = ref_results
    np.testing.assert_allclose(np.abs(hb.floquet), np.abs(sh.floquet), rtol=1e-7, atol=1e-12)
    np.testing.assert_allclose(hb.max_floquet, sh.max_floquet, rtol=1e-8)
    assert np.all(hb.stable) and np.all(sh.stable)


def test_exact_averaged_identities(ref_results, passenger):
    """docs/model.md: mean(x2 - x1) = x2s - x1s and kappa mean(xi1) + mu1 mean(xi1^2) = 0."""
    hb, sh, _, z0 = ref_results
    for r in (hb, sh):
        h = r.harmonics
        np.testing.assert_allclose(h.mean[:, 1] - h.mean[:, 0], 0.0, atol=1e-10 * z0.max())
        cars = [passenger.replace(**o) for _, o, _, _ in CASES]
        kap = np.array([float(c.kappa()) for c in cars])
        mu1 = np.array([float(c.mu1) for c in cars])
        m, c, s = h.mean[:, 0], h.cos[:, 0], h.sin[:, 0]
        msq = m**2 + 0.5 * np.sum(c**2 + s**2, axis=-1)
        lhs = kap * m + mu1 * msq
        assert np.all(np.abs(lhs) < 1e-10 * mu1 * msq), lhs / (mu1 * msq)


def test_linear_floquet_and_response(passenger):
    """mu1 = 0: multipliers exp(r T) for the roots r of det(r^2 M + r C + K) = 0, and the
    exact complex frequency response."""
    car = passenger.replace(mu1=0.0)
    om = np.array([3.0, 8.0, 40.0, 68.0, 140.0])
    r_hb = sweep(car, om, 0.01)
    r_sh = sweep(car, om, 0.01, method=Shooting())
    m1, m2, k1, k2, c2 = (float(getattr(car, k)) for k in ("m1", "m2", "k1", "k2", "c2"))
    # det = (m1 r^2 + c2 r + k1 + k2)(m2 r^2 + c2 r + k2) - (c2 r + k2)^2
    poly = np.polysub(np.polymul([m1, c2, k1 + k2], [m2, c2, k2]), np.polymul([c2, k2], [c2, k2]))
    r = np.roots(poly)
    assert np.all(r.real < 0)
    for i, w in enumerate(om):
        expect = np.sort_complex(np.exp(r * 2 * np.pi / w))
        for res, tol in ((r_hb, 1e-11), (r_sh, 1e-8)):
            got = np.sort_complex(res.floquet[i])
            np.testing.assert_allclose(got, expect, rtol=tol, atol=1e-13)
        # exact linear response: (K - w^2 M + i w C) X = F
        M = np.diag([m1, m2])
        C = c2 * np.array([[1, -1], [-1, 1]])
        K = np.array([[k1 + k2, -k2], [-k2, k2]])
        F = 0.01 * np.array([-k2 - 1j * w * c2 + m1 * w**2, k2 + 1j * w * c2])
        X = np.linalg.solve(K - w**2 * M + 1j * w * C, F)
        for res in (r_hb, r_sh):
            np.testing.assert_allclose(res.harmonics.cos[i, :, 0], X.real, atol=1e-12)
            np.testing.assert_allclose(res.harmonics.sin[i, :, 0], -X.imag, atol=1e-12)
            np.testing.assert_allclose(res.harmonics.cos[i, :, 1:], 0.0, atol=1e-13)
            np.testing.assert_allclose(res.harmonics.mean[i], 0.0, atol=1e-13)


@pytest.mark.slow
def test_closed_form_order_slopes(passenger):
    """At small z0 the closed form of order N differs from the exact solution by
    O(z0^(N+1)): regress log(error) on log(z0)."""
    asym = pytest.importorskip("qcar_jax.steady._asymptotic")
    z0s = np.geomspace(2e-4, 2e-3, 4)
    om = 30.0
    ex = sweep(passenger, np.full(4, om), z0s)
    assert np.all(ex.converged)
    for order in (1, 2, 3):
        errs = []
        for j, z in enumerate(z0s):
            a = asym.asymptotic_steady_state(passenger, om, z, order=order).harmonics
            Ha = a.cos.shape[-1]
            e = max(
                np.max(np.abs(ex.harmonics.mean[j] - np.asarray(a.mean))),
                np.max(np.abs(ex.harmonics.cos[j, :, :Ha] - np.asarray(a.cos))),
                np.max(np.abs(ex.harmonics.sin[j, :, :Ha] - np.asarray(a.sin))),
                np.max(np.abs(ex.harmonics.cos[j, :, Ha:])),
            )
            errs.append(e)
        slope = np.polyfit(np.log(z0s), np.log(errs), 1)[0]
        assert abs(slope - (order + 1)) < 0.15, (order, slope, errs)


def test_escaping_point_is_flagged_rest_kept(passenger):
    om = np.array([20.0, 67.7, 67.7, 100.0, 7.7])
    z0 = np.array([0.01, 0.01, 0.2, 0.01, 0.01])  # point 2 leaves the tire potential well
    r = sweep(passenger, om, z0)
    assert r.escaped.tolist() == [False, False, True, False, False]
    assert r.converged.tolist() == [True, True, False, True, True]
    assert np.all(np.isnan(r.harmonics.cos[2])) and np.isnan(r.max_floquet[2])
    good = np.array([0, 1, 3, 4])
    alone = sweep(passenger, om[good], z0[good])
    np.testing.assert_allclose(r.harmonics.cos[good], alone.harmonics.cos, rtol=0, atol=1e-15)
    np.testing.assert_allclose(r.max_floquet[good], alone.max_floquet, rtol=1e-13)


@pytest.mark.slow
def test_scalar_api_jit_vmap_matches_sweep(passenger):
    om = jnp.array([10.0, 60.0])
    f = jax.jit(jax.vmap(lambda w: periodic_steady_state(passenger, w, 0.01, harmonics=H)))
    r = f(om)
    s = sweep(passenger, np.asarray(om), 0.01)
    np.testing.assert_allclose(np.asarray(r.harmonics.cos), s.harmonics.cos, atol=1e-15)
    assert r.floquet.shape == (2, 4) and r.floquet.dtype == jnp.complex128
    # the default method is harmonic balance: bit for bit its explicit result, by
    # instance and by name (shooting would differ at ~1e-13 z0)
    for m in (HarmonicBalance(), "harmonic-balance"):
        e = sweep(passenger, np.asarray(om), 0.01, method=m)
        np.testing.assert_array_equal(e.harmonics.cos, s.harmonics.cos)


def test_batched_vehicles_and_grid(passenger):
    """Broadcasting: two vehicles x three frequencies, equal to separate sweeps."""
    cars = QuarterCar(
        *(
            np.full((2, 1), float(getattr(passenger, k)))
            for k in ("m1", "m2", "k1", "k2", "c2", "mu1", "g")
        )
    )
    cars = cars.replace(c2=np.array([[1500.0], [800.0]]))
    om = np.array([5.0, 30.0, 70.0])
    r = sweep(cars, om[None, :], 0.01)
    assert r.converged.shape == (2, 3) and r.harmonics.cos.shape == (2, 3, 2, H)
    soft = sweep(passenger.replace(c2=800.0), om, 0.01)
    np.testing.assert_allclose(r.harmonics.cos[1], soft.harmonics.cos, atol=1e-15)


_SHARD_SCRIPT = textwrap.dedent(
    """
    import sys, jax, numpy as np
    jax.config.update("jax_enable_x64", True)
    from qcar_jax import QuarterCar
    from qcar_jax.steady._sweep import exact_sweep
    assert len(jax.devices()) == 4, jax.devices()
    om = np.linspace(2.0, 150.0, 37)
    r = exact_sweep(QuarterCar.preset("passenger"), om, 0.01, harmonics=8, chunk_size=16)
    np.savez(sys.argv[1], cos=r.harmonics.cos, sin=r.harmonics.sin, mean=r.harmonics.mean,
             floq=r.max_floquet, conv=r.converged)
    """
)


@pytest.mark.slow
def test_sharded_over_four_cpu_devices_equals_unsharded(passenger, tmp_path):
    out = tmp_path / "sharded.npz"
    env = dict(
        os.environ, XLA_FLAGS="--xla_force_host_platform_device_count=4", JAX_PLATFORMS="cpu"
    )
    subprocess.run(
        [sys.executable, "-c", _SHARD_SCRIPT, str(out)], check=True, env=env, timeout=300
    )
    s = np.load(out)
    om = np.linspace(2.0, 150.0, 37)
    r = sweep(passenger, om, 0.01)
    assert s["conv"].all() and r.converged.all()
    for k, a in (("cos", r.harmonics.cos), ("sin", r.harmonics.sin), ("mean", r.harmonics.mean)):
        np.testing.assert_allclose(s[k], a, rtol=0, atol=1e-14 * 0.01)
    np.testing.assert_allclose(s["floq"], r.max_floquet, rtol=1e-12)


# ---------------------------------------------------------------------------
# folds and jumps (light damping, strong forcing: the wheel-hop peak folds)
# ---------------------------------------------------------------------------


@pytest.fixture(scope="module")
def folding(passenger):
    from qcar_jax.steady._continuation import continuation

    car = passenger.replace(c2=100.0)
    z0 = 0.004
    return car, z0, continuation(car, z0, 50.0, 75.0, ds=0.3)


@pytest.mark.slow
def test_continuation_folds_and_stability(folding):
    """Two folds; the middle branch between them is unstable (a multiplier leaves the
    unit circle through +1 at each fold); compared with the multiple-scales folds."""
    car, z0, b = folding
    assert len(b.folds) == 2
    i, j = sorted(b.folds)
    # past the upper fold the branch is stable except in 73.9-74.8 rad/s, a real
    # Neimark-Sacker band (a complex pair, |mu| <= 1.0007, at +-37 deg per period: the body
    # mode; harmonic balance with Magnus and Shooting agree to 1e-8 there)
    up = b.omega[j + 2 :]
    assert np.all(b.stable[: i - 1]) and np.all(b.stable[j + 2 :][(up < 73.5) | (up > 75.2)])
    assert np.all(~b.stable[i + 2 : j - 1]) and j - i > 4
    np.testing.assert_allclose(b.max_floquet[[i, j]], 1.0, atol=0.05)
    ms = pytest.importorskip("qcar_jax.steady._multiple_scales")
    fp = ms.fold_points(car, z0, mode=2)
    assert bool(fp.exists)
    # second-order multiple scales vs exact, at tire amplitudes up to ~20 z0 = 0.08 m
    np.testing.assert_allclose(np.sort(b.fold_omega), np.sort(np.asarray(fp.omega)), rtol=0.03)


@pytest.mark.slow
def test_up_down_sweeps_show_hysteresis(folding):
    from qcar_jax.steady._continuation import sweep_up_down

    car, z0, b = folding
    lo, hi = np.sort(b.fold_omega)
    om = np.linspace(55.0, 70.0, 61)
    up, dn = sweep_up_down(car, om, z0)
    a_up = np.hypot(up.harmonics.cos[:, 0, 0], up.harmonics.sin[:, 0, 0])
    a_dn = np.hypot(dn.harmonics.cos[:, 0, 0], dn.harmonics.sin[:, 0, 0])
    ok = np.asarray(up.converged & dn.converged)
    outside = ok & ((om < lo - 0.3) | (om > hi + 0.3))
    inside = ok & (om > lo + 0.3) & (om < hi - 0.3)
    np.testing.assert_allclose(a_up[outside], a_dn[outside], rtol=1e-9)
    assert inside.sum() >= 8 and np.all(a_dn[inside] > 2 * a_up[inside])  # two branches
    assert np.all(np.asarray(up.stable)[inside]) and np.all(np.asarray(dn.stable)[inside])
    # the up-sweep leaves the lower branch at the upper fold, the down-sweep the upper
    # branch at the lower fold
    jump_up = om[np.flatnonzero(np.asarray(up.converged) & (a_up > 0.5 * a_dn.max()))[0]]
    jump_dn = om[np.flatnonzero(np.asarray(dn.converged) & (a_dn > 0.5 * a_dn.max()))[0]]
    step = om[1] - om[0]
    assert hi <= jump_up <= hi + 2 * step and lo - step <= jump_dn <= lo + step


def test_newton_start_equals_public_linear_response(passenger):
    """The sweep's callback-free linear start is the library's linear response."""
    from qcar_jax.steady._periodic import linear_guess

    om = jnp.array([3.0, 7.7, 30.0, 67.7, 140.0])
    z0 = 0.01
    h = jax.vmap(lambda w: linear_guess(passenger, w, z0))(om)
    H = qj.linear_response(passenger, om) * z0
    np.testing.assert_allclose(h.cos[:, :, 0], H.real, rtol=1e-13, atol=1e-18)
    np.testing.assert_allclose(h.sin[:, :, 0], -H.imag, rtol=1e-13, atol=1e-18)
