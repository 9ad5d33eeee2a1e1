"""Folds and jumps of the exact frequency response: neighbour-started up/down sweeps
and pseudo-arclength continuation of the harmonic-balance solution in omega.

For light damping and strong forcing the response curve folds (the softening tire
bends the wheel-hop peak to lower frequency): over a band of omega there are three
periodic orbits, two stable and one unstable, and a slow sweep jumps at the folds.

* `sweep_up_down`: each point is started from its neighbour's solution (one
  ``lax.scan`` per direction), so the up-sweep follows the upper branch to its
  fold and jumps, the down-sweep the other way: both stable branches and the jump
  points, the hysteresis loop.
* `continuation`: pseudo-arclength continuation of the HB equations R(c, omega) = 0
  in (c, omega) (bordered Newton corrector, adaptive step), which passes the folds
  and traces the unstable middle branch as well; each point carries its Floquet
  multipliers (Magnus monodromy) and the folds are where d omega / ds changes sign.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from ..model._car import QuarterCar
from ._floquet import magnus_monodromy
from ._harmonic_balance import HarmonicBalance, hb_solve, hb_system
from ._harmonics import Harmonics, pad_harmonics
from ._orbit import start_vector
from ._scaled import from_vec, scaled_point

__all__ = ["Branch", "continuation", "sweep_up_down"]


def sweep_up_down(
    car: QuarterCar, omegas, z0, *, harmonics: int = 3, method: HarmonicBalance | None = None
):
    """Up- and down-sweeps over ``omegas`` [rad/s] (sorted ascending), z0 [m].

    Returns ``(up, down)``, two `SteadyState` over ``omegas`` (``down`` is
    reported in the same ascending order). Each point starts from its neighbour's
    converged harmonic-balance coefficients (the first from the linear response);
    where the two differ the response is multivalued, and the jumps are where
    ``up`` (resp. ``down``) changes branch.
    """
    method = method or HarmonicBalance()
    H = int(harmonics)
    H_hb = method.hb_size(H)
    om = jnp.asarray(omegas, dtype=float)

    @jax.jit
    def run(car, om, z0):
        c0 = start_vector(car, om[0], z0, None, H_hb, 1)

        def step(c, w):
            res, c_new = method.solve(car, w, z0, c, H)

            def retry(_):  # past a fold Newton may not reach the other branch: restart
                g = start_vector(car, w, z0, None, H_hb, 1)  # from the linear response
                return method.solve(car, w, z0, g, H)

            res, c_new = jax.lax.cond(res.converged, lambda _: (res, c_new), retry, None)
            c_next = jnp.where(res.converged, c_new, c)
            return c_next, (res, jnp.where(res.converged, c_new, jnp.nan))

        _, (up, c_up) = jax.lax.scan(step, c0, om)
        c1 = start_vector(car, om[-1], z0, None, H_hb, 1)
        _, (down, c_dn) = jax.lax.scan(step, c1, om[::-1])
        down, c_dn = jax.tree.map(lambda a: a[::-1], (down, c_dn))

        # repair: just past a fold a sweep must jump to the other branch, which the
        # opposite sweep has found: restart its failed points from those coefficients
        def fix(res, c_other):
            def one(r, w, c):
                alt = method.solve(car, w, z0, jnp.nan_to_num(c), H)[0]
                return jax.tree.map(lambda a, b: jnp.where(r.converged, a, b), r, alt)

            return jax.vmap(one)(res, om, c_other)

        return fix(up, c_dn), fix(down, c_up)

    return run(car, om, jnp.asarray(z0, dtype=float))


class Branch(eqx.Module):
    """A continued branch of periodic orbits (arrays over the branch points).

    ``omega`` [rad/s]; ``harmonics`` (`Harmonics` of xi [m]); ``converged`` (every
    point kept is a converged corrector solution, so all True; the flag of
    `SteadyState`); ``max_floquet`` and ``stable``; ``folds``: indices of the points
    where d omega/ds changes sign (fold / jump points), with ``fold_omega`` [rad/s] and
    ``fold_amplitude`` (the first-harmonic x1 amplitude there [m]).
    """

    omega: np.ndarray
    harmonics: Harmonics
    converged: np.ndarray
    max_floquet: np.ndarray
    stable: np.ndarray
    folds: np.ndarray
    fold_omega: np.ndarray
    fold_amplitude: np.ndarray


#: corrector convergence: Newton step in (c, 1e-3 omega) below this
CORRECTOR_TOL = 1e-9


def _arclength_ops(car: QuarterCar, z0: float, Hh: int, N: int):
    """(corrector(Xp, t), tangent(X, t_prev)) of the HB equations R(c, omega) = 0 in
    X = (c, omega), jitted: a bordered Newton corrector (8 steps) orthogonal to t."""

    @jax.jit
    def augmented(X):
        c, w = X[:-1], X[-1]
        residual, jacobian, _ = hb_system(scaled_point(car, w, z0), Hh, N)
        R = residual(c, w)
        J = jacobian(c, w)
        Rw = jax.jacfwd(lambda ww: residual(c, ww))(w)
        return R, jnp.concatenate([J, Rw[:, None]], axis=1)

    @jax.jit
    def corrector(Xp, t):
        def body(i, s):
            X, _ = s
            R, A = augmented(X)
            F = jnp.concatenate([R, jnp.array([t @ (X - Xp)])])
            B = jnp.concatenate([A, t[None, :]], axis=0)
            d = jnp.linalg.solve(B, -F)
            return X + d, jnp.max(jnp.abs(d[:-1])) + jnp.abs(d[-1]) * 1e-3

        X, dn = jax.lax.fori_loop(0, 8, body, (Xp, jnp.inf))
        return X, dn

    @jax.jit
    def tangent(X, t_prev):
        _, A = augmented(X)
        B = jnp.concatenate([A, t_prev[None, :]], axis=0)
        rhs = jnp.zeros(B.shape[0]).at[-1].set(1.0)
        t = jnp.linalg.solve(B, rhs)
        return t / jnp.linalg.norm(t)

    return corrector, tangent


def _trace(corrector, tangent, X, t, *, ds, ds_max, max_points, omega_stop, direction):
    """Pseudo-arclength steps from (X, t) (adaptive step): the points (n, len X) and the
    omega component of the tangent at each."""
    pts = [np.asarray(X)]
    tws = [float(t[-1])]
    h = ds
    while len(pts) < max_points:
        Xn, dn = corrector(X + h * t, t)
        if not (np.isfinite(float(dn)) and float(dn) < CORRECTOR_TOL):
            h *= 0.5
            if h < 1e-6:
                break
            continue
        tn = tangent(Xn, t)
        X, t = Xn, tn
        pts.append(np.asarray(X))
        tws.append(float(t[-1]))
        h = min(h * 1.3, ds_max)
        w = float(X[-1])
        if (w - omega_stop) * direction > 0:
            break
    return np.stack(pts), np.asarray(tws)


def _branch(car, z0: float, P, tw, H: int, Hh: int, method: HarmonicBalance) -> Branch:
    """The `Branch` of the continued points P (c, omega) with tangent omega-components tw."""
    cs, ws = jnp.asarray(P[:, :-1]), jnp.asarray(P[:, -1])

    @jax.jit
    @jax.vmap
    def floquet(c, w):
        p = scaled_point(car, w, z0)
        Phi = magnus_monodromy(p, c, Hh, method.floquet_steps)
        return jnp.max(jnp.abs(jnp.linalg.eigvals(Phi)))

    maxf = np.asarray(floquet(cs, ws))
    harm = jax.vmap(lambda c: pad_harmonics(from_vec(c, Hh, z0 if z0 else 1.0), H))(cs)
    harm = jax.tree.map(np.asarray, harm)
    folds = np.flatnonzero(np.sign(tw[1:]) != np.sign(tw[:-1]))
    amp = np.hypot(harm.cos[:, 0, 0], harm.sin[:, 0, 0])
    return Branch(
        omega=np.asarray(ws),
        harmonics=harm,
        converged=np.ones(len(ws), dtype=bool),
        max_floquet=maxf,
        stable=maxf < 1.0,
        folds=folds,
        fold_omega=np.asarray(ws)[folds],
        fold_amplitude=amp[folds],
    )


def continuation(
    car: QuarterCar,
    z0,
    omega_start,
    omega_stop,
    *,
    harmonics: int = 3,
    method: HarmonicBalance | None = None,
    ds: float = 0.5,
    ds_max: float = 2.0,
    max_points: int = 2000,
) -> Branch:
    """Pseudo-arclength continuation of the exact (HB) periodic orbit in omega.

    Starts at ``omega_start`` from the HB solution (linear start) and follows the
    branch until omega passes ``omega_stop`` (either direction) or ``max_points``.
    The arclength is measured in (c, omega) with c the z0-scaled coefficients and
    omega in rad/s; ``ds`` is the initial step, ``ds_max`` the largest.
    """
    method = method or HarmonicBalance()
    H = int(harmonics)
    Hh = method.hb_size(H)
    N = method.n_samples(Hh)
    z0 = float(z0)
    direction = 1.0 if omega_stop > omega_start else -1.0
    corrector, tangent = _arclength_ops(car, z0, Hh, N)

    # first point
    p0 = scaled_point(car, omega_start, z0)
    c0 = start_vector(car, omega_start, z0, None, Hh, 1)
    c0, ok, _, _, _ = hb_solve(p0, c0, Hh, method)
    if not bool(ok):
        raise ValueError(f"no periodic orbit found at omega_start = {omega_start}")
    X = jnp.concatenate([c0, jnp.array([float(omega_start)])])
    t = jnp.zeros_like(X).at[-1].set(direction)
    t = tangent(X, t)
    P, tw = _trace(
        corrector,
        tangent,
        X,
        t,
        ds=ds,
        ds_max=ds_max,
        max_points=max_points,
        omega_stop=omega_stop,
        direction=direction,
    )
    return _branch(car, z0, P, tw, H, Hh, method)
