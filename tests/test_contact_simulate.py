"""Unilateral tire contact in `simulate`: lift-off and touchdown located by root finding.

Oracles: the closed-form ballistic flight and harmonic contact of a free wheel (k2 = c2 = 0,
mu1 = 0), energy conservation (c2 = 0), an independent SciPy DOP853 integration that locates
the switches with its own events and restarts there, and the bilateral simulation below the
lift-off threshold. All simulations share one option set (Tsit5, rtol 1e-12, atol 1e-14,
401 samples, explicit y0) so that they share one compiled program per road type.
"""

import json
from types import SimpleNamespace

import diffrax
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.integrate import solve_ivp

import qcar_jax as qj
from qcar_jax.cli import build_parser, main
from qcar_jax.cli._common import CONTACT_CHOICES
from qcar_jax.cli._inputs import vehicle_from_args
from qcar_jax.model._equations import CONTACTS, LIFT_OFF_HINT
from qcar_jax.report import simulation_warnings, sweep_warnings

G = 9.81
N_TS = 401
RTOL, ATOL = 1e-12, 1e-14


def usim(car, road, t1, y0, contact="unilateral"):
    """The shared option set (one compiled program per road type and contact model)."""
    return qj.simulate(
        car.with_contact(contact),
        road,
        t1,
        ts=np.linspace(0.0, t1, N_TS),
        y0=jnp.asarray(y0, dtype=float),
        solver=diffrax.Tsit5(),
        rtol=RTOL,
        atol=ATOL,
        max_steps=200_000,
    )


# ---------------------------------------------------------------------------
# the SciPy reference: piecewise DOP853, each phase ended by its own event


def scipy_unilateral(car, road_np, t1, y0abs, ts, tstops=()):
    """(ys at ts (N, 4) absolute state, switch times) from SciPy DOP853 (rtol 1e-12), one
    solve_ivp per contact phase, ended by its terminal event x1 = 0 (lift-off upward in
    contact, touchdown downward in flight), the phase's field the smooth one (tire law or
    no tire force). ``road_np(t)`` -> z; ``tstops``: times where z'' jumps (a bump's ends),
    where the integration also restarts so that no step straddles them."""
    m1, m2, k1, k2, c2, mu1, g = (float(getattr(car, k)) for k in qj.PARAM_NAMES)

    def field(air):
        def f(t, y):
            xb1, x2, vb1, v2 = y
            x1 = xb1 - road_np(t)
            fs = k2 * (x2 - xb1) + c2 * (v2 - vb1)
            ft = 0.0 if air else -(k1 * x1 + mu1 * x1 * x1)
            return [vb1, v2, (fs + ft) / m1 - g, -fs / m2 - g]

        return f

    def gap(t, y):
        return y[0] - road_np(t)

    gap.terminal = True
    t, y = 0.0, np.asarray(y0abs, float)
    air = gap(t, y) > 0
    out = np.full((len(ts), 4), np.nan)
    switches = []
    stops = sorted(s for s in tstops if 0 < s < t1) + [t1]
    while t < t1:
        gap.direction = -1.0 if air else 1.0
        t_end = next(s for s in stops if s > t)
        sol = solve_ivp(
            field(air), (t, t_end), y, method="DOP853", rtol=1e-12, atol=1e-14,
            events=gap, dense_output=True,
        )  # fmt: skip
        assert sol.status >= 0, sol.message
        te = sol.t[-1]
        hit = sol.status == 1 and te > t + 1e-12  # a root at the phase's own start is no event
        if sol.status == 1 and not hit:
            raise AssertionError("zero-length phase in the reference")
        sel = (ts >= t) & (ts <= te)
        out[sel] = sol.sol(ts[sel]).T
        t, y = te, sol.y[:, -1]
        if hit:
            y = sol.y_events[0][0]
            switches.append(te)
            air = not air
    return out, np.array(switches)


def flight_stats(switches, t1, air0=False):
    """(flights, airborne fraction, longest flight) from alternating switch times."""
    edges = np.concatenate([[0.0], switches, [t1]])
    spans = np.diff(edges)
    air = (np.arange(len(spans)) % 2 == 0) == air0
    return int(np.sum(air[: len(spans)] & (spans > 0))), spans[air].sum() / t1, spans[air].max()


