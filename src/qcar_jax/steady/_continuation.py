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
  in (c1, omega), the tire channel's coefficients (the sprung mass eliminated exactly,
  `reduced_system`; bordered Newton corrector, adaptive step), which passes the folds
  and traces the unstable middle branch as well; each point carries its Floquet
  multipliers (Magnus monodromy) and the folds are where d omega / ds changes sign.
  The truncation follows the orbit (doubled where the tail is too large, halved where
  the upper half is negligible); the corrector is compiled once per truncation for
  every vehicle and z0.
"""

from __future__ import annotations

import functools

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .._errors import QcarInputError
from ..model._car import PARAM_NAMES, QuarterCar
from ..model._equations import is_unilateral
from ._batches import assign_rows
from ._contact_sweep import contact_starts, shoot_flying, single_mesh
from ._harmonic_balance import (
    HarmonicBalance,
    hb_solve,
    reduced_system,
    resize_vec,
    tail_ratio,
)
from ._harmonics import Harmonics, pad_harmonics
from ._magnus import monodromy
from ._orbit import start_vector
from ._scaled import from_vec, scaled_point
from ._shooting import Shooting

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

    ``omega`` [rad/s]; ``harmonics`` (`Harmonics` of xi [m]); ``converged``: the point
    is a converged corrector solution whose tail is resolved (the two highest retained
    harmonics below ``tail_tol`` times the largest coefficient); False where even
    ``max_harmonics`` harmonics do not resolve the orbit (the point is kept, flagged, and
    is not a trusted orbit); ``harmonics_used``: the truncation of each point (it
    follows the orbit: doubled where the tail is too large, halved where the upper half
    is negligible); ``tail``: the tail ratio there; ``max_floquet`` and ``stable``
    (NaN / False where not converged); ``folds``: indices of the points where
    d omega/ds changes sign (fold / jump points), with ``fold_omega`` [rad/s] and
    ``fold_amplitude`` (the first-harmonic x1 amplitude there [m]).

    Unilateral contact: ``shot`` marks the points whose HB orbit comes within
    `FLY_MARGIN` of lift-off, polished by shooting with the switches located (their
    ``harmonics``, ``converged``, ``max_floquet`` and ``stable`` are the shooting's: the
    1e-8 z0 contract, multipliers from the monodromy through the switches; a point whose
    shooting fails is flagged ``converged=False``); ``airborne_fraction`` per point (None
    for the bilateral model). The folds stay those of the continued HB equations.
    """

    omega: np.ndarray
    harmonics: Harmonics
    converged: np.ndarray
    harmonics_used: np.ndarray
    tail: np.ndarray
    max_floquet: np.ndarray
    stable: np.ndarray
    folds: np.ndarray
    fold_omega: np.ndarray
    fold_amplitude: np.ndarray
    airborne_fraction: np.ndarray | None = None
    shot: np.ndarray | None = None


#: corrector convergence: Newton step in (c, 1e-3 omega) below this
CORRECTOR_TOL = 1e-9


def _augmented(car: QuarterCar, z0, Y, Hh: int, N: int):
    """(R1, [dR1/dc1, dR1/domega]) of the HB equations reduced to the tire channel
    (`reduced_system`: the sprung-mass harmonics solved exactly) at Y = (c1, omega)."""
    c1, w = Y[:-1], Y[-1]
    residual, jacobian, _ = reduced_system(scaled_point(car, w, z0), Hh, N)
    Rw = jax.jacfwd(lambda ww: reduced_system(scaled_point(car, ww, z0), Hh, N)[0](c1))(w)
    return residual(c1), jnp.concatenate([jacobian(c1), Rw[:, None]], axis=1)


