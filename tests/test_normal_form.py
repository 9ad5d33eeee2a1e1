"""The modal form reproduces the equations of motion; its frequencies are eig(A)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import qcar_jax as qj


def eom_acceleration(car, x, xd, z, zd, zdd):
    """Paper eq (3) solved for (x1'', x2'') in paper coordinates (independent of the library)."""
    m1, m2, k1, k2, c2, mu1, g = (float(getattr(car, k)) for k in qj.PARAM_NAMES)
    fs = k2 * (x[1] - x[0] - z) + c2 * (xd[1] - xd[0] - zd)
    a1 = (fs - k1 * x[0] - mu1 * x[0] ** 2 - m1 * g) / m1 - zdd
    a2 = (-fs - m2 * g) / m2
    return np.array([a1, a2])


CARS = {
    "passenger": qj.QuarterCar.preset("passenger"),
    "truck": qj.QuarterCar.preset("truck"),
    "hardening": qj.QuarterCar.preset("passenger").replace(mu1=-2e6, c2=300.0),
    "nonlinear-tire": qj.QuarterCar.preset("nonlinear-tire"),
}


@pytest.mark.parametrize("about", ["equilibrium", "origin"])
@pytest.mark.parametrize("name", sorted(CARS))
def test_modal_equations_reproduce_eom(name, about):
    car = CARS[name]
    nf = qj.normal_form(car, about)
    rng = np.random.default_rng(0)
    x1s, x2s, _ = (float(v) for v in car.static_equilibrium())
    for _ in range(20):
        x = np.array([x1s, x2s]) + rng.normal(scale=[0.01, 0.05])
        xd = rng.normal(scale=[0.5, 0.3])
        z, zd, zdd = rng.normal(scale=[0.02, 0.5, 20.0])
        want = eom_acceleration(car, x, xd, z, zd, zdd)
        y, yd = nf.to_modal(jnp.asarray(x)), nf.P_inv @ jnp.asarray(xd)
        ydd = nf.modal_acceleration(y, yd, z, zd, zdd)
        got = np.asarray(nf.P @ ydd)
        scale = np.max(np.abs(want)) + 1.0
        np.testing.assert_allclose(got, want, rtol=0, atol=1e-12 * scale)
        np.testing.assert_allclose(np.asarray(nf.to_physical(y)), x, rtol=1e-14, atol=1e-16)


@pytest.mark.parametrize("about", ["equilibrium", "origin"])
def test_frequencies_are_eigenvalues_and_scaling(passenger, about):
    nf = qj.normal_form(passenger, about)
    ev = np.sort(np.linalg.eigvals(np.asarray(nf.A)).real)
    np.testing.assert_allclose(np.asarray(nf.omega) ** 2, ev, rtol=1e-13)
    assert float(nf.omega[0]) < float(nf.omega[1])
    P, Q = np.asarray(nf.P), np.asarray(nf.P_inv)
    np.testing.assert_allclose(Q @ P, np.eye(2), atol=1e-13)
    np.testing.assert_allclose(Q @ np.asarray(nf.A) @ P, np.diag(ev), atol=1e-9 * ev[1])
    # stated scaling: q1 - q2 = -1 in mode 1 and +1 in mode 2
    np.testing.assert_allclose(P[0] - P[1], [-1.0, 1.0], atol=1e-14)
    # modal damping: rank one, acting through (y2' - y1') in both modes
    D = np.asarray(nf.modal_damping)
    np.testing.assert_allclose(D[:, 0], -D[:, 1], rtol=1e-13)
    assert abs(np.linalg.det(D)) < 1e-12 * np.abs(D).max() ** 2
    # A is not symmetric and P^-1 != P^T (erratum 3)
    assert not np.allclose(Q, P.T)


def test_quadratic_terms_in_both_modes(passenger):
    G = np.asarray(qj.normal_form(passenger).quadratic)
    # erratum 6: the second modal equation's quadratic terms are Q21/Q11 times the first's
    Q = np.asarray(qj.normal_form(passenger).P_inv)
    np.testing.assert_allclose(G[1], G[0] * Q[1, 0] / Q[0, 0], rtol=1e-13)
    assert abs(G[1, 0] / G[0, 0]) > 50  # ~77 for a car


def test_gravity_terms(passenger):
    assert np.all(np.asarray(qj.normal_form(passenger).gravity) == 0)
    g0 = np.asarray(qj.normal_form(passenger, "origin").gravity)
    P = np.asarray(qj.normal_form(passenger, "origin").P)
    np.testing.assert_allclose(P @ g0, [-9.81, -9.81], rtol=1e-14)


def test_normal_form_jit_vmap_grad(passenger):
    batch = jax.tree_util.tree_map(lambda x: x * jnp.array([1.0, 1.1, 0.9]), passenger)
    om = jax.jit(jax.vmap(lambda c: qj.normal_form(c).omega))(batch)
    for i in range(3):
        one = jax.tree_util.tree_map(lambda x, i=i: x[i], batch)
        np.testing.assert_allclose(om[i], qj.normal_form(one).omega, rtol=1e-14)
    # d omega2 / d mu1 by grad vs central differences
    f = lambda mu: qj.normal_form(passenger.replace(mu1=mu)).omega[1]
    h = 1e2
    fd = (f(1e6 + h) - f(1e6 - h)) / (2 * h)
    assert float(jax.grad(f)(jnp.asarray(1e6))) == pytest.approx(float(fd), rel=1e-7)