# ---------------------------------------------------------------------------
# closed form: a free wheel (k2 = c2 = 0, mu1 = 0) dropped on a flat road

FREE = qj.QuarterCar(m1=40.0, m2=300.0, k1=2e5, k2=0.0, c2=0.0, mu1=0.0)
FLAT = qj.Harmonic(z0=0.0, omega=0.0)


@pytest.fixture(scope="module")
def drop():
    h = 0.05
    return h, usim(FREE, FLAT, 1.0, [h, 0.0, 0.0, 0.0])


def test_drop_flight_and_touchdown_closed_form(drop):
    h, sim = drop
    m1, k1 = float(FREE.m1), float(FREE.k1)
    t_fall, v_td = np.sqrt(2 * h / G), np.sqrt(2 * G * h)
    # contact phase: x1 = -d + R cos(w (t - t_td) + th0), d = m1 g / k1, elastic rebound
    w, d = np.sqrt(k1 / m1), m1 * G / k1
    th0 = np.arccos(d / np.hypot(d, v_td / w))
    t_contact = (2 * np.pi - 2 * th0) / w
    want = [t_fall]
    while want[-1] < 1.0:
        want.append(want[-1] + (t_contact if len(want) % 2 else 2 * t_fall))
    want = np.array([t for t in want if t < 1.0])
    n = int(sim.n_switches)
    assert n == len(want) == 8
    got = np.asarray(sim.t_switch)[:n]
    # the roots are located on the dense output at rtol 1e-12: 1e-9 relative leaves 1000x
    np.testing.assert_allclose(got, want, rtol=1e-9)
    assert np.all(np.isinf(np.asarray(sim.t_switch)[n:]))
    # touchdown and lift-off velocities +-sqrt(2 g h), from the state at the located roots
    # (the state just after the last switch, through energy conservation of the free wheel
    # in flight, is checked by the samples): every airborne sample is on the parabola
    ts, x1, v1 = (np.asarray(a) for a in (sim.t, sim.x1, sim.v1))
    air = ~np.asarray(sim.in_contact)
    k = np.searchsorted(want, ts[air], side="right")  # index of the flight's start switch
    t_start = np.where(k == 0, -t_fall, want[np.maximum(k - 1, 0)])  # apex-centred parabola
    s = ts[air] - t_start  # time since lift-off (or since the virtual lift-off before t = 0)
    np.testing.assert_allclose(x1[air], v_td * s - 0.5 * G * s**2, rtol=0, atol=1e-12)
    np.testing.assert_allclose(v1[air], v_td - G * s, rtol=0, atol=1e-10)
    # samples classified by the closed-form phases
    phase_air = (np.searchsorted(want, ts, side="right") % 2) == 0
    assert np.array_equal(air, phase_air)


def test_drop_summary_closed_form(drop):
    h, sim = drop
    t_fall = np.sqrt(2 * h / G)
    sw = np.asarray(sim.t_switch)[: int(sim.n_switches)]
    flights, frac, longest = flight_stats(sw, 1.0, air0=True)
    assert int(sim.n_flights) == flights == 5  # the initial fall and four rebounds
    assert float(sim.airborne_fraction) == pytest.approx(frac, rel=1e-10)
    assert float(sim.longest_flight) == pytest.approx(2 * t_fall, rel=1e-9)  # apex to apex
    # largest gap: the drop height (sample at t = 0); peak load m1 g + sqrt(m1 k1) v_td is
    # reached at mid-contact, between samples (dt = 2.5 ms): below it, within (w dt)^2/2
    assert float(sim.largest_gap) == pytest.approx(h, rel=1e-12)
    m1, k1, v_td = 40.0, 2e5, np.sqrt(2 * G * h)
    kR = np.hypot(m1 * G, np.sqrt(m1 * k1) * v_td)  # k1 x the contact oscillation amplitude
    peak = m1 * G + kR  # F = m1 g + kR cos(w (t - t_mid)) in contact
    w = np.sqrt(k1 / m1)
    lower = peak - kR * (w * 2.5e-3 / 2) ** 2 / 2  # the nearest sample is within dt/2
    assert lower <= float(sim.peak_touchdown_load) <= peak * (1 + 1e-12)
    assert not bool(sim.tension) and bool(sim.ok)


# ---------------------------------------------------------------------------
# energy through many bounces (c2 = 0, constant road, coupled body, nonlinear tire)


