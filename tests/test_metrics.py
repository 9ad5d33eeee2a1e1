"""Ride metrics: Wk filter, exact white-noise results, band quadrature, second-order
(mu1) statistics, and agreement with a long Diffrax simulation of a road realisation."""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from qcar_jax import ISO8608, QuarterCar
from qcar_jax._errors import QcarInputError
from qcar_jax.ride._metrics import (
    METRIC_NAMES,
    comfort_optimal_damping,
    road_metrics,
    simulated_metrics,
    white_noise_metrics,
)
from qcar_jax.ride._spectral import RoadSpectrum, response_statistics
from qcar_jax.ride._weighting import (
    wk_filter_samples,
    wk_gain,
    wk_response,
    wk_state_space,
)

# ISO 2631-1:1997 Table 3, Wk weighting factors (x 1000) at the nominal one-third
# octave band centres 0.5 ... 80 Hz (an independent, tabulated reference).
ISO_WK_TABLE = {
    0.5: 418, 0.63: 459, 0.8: 477, 1.0: 482, 1.25: 484, 1.6: 494, 2.0: 531, 2.5: 631,
    3.15: 804, 4.0: 967, 5.0: 1039, 6.3: 1054, 8.0: 1036, 10.0: 988, 12.5: 902, 16.0: 768,
    20.0: 636, 25.0: 513, 31.5: 405, 40.0: 314, 50.0: 246, 63.0: 186, 80.0: 132,
}  # fmt: skip


def test_wk_gain_matches_iso_table():
    f = np.array(list(ISO_WK_TABLE))
    tab = np.array(list(ISO_WK_TABLE.values())) / 1000
    got = np.asarray(wk_gain(f))
    # the table is rounded to 3 decimals (5e-4); at 16 Hz it differs from the Annex A
    # formulas by 7e-4: allow 1e-3 (0.1-0.8 % relative; the standard's tolerances on
    # realised filters are far wider)
    np.testing.assert_array_less(np.abs(got - tab), 1e-3)


def test_wk_state_space_equals_transfer_function():
    A, B, C, D = (np.asarray(x) for x in wk_state_space())
    assert A.shape == (8, 8) and float(D[0, 0]) == 0.0
    assert np.all(np.linalg.eigvals(A).real < 0)
    f = np.logspace(-2, 3, 40)
    H = np.array([(C @ np.linalg.solve(2j * np.pi * fi * np.eye(8) - A, B))[0, 0] for fi in f])
    np.testing.assert_allclose(H, np.asarray(wk_response(f)), rtol=1e-12)


def test_wk_filter_samples_on_a_sinusoid():
    dt, n = 1e-3, 20000
    t = dt * np.arange(n)
    f0 = 4.0  # integer number of periods in the record: the DFT filter is exact
    y = np.asarray(wk_filter_samples(np.sin(2 * np.pi * f0 * t), dt))
    H = complex(wk_response(f0))
    np.testing.assert_allclose(y, abs(H) * np.sin(2 * np.pi * f0 * t + np.angle(H)), atol=1e-10)


@pytest.fixture(scope="module")
def linear_cars():
    return [
        QuarterCar.preset("passenger").replace(mu1=0.0),
        QuarterCar(m1=55.0, m2=410.0, k1=2.6e5, k2=3.1e4, c2=2400.0, mu1=0.0),
        QuarterCar.preset("truck").replace(mu1=0.0),
    ]


@pytest.fixture(scope="module")
def spectrum_c():
    return RoadSpectrum.iso8608("C", 20.0)


def test_white_noise_closed_forms(linear_cars, spectrum_c):
    """Lyapunov route == the closed forms (issue: 1e-6 relative) for several cars,
    including sigma^2(x2'') = W [c2^2 k1 + k2^2 M] / (2 c2 m2^2) and
    sigma^2(travel) = W M / (2 c2)."""
    W = float(spectrum_c.white_velocity_intensity())
    assert W == pytest.approx(2 * np.pi**2 * 256e-6 * 0.1**2 * 20.0, rel=1e-15)
    for car in linear_cars:
        got = road_metrics(car, spectrum_c, method="white").to_dict()
        ref = white_noise_metrics(car, W).to_dict()
        m1, m2, k1, k2, c2 = (float(getattr(car, k)) for k in ("m1", "m2", "k1", "k2", "c2"))
        M = m1 + m2
        assert ref["rms_a2"] ** 2 == pytest.approx(
            W * (c2**2 * k1 + k2**2 * M) / (2 * c2 * m2**2), rel=1e-14
        )
        assert ref["rms_travel"] ** 2 == pytest.approx(W * M / (2 * c2), rel=1e-14)
        for k in METRIC_NAMES:
            if k == "rms_a2_wk":
                continue
            assert got[k] == pytest.approx(ref[k], rel=1e-6), k


