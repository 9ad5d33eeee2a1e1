"""The KKT polish of the tuning solve (docs/tuning.md, "Tuning"): its residual F and
Jacobian (Hessian of the Lagrangian by central differences of the exact gradient)
against forward-over-reverse automatic differentiation of the KKT system, from the
evaluations that one Newton iteration of the solve's loop takes (`_tuning_solve`)."""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from qcar_jax import QuarterCar
from qcar_jax.ride._spectral import RoadSpectrum
from qcar_jax.ride._tuning import _kkt, make_problem
from qcar_jax.ride._tuning_solve import kkt_system


@eqx.filter_jit
def _both(problem, z, w, act):
    exact = jax.jacfwd(lambda z: _kkt(problem, z, w, act))(z)
    F, Jz = kkt_system(problem, w, z, act)
    return _kkt(problem, z, w, act), exact, F, Jz


def test_kkt_jacobian_by_differences_of_the_exact_gradient():
    """ISO C band, k2 and c2 tuned with a travel limit (and the default static sag
    limit), at a point off the optimum with the travel, the sag and the upper bound of c2
    active and nonzero multipliers.
    F must equal `_kkt` to rounding; the Jacobian must match jacfwd(F): the constraint
    and multiplier blocks exactly (they are dg and the identity, no differencing), the
    Hessian block to 1e-8 relative (central differences with h = 1e-5 max(1, |u|):
    truncation ~h^2 |grad^3 L| ~ 1e-10, rounding ~eps/h ~ 1e-11; measured ~2e-11 on the
    band-method cases of docs/tuning.md)."""
    car = QuarterCar.preset("passenger")
    road = RoadSpectrum.iso8608("C", 20.0)
    # 32 band nodes (the default 256 compiles slower; the check is of derivatives of the
    # same discretised metrics, so the quadrature's accuracy does not enter)
    problem = make_problem(car, road, method="band", weighting="none", max_travel=0.012, nodes=32)
    nc, n = len(problem.constraint_names), len(problem.names)
    z = jnp.concatenate([jnp.array([-0.4, 0.3]), jnp.array([0.2, 0.05, 0.0, 0.3, 0.0, 0.0])])
    act = jnp.zeros(nc + 2 * n, bool).at[jnp.array([0, 1, 3])].set(True)
    F_ref, exact, F, Jz = _both(problem, z, jnp.asarray(0.5), act)
    np.testing.assert_allclose(F, F_ref, rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(Jz[:, n:], exact[:, n:], rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(Jz[n:, :n], exact[n:, :n], rtol=1e-12, atol=1e-15)
    hess = np.asarray(exact[:n, :n])
    err = np.max(np.abs(np.asarray(Jz[:n, :n]) - hess)) / np.max(np.abs(hess))
    assert err < 1e-8
    assert np.max(np.abs(hess)) > 1e-3  # a non-trivial Hessian was compared