def test_energy_conserved_through_bounces():
    car = qj.QuarterCar.preset("passenger").replace(c2=0.0)
    x1s, x2s, _ = (float(v) for v in car.static_equilibrium())
    y0 = [x1s + 0.04, x2s + 0.04, 0.0, 0.0]  # the whole car lifted 4 cm above rest
    sim = usim(car, FLAT, 1.0, y0)
    assert int(sim.n_flights) >= 5
    E = np.asarray(qj.mechanical_energy(car.with_contact("unilateral"), sim.x1, sim.x2, sim.v1,
                                        sim.v2, 0.0))  # fmt: skip
    scale = float(car.weight) * 0.04  # the energy above rest
    # rtol 1e-12 per step, ~1e4 steps: drift well below 1e-9 of the energy above rest
    assert np.max(np.abs(E - E[0])) < 1e-9 * scale, np.max(np.abs(E - E[0])) / scale


# ---------------------------------------------------------------------------
# time histories against SciPy


def harmonic_np(z0, omega):
    return lambda t: z0 * np.cos(omega * t)


@pytest.fixture(scope="module")
def harmonic_case():
    car = qj.QuarterCar.preset("passenger")
    road = qj.Harmonic(z0=0.03, omega=65.0)
    t1 = 1.0
    y0 = qj.equilibrium_state(car, road)
    sim = usim(car, road, t1, y0)
    y0abs = np.asarray(y0) + np.array([0.03, 0.0, 0.0, 0.0])  # xb1 = x1 + z(0), z'(0) = 0
    ref, sw = scipy_unilateral(car, harmonic_np(0.03, 65.0), t1, y0abs, np.asarray(sim.t))
    return car, sim, ref, sw


def test_harmonic_past_lift_off_vs_scipy(harmonic_case):
    car, sim, ref, sw = harmonic_case
    n = int(sim.n_switches)
    assert n == len(sw) and n >= 20
    # both locate roots of smooth phase fields at rtol 1e-12: 1e-9 s
    np.testing.assert_allclose(np.asarray(sim.t_switch)[:n], sw, rtol=0, atol=1e-9)
    z = np.asarray(sim.z)
    x1_ref, v1_ref = ref[:, 0] - z, ref[:, 2] - 0.03 * -65.0 * np.sin(65.0 * np.asarray(sim.t))
    scale = 0.03  # the input amplitude
    # two rtol-1e-12 integrations through 20+ switches: agreement 1e-9 z0 (measured ~1e-11)
    for got, want, s in (
        (sim.x1, x1_ref, scale),
        (sim.x2, ref[:, 1], scale),
        (sim.v1, v1_ref, scale * 65.0),
        (sim.v2, ref[:, 3], scale * 65.0),
    ):
        np.testing.assert_allclose(np.asarray(got), want, rtol=0, atol=1e-9 * s)


def test_harmonic_summary_vs_scipy(harmonic_case):
    car, sim, ref, sw = harmonic_case
    flights, frac, longest = flight_stats(sw, 1.0)
    assert int(sim.n_flights) == flights
    # from located switch times: as accurate as they are (1e-9 s over 1 s)
    assert float(sim.airborne_fraction) == pytest.approx(frac, abs=1e-8)
    assert float(sim.longest_flight) == pytest.approx(longest, abs=2e-9)
    x1_ref = ref[:, 0] - np.asarray(sim.z)
    air_ref = x1_ref > 0
    inside = np.min(np.abs(np.asarray(sim.t)[:, None] - sw[None, :]), axis=1) > 1e-6
    assert np.array_equal(~np.asarray(sim.in_contact)[inside], air_ref[inside])
    assert float(sim.largest_gap) == pytest.approx(np.max(x1_ref[air_ref]), abs=1e-10)
    # the tire force in contact after the first touchdown, SciPy state, tire law
    td = sw[1]  # lift-off first from rest in contact, so sw[1] is the first touchdown
    k1, mu1 = float(car.k1), float(car.mu1)
    after = (np.asarray(sim.t) >= td) & ~air_ref
    ft = -(k1 * x1_ref + mu1 * x1_ref**2)
    assert float(sim.peak_touchdown_load) == pytest.approx(np.max(ft[after]), rel=1e-9)
    assert not bool(sim.tension) and float(sim.tension_fraction) == 0.0


