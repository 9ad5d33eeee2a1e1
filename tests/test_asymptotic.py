"""The closed-form steady state (regular expansion in z0) against independent references.

References: the exact periodic steady state of paper eq (3) by collocation harmonic
balance in NumPy (`hb_reference`, itself checked against scipy DOP853 shooting at rtol
1e-12), the exact linear response for mu1 = 0 (a 2x2 complex solve in NumPy), the exact
averaged identities of docs/model.md, and central differences for gradients.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.integrate import solve_ivp

from qcar_jax import QuarterCar
from qcar_jax._errors import QcarInputError
from qcar_jax.steady._asymptotic import (
    _sweep_jit,
    asymptotic_steady_state,
    asymptotic_sweep,
)


def _static(p):
    m1, m2, k1, k2, mu1, g = (p[k] for k in ("m1", "m2", "k1", "k2", "mu1", "g"))
    W = (m1 + m2) * g
    x1s = -2 * W / (k1 + np.sqrt(k1**2 - 4 * mu1 * W))
    return x1s, x1s - m2 * g / k2


def hb_reference(p, omega, z0, nt=64, maxit=60):
    """Exact periodic steady state of paper eq (3) for z = z0 cos(omega t), by collocation
    harmonic balance (spectral differentiation, Newton, NumPy).

    The unknown is xi = x - xs at nt equispaced times; the equations are eq (3) verbatim,
    with k1 x1 + mu1 x1^2 expanded about xs and the static residual kept, so nothing
    cancels. Returns (xi (2, nt), t (nt,)) plus xs.
    """
    m1, m2, k1, k2, c2, mu1, g = (p[k] for k in ("m1", "m2", "k1", "k2", "c2", "mu1", "g"))
    x1s, x2s = _static(p)
    r1s = k2 * (x2s - x1s) - k1 * x1s - mu1 * x1s**2 - m1 * g
    r2s = -k2 * (x2s - x1s) - m2 * g
    t = 2 * np.pi / omega * np.arange(nt) / nt
    kk = np.fft.fftfreq(nt, 1.0 / nt) * omega
    kk1 = kk.copy()
    kk1[nt // 2] = 0.0
    E = np.fft.fft(np.eye(nt), axis=0)
    D1 = np.real(np.fft.ifft(1j * kk1[:, None] * E, axis=0))
    D2 = np.real(np.fft.ifft(-(kk**2)[:, None] * E, axis=0))
    z = z0 * np.cos(omega * t)
    zd = -z0 * omega * np.sin(omega * t)
    zdd = -(omega**2) * z

    def resid(u):
        a, b = u[:nt], u[nt:]
        s = k2 * (b - a - z) + c2 * (D1 @ (b - a) - zd)  # suspension force on m1
        # m1 (x1'' + z'') = s - k1 x1 - mu1 x1^2 - m1 g ;  m2 x2'' = -s - m2 g
        R1 = m1 * (D2 @ a + zdd) - s + k1 * a + mu1 * (2 * x1s * a + a * a) - r1s
        R2 = m2 * (D2 @ b) + s - r2s
        return np.concatenate([R1, R2])

    I = np.eye(nt)
    Ks = k2 * I + c2 * D1
    u = np.zeros(2 * nt)
    for _ in range(maxit):
        J11 = m1 * D2 + Ks + np.diag(k1 + mu1 * (2 * x1s + 2 * u[:nt]))
        J = np.block([[J11, -Ks], [-Ks, m2 * D2 + Ks]])
        du = np.linalg.solve(J, -resid(u))
        u = u + du
        if np.max(np.abs(du)) <= 1e-15 * np.max(np.abs(u)):
            break
    return u.reshape(2, nt), t, (x1s, x2s)


def shooting_reference(p, omega, z0):
    """Periodic steady state by Newton on the period map of paper eq (3) (absolute
    coordinates, scipy DOP853 rtol 1e-12). Returns xi (2, nt) at t = s T / nt, nt = 64."""
    m1, m2, k1, k2, c2, mu1, g = (p[k] for k in ("m1", "m2", "k1", "k2", "c2", "mu1", "g"))
    x1s, x2s = _static(p)
    T = 2 * np.pi / omega

    def rhs(t, y):
        xb1, x2, vb1, v2 = y
        z = z0 * np.cos(omega * t)
        x1 = xb1 - z
        fs = k2 * (x2 - xb1) + c2 * (v2 - vb1)
        return [vb1, v2, (fs - k1 * x1 - mu1 * x1**2) / m1 - g, -fs / m2 - g]

    def pmap(y0, t_eval=None):
        s = solve_ivp(rhs, (0, T), y0, method="DOP853", rtol=1e-12, atol=1e-15, t_eval=t_eval)
        return s

    y = np.array([x1s + z0, x2s, 0.0, 0.0])
    for _ in range(20):  # transient first, then Newton on y -> P(y) - y
        y = pmap(y).y[:, -1]
    for _ in range(8):
        F = pmap(y).y[:, -1] - y
        J = np.zeros((4, 4))
        for i in range(4):
            h = 1e-7 * max(abs(y[i]), 1e-3)
            d = np.zeros(4)
            d[i] = h
            J[:, i] = (pmap(y + d).y[:, -1] - pmap(y - d).y[:, -1]) / (2 * h)
        y = y - np.linalg.solve(J - np.eye(4), F)
    ts = T * np.arange(64) / 64
    s = pmap(y, ts)
    xb1, x2 = s.y[0], s.y[1]
    return np.stack([xb1 - z0 * np.cos(omega * ts) - x1s, x2 - x2s])


B = 5  # one batch shape for every direct call: compiled functions are shared across tests


def _ss5(car, omega, z0, **kw):
    """asymptotic_steady_state on inputs broadcast to shape (B,) (compile-cache friendly)."""
    om = jnp.broadcast_to(jnp.asarray(omega, dtype=float), (B,))
    zz = jnp.broadcast_to(jnp.asarray(z0, dtype=float), (B,))
    return asymptotic_steady_state(car, om, zz, **kw)


def _on_grid(h, omega, t):
    """Evaluate a Harmonics (batch (B,)) at times t: (B, 2, nt)."""
    k = np.arange(1, h.cos.shape[-1] + 1)
    ph = k[None, :, None] * np.asarray(omega)[..., None, None] * t[None, None, :]
    c, s, m = np.asarray(h.cos), np.asarray(h.sin), np.asarray(h.mean)
    return (
        m[..., None]
        + np.einsum("bik,bkt->bit", c, np.cos(ph))
        + np.einsum("bik,bkt->bit", s, np.sin(ph))
    )


def _coeffs(xi, t, omega, H):
    """mean, cos, sin (2, H) of samples on a uniform period grid."""
    k = np.arange(1, H + 1)
    ph = k[:, None] * omega * t[None, :]
    return (xi.mean(-1), 2 * xi @ np.cos(ph).T / len(t), 2 * xi @ np.sin(ph).T / len(t))


def test_reference_harmonic_balance_vs_shooting(passenger):
    """The harmonic-balance reference agrees with DOP853 shooting (to the latter's accuracy)."""
    p = passenger.to_dict()
    om, z0 = 40.0, 0.01
    xi_hb, _, _ = hb_reference(p, om, z0)
    xi_sh = shooting_reference(p, om, z0)
    assert np.max(np.abs(xi_hb - xi_sh)) < 1e-9 * np.max(np.abs(xi_hb))


@pytest.mark.parametrize("omega", [20.0, 50.0])
def test_truncation_error_slope(passenger, omega):
    """Order N leaves an error ~ z0^(N+1): fitted log-log slope within 0.05, N = 1..4."""
    p = passenger.to_dict()
    z0s = np.geomspace(1e-3, 1e-2, 5)
    refs = [hb_reference(p, omega, z) for z in z0s]
    t = refs[0][1]
    for N in range(1, 5):
        r = _ss5(passenger, omega, z0s, order=N)
        ev = _on_grid(r.harmonics, np.full(5, omega), t)
        err = [np.sqrt(np.mean((ev[i] - refs[i][0]) ** 2)) for i in range(5)]
        slope = np.polyfit(np.log(z0s), np.log(err), 1)[0]
        assert abs(slope - (N + 1)) < 0.05, (N, slope)


def test_linear_exact_at_every_order(passenger):
    """mu1 = 0: every order equals the exact linear response (2x2 complex solve)."""
    car = passenger.replace(mu1=0.0)
    p = car.to_dict()
    om = np.array([2.0, 7.5, 20.0, 67.0, 150.0])
    z0 = 0.03
    M = np.diag([p["m1"], p["m2"]])
    C = p["c2"] * np.array([[1.0, -1.0], [-1.0, 1.0]])
    K = np.array([[p["k1"] + p["k2"], -p["k2"]], [-p["k2"], p["k2"]]])
    ref = []
    for w in om:  # forcing (-k2 z - c2 z' - m1 z'', k2 z + c2 z') for z = Re(z0 e^{iwt})
        f = z0 * np.array(
            [-p["k2"] - 1j * w * p["c2"] + p["m1"] * w**2, p["k2"] + 1j * w * p["c2"]]
        )
        ref.append(np.linalg.solve(K - w**2 * M + 1j * w * C, f))
    ref = np.array(ref)
    for N in range(1, 5):
        for about in ("equilibrium", "origin"):
            if about == "origin" and N != 3:
                continue
            r = _ss5(car, om, z0, order=N, about=about)
            h = r.harmonics
            scale = np.abs(ref).max(axis=1, keepdims=True)
            np.testing.assert_allclose(h.cos[..., 0], ref.real, rtol=0, atol=1e-13 * scale.max())
            np.testing.assert_allclose(h.sin[..., 0], -ref.imag, rtol=0, atol=1e-13 * scale.max())
            assert np.max(np.abs(h.mean)) < 1e-15
            assert np.max(np.abs(h.cos[..., 1:]), initial=0.0) == 0.0


def test_averaged_identities(passenger):
    """docs/model.md: mean(xi2 - xi1) = 0 exactly, and kappa mean(xi1) + mu1 mean(xi1^2) = 0
    to the order of the expansion (residual ~ z0^(N+1)); the tire load's mean vanishes."""
    _, _, kap = passenger.static_equilibrium()
    mu1 = float(passenger.mu1)
    z0s = np.array([2e-3, 4e-3, 4e-3, 4e-3, 4e-3])
    for N in (1, 2, 3, 4):  # (the second identity is O(z0^2): it needs N >= 2)
        r = _ss5(passenger, 30.0, z0s, order=N)
        h = r.harmonics
        amp = np.asarray(h.amplitude(1))
        d = np.asarray(h.mean[:, 1] - h.mean[:, 0])
        assert np.all(np.abs(d) <= 1e-14 * amp[:, 0])
        m1 = np.asarray(h.mean[:, 0])
        sq = m1**2 + 0.5 * np.sum(np.asarray(h.cos[:, 0]) ** 2 + np.asarray(h.sin[:, 0]) ** 2, -1)
        res = np.abs(float(kap) * m1 + mu1 * sq) / (mu1 * amp[:, 0] ** 2)
        if N >= 2:
            slope = np.log(res[1] / res[0]) / np.log(2.0)  # relative to the O(z0^2) terms
            assert slope > N - 1 - 0.05 and res[1] < 1e-2, (N, res, slope)
        np.testing.assert_allclose(r.tire_force.mean, 0.0, atol=1e-12 * float(kap) * amp[0, 0])
    # the exact steady state satisfies both (sanity of the identities themselves)
    xi, _, _ = hb_reference(passenger.to_dict(), 30.0, 4e-3)
    assert abs(np.mean(xi[1] - xi[0])) < 1e-15
    assert abs(float(kap) * np.mean(xi[0]) + mu1 * np.mean(xi[0] ** 2)) < 1e-10 * mu1 * np.mean(
        xi[0] ** 2
    )


def test_harmonics_and_derived_channels_vs_exact(passenger):
    """Order 3 at moderate z0: harmonics, tire load, suspension deflection and sprung
    acceleration against the exact steady state, with errors ~ z0^4."""
    p = passenger.to_dict()
    om, z0 = 45.0, 2e-3
    xi, t, (x1s, _) = hb_reference(p, om, z0)
    r = jax.tree.map(lambda a: a[0], _ss5(passenger, om, z0, order=3))
    h = r.harmonics
    m, c, s = _coeffs(xi, t, om, 3)
    amp = float(np.max(np.asarray(h.amplitude(1))))
    tol = 5e-6 * amp  # ~ (z0 mu1 / kappa)^3
    np.testing.assert_allclose(h.mean, m, atol=tol)
    np.testing.assert_allclose(h.cos, c, atol=tol)
    np.testing.assert_allclose(h.sin, s, atol=tol)
    # tire load - W = -(k1 x1 + mu1 x1^2) - W, from the exact samples
    x1 = x1s + xi[0]
    W = (p["m1"] + p["m2"]) * p["g"]
    ft = -(p["k1"] * x1 + p["mu1"] * x1**2) - W
    fm, fc, fs = _coeffs(ft[None], t, om, 3)
    ftol = 5e-6 * p["k1"] * amp
    np.testing.assert_allclose(r.tire_force.mean, fm[0], atol=ftol)
    np.testing.assert_allclose(r.tire_force.cos, fc[0], atol=ftol)
    np.testing.assert_allclose(r.tire_force.sin, fs[0], atol=ftol)
    sd = xi[1] - xi[0] - z0 * np.cos(om * t)
    sm, sc, ss = _coeffs(sd[None], t, om, 3)
    np.testing.assert_allclose(r.suspension_deflection.cos, sc[0], atol=tol)
    np.testing.assert_allclose(r.suspension_deflection.sin, ss[0], atol=tol)
    np.testing.assert_allclose(r.suspension_deflection.mean, sm[0], atol=tol)
    # x2'' by spectral differentiation of the exact samples
    kk = np.fft.fftfreq(len(t), 1.0 / len(t)) * om
    a2 = np.real(np.fft.ifft(-(kk**2) * np.fft.fft(xi[1])))
    am, ac, as_ = _coeffs(a2[None], t, om, 3)
    np.testing.assert_allclose(r.sprung_acceleration.cos, ac[0], atol=tol * om**2)
    np.testing.assert_allclose(r.sprung_acceleration.sin, as_[0], atol=tol * om**2)


def test_paper_expansion_about_origin(passenger):
    """The paper's expansion (about x = 0, gravity as O(eps)) does not converge to the exact
    steady state as z0 -> 0: for a strongly softening tire its first harmonic stays 15-70 %
    off and its mean millimetres off at every z0, while the default's error vanishes. With
    negligible gravity the two coincide."""
    soft = QuarterCar.preset("nonlinear-tire")
    p = soft.to_dict()
    for om in (40.0, 60.0):
        for z0 in (1e-4, 2e-4):
            xi, t, _ = hb_reference(p, om, z0)
            m, c, s = _coeffs(xi, t, om, 1)
            ex = np.hypot(c[0, 0], s[0, 0])
            eq = _ss5(soft, om, z0, order=3)
            orig = _ss5(soft, om, z0, order=3, about="origin")
            assert abs(float(eq.harmonics.amplitude(1)[0, 0]) / ex - 1) < 1e-7
            assert abs(float(eq.harmonics.mean[0, 0]) / m[0] - 1) < 1e-4
            assert abs(float(orig.harmonics.amplitude(1)[0, 0]) / ex - 1) > 0.15
            assert abs(float(orig.harmonics.mean[0, 0]) - m[0]) > 1e-3
    light = passenger.replace(g=1e-9)
    a = _ss5(light, 60.0, 1e-3, order=3)
    b = _ss5(light, 60.0, 1e-3, order=3, about="origin")
    np.testing.assert_allclose(b.harmonics.cos, a.harmonics.cos, rtol=1e-6, atol=1e-14)
    np.testing.assert_allclose(b.harmonics.mean, a.harmonics.mean, rtol=1e-5, atol=1e-14)


def test_validity_diagnostics(passenger):
    """x1 extremes match a dense evaluation; tension, escape and resonance flags fire
    where they should and valid holds for small damped motion."""
    om = jnp.linspace(2.0, 120.0, 60)
    r = asymptotic_sweep(passenger, om, 0.01)
    x1s, _, _ = passenger.static_equilibrium()
    tt = np.linspace(0, 1, 4001)[:-1]
    k = np.arange(1, 4)  # dense phase grid over one period
    ph = 2 * np.pi * tt[None, :] * k[:, None]
    dense = (
        np.asarray(r.harmonics.mean[:, 0])[:, None]
        + np.asarray(r.harmonics.cos[:, 0]) @ np.cos(ph)
        + np.asarray(r.harmonics.sin[:, 0]) @ np.sin(ph)
    )
    amp = np.asarray(r.harmonics.amplitude(1)[:, 0])
    np.testing.assert_allclose(
        np.asarray(r.x1_max) - float(x1s), dense.max(1), atol=1e-6 * amp.max()
    )
    np.testing.assert_allclose(
        np.asarray(r.x1_min) - float(x1s), dense.min(1), atol=1e-6 * amp.max()
    )
    assert bool(jnp.all(r.tire_tension == (r.x1_max > 0)))
    small = asymptotic_sweep(passenger, om, 1e-4)
    assert bool(jnp.all(small.valid)) and not bool(jnp.any(small.tire_tension))
    big = asymptotic_sweep(passenger, om, 0.05)
    assert bool(jnp.any(big.tire_tension)) and not bool(jnp.all(big.valid))
    assert bool(jnp.all(~big.valid | ~big.tire_tension))
    # lightly damped wheel hop: the resonance diagnostic fires near omega_2 only
    light = passenger.replace(c2=30.0)
    w2 = float(light.linear_frequencies()[1])
    near = _ss5(light, jnp.array([0.5 * w2, w2, 1.5 * w2, w2, w2]), 1e-3)
    ratio = np.asarray(near.resonance_ratio[:, 1])
    assert ratio[1] > 0.1 and ratio[0] < 1e-2 and ratio[2] < 1e-2
    assert not bool(near.valid[1])
    # escape: a strongly softening tire driven hard
    soft = QuarterCar.preset("nonlinear-tire")
    esc = _ss5(soft, 60.0, 0.03)
    assert float(esc.escape_margin[0]) < 0.5 and not bool(esc.valid[0])


@pytest.fixture(scope="module")
def grad_point():
    car = QuarterCar.preset("passenger")
    return car, 45.0, 5e-3


def _scalar(car, omega, z0):
    r = asymptotic_steady_state(car, omega, z0, order=3)
    h = r.harmonics
    w = jnp.arange(1.0, 4.0)
    return (jnp.sum(h.cos * w) + 2 * jnp.sum(h.sin * w**2) + 3 * jnp.sum(h.mean)) / z0 + (
        jnp.sum(r.tire_force.cos) / car.k1 / z0 + r.x1_max
    )


@pytest.mark.slow
def test_gradients_vs_central_differences(grad_point):
    """d/d(every parameter, omega, z0) of a functional of the harmonics, tire load and x1
    extreme, against central differences (float64)."""
    car, om, z0 = grad_point
    g_car, g_om, g_z0 = jax.jit(jax.grad(_scalar, argnums=(0, 1, 2)))(car, om, z0)
    f = jax.jit(_scalar)
    for name in ("m1", "m2", "k1", "k2", "c2", "mu1", "g"):
        v = float(getattr(car, name))
        h = 1e-5 * v
        fd = (f(car.replace(**{name: v + h}), om, z0) - f(car.replace(**{name: v - h}), om, z0)) / (
            2 * h
        )
        np.testing.assert_allclose(getattr(g_car, name), fd, rtol=2e-6, err_msg=name)
    h = 1e-5 * om
    fd = (f(car, om + h, z0) - f(car, om - h, z0)) / (2 * h)
    np.testing.assert_allclose(g_om, fd, rtol=2e-6)
    h = 1e-5 * z0
    fd = (f(car, om, z0 + h) - f(car, om, z0 - h)) / (2 * h)
    np.testing.assert_allclose(g_z0, fd, rtol=2e-6)
    # gradients also flow through the batched sweep path (cond fusion barriers)
    oms = jnp.array([om, 2 * om])
    gs = jax.grad(lambda c: jnp.sum(asymptotic_sweep(c, oms, z0).harmonics.cos[:, 0, 0]))(car)
    fs = lambda c: float(jnp.sum(asymptotic_sweep(c, oms, z0).harmonics.cos[:, 0, 0]))
    for name in ("k1", "mu1", "c2"):
        v = float(getattr(car, name))
        h = 1e-5 * v
        fd = (fs(car.replace(**{name: v + h})) - fs(car.replace(**{name: v - h}))) / (2 * h)
        np.testing.assert_allclose(getattr(gs, name), fd, rtol=2e-6, err_msg=name)


@pytest.mark.slow
def test_sweep_equals_pointwise(passenger):
    """10^5 frequencies, batched (chunked) = vmapped = scalar calls; no recompilation for
    new parameter values."""
    n = 100_000
    om = jnp.linspace(0.5, 200.0, n)
    r = asymptotic_sweep(passenger, om, 0.01)
    rv = jax.jit(jax.vmap(lambda w: asymptotic_steady_state(passenger, w, 0.01)))(om)
    close = lambda a, b: np.testing.assert_allclose(
        a, b, rtol=1e-10, atol=1e-13 * float(np.max(np.abs(np.asarray(b, dtype=float))))
    )
    for a, b in zip(jax.tree.leaves(r), jax.tree.leaves(rv), strict=True):
        close(a, b)
    idx = np.random.default_rng(0).choice(n, 12, replace=False)
    for i in idx:
        s = asymptotic_steady_state(passenger, om[i], 0.01)
        ri = jax.tree.map(lambda x, i=i: x[i], r)
        for a, b in zip(jax.tree.leaves(s), jax.tree.leaves(ri), strict=True):
            close(a, b)
    # a length with no chunk-sized divisor takes the padded path
    rp = asymptotic_sweep(passenger, om[:5003], 0.01)
    for a, b in zip(jax.tree.leaves(rp), jax.tree.leaves(r), strict=True):
        close(a, b[:5003])
    before = _sweep_jit._cache_size()
    asymptotic_sweep(passenger.replace(k1=2.1e5, mu1=-3e5), om, 0.02)
    assert _sweep_jit._cache_size() == before
    # vmap over cars
    cars = jax.tree.map(lambda *a: jnp.stack(a), passenger, passenger.replace(k2=3e4))
    rc = jax.vmap(lambda c: asymptotic_steady_state(c, 30.0, 0.01))(cars)
    one = asymptotic_steady_state(passenger.replace(k2=3e4), 30.0, 0.01)
    np.testing.assert_allclose(rc.harmonics.cos[1], one.harmonics.cos, rtol=1e-13)


def test_input_errors(passenger):
    with pytest.raises(QcarInputError, match="order"):
        asymptotic_steady_state(passenger, 10.0, 0.01, order=0)
    with pytest.raises(ValueError, match="about"):
        asymptotic_steady_state(passenger, 10.0, 0.01, about="paper")
    with pytest.raises(QcarInputError, match="1-D"):
        asymptotic_sweep(passenger, jnp.ones((2, 2)), 0.01)
