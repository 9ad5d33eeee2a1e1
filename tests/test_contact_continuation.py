"""Continuation through the fold pair that lift-off creates (unilateral contact), checked
against long event-located SciPy simulations (docs/sweeps.md, "Unilateral contact: orbits
with flight phases", "Folds").

A lightly damped passenger car (c2 = 300 N s/m) at z0 = 1 cm: past lift-off near the
wheel-hop resonance the response bends back (the flying wheel has no tire stiffness), so
the branch folds twice and three orbits coexist between the folds. The reference is SciPy's
``solve_ivp`` (DOP853) in the absolute coordinates of docs/model.md with lift-off and
touchdown located by its event finder; it shares no code with the continuation (harmonic
balance with the shooting polish).
"""

import numpy as np
import pytest
from scipy.integrate import solve_ivp

import qcar_jax as qj

C2, Z0, H = 300.0, 0.01, 3


def simulate_periods(p, om, y0, periods):
    """Event-located simulation over ``periods`` periods from y0 = (x1, x2, v1, v2):
    (final state, first-harmonic amplitude of x1 over the last period [m])."""
    m1, m2, k1, k2, c2, mu1, g = (p[k] for k in ("m1", "m2", "k1", "k2", "c2", "mu1", "g"))
    T = 2 * np.pi / om

    def rhs(t, y, contact):
        x1, x2, v1, v2 = y[:4]
        c, s = np.cos(om * t), np.sin(om * t)
        fs = k2 * (x2 - x1 - Z0 * c) + c2 * (v2 - v1 + Z0 * om * s)
        tire = (k1 * x1 + mu1 * x1**2) if contact else 0.0
        return [v1, v2, (fs - tire - m1 * g) / m1 + Z0 * om**2 * c, (-fs - m2 * g) / m2,
                x1 * c * om / np.pi, x1 * s * om / np.pi]

    def ev(t, y, contact):
        return y[0]

    ev.terminal = True
    y, t, t1 = np.concatenate([y0, [0.0, 0.0]]), 0.0, periods * T
    contact = bool(y[0] < 0 or (y[0] == 0 and y[2] <= 0))
    while True:
        ev.direction = 1.0 if contact else -1.0
        t_to = t1 - T if t < t1 - T else t1
        sol = solve_ivp(rhs, (t, t_to), y, method="DOP853", rtol=1e-10, atol=1e-13,
                        events=ev, args=(contact,))
        y, t = sol.y[:, -1].copy(), sol.t[-1]
        if sol.status == 1:
            y[0], contact = 0.0, not contact
            continue
        if t_to == t1:
            break
        y[4:] = 0.0  # the quadratures of the last period only
    return y[:4], float(np.hypot(y[4], y[5]))


@pytest.fixture(scope="module")
def car(passenger):
    vals = {k: float(getattr(passenger, k)) for k in qj.PARAM_NAMES}
    return qj.QuarterCar(**{**vals, "c2": C2}).with_contact("unilateral")


@pytest.fixture(scope="module")
def branch(car):
    return qj.continuation(car, Z0, 40.0, 70.0, harmonics=H, ds=1.0, ds_max=3.0)


def _amp(b):
    return np.hypot(b.harmonics.cos[:, 0, 0], b.harmonics.sin[:, 0, 0])


def _state(b, i, car):
    """The state at t = 0 of branch point i from its reported harmonics (approximate:
    H harmonics), absolute coordinates."""
    x1s, x2s, _ = (float(a) for a in car.static_equilibrium())
    h, k = b.harmonics, np.arange(1, H + 1)
    x = h.mean[i] + h.cos[i].sum(axis=1) + np.array([x1s, x2s])
    v = (h.sin[i] * k * b.omega[i]).sum(axis=1)
    return np.concatenate([x, v])


@pytest.mark.slow
def test_lift_off_fold_pair_against_simulation(branch, car):
    b = branch
    p = {k: float(getattr(car, k)) for k in qj.PARAM_NAMES}
    assert len(b.folds) == 2 and np.all(b.converged)
    i0, i1 = b.folds
    hi, lo = b.fold_omega
    assert hi > lo + 2.0  # the curve bends back by 4.5 rad/s (measured 56.8 -> 52.3)
    # the folds come from flight: the wheel is airborne at both, and every point between
    # them is a polished shooting orbit (1e-8 z0 contract)
    assert b.airborne_fraction[i0] > 0.05 and np.all(b.shot[i0 : i1 + 2])
    # Floquet multipliers from the monodromy through the switches: the middle branch is
    # unstable (measured max |mu| 1.13 to 1.64), the outer ones stable (0.95 to 0.97)
    assert np.all(b.max_floquet[i0 + 1 : i1 + 1] > 1.05)
    out = np.r_[0 : i0 + 1, i1 + 1 : len(b.omega)]
    assert np.all(b.stable[out])
    # independent check between the folds: simulations started near the lower and the
    # upper stable orbits settle on two different orbits, each with the amplitude of its
    # branch there (linear interpolation between the two bracketing branch points)
    w = 0.5 * (hi + lo)
    A = _amp(b)
    for part in (np.r_[0 : i0 + 1], np.r_[i1 + 1 : len(b.omega)]):
        om, amp = b.omega[part], A[part]
        j = part[np.argmin(np.abs(om - w))]
        _, a_sim = simulate_periods(p, w, _state(b, j, car), 200)
        order = np.argsort(om)
        a_br = np.interp(w, om[order], amp[order])
        print(f"omega {w:.3f}: simulated {a_sim:.6e} m, branch {a_br:.6e} m")
        # interpolation over <= 3 rad/s of a smooth stable part: measured 0.8 % (lower
        # branch) and 0.09 % (upper) after 200 periods (transients decay like 0.96^n);
        # the three branches at w are 30 % to 2x apart
        assert abs(a_sim - a_br) < 0.02 * a_br, (w, a_sim, a_br)
    # and the middle orbit is unstable in the simulation too: started from its (3-harmonic)
    # orbit, the motion leaves it for one of the stable ones
    m = (i0 + i1) // 2
    _, a_sim = simulate_periods(p, b.omega[m], _state(b, m, car), 200)
    print(f"middle orbit at {b.omega[m]:.3f}: {A[m]:.4e} m, simulated from it {a_sim:.4e} m")
    assert abs(a_sim - A[m]) > 0.15 * A[m], (a_sim, A[m])
