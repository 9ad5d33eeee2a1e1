"""Multiple scales near resonance: backbones, frequency response, folds.

Oracles: the classical single-oscillator backbone (and a shooting measurement of it),
free periodic orbits of the exact undamped system (scipy DOP853 shooting), and the exact
forced steady state by harmonic balance (`test_asymptotic.hb_reference`).
"""

import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.integrate import solve_ivp

from qcar_jax.steady._multiple_scales import (
    CUSP_R,
    backbone,
    fold_points,
    frequency_response,
    modal_backbone,
    resonance_parameters,
    response_curve,
)
from test_asymptotic import hb_reference


def _shoot_period(rhs, y0_fixed, i_free, guess, T_guess, rtol=1e-12):
    """Symmetric periodic orbit from a turning point: unknowns (y0[i_free], T/2), zero
    velocities at T/2. Returns (T, y0)."""
    n = len(y0_fixed)
    x = np.array([guess, T_guess / 2])

    def shoot(x):
        y0 = np.concatenate([np.array(y0_fixed, float), np.zeros(n)])
        y0[i_free] = x[0]
        sol = solve_ivp(rhs, (0, x[1]), y0, method="DOP853", rtol=rtol, atol=1e-16)
        return sol.y[n:, -1]

    for _ in range(20):
        F = shoot(x)
        J = np.zeros((n, 2))
        for i in range(2):
            h = 1e-7 * (abs(x[i]) + 1e-6)
            d = np.zeros(2)
            d[i] = h
            J[:, i] = (shoot(x + d) - shoot(x - d)) / (2 * h)
        step = np.linalg.lstsq(J, -F, rcond=None)[0]
        x = x + step
        if abs(step[1]) < 1e-14 * x[1]:
            break
    y0 = np.concatenate([np.array(y0_fixed, float), np.zeros(n)])
    y0[i_free] = x[0]
    return 2 * x[1], y0


def nnm_frequency(p, mode, amp):
    """Frequency [rad/s] and first-harmonic tire-deflection amplitude [m] of the exact
    undamped (c2 = 0) free periodic orbit continuing linear mode ``mode``, from paper eq (3)
    written for xi = x - xs (static residual kept, so no cancellation)."""
    m1, m2, k1, k2, mu1, g = (p[k] for k in ("m1", "m2", "k1", "k2", "mu1", "g"))
    W = (m1 + m2) * g
    x1s = -2 * W / (k1 + np.sqrt(k1**2 - 4 * mu1 * W))
    x2s = x1s - m2 * g / k2
    r1 = k2 * (x2s - x1s) - k1 * x1s - mu1 * x1s**2 - m1 * g
    r2 = -k2 * (x2s - x1s) - m2 * g

    def rhs(t, y):
        a, b, va, vb = y
        s = k2 * (b - a)
        return [va, vb, (s - k1 * a - mu1 * (2 * x1s * a + a * a) + r1) / m1, (-s + r2) / m2]

    kap = k1 + 2 * mu1 * x1s
    lam, V = np.linalg.eig(np.diag([1 / m1, 1 / m2]) @ np.array([[kap + k2, -k2], [-k2, k2]]))
    o = np.argsort(lam)
    lam, V = lam[o], V[:, o]
    j = mode - 1
    dom = 1 if mode == 1 else 0  # the coordinate that dominates the mode is fixed
    fixed = [0.0, 0.0]
    fixed[dom] = amp
    T, y0 = _shoot_period(
        rhs, fixed, 1 - dom, V[1 - dom, j] / V[dom, j] * amp, 2 * np.pi / np.sqrt(lam[j])
    )
    w = 2 * np.pi / T
    ts = np.linspace(0, T, 257)[:-1]
    sol = solve_ivp(rhs, (0, T), y0, method="DOP853", rtol=1e-12, atol=1e-16, t_eval=ts)
    c1 = 2 * np.mean(sol.y[0] * np.cos(w * ts))
    s1 = 2 * np.mean(sol.y[0] * np.sin(w * ts))
    return w, np.hypot(c1, s1)


def test_single_mode_reduction():
    """One mode alone: omega = omega0 - 5 alpha^2 a^2 / (12 omega0^3), for either slot."""
    w0, alpha = 3.0, 0.7
    omega = jnp.array([w0, 11.0])
    kp = modal_backbone(omega, jnp.array([[-alpha, 0.0, 0.0], [0.0, 0.0, 0.0]]))
    classical = -5 * alpha**2 / (12 * w0**3)
    np.testing.assert_allclose(kp[0], classical, rtol=1e-14)
    kp2 = modal_backbone(jnp.array([0.5, w0]), jnp.array([[0.0, 0.0, 0.0], [0.0, 0.0, -alpha]]))
    np.testing.assert_allclose(kp2[1], classical, rtol=1e-14)


