"""Road inputs against formulas written out independently here (not AD against AD).

- `qj.Chirp`: z = z0 sin(phi(t)) with phi' = 2 pi f(t), f(t) = f0 (f1/f0)^(t/T),
  phi(0) = 0 (docs/model.md, the `Chirp` docstring). The phase is obtained here by
  numerical quadrature of 2 pi f, the derivatives from the chain rule, and z'' is
  checked once more against a sixth-order central difference of the road's own z'.
- ``file:`` roads through the CLI: ``qcar simulate --road file:PATH`` against
  `qj.simulate` on `qj.Sampled` of the same samples, and its z column against
  SciPy's natural cubic spline of the samples.
"""

import diffrax
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.integrate import quad
from scipy.interpolate import CubicSpline

import qcar_jax as qj
from qcar_jax.cli import main

SWEEPS = {  # (z0 [m], f0 [Hz], f1 [Hz], T [s])
    "up 0.5-20 Hz": (0.005, 0.5, 20.0, 20.0),
    "down 15-1 Hz": (0.002, 15.0, 1.0, 4.0),
}
TIMES = np.array([0.0, 0.013, 0.37, 1.05, 1.99, 2.71, 3.3, 3.97])


def frequency(t, f0, f1, T):
    """The exponential law f(t) = f0 (f1/f0)^(t/T) [Hz]."""
    return f0 * (f1 / f0) ** (t / T)


def phase_by_quadrature(t, f0, f1, T):
    """phi(t) = integral_0^t 2 pi f(s) ds, by adaptive Gauss-Kronrod quadrature."""
    val, err = quad(lambda s: 2 * np.pi * frequency(s, f0, f1, T), 0.0, t, epsabs=0, epsrel=2e-14)
    assert err < 1e-12 * max(abs(val), 1.0)
    return val


def road_values(road, t):
    z, zd, zdd = jax.vmap(road)(jnp.asarray(t, dtype=float))
    return np.asarray(z), np.asarray(zd), np.asarray(zdd)


@pytest.mark.parametrize("name", list(SWEEPS))
def test_chirp_follows_the_exponential_law(name):
    z0, f0, f1, T = SWEEPS[name]
    road = qj.Chirp(z0=z0, f0=f0, f1=f1, length_s=T)
    assert road.duration() == T
    t = TIMES * T / 4
    z, zd, zdd = road_values(road, t)
    phi = np.array([phase_by_quadrature(s, f0, f1, T) for s in t])
    w = 2 * np.pi * frequency(t, f0, f1, T)  # phi'
    wd = w * np.log(f1 / f0) / T  # phi''
    # phi is at most ~700 rad here: rounding of phi (~1e-13 rad) bounds the agreement
    np.testing.assert_allclose(z, z0 * np.sin(phi), rtol=0, atol=1e-11 * z0)
    np.testing.assert_allclose(zd, z0 * w * np.cos(phi), rtol=0, atol=1e-11 * z0 * w.max())
    want_zdd = z0 * (wd * np.cos(phi) - w**2 * np.sin(phi))
    np.testing.assert_allclose(zdd, want_zdd, rtol=0, atol=1e-11 * z0 * w.max() ** 2)
    # starts at rest in phase 0 with the frequency f0, ends at f1
    assert z[0] == 0.0 and zd[0] == pytest.approx(2 * np.pi * f0 * z0, rel=1e-14)
    end = road_values(road, np.array([T]))[1][0]
    assert abs(end) <= 2 * np.pi * f1 * z0 * (1 + 1e-12)


@pytest.mark.parametrize("name", list(SWEEPS))
def test_chirp_acceleration_is_the_derivative_of_its_velocity(name):
    z0, f0, f1, T = SWEEPS[name]
    road = qj.Chirp(z0=z0, f0=f0, f1=f1, length_s=T)
    t = TIMES[1:] * T / 4
    h = 1e-3 / max(f0, f1)
    # sixth-order central difference of the road's z': truncation ~ h^6 z^(7) / 140,
    # below 1e-12 of the scale of z'' here; rounding ~ 1e-16 |z'| / h
    c = {1: 3 / 4, 2: -3 / 20, 3: 1 / 60}
    fd = sum(c[k] * (road_values(road, t + k * h)[1] - road_values(road, t - k * h)[1]) for k in c)
    fd /= h
    scale = z0 * (2 * np.pi * max(f0, f1)) ** 2
    np.testing.assert_allclose(road_values(road, t)[2], fd, rtol=0, atol=1e-9 * scale)
    # and z' of the difference of z (same stencil), independent of the derivative code
    fz = sum(c[k] * (road_values(road, t + k * h)[0] - road_values(road, t - k * h)[0]) for k in c)
    fz /= h
    np.testing.assert_allclose(
        road_values(road, t)[1], fz, rtol=0, atol=1e-9 * z0 * 2 * np.pi * max(f0, f1)
    )


@pytest.mark.slow
def test_file_road_through_the_cli(tmp_path, capsys, passenger):
    # a measured-looking profile: non-uniform times, two sinusoids and a step-like rise
    rng = np.random.default_rng(3)
    tk = np.cumsum(np.r_[0.0, rng.uniform(0.008, 0.012, 120)])
    zk = 0.01 * np.sin(9 * tk) + 0.004 * np.cos(31 * tk) + 0.01 * np.tanh(20 * (tk - 0.6))
    road_csv = tmp_path / "road.csv"
    road_csv.write_text(
        "t,z\n" + "".join(f"{a:.17g},{b:.17g}\n" for a, b in zip(tk, zk, strict=True))
    )
    out = tmp_path / "sim.csv"
    t1, dt = 1.0, 2.5e-3
    argv = ["simulate", "--road", f"file:{road_csv}", "--t1", str(t1), "--dt", str(dt)]
    argv += ["--solver", "dopri8", "--rtol", "1e-10", "--atol", "1e-12", "--out", str(out)]
    code = main(argv)
    assert code == 0, capsys.readouterr().err
    cols = qj.read_table(out, allow_other=True)
    # the road column is the natural cubic spline through the samples
    spline = CubicSpline(tk, zk, bc_type="natural")
    np.testing.assert_allclose(cols["z"], spline(cols["t"]), rtol=0, atol=1e-14)
    # the whole run equals the library's run on qj.Sampled of the same samples
    sim = qj.simulate(
        passenger,
        qj.Sampled.from_samples(tk, zk),
        t1,
        dt=dt,
        solver=diffrax.Dopri8(),
        rtol=1e-10,
        atol=1e-12,
        max_steps=2**18,
        throw=False,  # as the CLI calls it: one compiled program for both
    )
    for k, want in sim.columns().items():
        np.testing.assert_allclose(cols[k], want, rtol=1e-13, atol=1e-15, err_msg=k)
