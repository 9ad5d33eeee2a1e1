"""Periodic orbits with flight phases (unilateral tire contact), against independent oracles.

The reference is SciPy's ``solve_ivp`` (DOP853, rtol 1e-12) in the absolute paper
coordinates of docs/model.md (x1 tire elongation, gravity explicit, tire force
-(k1 x1 + mu1 x1^2) for x1 <= 0 and 0 for x1 > 0), with lift-off and touchdown located by
its event root finder and the integration restarted in the other mode at each switch: it
shares no code and no coordinates with qcar_jax's z0-scaled shooting (fixed Dopri8 steps
between switching times that are Newton unknowns).
"""

import numpy as np
import pytest
from scipy.integrate import solve_ivp

import qcar_jax as qj
from qcar_jax.steady._periodic import HarmonicBalance

OMEGA, Z0, H = 70.0, 0.03, 4  # wheel hop, z0 = 3 cm: one flight over 42 % of the period


def scipy_contact_run(p, om, z0, y0, t1, quad_H=0, rtol=1e-12, atol=1e-16):
    """Integrate the paper-coordinate equations from y0 = (x1, x2, v1, v2) over [0, t1]
    with the switches located; returns (final state, switch times, Fourier quadratures of
    (x1, x2) over [0, t1] as (2, 2 quad_H + 1) [mean, cos k, sin k] when quad_H)."""
    m1, m2, k1, k2, c2, mu1, g = (p[k] for k in ("m1", "m2", "k1", "k2", "c2", "mu1", "g"))
    k = np.arange(1, quad_H + 1)

    def rhs(t, y, contact):
        x1, x2, v1, v2 = y[:4]
        c, s = np.cos(om * t), np.sin(om * t)
        z, zd, zdd = z0 * c, -z0 * om * s, -z0 * om**2 * c
        fs = k2 * (x2 - x1 - z) + c2 * (v2 - v1 - zd)
        tire = (k1 * x1 + mu1 * x1**2) if contact else 0.0
        d = [v1, v2, (fs - tire - m1 * g) / m1 - zdd, (-fs - m2 * g) / m2]
        if quad_H:
            b = np.concatenate([[0.5], np.cos(k * om * t), np.sin(k * om * t)])
            d += list((np.outer(y[:2], b) * om / np.pi).ravel())
        return d

    def lift(t, y, contact):
        return y[0]

    def touch(t, y, contact):
        return y[0]

    lift.terminal, lift.direction = True, 1.0
    touch.terminal, touch.direction = True, -1.0
    y = np.concatenate([y0, np.zeros(2 * (2 * quad_H + 1))]) if quad_H else np.array(y0, float)
    t, switches = 0.0, []
    contact = bool(y[0] < 0 or (y[0] == 0 and y[2] <= 0))
    while True:
        sol = solve_ivp(
            rhs, (t, t1), y, method="DOP853", rtol=rtol, atol=atol,
            events=lift if contact else touch, args=(contact,),
        )
        y, t = sol.y[:, -1].copy(), sol.t[-1]
        if sol.status != 1:
            break
        switches.append(t)
        y[0], contact = 0.0, not contact
    q = y[4:].reshape(2, 2 * quad_H + 1) if quad_H else None
    return y[:4], np.array(switches), q


def _err(h, ref, f):
    """Largest difference of coefficient ``f`` of unbatched h from point 0 of ref [m]."""
    return float(np.max(np.abs(np.asarray(getattr(h, f)) - np.asarray(getattr(ref, f))[0])))


@pytest.fixture(scope="module")
def uni(passenger):
    return passenger.with_contact("unilateral")


@pytest.fixture(scope="module")
def params(passenger):
    return {k: float(getattr(passenger, k)) for k in qj.PARAM_NAMES}