def test_classical_backbone_measured():
    """The classical formula itself, against the measured period of x'' + w0^2 x + a x^2 = 0."""
    w0, alpha = 2.0, 1.5
    rhs = lambda t, y: [y[1], -(w0**2) * y[0] - alpha * y[0] ** 2]
    est = []
    amps = (0.02, 0.04)
    for x0 in amps:
        T, _ = _shoot_period(lambda t, y: rhs(t, y), [x0], 0, x0, 2 * np.pi / w0)
        # first-harmonic amplitude of the orbit
        w = 2 * np.pi / T
        ts = np.linspace(0, T, 257)[:-1]
        sol = solve_ivp(rhs, (0, T), [x0, 0.0], method="DOP853", rtol=1e-12, atol=1e-16, t_eval=ts)
        a = 2 * np.mean(sol.y[0] * np.cos(w * ts))
        est.append((w - w0) / a**2)
    rich = (4 * est[0] - est[1]) / 3  # the O(a^2) remainder removed
    np.testing.assert_allclose(rich, -5 * alpha**2 / (12 * w0**3), rtol=1e-4)


@pytest.mark.parametrize("mode, amps", [(1, (0.02, 0.04)), (2, (0.002, 0.004))])
def test_two_mode_backbone_vs_free_oscillation(passenger, mode, amps):
    """kappa_j (with the coupling through the other mode) = lim (omega - omega_j)/A^2 of
    the exact system's free oscillations, c2 = 0; the uncoupled estimate is clearly off."""
    car = passenger.replace(c2=0.0)
    p = car.to_dict()
    rp = resonance_parameters(car)
    j = mode - 1
    est = []
    for a in amps:
        w, A = nnm_frequency(p, mode, a)
        est.append((w - float(rp.omega[j])) / A**2)
    rich = (4 * est[0] - est[1]) / 3  # amplitudes in ratio 2: O(A^2) error removed
    kap = float(backbone(car)[j])
    np.testing.assert_allclose(rich, kap, rtol=1e-4)
    # the same formula with the other mode's contributions dropped (the paper's
    # one-equation quadratic terms) misses the exact value by far more than the tolerance
    from qcar_jax import normal_form

    nf = normal_form(car)
    G = np.asarray(nf.quadratic).copy()
    G[1 - j, :] = 0.0  # the other modal equation gets no quadratic forcing
    G[j, 1] = 0.0
    unc = float(modal_backbone(nf.omega, jnp.asarray(G))[j] / nf.P[0, j] ** 2)
    assert abs(unc / kap - 1) > 1e-2


def test_backbone_origin_vs_equilibrium(passenger):
    """About x = 0 (the paper) the backbone differs; with negligible gravity both agree."""
    b_eq, b_or = backbone(passenger), backbone(passenger, "origin")
    assert np.all(np.abs(np.asarray(b_or) / np.asarray(b_eq) - 1) > 0.1)
    light = passenger.replace(g=1e-9)
    np.testing.assert_allclose(backbone(light, "origin"), backbone(light), rtol=1e-9)


def test_backbone_gradient(passenger):
    """d kappa_j / d parameter against central differences."""
    names = ("m1", "m2", "k1", "k2", "mu1")
    f = jax.jit(lambda car: backbone(car))
    J = jax.jacobian(f)(passenger)
    for n in names:
        v = float(getattr(passenger, n))
        h = 1e-5 * v
        fd = (f(passenger.replace(**{n: v + h})) - f(passenger.replace(**{n: v - h}))) / (2 * h)
        np.testing.assert_allclose(getattr(J, n), fd, rtol=1e-7, err_msg=n)


def test_normal_form_json_has_backbone(passenger, tmp_path):
    from qcar_jax.cli import main

    out = tmp_path / "nf.json"
    assert main(["normal-form", "--out", str(out)]) == 0
    d = json.loads(out.read_text())
    np.testing.assert_allclose(d["backbone"], backbone(passenger), rtol=1e-12)
    assert main(["normal-form", "--about", "origin", "--out", str(out)]) == 0
    d = json.loads(out.read_text())
    np.testing.assert_allclose(d["backbone"], backbone(passenger, "origin"), rtol=1e-12)


def test_frequency_response_vs_exact_steady_state(passenger):
    """Light damping near wheel hop: the frequency-response equation against the exact
    steady state (harmonic balance), within 2 %, where the linear response is 7-20 % off."""
    car = passenger.replace(c2=30.0)
    p = car.to_dict()
    rp = jax.tree.map(np.asarray, resonance_parameters(car))
    z0 = 2e-4
    peak = rp.omega[1] + rp.kappa[1] * (rp.forcing[1] * z0 / rp.mu[1]) ** 2
    worst_lin = 0.0
    for om in peak + np.linspace(-0.4, 0.4, 5):
        xi, t, _ = hb_reference(p, float(om), z0, nt=48)
        A_ex = np.hypot(2 * np.mean(xi[0] * np.cos(om * t)), 2 * np.mean(xi[0] * np.sin(om * t)))
        A, stable = frequency_response(car, om, z0, mode=2)
        assert int(np.sum(np.isfinite(A))) == 1 and bool(stable[0])
        assert abs(A_ex / float(A[0]) - 1) < 0.02, om
        A_lin = rp.forcing[1] * z0 / np.hypot(om - rp.omega[1], rp.mu[1])
        worst_lin = max(worst_lin, abs(A_ex / A_lin - 1))
    assert worst_lin > 0.07


