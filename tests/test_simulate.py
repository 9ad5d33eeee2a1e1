"""Exact simulation against the linear frequency response, invariants and gradients."""

import diffrax
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import qcar_jax as qj


def linear_frf(car, omega, z0):
    """Complex amplitudes (X1, X2) of x - xs for z = z0 cos(wt), mu1 = 0 (2x2 complex solve)."""
    m1, m2, k1, k2, c2 = (float(getattr(car, k)) for k in ("m1", "m2", "k1", "k2", "c2"))
    w = omega
    Kd = np.array(
        [
            [k1 + k2 - w**2 * m1 + 1j * w * c2, -k2 - 1j * w * c2],
            [-k2 - 1j * w * c2, k2 - w**2 * m2 + 1j * w * c2],
        ]
    )
    F = z0 * np.array([-k2 - 1j * w * c2 + m1 * w**2, k2 + 1j * w * c2])
    return np.linalg.solve(Kd, F)


def slowest_decay(car):
    m1, m2, k1, k2, c2 = (float(getattr(car, k)) for k in ("m1", "m2", "k1", "k2", "c2"))
    M = np.diag([m1, m2])
    C = c2 * np.array([[1, -1], [-1, 1]])
    K = np.array([[k1 + k2, -k2], [-k2, k2]])
    Minv = np.linalg.inv(M)
    A = np.block([[np.zeros((2, 2)), np.eye(2)], [-Minv @ K, -Minv @ C]])
    return -np.max(np.linalg.eigvals(A).real)


@pytest.mark.parametrize("omega", [8.0, 30.0, 67.7])
def test_linear_case_matches_frequency_response(omega):
    car = qj.QuarterCar.preset("passenger").replace(mu1=0.0, c2=3000.0)
    z0 = 0.01
    # run until the slowest transient has decayed below 1e-12 of its start
    t_settle = np.log(1e12) / slowest_decay(car)
    T = 2 * np.pi / omega
    n0 = int(np.ceil(t_settle / T))
    ts = (n0 + np.linspace(0, 1, 41)) * T
    sim = qj.simulate(
        car,
        qj.Harmonic(z0=z0, omega=omega),
        ts[-1],
        ts=ts,
        solver=diffrax.Dopri8(),
        rtol=1e-12,
        atol=1e-15,
        max_steps=200_000,
    )
    X = linear_frf(car, omega, z0)
    x1s, x2s, _ = (float(v) for v in car.static_equilibrium())
    want1 = x1s + np.real(X[0] * np.exp(1j * omega * ts))
    want2 = x2s + np.real(X[1] * np.exp(1j * omega * ts))
    amp = np.abs(X)
    err1 = np.max(np.abs(np.asarray(sim.x1) - want1)) / amp[0]
    err2 = np.max(np.abs(np.asarray(sim.x2) - want2)) / amp[1]
    assert err1 < 1e-9 and err2 < 1e-9, (err1, err2)
    # derived channels are consistent: tire force, deflection
    np.testing.assert_allclose(
        np.asarray(sim.tire_force), -float(car.k1) * np.asarray(sim.x1), rtol=1e-13
    )


@pytest.mark.slow
def test_energy_conserved_without_damping():
    car = qj.QuarterCar.preset("passenger").replace(c2=0.0)
    x1s, x2s, _ = (float(v) for v in car.static_equilibrium())
    y0 = jnp.array([x1s + 0.004, x2s - 0.02, 0.1, -0.05])
    road = qj.Harmonic(z0=0.0, omega=0.0)
    E_rest = float(qj.mechanical_energy(car, x1s, x2s, 0.0, 0.0, 0.0))

    def drift(rtol):
        sim = qj.simulate(
            car,
            road,
            5.0,
            dt=0.01,
            y0=y0,
            rtol=rtol,
            atol=rtol * 1e-2,
            solver=diffrax.Dopri8(),
            max_steps=20_000,
        )
        E = qj.mechanical_energy(car, sim.x1 + sim.z, sim.x2, sim.v1, sim.v2, sim.z)
        assert float(jnp.std(sim.x2)) > 1e-3  # the motion is not trivial
        return float(jnp.max(jnp.abs(E - E[0]))) / (float(E[0]) - E_rest)

    loose, tight = drift(1e-8), drift(1e-12)
    # conserved to the integrator's tolerance: the drift is a small multiple of rtol
    # and falls with it (the gravity potential makes E ~ 70x the oscillation energy)
    assert tight < 1e-8, tight
    assert loose < 1e-4 and tight < 1e-2 * loose, (loose, tight)