def test_white_noise_nonlinear_tire_uses_tangent_stiffness(spectrum_c, passenger):
    """For mu1 != 0 the linear variances are those of the tangent stiffness kappa."""
    W = float(spectrum_c.white_velocity_intensity())
    got = road_metrics(passenger, spectrum_c, method="white", nonlinear=False).to_dict()
    kap = float(passenger.kappa())
    lin = passenger.replace(k1=kap, mu1=0.0)
    ref = white_noise_metrics(lin, W).to_dict()
    for k in ("rms_a2", "rms_travel", "rms_tire_load"):
        assert got[k] == pytest.approx(ref[k], rel=1e-6)


@pytest.fixture(scope="module")
def wide_band(spectrum_c):
    # 1e-4 .. 1e8 Hz: the tire-load tail beyond f_b is ~ f_char/f_b ~ 1e-8 relative
    return RoadSpectrum(gd0=spectrum_c.gd0, speed=20.0, n_min=1e-4 / 20, n_max=1e8 / 20)


def test_band_quadrature_converges_to_white(linear_cars, wide_band):
    """Band quadrature (closed-form H(s), GL in ln f) over a very wide band equals the
    exact white-noise closed forms; Wk by quadrature equals Wk by the augmented
    Lyapunov solve (independent: TF product vs 8-state realisation)."""
    W = float(wide_band.white_velocity_intensity())
    for car in linear_cars:
        band = road_metrics(car, wide_band, method="band", nodes=2048, nonlinear=False)
        ref = white_noise_metrics(car, W)
        lyap = road_metrics(car, wide_band, method="white", nonlinear=False)
        for k in ("rms_a2", "rms_travel", "rms_tire_load"):
            assert float(band[k]) == pytest.approx(float(ref[k]), rel=1e-6), k
        assert float(band.rms_a2_wk) == pytest.approx(float(lyap.rms_a2_wk), rel=1e-8)


def test_band_variance_against_numpy_trapezoid(passenger, spectrum_c):
    """ISO-band variance vs an independent NumPy evaluation: dense trapezoid of
    |H|^2 from a complex 2x2 solve of the equations of motion."""
    st = response_statistics(passenger, spectrum_c, method="band", nonlinear=False)
    m1, m2, k2, c2 = 40.0, 300.0, 2e4, 1500.0
    kap = float(passenger.kappa())
    fa, fb = (float(x) for x in spectrum_c.band_hz())
    f = np.geomspace(fa, fb, 400001)
    s = 2j * np.pi * f
    ks = k2 + c2 * s
    # absolute wheel/body displacement per unit road displacement, then per unit z'
    D = np.array([[m1 * s**2 + ks + kap, -ks], [-ks, m2 * s**2 + ks]]).transpose(2, 0, 1)
    rhs = np.stack([kap * np.ones_like(s), 0 * s], axis=1)[..., None]
    X = np.linalg.solve(D, rhs)[..., 0] / s[:, None]
    h_a2 = s**2 * X[:, 1]
    h_d = X[:, 1] - X[:, 0]
    h_x1 = X[:, 0] - 1 / s
    W = float(spectrum_c.white_velocity_intensity())
    for h, v in ((h_a2, st.var_a2), (h_d, st.var_travel), (h_x1, st.var_x1)):
        ref = np.trapezoid(2 * W * np.abs(h) ** 2, f)
        assert float(v) == pytest.approx(ref, rel=1e-7)


def test_third_cumulant_two_independent_routes(passenger, spectrum_c, wide_band):
    """O(mu1) third cumulant of the tire elongation: exact white-noise Kronecker-sum
    solve vs the band route (partial-fraction inner integral, GL outer) on a very
    wide band; plus its mu1 scaling and sign (mu1 > 0 softens in compression:
    negative skew)."""
    for car in (passenger, passenger.replace(c2=3500.0, k2=3e4)):
        wt = response_statistics(car, spectrum_c, method="white", wk=False)
        bd = response_statistics(
            car, wide_band, method="band", wk=False, nodes=1024, skew_nodes=512
        )
        assert float(bd.cum3_x1) == pytest.approx(float(wt.cum3_x1), rel=1e-6)
        assert float(wt.cum3_x1) < 0
        assert float(wt.mean_x1) == pytest.approx(
            -float(car.mu1) * float(wt.var_x1) / float(wt.kappa), rel=1e-12
        )


def test_band_cumulant_quadrature_converged(passenger, spectrum_c):
    """The default outer quadrature (128 nodes) is converged on the ISO band."""
    ref = response_statistics(passenger, spectrum_c, skew_nodes=1024, nodes=1024)
    got = response_statistics(passenger, spectrum_c)
    assert float(got.cum3_x1) == pytest.approx(float(ref.cum3_x1), rel=1e-6)
    for k in ("var_a2", "var_a2_wk", "var_travel", "var_x1"):
        assert float(getattr(got, k)) == pytest.approx(float(getattr(ref, k)), rel=1e-9)