def test_bump_at_speed_vs_scipy():
    car = qj.QuarterCar.preset("passenger")
    # the bump starts at t0: from rest on a flat road the step size grows unchecked and a
    # short bump starting later can be stepped over (the road gives no breakpoints)
    h, L, v, t_on = 0.08, 0.6, 15.0, 0.0
    road = qj.Bump(height=h, length=L, speed=v, start=t_on)
    t1 = 0.6
    y0 = qj.equilibrium_state(car, road)
    sim = usim(car, road, t1, y0)
    w = 2 * np.pi * v / L

    def z_np(t):
        s = t - t_on
        return 0.5 * h * (1 - np.cos(w * s)) if 0 <= s <= L / v else 0.0

    ref, sw = scipy_unilateral(
        car, z_np, t1, np.asarray(y0), np.asarray(sim.t), tstops=(t_on, t_on + L / v)
    )
    n = int(sim.n_switches)
    assert n == len(sw) and n >= 2 and int(sim.n_flights) >= 1
    # Diffrax steps over the bump's ends (z'' jumps there, z and z' do not): the error
    # control keeps that within the tolerance; 1e-9 s on the switches, 1e-9 h on x
    np.testing.assert_allclose(np.asarray(sim.t_switch)[:n], sw, rtol=0, atol=1e-9)
    np.testing.assert_allclose(np.asarray(sim.x1), ref[:, 0] - np.asarray(sim.z), atol=1e-9 * h)
    np.testing.assert_allclose(np.asarray(sim.x2), ref[:, 1], atol=1e-9 * h)


def test_below_lift_off_both_contact_models_agree():
    car = qj.QuarterCar.preset("passenger")
    road = qj.Harmonic(z0=0.003, omega=65.0)
    y0 = qj.equilibrium_state(car, road)
    uni = usim(car, road, 1.0, y0)
    bil = usim(car, road, 1.0, y0, contact="bilateral")
    assert float(jnp.max(bil.x1)) < 0  # the tire stays loaded
    assert int(uni.n_flights) == 0 and int(uni.n_switches) == 0 and bool(jnp.all(uni.in_contact))
    assert float(uni.airborne_fraction) == 0.0
    # the same steps of the same field: identical to rounding
    for k in ("x1", "x2", "v1", "v2", "a1", "a2", "tire_force"):
        a, b = np.asarray(getattr(uni, k)), np.asarray(getattr(bil, k))
        np.testing.assert_allclose(a, b, rtol=1e-13, atol=1e-13 * np.max(np.abs(b)), err_msg=k)


# ---------------------------------------------------------------------------
# gradients through the located switches


@pytest.mark.slow
def test_gradient_through_flights_vs_finite_differences():
    base = qj.QuarterCar.preset("passenger")
    road = qj.Harmonic(z0=0.03, omega=65.0)
    y0 = qj.equilibrium_state(base, road)

    def loss(p):
        car = base.replace(k1=p[0], c2=p[1])
        sim = usim(car, road, 0.5, y0)
        return jnp.mean(sim.x1**2) * 1e4 + sim.airborne_fraction + sim.t_switch[3]

    p0 = jnp.array([2e5, 1500.0])
    g = np.asarray(jax.grad(loss)(p0))
    fd = []
    for i, hrel in enumerate((1e-5, 1e-5)):
        e = np.zeros(2)
        e[i] = hrel * float(p0[i])
        fd.append((float(loss(p0 + e)) - float(loss(p0 - e))) / (2 * e[i]))
    # central differences: truncation ~(h)^2, noise ~rtol / h = 1e-7 relative
    np.testing.assert_allclose(g, fd, rtol=1e-5)


# ---------------------------------------------------------------------------
# the command line


def test_contact_choices_match_model_and_tension_warnings_name_the_option():
    assert CONTACT_CHOICES == CONTACTS
    assert "--contact unilateral" in LIFT_OFF_HINT and "lift off" in LIFT_OFF_HINT
    car = qj.QuarterCar.preset("passenger")
    flags = SimpleNamespace(
        escaped=False, tension=True, tension_fraction=0.25, switches_exhausted=False
    )
    (line,) = simulation_warnings(car, flags)
    assert "25 %" in line and line.endswith(LIFT_OFF_HINT)
    exact = SimpleNamespace(
        converged=np.array([True, True]),
        escaped=np.array([False, False]),
        stable=np.array([True, True]),
        tire_tension=np.array([True, False]),
        airborne_fraction=np.zeros(2),
    )
    (line,) = [w for w in sweep_warnings({"exact": exact, "asym": None}) if "tension" in w]
    assert "1 of 2" in line and line.endswith(LIFT_OFF_HINT)


