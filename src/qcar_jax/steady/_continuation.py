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
from ._harmonics import Harmonics
from ._periodic import (
    HarmonicBalance,
    _from_vec,
    _guess_vec,
    _hb_system,
    _magnus_monodromy,
    _pad_harmonics,
    _point,
    _solve,
)

__all__ = ["Branch", "continuation", "sweep_up_down"]


def sweep_up_down(
    car: QuarterCar, omegas, z0, *, harmonics: int = 3, method: HarmonicBalance | None = None
):
    """Up- and down-sweeps over ``omegas`` [rad/s] (sorted ascending), z0 [m].

    Returns ``(up, down)``, two `PeriodicSteadyState` over ``omegas`` (``down`` is
    reported in the same ascending order). Each point starts from its neighbour's
    converged harmonic-balance coefficients (the first from the linear response);
    where the two differ the response is multivalued, and the jumps are where
    ``up`` (resp. ``down``) changes branch.
    """
    method = method or HarmonicBalance()
    H = int(harmonics)
    H_hb = max(method.harmonics, H)
    om = jnp.asarray(omegas, dtype=float)

    @jax.jit
    def run(car, om, z0):
        c0 = _guess_vec(car, om[0], z0, None, H_hb, 1)

        def step(c, w):
            res, c_new = _solve(car, w, z0, c, H, method, H_hb)

            def retry(_):  # past a fold Newton may not reach the other branch: restart
                g = _guess_vec(car, w, z0, None, H_hb, 1)  # from the linear response
                return _solve(car, w, z0, g, H, method, H_hb)

            res, c_new = jax.lax.cond(res.converged, lambda _: (res, c_new), retry, None)
            c_next = jnp.where(res.converged, c_new, c)
            return c_next, (res, jnp.where(res.converged, c_new, jnp.nan))

        _, (up, c_up) = jax.lax.scan(step, c0, om)
        c1 = _guess_vec(car, om[-1], z0, None, H_hb, 1)
        _, (down, c_dn) = jax.lax.scan(step, c1, om[::-1])
        down, c_dn = jax.tree.map(lambda a: a[::-1], (down, c_dn))

        # repair: just past a fold a sweep must jump to the other branch, which the
        # opposite sweep has found: restart its failed points from those coefficients
        def fix(res, c_other):
            def one(r, w, c):
                alt = _solve(car, w, z0, jnp.nan_to_num(c), H, method, H_hb)[0]
                return jax.tree.map(lambda a, b: jnp.where(r.converged, a, b), r, alt)

            return jax.vmap(one)(res, om, c_other)

        return fix(up, c_dn), fix(down, c_up)

    return run(car, om, jnp.asarray(z0, dtype=float))


class Branch(eqx.Module):
    """A continued branch of periodic orbits (arrays over the branch points).

    ``omega`` [rad/s]; ``harmonics`` (`Harmonics` of xi [m]); ``max_floquet`` and
    ``stable``; ``folds``: indices of the points where d omega/ds changes sign
    (fold / jump points), with ``fold_omega`` [rad/s] and ``fold_amplitude`` (the
    first-harmonic x1 amplitude there [m]).
    """

    omega: np.ndarray
    harmonics: Harmonics
    max_floquet: np.ndarray
    stable: np.ndarray
    folds: np.ndarray
    fold_omega: np.ndarray
    fold_amplitude: np.ndarray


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
    Hh = max(method.harmonics, H)
    N = method.n_samples(Hh)
    z0 = float(z0)
    direction = 1.0 if omega_stop > omega_start else -1.0

    def system(c, w):
        p = _point(car, w, z0)
        return _hb_system(p, Hh, N)

    @jax.jit
    def augmented(X):
        c, w = X[:-1], X[-1]
        residual, jacobian, _ = system(c, w)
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

    # first point
    from ._periodic import _hb_solve

    p0 = _point(car, omega_start, z0)
    c0 = _guess_vec(car, omega_start, z0, None, Hh, 1)
    c0, ok, _, _, _ = _hb_solve(p0, c0, Hh, method)
    if not bool(ok):
        raise ValueError(f"no periodic orbit found at omega_start = {omega_start}")
    X = jnp.concatenate([c0, jnp.array([float(omega_start)])])
    t = jnp.zeros_like(X).at[-1].set(direction)
    t = tangent(X, t)
    pts = [np.asarray(X)]
    tws = [float(t[-1])]
    h = ds
    while len(pts) < max_points:
        Xn, dn = corrector(X + h * t, t)
        if not (np.isfinite(float(dn)) and float(dn) < 1e-9):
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
    P = np.stack(pts)
    cs, ws = jnp.asarray(P[:, :-1]), jnp.asarray(P[:, -1])

    @jax.jit
    @jax.vmap
    def floquet(c, w):
        p = _point(car, w, z0)
        Phi = _magnus_monodromy(p, c, Hh, method.floquet_steps)
        return jnp.max(jnp.abs(jnp.linalg.eigvals(Phi)))

    maxf = np.asarray(floquet(cs, ws))
    harm = jax.vmap(lambda c: _pad_harmonics(_from_vec(c, Hh, z0 if z0 else 1.0), H))(cs)
    harm = jax.tree.map(np.asarray, harm)
    tw = np.asarray(tws)
    folds = np.flatnonzero(np.sign(tw[1:]) != np.sign(tw[:-1]))
    amp = np.hypot(harm.cos[:, 0, 0], harm.sin[:, 0, 0])
    return Branch(
        omega=np.asarray(ws),
        harmonics=harm,
        max_floquet=maxf,
        stable=maxf < 1.0,
        folds=folds,
        fold_omega=np.asarray(ws)[folds],
        fold_amplitude=amp[folds],
    )