@pytest.fixture(scope="module")
def orbit(uni):
    """The default exact method for a unilateral car (shooting with the switches located,
    started from harmonic balance) at the test point."""
    # 4 points: the program of the test below; 20 rad/s stays on the road at z0 = 3 cm
    om = np.array([OMEGA, 20.0, 100.0, 130.0])
    r = qj.exact_sweep(uni, om, Z0, harmonics=H, chunk_size=4)
    assert bool(r.converged[0]) and int(r.flights[0]) == 1
    return r


def test_shooting_equals_long_simulation_from_rest(orbit, params, uni):
    x1s, x2s, _ = (float(a) for a in uni.static_equilibrium())
    T = 2 * np.pi / OMEGA
    y, prev = np.array([x1s, x2s, 0.0, 0.0]), None
    for _ in range(60):  # 10 periods a block until the period-10 map is settled
        y, _, _ = scipy_contact_run(params, OMEGA, Z0, y, 10 * T)
        if prev is not None and np.max(np.abs(y - prev)) < 1e-12 * Z0:
            break
        prev = y
    else:
        pytest.fail("the simulation from rest did not settle")
    _, sw, q = scipy_contact_run(params, OMEGA, Z0, y, T, quad_H=H)
    h = orbit.harmonics
    err = max(
        np.max(np.abs(h.mean[0] - (q[:, 0] - [x1s, x2s]))),
        np.max(np.abs(h.cos[0] - q[:, 1 : H + 1])),
        np.max(np.abs(h.sin[0] - q[:, H + 1 :])),
    )
    # measured 2e-13 z0 with 96 steps a period; the default 32 steps and the extrapolated
    # last Newton step stay within 2.4e-10 z0 of a 128-step solve over the benchmark sweep
    # (docs/sweeps.md); the bound 1e-9 z0 (the settling test stops at 1e-12 z0)
    assert err < 1e-9 * Z0, err / Z0
    # the flight is real (the wheel is airborne over 42 % of the period) and located:
    # lift-off and touchdown times from SciPy's event finder give the same fraction
    assert len(sw) == 2
    assert abs(float(orbit.airborne_fraction[0]) - (sw[1] - sw[0]) / T) < 1e-9
    assert 0.3 < float(orbit.airborne_fraction[0]) < 0.5
    assert float(orbit.max_gap[0]) > 0.02  # the wheel flies by ~3 cm
    assert not bool(orbit.tire_tension[0])  # a unilateral tire never pulls


def test_floquet_multipliers_equal_finite_difference_monodromy(orbit, params, uni):
    x1s, x2s, _ = (float(a) for a in uni.static_equilibrium())
    T = 2 * np.pi / OMEGA
    y0 = np.asarray(orbit.state0[0]) + [x1s, x2s, 0.0, 0.0]
    # scaled state (u, du/dtau) of the library: xi = z0 u, d xi/dt = z0 omega du/dtau
    S = np.array([Z0, Z0, Z0 * OMEGA, Z0 * OMEGA])
    eps = 1e-4
    cols = []
    for i in range(4):
        d = np.zeros(4)
        d[i] = eps * S[i]
        yp, _, _ = scipy_contact_run(params, OMEGA, Z0, y0 + d, T)
        ym, _, _ = scipy_contact_run(params, OMEGA, Z0, y0 - d, T)
        cols.append((yp - ym) / (2 * eps) / S)
    Phi_fd = np.stack(cols, axis=1)
    Phi = np.asarray(orbit.monodromy[0])
    # central differences: truncation ~eps^2, integration noise ~1e-12 / eps = 1e-8
    assert np.max(np.abs(Phi - Phi_fd)) < 1e-6 * np.max(np.abs(Phi_fd))
    mult = np.sort_complex(np.linalg.eigvals(Phi_fd))
    np.testing.assert_allclose(
        np.sort_complex(np.asarray(orbit.floquet[0])), mult, atol=1e-6
    )
    assert 0.5 < float(orbit.max_floquet[0]) < 1.0 and bool(orbit.stable[0])