@pytest.mark.slow
def test_cli_unilateral_contact_column_and_summary(capsys, tmp_path):
    out, summ = tmp_path / "u.csv", tmp_path / "u.json"
    code = main(
        ["simulate", "--contact", "unilateral", "--road", "harmonic:z0=0.03,omega=65",
         "--t1", "0.5", "--dt", "0.01", "--out", str(out), "--summary", str(summ)]
    )  # fmt: skip
    _, err = capsys.readouterr()
    assert code == 0, err
    header = out.read_text().splitlines()[0].split(",")
    assert header[-1] == "contact" and header[:-1] == list(qj.SIMULATE_COLUMNS)
    data = np.loadtxt(out, delimiter=",", skiprows=1)
    car = qj.QuarterCar.preset("passenger", contact="unilateral")
    road = qj.Harmonic(z0=0.03, omega=65.0)  # the CLI's options: one compiled program
    sim = qj.simulate(car, road, 0.5, dt=0.01, max_steps=2**18, throw=False)
    np.testing.assert_array_equal(data[:, -1], np.asarray(sim.in_contact).astype(float))
    assert set(np.unique(data[:, -1])) == {0.0, 1.0}
    np.testing.assert_allclose(data[:, 3], np.asarray(sim.x2), rtol=1e-15)
    doc = json.loads(summ.read_text())
    assert doc["contact"] == "unilateral" and doc["flights"] == int(sim.n_flights) > 0
    assert doc["airborne_fraction"] == pytest.approx(float(sim.airborne_fraction), rel=1e-15)
    assert "contact:" in err and "flight(s)" in err and "tension" not in err


def test_cli_contact_option_errors_and_params(capsys, tmp_path):
    code = main(["simulate", "--contact", "x", "--road", "harmonic:z0=0.01,omega=30",
                 "--t1", "0.1"])  # fmt: skip
    _, err = capsys.readouterr()
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert code == 2 and len(lines) == 1 and lines[0].startswith("error: ") and "contact" in err
    # a params file may carry "contact"; --contact overrides it
    p = tmp_path / "car.json"
    p.write_text(
        json.dumps({**qj.QuarterCar.preset("passenger").to_dict(), "contact": "unilateral"})
    )
    args = build_parser().parse_args(["normal-form", "--params", str(p)])
    assert vehicle_from_args(args).contact == "unilateral"
    args = build_parser().parse_args(["normal-form", "--params", str(p), "--contact", "bilateral"])
    assert vehicle_from_args(args).contact == "bilateral"
    args = build_parser().parse_args(
        ["simulate", "--road", "harmonic:z0=0.01,omega=30", "--t1", "1", "--contact", "unilateral"]
    )
    assert vehicle_from_args(args).contact == "unilateral"


@pytest.mark.slow
def test_rough_road_flights_and_grazes_stay_physical():
    """A class D road at 20 m/s on a soft design: tens of flights, some shorter than one
    step (a lift-off whose touchdown falls in the same step). Every sample flagged airborne
    has a non-negative gap and every sample in contact a compressed tire (to the 1e-12 m
    switch location); a missed touchdown would let the wheel fall through the road."""
    car = qj.QuarterCar.preset("passenger", contact="unilateral").replace(k2=1.5e4, c2=900.0)
    road = qj.parse_road("iso8608:class=D,speed=20,components=200,seed=1")
    sim = qj.simulate(car, road, 4.0, dt=0.002)
    x1, air = np.asarray(sim.x1), ~np.asarray(sim.in_contact)
    assert int(sim.n_flights) >= 5 and air.any()
    assert np.all(np.isfinite(x1))
    assert np.all(x1[air] >= -1e-12) and np.all(x1[~air] <= 1e-12)
    # the wheel stays within centimetres of the road (a free fall would leave by metres)
    assert np.max(np.abs(x1)) < 0.1