@functools.partial(jax.jit, static_argnums=(4, 5))
def _corrector_step(car: QuarterCar, z0, Yp, t, Hh: int, N: int):
    """One pseudo-arclength correction at Hh harmonics (N samples), compiled once per
    truncation for every vehicle and z0 (both traced), in Y = (c1, omega): the tire
    channel's coefficients and omega (the sprung mass follows exactly, so the Newton
    steps are those of the full balance in half the unknowns). The bordered Newton
    corrector (8 steps) from the predictor Yp orthogonal to the unit tangent t, then
    the new unit tangent at the result (oriented along t). Returns (Y, last step in
    (c1, 1e-3 omega), tangent, X = (c, omega) with both channels, (tail ratio of c,
    tail ratio of c truncated to Hh // 2))."""

    def body(i, s):
        Y, _ = s
        R, A = _augmented(car, z0, Y, Hh, N)
        F = jnp.concatenate([R, jnp.array([t @ (Y - Yp)])])
        d = jnp.linalg.solve(jnp.concatenate([A, t[None, :]], axis=0), -F)
        return Y + d, jnp.max(jnp.abs(d[:-1])) + jnp.abs(d[-1]) * 1e-3

    Y, dn = jax.lax.fori_loop(0, 8, body, (Yp, jnp.asarray(jnp.inf, dtype=Yp.dtype)))
    _, A = _augmented(car, z0, Y, Hh, N)
    B = jnp.concatenate([A, t[None, :]], axis=0)
    tn = jnp.linalg.solve(B, jnp.zeros(B.shape[0]).at[-1].set(1.0))
    u2 = reduced_system(scaled_point(car, Y[-1], z0), Hh, N)[2](Y[:-1])
    X = jnp.concatenate([Y[:-1], u2, Y[-1:]])
    half = tail_ratio(resize_vec(X[:-1], Hh, Hh // 2), Hh // 2) if Hh >= 2 else jnp.inf
    return Y, dn, tn / jnp.linalg.norm(tn), X, jnp.stack([tail_ratio(X[:-1], Hh), half])


@eqx.filter_jit
def _solve_at(car: QuarterCar, omega, z0, c0, method: HarmonicBalance):
    """Newton (`hb_solve`) at the truncation ``method.harmonics`` (fixed, see
    `HarmonicBalance.at_level`): (c, converged with the tail resolved)."""
    return hb_solve(scaled_point(car, omega, z0), c0, method.harmonics, method)[:2]


def _resize_Y(Y, H_from: int, H_to: int):
    """(c1, omega) with the one-channel coefficients resized (`resize_vec`)."""
    Y = jnp.asarray(Y)
    c1 = jnp.concatenate([Y[:-1], Y[:-1]])
    return jnp.concatenate([resize_vec(c1, H_from, H_to)[: 2 * H_to + 1], Y[-1:]])


def _unit(t):
    return t / jnp.linalg.norm(t)


def _first_point(car, z0, w0, direction: float, method: HarmonicBalance, levels):
    """(Y, tangent, X, Hh, resolved, tail) of the start of the branch at w0."""
    c = start_vector(car, w0, z0, None, levels[0], 1)
    Hh = levels[0]
    while True:
        n1 = 2 * Hh + 1
        Y = jnp.concatenate([c[:n1], w0[None]])
        e = jnp.zeros_like(Y).at[-1].set(direction)
        out = None
        for _ in range(4):  # the corrector keeps omega fixed for this tangent
            Y, dn, t, X, tl = _corrector_step(car, z0, Y, e, Hh, method.n_samples(Hh))
            if float(dn) < CORRECTOR_TOL:
                out = (Y, t, X, float(tl[0]))
                break
        if out is None:  # a far start: Newton with its step control
            c, _ = _solve_at(car, w0, z0, c, method.at_level(Hh))
            Y = jnp.concatenate([c[:n1], w0[None]])
            Y, dn, t, X, tl = _corrector_step(car, z0, Y, e, Hh, method.n_samples(Hh))
            out = (Y, t, X, float(tl[0])) if float(dn) < CORRECTOR_TOL else None
        if out is None:
            break
        if out[3] <= method.tail_tol or Hh == levels[-1]:
            return (*out[:3], Hh, out[3] <= method.tail_tol, out[3])
        c, Hh = resize_vec(out[2][:-1], Hh, 2 * Hh), 2 * Hh
    raise QcarInputError(f"no periodic orbit found at omega_start = {float(w0):g} rad/s")


class _Tracer:
    """Pseudo-arclength continuation whose truncation follows the orbit (host loop)."""

    def __init__(self, car, z0, method: HarmonicBalance, levels):
        self.car, self.z0, self.method, self.levels = car, jnp.asarray(z0, float), method, levels
        self.tol = method.tail_tol

    def step(self, Yp, t, Hh):
        """`_corrector_step` at Hh: (Y, tangent, X, tail, tail at Hh // 2) or None where
        it fails."""
        Y, dn, tn, X, tl = _corrector_step(self.car, self.z0, Yp, t, Hh, self.method.n_samples(Hh))
        dn = float(dn)
        if not (np.isfinite(dn) and dn < CORRECTOR_TOL):
            return None
        tl = np.asarray(tl)
        return Y, tn, X, float(tl[0]), float(tl[1])

    def correct(self, Yp, t, Hh):
        """Corrector at Hh, then doubled while the tail is too large and halved while the
        upper half of the harmonics is negligible: (Y, t, X, Hh, ok, tail) or None when
        the corrector fails at the first level."""
        out = self.step(Yp, t, Hh)
        if out is None:
            return None
        Y, t, X, tl, half = out
        while tl > self.tol and Hh < self.levels[-1]:
            H2 = 2 * Hh
            out = self.step(_resize_Y(Y, Hh, H2), _unit(_resize_Y(t, Hh, H2)), H2)
            if out is None:
                break
            (Y, t, X, tl, half), Hh = out, H2
        while Hh > self.levels[0]:
            if half >= 1e-2 * self.tol:
                break
            out = self.step(_resize_Y(Y, Hh, Hh // 2), _unit(_resize_Y(t, Hh, Hh // 2)), Hh // 2)
            if out is None or out[3] > self.tol:
                break
            (Y, t, X, tl, half), Hh = out, Hh // 2
        return Y, t, X, Hh, tl <= self.tol, tl

    def trace(self, start, *, ds, ds_max, max_points, omega_stop, direction):
        """Adaptive pseudo-arclength steps from ``start`` = (Y, t, X, Hh, ok, tail):
        lists of (X, Hh, ok, tail, d omega/ds)."""
        Y, t, X, Hh, ok, tl = start
        pts = [(np.asarray(X), Hh, ok, tl, float(t[-1]))]
        h = ds
        while len(pts) < max_points:
            out = self.correct(Y + h * t, t, Hh)
            if out is None:
                h *= 0.5
                if h < 1e-6:
                    break
                continue
            Y, t, X, Hh, ok, tl = out
            pts.append((np.asarray(X), Hh, ok, tl, float(t[-1])))
            h = min(h * 1.3, ds_max)
            if (float(Y[-1]) - omega_stop) * direction > 0:
                break
        return pts


def _branch(car, z0: float, pts, H: int, method: HarmonicBalance) -> Branch:
    """The `Branch` of the continued points (X, Hh, ok, tail, d omega/ds)."""
    ws = np.array([float(p[0][-1]) for p in pts])
    Hs = np.array([p[1] for p in pts])
    ok = np.array([bool(p[2]) for p in pts])
    tw = np.array([p[4] for p in pts])
    scale = z0 if z0 else 1.0
    maxf = np.full(len(pts), np.nan)
    harm = []
    for Hh in sorted(set(Hs.tolist())):
        sel = np.flatnonzero(Hs == Hh)
        cs = jnp.asarray(np.stack([pts[i][0][:-1] for i in sel]))
        maxf[sel] = np.asarray(
            _floquet(
                car, z0, cs, jnp.asarray(ws[sel]), Hh, method.floquet_steps, method.floquet_order
            )
        )
        h = jax.vmap(lambda c, Hh=Hh: pad_harmonics(from_vec(c, Hh, scale), H))(cs)
        harm.append((sel, jax.tree.map(np.asarray, h)))
    harm = jax.tree.map(
        lambda *a: np.concatenate(a)[np.argsort(np.concatenate([s for s, _ in harm]))],
        *[h for _, h in harm],
    )
    maxf = np.where(ok, maxf, np.nan)
    folds = np.flatnonzero(np.sign(tw[1:]) != np.sign(tw[:-1]))
    amp = np.hypot(harm.cos[:, 0, 0], harm.sin[:, 0, 0])
    return Branch(
        omega=ws,
        harmonics=harm,
        converged=ok,
        harmonics_used=Hs,
        tail=np.array([p[3] for p in pts]),
        max_floquet=maxf,
        stable=ok & (np.nan_to_num(maxf, nan=np.inf) < 1.0),
        folds=folds,
        fold_omega=ws[folds],
        fold_amplitude=amp[folds],
    )


@functools.partial(jax.jit, static_argnums=(4, 5, 6))
def _floquet(car, z0, cs, ws, Hh: int, steps: int, order: int):
    """Largest Floquet multiplier modulus of the HB orbits cs (Hh harmonics) at ws."""

    def maxf(c, w):
        Phi = monodromy(scaled_point(car, w, z0), c, Hh, steps, order)
        return jnp.max(jnp.abs(jnp.linalg.eigvals(Phi)))

    return jax.vmap(maxf)(cs, ws)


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
    shooting: Shooting | None = None,
) -> Branch:
    """Pseudo-arclength continuation of the exact (HB) periodic orbit in omega.

    Starts at ``omega_start`` from the HB solution (linear start) and follows the
    branch until omega passes ``omega_stop`` (either direction) or ``max_points``.
    The arclength is measured in (c1, omega) with c1 the z0-scaled coefficients of the
    tire channel (the sprung mass is eliminated exactly, `reduced_system`) and omega in
    rad/s; ``ds`` is the initial step, ``ds_max`` the largest. The number of
    harmonics follows the orbit (``method.harmonics`` up to ``method.max_harmonics``,
    doubled where the tail exceeds ``method.tail_tol``); points that no truncation up to
    the largest resolves are kept and flagged (``Branch.converged`` False).
    ``harmonics``: harmonics reported. Unilateral contact: the points that come near
    lift-off are polished by ``shooting`` (default ``Shooting(hb=method)``), see `Branch`.
    """
    method = method or HarmonicBalance()
    H = int(harmonics)
    levels = method.levels(H)
    z0 = float(z0)
    direction = 1.0 if omega_stop > omega_start else -1.0
    tracer = _Tracer(car, z0, method, levels)
    w0, zz = jnp.asarray(float(omega_start)), jnp.asarray(z0)

    # first point: the corrector at fixed omega (tangent e_omega), doubling the
    # truncation while the tail asks for it; Newton with step control if that fails
    start = _first_point(car, zz, w0, direction, method, levels)
    pts = tracer.trace(
        start,
        ds=ds,
        ds_max=ds_max,
        max_points=max_points,
        omega_stop=omega_stop,
        direction=direction,
    )
    br = _branch(car, z0, pts, H, method)
    if is_unilateral(car):
        br = _polish(car, z0, br, pts, shooting or Shooting(hb=method), H)
    return br


def _polish(car, z0: float, br: Branch, pts, sh: Shooting, H: int) -> Branch:
    """Shoot the branch points whose HB orbit comes near lift-off (see `Branch`)."""
    Hs = sh.hb_size(H)
    cs = np.stack([np.asarray(resize_vec(jnp.asarray(p[0][:-1]), p[1], Hs)) for p in pts])
    par = [float(getattr(car, k)) for k in PARAM_NAMES]
    rows = np.array([[*par, w, z0] for w in br.omega])
    kw = dict(H=H, mesh=single_mesh(), contact=car.contact)
    start = contact_starts(sh, rows, cs, **kw)
    use, r = shoot_flying(sh, rows, start, br.converged, lapack=True, **kw)
    shot = np.zeros(len(pts), dtype=bool)
    air = np.zeros(len(pts))
    if r is None:
        return eqx.tree_at(
            lambda b: (b.airborne_fraction, b.shot), br, (air, shot), is_leaf=lambda x: x is None
        )
    shot[use] = True
    air[use] = np.nan_to_num(np.asarray(r.airborne_fraction))
    harm = jax.tree.map(lambda a, b: assign_rows(a, use, b), br.harmonics, r.harmonics)
    conv = assign_rows(br.converged, use, np.asarray(r.converged))
    maxf = assign_rows(br.max_floquet, use, np.asarray(r.max_floquet))
    stable = conv & (np.nan_to_num(maxf, nan=np.inf) < 1.0)
    return eqx.tree_at(
        lambda b: (b.harmonics, b.converged, b.max_floquet, b.stable, b.airborne_fraction, b.shot),
        br,
        (harm, conv, maxf, stable, air, shot),
        is_leaf=lambda x: x is None,
    )