@pytest.mark.slow
def test_harmonic_balance_error_falls_with_harmonics(orbit, uni):
    """Harmonic balance with the piecewise force at the collocation points converges
    slowly (the force has a kink at lift-off and touchdown): its error against shooting,
    per number of harmonics, must fall (measured: see docs/sweeps.md)."""
    errs = {}
    for Hh in (16, 32, 64):
        # 16 H collocation points (the kink's aliasing dominates at the default 4 H) and the
        # truncation check off on purpose
        hb = HarmonicBalance(harmonics=Hh, samples=16 * Hh, tail_tol=1.0)
        r = qj.periodic_steady_state(uni, OMEGA, Z0, harmonics=H, method=hb)
        assert bool(r.converged)
        errs[Hh] = max(
            _err(r.harmonics, orbit.harmonics, f)
            for f in ("mean", "cos", "sin")
        ) / Z0
    print("HB error vs shooting [z0] per harmonics:", errs)
    # a kinked force: the error falls roughly like N^-2 in the collocation points (the
    # quadrature of the kink), irregularly (where the kink falls between two points):
    # measured 2.8e-5, 5.8e-6, 7.0e-7 z0; at least 1.5x per doubling, 8x over the three
    assert errs[32] < errs[16] / 1.5 and errs[64] < errs[32] / 1.5
    assert errs[64] < errs[16] / 8
    assert errs[64] > 1e-8  # HB alone misses the 1e-8 z0 contract: shooting is needed


def test_below_lift_off_both_contact_models_agree_to_rounding(passenger, uni):
    om = np.array([5.0, 20.0, 40.0, 110.0])  # z0 = 1 cm: the tire stays loaded here
    bi = qj.exact_sweep(passenger, om, 0.01, harmonics=H, chunk_size=4)
    un = qj.exact_sweep(uni, om, 0.01, harmonics=H, chunk_size=4)
    assert np.all(bi.converged) and np.all(un.converged) and np.all(bi.x1_max < 0)
    # the same harmonic-balance arithmetic in two compiled programs: measured 1.4e-20 m
    # apart (last-bit differences of fused operations); 1e-15 m is 1e5 below the Newton
    # tolerance
    for f in ("mean", "cos", "sin"):
        np.testing.assert_allclose(
            getattr(bi.harmonics, f), getattr(un.harmonics, f), rtol=0, atol=1e-15
        )
    np.testing.assert_allclose(bi.max_floquet, un.max_floquet, rtol=1e-13)
    assert np.all(un.airborne_fraction == 0) and np.all(un.flights == 0)


def test_sweep_shoots_only_the_flying_points(orbit, passenger):
    """A sweep mixing points on the road and in flight (docs/sweeps.md, "Unilateral
    contact"): the point that stays on the road keeps the harmonic-balance result of the
    bilateral model, the flying ones are shot with the switches located."""
    om = np.asarray(orbit.omega)
    bi = qj.exact_sweep(passenger, om, Z0, harmonics=H, chunk_size=4)
    assert bool(bi.x1_max[1] < 0) and int(orbit.flights[1]) == 0
    # the same harmonic-balance arithmetic in two compiled programs (rounding only, see
    # the test above)
    for f in ("mean", "cos", "sin"):
        np.testing.assert_allclose(
            getattr(orbit.harmonics, f)[1], getattr(bi.harmonics, f)[1], rtol=0, atol=1e-15
        )
    assert int(orbit.iterations[1]) == int(bi.iterations[1])  # HB Newton steps, not shooting
    fly = np.array([0, 2, 3])
    assert np.all(orbit.converged[fly]) and np.all(orbit.flights[fly] == 1)
    assert np.all(orbit.airborne_fraction[fly] > 0.1) and np.all(bi.tire_tension[fly])
    assert np.all(orbit.iterations[fly] == 2)  # two integrations, the last step extrapolated
