"""Nonlinear `simulate` (mu1 != 0) against an independent SciPy integration.

The reference below is written from docs/model.md (paper eq 3) alone, in absolute
coordinates xb1 = x1 + z, in which only z (not z', z'') enters:

    m1 xb1'' =  k2 (x2 - xb1) + c2 (x2' - xb1') - k1 (xb1 - z) - mu1 (xb1 - z)^2 - m1 g
    m2 x2''  = -k2 (x2 - xb1) - c2 (x2' - xb1')                                - m2 g

started from static equilibrium at rest (x1 = x1s, x2 = x2s + z(0), both masses
still), with every road written out again here (no package code but the car's
parameters). SciPy DOP853 at rtol 1e-12, atol 1e-14 [m] is restarted at the bump's
edges (where z'' jumps). Each output channel is compared, at the same sample times,
in units of that channel's range over the run.

Tolerance: `simulate` runs Dopri8 at rtol 1e-11, atol 1e-13; its global error was
measured at <= 7.5e-10 of the range (bump, a1), the reference's own at <= 5e-12
(DOP853 with and without the restarts), so 3e-9 of the range is tight: a relative
change of 1e-6 in mu1, c2 or g in the reference moves every channel by 5e-8 to 1e-5
of its range (checked), 17 times the tolerance or more.
"""

import diffrax
import numpy as np
import pytest
from scipy.integrate import solve_ivp

import qcar_jax as qj

RTOL_SIM, ATOL_SIM = 1e-11, 1e-13
TOL = 3e-9  # of each channel's range (see the module docstring)
CHANNELS = ("x1", "x2", "v1", "v2", "a1", "a2", "tire_force", "suspension_deflection")


class Reference:
    """docs/model.md eq (3) in absolute coordinates, for one parameter dict."""

    def __init__(self, p):
        self.m1, self.m2, self.k1, self.k2 = p["m1"], p["m2"], p["k1"], p["k2"]
        self.c2, self.mu1, self.g = p["c2"], p["mu1"], p["g"]
        W = (self.m1 + self.m2) * self.g
        self.x1s = -2 * W / (self.k1 + np.sqrt(self.k1**2 - 4 * self.mu1 * W))
        self.x2s = self.x1s - self.m2 * self.g / self.k2

    def accelerations(self, y, z):
        xb1, x2, vb1, v2 = y
        x1 = xb1 - z
        fs = self.k2 * (x2 - xb1) + self.c2 * (v2 - vb1)
        a1 = (fs - self.k1 * x1 - self.mu1 * x1**2 - self.m1 * self.g) / self.m1
        return a1, (-fs - self.m2 * self.g) / self.m2

    def solve(self, road, ts, breaks=()):
        """Absolute state (xb1, x2, vb1, v2) at ``ts``, restarting at ``breaks``."""
        z0 = road(ts[0])[0]
        y = np.array([self.x1s + z0, self.x2s + z0, 0.0, 0.0])

        def rhs(t, s):
            return [s[2], s[3], *self.accelerations(s, road(t)[0])]

        edges = [ts[0], *(b for b in breaks if ts[0] < b < ts[-1]), ts[-1]]
        out = np.empty((4, len(ts)))
        for a, b in zip(edges[:-1], edges[1:], strict=True):
            inside = (ts >= a) & (ts <= b)
            t_eval = np.unique(np.r_[ts[inside], b])
            sol = solve_ivp(rhs, (a, b), y, method="DOP853", rtol=1e-12, atol=1e-14, t_eval=t_eval)
            assert sol.success, sol.message
            out[:, inside] = sol.y[:, np.searchsorted(t_eval, ts[inside])]
            y = sol.y[:, -1]
        return out

    def channels(self, road, ts, y):
        z, zd, _ = road(ts)
        xb1, x2, vb1, v2 = y
        a1, a2 = self.accelerations(y, z)
        x1 = xb1 - z
        return {
            "x1": x1,
            "x2": x2,
            "v1": vb1 - zd,
            "v2": v2,
            "a1": a1,
            "a2": a2,
            "tire_force": -(self.k1 * x1 + self.mu1 * x1**2),
            "suspension_deflection": x2 - xb1 - (self.x2s - self.x1s),
        }


# roads written out independently: (z, z', z'') of NumPy time arrays


def bump_road(h, length, v, start):
    w = 2 * np.pi * v / length

    def road(t):
        s = np.asarray(t, float) - start
        on = (s >= 0) & (s <= length / v)
        z = np.where(on, h / 2 * (1 - np.cos(w * s)), 0.0)
        return (
            z,
            np.where(on, h / 2 * w * np.sin(w * s), 0.0),
            np.where(on, h / 2 * w**2 * np.cos(w * s), 0.0),
        )

    return road


def chirp_road(z0, f0, f1, T):
    r = np.log(f1 / f0) / T  # f(t) = f0 exp(r t) = f0 (f1/f0)^(t/T)

    def road(t):
        t = np.asarray(t, float)
        phi = 2 * np.pi * f0 * (np.exp(r * t) - 1) / r
        dphi = 2 * np.pi * f0 * np.exp(r * t)
        return (
            z0 * np.sin(phi),
            z0 * np.cos(phi) * dphi,
            z0 * (np.cos(phi) * r * dphi - np.sin(phi) * dphi**2),
        )

    return road


def harmonic_road(z0, om):
    def road(t):
        c, s = np.cos(om * np.asarray(t, float)), np.sin(om * np.asarray(t, float))
        return z0 * c, -z0 * om * s, -z0 * om**2 * c

    return road


CASES = {  # name: (package road, reference road, t1 [s], restart times)
    "bump at 5 m/s": (
        qj.Bump(height=0.05, length=1.0, speed=5.0, start=0.1),
        bump_road(0.05, 1.0, 5.0, 0.1),
        1.0,
        (0.1, 0.3),
    ),
    "chirp 0.5-20 Hz": (
        qj.Chirp(z0=0.005, f0=0.5, f1=20.0, length_s=2.0),
        chirp_road(0.005, 0.5, 20.0, 2.0),
        2.0,
        (),
    ),
    "harmonic near tension": (
        qj.Harmonic(z0=0.009, omega=67.0),
        harmonic_road(0.009, 67.0),
        1.0,
        (),
    ),
}


@pytest.mark.slow
@pytest.mark.parametrize("name", list(CASES))
def test_simulate_matches_scipy_reference(passenger, name):
    road, ref_road, t1, breaks = CASES[name]
    assert float(passenger.mu1) != 0.0
    ts = np.linspace(0.0, t1, 201)
    ref = Reference(passenger.to_dict())
    want = ref.channels(ref_road, ts, ref.solve(ref_road, ts, breaks))
    sim = qj.simulate(
        passenger,
        road,
        t1,
        ts=ts,
        solver=diffrax.Dopri8(),
        rtol=RTOL_SIM,
        atol=ATOL_SIM,
        max_steps=100_000,
    )
    assert not bool(sim.escaped) and int(sim.n_valid) == len(ts)
    # the input is strongly nonlinear: the tire load swings by >= 50 % of its static value
    swing = np.ptp(want["tire_force"]) / want["tire_force"][0]
    assert swing > 0.5, swing
    if name == "harmonic near tension":
        # near wheel hop the tire comes within 20 % of its static compression of
        # tension (x1 = 0) without reaching it
        assert 0.2 * ref.x1s < np.max(want["x1"]) < 0.0, np.max(want["x1"]) / ref.x1s
    for k in CHANNELS:
        got = np.asarray(getattr(sim, k))
        err = np.max(np.abs(got - want[k])) / np.ptp(want[k])
        assert err < TOL, (k, err)