@pytest.mark.slow
def test_escape_detected_and_truncated(passenger):
    sim = qj.simulate(passenger, qj.Harmonic(z0=0.2, omega=67.0), 2.0)
    assert bool(sim.escaped)
    saddle, _ = passenger.escape()
    n = int(sim.n_valid)
    assert 0 < n < sim.t.shape[0]
    assert np.all(np.isnan(np.asarray(sim.x1[n:])))
    assert float(sim.t_escape) == pytest.approx(float(sim.t[n - 1]), abs=1e-3)
    assert np.all(np.asarray(sim.x1[:n]) > float(saddle))
    cols = sim.columns()
    assert len(cols["t"]) == n and np.all(np.isfinite(cols["x1"]))
    # no escape for a gentle input, and no tension
    ok = qj.simulate(passenger, qj.Harmonic(z0=0.005, omega=30.0), 1.0)
    assert not bool(ok.escaped) and not bool(ok.tension) and int(ok.n_valid) == ok.t.shape[0]


def test_tension_flagged(passenger):
    # 30 mm at wheel hop lifts the tire's load through zero without escaping
    sim = qj.simulate(passenger, qj.Harmonic(z0=0.03, omega=67.0), 2.0)
    assert not bool(sim.escaped)
    assert bool(sim.tension) and 0 < float(sim.tension_fraction) < 0.5
    np.testing.assert_array_equal(np.asarray(sim.x1 > 0).mean(), float(sim.tension_fraction))


@pytest.mark.slow
def test_max_steps_is_an_error(passenger, eqx_raise):
    road = qj.Harmonic(z0=0.01, omega=30.0)
    sim = qj.simulate(passenger, road, 5.0, max_steps=50, throw=False)
    assert sim.result == diffrax.RESULTS.max_steps_reached
    with pytest.raises(Exception, match="maximum number of solver steps"):
        qj.simulate(passenger, road, 5.0, max_steps=50).x1.block_until_ready()


def test_gradient_matches_finite_differences(passenger):
    road = qj.Bump(height=0.05, length=1.0, speed=5.0, start=0.1)
    ts = jnp.linspace(0.0, 1.5, 151)

    def objective(car):
        sim = qj.simulate(
            car, road, 1.5, ts=ts, rtol=1e-13, atol=1e-15, solver=diffrax.Dopri8(), max_steps=20_000
        )
        # comfort and dynamic road-holding quantities, both O(1) here
        return jnp.mean(sim.a2**2) + 1e-6 * jnp.mean((sim.tire_force - car.weight) ** 2)

    J0 = float(objective(passenger))
    g = jax.grad(objective)(passenger)

    def central(name, h):
        v = float(getattr(passenger, name))
        fp = objective(passenger.replace(**{name: v + h}))
        fm = objective(passenger.replace(**{name: v - h}))
        return float(fp - fm) / (2 * h)

    for name in qj.PARAM_NAMES:
        v = abs(float(getattr(passenger, name)))
        # Richardson-extrapolated central differences: O(h^4) truncation (~1e-10 here),
        # solver noise ~1e-13 / 5e-4
        h = 1e-3 * v
        fd = (4 * central(name, h / 2) - central(name, h)) / 3
        # relative to the derivative, or to the natural scale J/p for weak ones (g)
        assert float(getattr(g, name)) == pytest.approx(fd, rel=1e-6, abs=1e-8 * J0 / v), name
