"""A bump that starts after the simulation does is not stepped over: the response is the
time-shifted response of the same bump starting at t = 0 (the car rests in equilibrium
before either bump, and the equations do not depend on t explicitly)."""

import numpy as np

import qcar_jax as qj


def test_late_bump_is_the_shifted_early_bump(passenger):
    delay, n, dt = 0.05, 551, 0.001
    ts = dt * np.arange(n)
    early = qj.simulate(passenger, qj.Bump(0.08, 0.6, 15.0, start=0.0), ts[-1], ts=ts)
    late = qj.simulate(
        passenger, qj.Bump(0.08, 0.6, 15.0, start=delay), delay + ts[-1], ts=delay + ts
    )
    motion = np.max(np.abs(np.asarray(early.x1) - float(early.x1[0])))
    assert motion > 1e-3  # the bump moves the wheel by millimetres
    # both are integrated at rtol 1e-8 from the same state; agreement well below 1e-6 of the
    # motion shows that the late bump was integrated (stepping over it leaves x1 at rest)
    for ch in ("x1", "x2", "v1", "v2"):
        a, b = np.asarray(getattr(early, ch)), np.asarray(getattr(late, ch))
        assert np.max(np.abs(a - b)) < 1e-6 * max(motion, np.max(np.abs(a))), ch