def test_metric_gradients_match_finite_differences(passenger, spectrum_c):
    f = eqx.filter_jit(
        lambda p: jnp.stack(
            [
                getattr(
                    road_metrics(
                        passenger.replace(k2=p[0], c2=p[1], mu1=p[2]),
                        RoadSpectrum.iso8608("E", 20.0),
                    ),
                    k,
                )
                for k in METRIC_NAMES
            ]
        )
    )
    p = jnp.array([2e4, 1500.0, 1e6])
    J = np.asarray(jax.jacfwd(f)(p))
    for i, h in enumerate((1.0, 0.1, 100.0)):
        e = np.zeros(3)
        e[i] = h
        fd = (np.asarray(f(p + e)) - np.asarray(f(p - e))) / (2 * h)
        np.testing.assert_allclose(J[:, i], fd, rtol=1e-6, atol=1e-14)


def test_comfort_optimal_damping_is_stationary(linear_cars, spectrum_c):
    for car in linear_cars:
        c_opt = comfort_optimal_damping(car)

        def rms_a2(c, car=car):
            m = road_metrics(
                car.replace(c2=c), spectrum_c, method="white", wk=False, nonlinear=False
            )
            return m.rms_a2

        g = jax.grad(rms_a2)(c_opt)
        scale = float(road_metrics(car, spectrum_c, method="white", wk=False).rms_a2) / float(c_opt)
        assert abs(float(g)) < 1e-9 * scale


def test_spectrum_inputs():
    with pytest.raises(QcarInputError, match="road class"):
        RoadSpectrum.iso8608("Z", 20.0)
    with pytest.raises(QcarInputError, match="speed"):
        RoadSpectrum.iso8608("C", 0.0)
    with pytest.raises(QcarInputError, match="speed"):
        RoadSpectrum.iso8608("C", -3.0)
    sp = RoadSpectrum.iso8608("b", 10.0)
    assert float(sp.gd0) == pytest.approx(64e-6)
    # psd_velocity is white in the band at 2 W; displacement PSD = Gd(f/v)/v
    f = jnp.array([0.5, 2.0, 20.0])
    np.testing.assert_allclose(sp.psd_velocity(f), 2 * float(sp.white_velocity_intensity()))
    np.testing.assert_allclose(sp.psd_displacement(f), 64e-6 * (f / 10 / 0.1) ** -2 / 10)
    road = ISO8608.make("C", 20.0, 0, components=100)
    sp = RoadSpectrum.from_road(road)
    assert float(sp.n_min) == pytest.approx(0.011) and float(sp.n_max) == pytest.approx(2.83)


@pytest.mark.slow
def test_simulation_agrees_with_frequency_domain(passenger):
    """A 400 s Diffrax simulation of an ISO class D realisation (passenger car, mu1 =
    1e6) against the frequency-domain metrics of the spectrum it samples: every
    metric within 4 batch-means standard errors (10 batches of 39.5 s, longer than
    the 1/line-spacing = 7 s beat of the 400 sinusoids). The second-order
    corrections are resolved: the tension fraction and the mean tire elongation
    shift agree with them and reject the linear Gaussian predictions."""
    road = ISO8608.make("D", 20.0, 3, components=400)
    sp = RoadSpectrum.from_road(road)
    fm = road_metrics(passenger, sp).to_dict()
    lin = road_metrics(passenger, sp, nonlinear=False).to_dict()
    est, se, sim = simulated_metrics(passenger, road, 400.0, batches=10, t_transient=5.0)
    est, se = est.to_dict(), se.to_dict()
    for k in METRIC_NAMES:
        assert abs(est[k] - fm[k]) < 4 * se[k], (k, est[k], fm[k], se[k])
        assert se[k] < 0.05 * fm[k]  # the check has teeth: errors of a few % at most
    assert abs(est["tension_fraction"] - lin["tension_fraction"]) > 4 * se["tension_fraction"]
    st = response_statistics(passenger, sp)
    xi = np.asarray(sim.x1)[2500:] - float(passenger.static_equilibrium()[0])
    n = len(xi) // 10 * 10
    bm = xi[:n].reshape(10, -1).mean(axis=1)
    se_mean = bm.std(ddof=1) / np.sqrt(10)
    assert abs(xi.mean() - float(st.mean_x1)) < 4 * se_mean
    assert abs(xi.mean()) > 20 * se_mean  # a linear model (zero shift) is rejected
    c3 = ((xi[:n] - xi.mean()) ** 3).reshape(10, -1).mean(axis=1)
    assert abs(c3.mean() - float(st.cum3_x1)) < 4 * c3.std(ddof=1) / np.sqrt(10)
