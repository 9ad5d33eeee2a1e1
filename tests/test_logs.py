"""Measurement logs: reading, validation, noise estimation, channel definitions."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from qcar_jax import Chirp, QcarInputError, estimate_noise, make_log, read_log, simulate
from qcar_jax.identify._fleet import pad_log
from qcar_jax.identify._logs import CHANNELS, check_same_vehicle, synthetic_log, write_log
from qcar_jax.model._spline import natural_spline_second_derivatives

T = np.arange(301) * 5e-3


def _write_csv(path, header, rows, comment=None):
    text = (f"# {comment}\n" if comment else "") + ",".join(header) + "\n"
    text += "\n".join(",".join(repr(float(v)) for v in r) for r in rows) + "\n"
    path.write_text(text)
    return str(path)


def _cols(n=60):
    t = np.arange(n) * 0.01
    return t, 0.001 * np.sin(3 * t), -0.018 + 1e-4 * np.cos(3 * t)


def test_read_csv_and_npz_with_vehicle(tmp_path):
    t, z, x1 = _cols()
    p = _write_csv(
        tmp_path / "a.csv",
        ["t", "z", "x1", "a2"],
        np.column_stack([t, z, x1, 2 * z]),
        comment="vehicle: car 7",
    )
    lg = read_log(p)
    assert lg.channels == ("x1", "a2") and lg.vehicle == "car 7" and lg.n_samples == len(t)
    np.testing.assert_array_equal(np.asarray(lg.channel("x1")), x1)
    q = tmp_path / "b.npz"
    np.savez(q, t=t, z=z, a1=z, vehicle=np.array("car 8"))
    lg2 = read_log(q)
    assert lg2.channels == ("a1",) and lg2.vehicle == "car 8"
    # round trip through write_log, both formats
    for name in ("c.csv", "c.npz"):
        write_log(tmp_path / name, lg)
        back = read_log(tmp_path / name)
        assert back.vehicle == "car 7" and back.channels == lg.channels
        np.testing.assert_array_equal(np.asarray(back.y), np.asarray(lg.y))


@pytest.mark.parametrize(
    "header, mutate, match",
    [
        (["z", "x1"], None, "missing required column.*t"),
        (["t", "x1"], None, "missing required column.*z"),
        (["t", "z", "x1", "speed"], None, "unknown column.*speed"),
        (["t", "z"], None, "no measured channel"),
        (["t", "z", "x1"], ("t", 10, None), "duplicate time"),
        (["t", "z", "x1"], ("t", 10, -1.0), "decreasing time"),
        (["t", "z", "x1"], ("x1", 7, np.nan), "row 8, column 'x1'.*nan"),
        (["t", "z", "x1"], ("z", 3, np.inf), "row 4, column 'z'.*inf"),
    ],
)
def test_bad_logs(tmp_path, header, mutate, match):
    t, z, x1 = _cols()
    data = {"t": t.copy(), "z": z.copy(), "x1": x1.copy(), "speed": t}
    if mutate is not None:
        col, row, val = mutate
        data[col][row] = data[col][row - 1] if val is None else val
    p = _write_csv(tmp_path / "bad.csv", header, np.column_stack([data[h] for h in header]))
    with pytest.raises(QcarInputError, match=match):
        read_log(p)
    if "speed" in header:  # --ignore skips it
        assert read_log(p, ignore=["speed"]).channels == ("x1",)


def test_too_few_samples_and_npz_errors(tmp_path):
    t, z, x1 = _cols(12)
    p = _write_csv(tmp_path / "short.csv", ["t", "z", "x1"], np.column_stack([t, z, x1]))
    with pytest.raises(QcarInputError, match="too few samples \\(12\\)"):
        read_log(p)
    q = tmp_path / "bad.npz"
    t, z, x1 = _cols()
    np.savez(q, t=t, z=z, x1=x1, foo=x1)
    with pytest.raises(QcarInputError, match="unknown column.*foo"):
        read_log(q)
    np.savez(q, t=t, z=z[:-1], x1=x1)
    with pytest.raises(QcarInputError, match="different lengths"):
        read_log(q)
    with pytest.raises(QcarInputError, match="does not exist"):
        read_log(tmp_path / "nope.csv")


def test_mixed_vehicles():
    t, z, x1 = _cols()
    a = make_log(t, z, {"x1": x1}, name="a", vehicle="A")
    b = make_log(t, z, {"x1": x1}, name="b", vehicle="B")
    u = make_log(t, z, {"x1": x1}, name="u")
    assert check_same_vehicle([a, a]) == "A"
    assert check_same_vehicle([u, u]) is None
    for pair in ([a, b], [a, u]):
        with pytest.raises(QcarInputError, match="different vehicles"):
            check_same_vehicle(pair)


def test_noise_estimate_non_uniform():
    """Divided differences on a non-uniform grid: white noise under a smooth
    signal is recovered (MAD scale: ~2 % sampling error at N = 4000), and a
    noise-free polynomial-like signal gives (almost) nothing."""
    rng = np.random.default_rng(3)
    t = np.cumsum(rng.uniform(0.5e-3, 1.5e-3, 4000))
    smooth = 0.01 * np.sin(2 * np.pi * 3 * t) + 0.004 * np.cos(2 * np.pi * 11 * t)
    sigma = 2e-5
    est = estimate_noise(t, smooth + sigma * rng.standard_normal(len(t)))
    assert abs(est / sigma - 1) < 0.08
    assert estimate_noise(t, smooth) < 1e-3 * sigma


def test_masked_spline_matches_natural_spline_and_ignores_padding():
    rng = np.random.default_rng(0)
    t = jnp.asarray(np.cumsum(rng.uniform(0.5, 1.5, 40)))
    z = jnp.asarray(rng.standard_normal(40))
    m_ref = natural_spline_second_derivatives(t, z)
    np.testing.assert_allclose(natural_spline_second_derivatives(t, z, 40), m_ref, atol=1e-12)
    lg = make_log(t, z, {"a1": z})
    p = pad_log(lg, 55)
    m_pad = natural_spline_second_derivatives(p.t, p.z, 40)
    np.testing.assert_allclose(m_pad[:40], m_ref, atol=1e-12)
    assert np.all(np.asarray(m_pad[40:]) == 0) and np.all(np.asarray(p.weight[40:]) == 0)


def test_channels_match_simulate(passenger):
    """Every log channel's definition (docs/formats.md) against `simulate`'s columns
    (and the static equilibrium for the dx channels)."""
    road = Chirp(z0=0.008, f0=1.0, f1=12.0, length_s=1.5)
    log, truth = synthetic_log(passenger, road, T, channels=CHANNELS, noise=0.0)
    sim = simulate(passenger, road, float(T[-1]), ts=T, rtol=1e-11, atol=1e-13)
    x1s, x2s, _ = passenger.static_equilibrium()
    ref = {
        "x1": sim.x1,
        "x2": sim.x2,
        "dx1": sim.x1 - x1s,
        "dx2": sim.x2 - x2s,
        "s": sim.suspension_deflection,
        "a1": sim.a1,
        "a2": sim.a2,
        "tire_force": sim.tire_force,
        "v1": sim.v1,
        "v2": sim.v2,
    }
    for c in CHANNELS:
        scale = float(np.max(np.abs(np.asarray(ref[c])))) + 1e-3
        np.testing.assert_allclose(truth[c], np.asarray(ref[c]), atol=1e-10 * scale, err_msg=c)
    # at rest: zero acceleration, tire load = weight
    assert abs(truth["a1"][0]) < 1e-9 and abs(truth["tire_force"][0] / passenger.weight - 1) < 1e-3


def test_synthetic_noise_levels(passenger):
    road = Chirp(z0=0.008, f0=1.0, f1=12.0, length_s=1.5)
    log, truth = synthetic_log(
        passenger, road, T, channels=("x1", "a2"), noise=0.01, seed=1, give_sigma=True
    )
    np.testing.assert_allclose(
        np.asarray(log.sigma), [0.01 * np.std(truth["x1"]), 0.01 * np.std(truth["a2"])]
    )
    resid = np.asarray(log.y[:, 1]) - truth["a2"]
    assert abs(np.std(resid) / float(log.sigma[1]) - 1) < 0.15
    assert jax.numpy.isfinite(log.sigma_z)