def test_frequency_response_roots_and_branches(passenger):
    """Every returned amplitude solves the equation; response_curve inverts it; the
    middle root of a three-root band is unstable."""
    car = passenger.replace(c2=30.0)
    z0 = 1e-3
    rp = resonance_parameters(car)
    w, k, mu, F = (
        float(rp.omega[1]),
        float(rp.kappa[1]),
        float(rp.mu[1]),
        float(rp.forcing[1]) * z0,
    )
    om = jnp.linspace(w - 40 * mu, w + 5 * mu, 400)
    A, stable = frequency_response(car, om, z0, mode=2)
    A, stable, om = np.asarray(A), np.asarray(stable), np.asarray(om)
    fin = np.isfinite(A)
    sig = (om - w)[:, None]
    res = ((sig - k * A**2) ** 2 + mu**2) * A**2 - F**2
    assert np.all(np.abs(res[fin]) <= 1e-9 * F**2)
    three = fin.sum(1) == 3
    assert three.any() and (fin.sum(1) == 1).any()
    assert not stable[three, 1].any() and stable[three][:, [0, 2]].all()
    Aq = np.linspace(0.2, 0.95, 7) * F / mu
    lo, hi = response_curve(car, Aq, z0, mode=2)
    for wq, a in zip(np.concatenate([lo, hi]), np.concatenate([Aq, Aq]), strict=True):
        got, _ = frequency_response(car, wq, z0, mode=2)
        assert np.nanmin(np.abs(np.asarray(got) - a)) < 1e-9 * a


def test_fold_points(passenger):
    """Folds: double roots of the cubic, bounding the three-root band; cusp threshold."""
    car = passenger.replace(c2=30.0)
    z0 = 1e-3
    fp = fold_points(car, z0, mode=2)
    assert bool(fp.exists) and float(fp.r) > CUSP_R
    rp = resonance_parameters(car)
    k, mu = float(rp.kappa[1]), float(rp.mu[1])
    F = float(rp.forcing[1]) * z0
    w = float(rp.omega[1])
    for i in range(2):
        u, sig = float(fp.amplitude[i]) ** 2, float(fp.omega[i]) - w
        f = ((sig - k * u) ** 2 + mu**2) * u - F**2
        df = 3 * k**2 * u**2 - 4 * sig * k * u + sig**2 + mu**2
        assert abs(f) < 1e-9 * F**2 and abs(df) < 1e-7 * (sig**2 + mu**2)
        uo = float(fp.jump_to[i]) ** 2
        assert abs(((sig - k * uo) ** 2 + mu**2) * uo - F**2) < 1e-9 * F**2
    lo, hi = sorted(np.asarray(fp.omega))
    eps = 1e-3 * (hi - lo)
    n = lambda o: int(np.sum(np.isfinite(np.asarray(frequency_response(car, o, z0, mode=2)[0]))))
    assert n(lo + eps) == 3 and n(hi - eps) == 3 and n(lo - eps) == 1 and n(hi + eps) == 1
    # softening (kappa < 0): an upward sweep jumps up at the lower fold (lower frequency)
    assert k < 0 and float(fp.omega_up) == hi and float(fp.omega_down) == lo
    assert float(fp.amplitude[0]) > float(fp.amplitude[1])
    # The cusp, derived here from the frequency-response equation alone (not from the
    # threshold that defines `exists`): d/du of its left side has a double root at
    # sigma = sign(kappa) sqrt(3) mu, u = 2 sigma / (3 kappa), where F^2 = 8 mu^3 /
    # (3 sqrt(3) |kappa|). 5 % below it (in F^2) no detuning has three roots (NumPy's
    # cubic roots on a fine grid) and no folds are reported; 5 % above, a narrow band
    # of three roots opens, folds are reported, and the package finds the three roots.
    F2_cusp = 8 * mu**3 / (3 * np.sqrt(3) * abs(k))
    sig = np.sign(k) * mu * np.linspace(0.0, 6.0, 6001)
    for ratio, folds in ((0.95, False), (1.05, True)):
        F2 = ratio * F2_cusp
        three = []
        for s in sig:
            r = np.roots([k**2, -2 * s * k, s**2 + mu**2, -F2])
            real = r.real[np.abs(r.imag) < 1e-9 * np.abs(r)]
            if np.sum(real > 0) == 3:
                three.append(s)
        assert bool(three) == folds, ratio
        zr = np.sqrt(F2) / float(rp.forcing[1])
        assert bool(fold_points(car, zr, mode=2).exists) == folds, ratio
        if folds:
            o = w + float(np.median(three))
            got = frequency_response(car, o, zr, mode=2)[0]
            assert int(np.sum(np.isfinite(np.asarray(got)))) == 3
