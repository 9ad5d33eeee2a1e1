"""Ground inputs: consistent derivatives, spline accuracy, the --road grammar."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import qcar_jax as qj


def derivatives_by_ad(road, t):
    z = lambda s: road(s)[0]
    return jax.grad(z)(t), jax.grad(jax.grad(z))(t)


ROADS = {
    "harmonic": qj.Harmonic(z0=0.01, omega=30.0),
    "chirp": qj.Chirp(z0=0.005, f0=0.5, f1=20.0, length_s=20.0),
    "iso": qj.ISO8608.make("C", 20.0, 1, components=50),
    "bump": qj.Bump(height=0.05, length=1.0, speed=5.0, start=1.0),
}


@pytest.mark.parametrize("name", sorted(ROADS))
def test_derivatives_consistent(name):
    road = ROADS[name]
    for t in [0.37, 1.05, 1.13, 3.3]:
        z, zd, zdd = road(jnp.asarray(t))
        zd_ad, zdd_ad = derivatives_by_ad(road, jnp.asarray(t))
        assert float(zd) == pytest.approx(float(zd_ad), rel=1e-12, abs=1e-15)
        assert float(zdd) == pytest.approx(float(zdd_ad), rel=1e-12, abs=1e-12)


def test_roads_follow_the_abstract_final_pattern():
    """Equinox's abstract/final pattern: the base is abstract, every concrete road
    final (never subclassed), and the base's concrete ``z`` never overridden."""
    with pytest.raises(TypeError, match="abstract"):
        qj.Road()
    assert qj.Road is qj.AbstractRoad
    concrete = {qj.Harmonic, qj.Bump, qj.Chirp, qj.ISO8608, qj.Sampled, qj.SineTable}
    assert set(qj.AbstractRoad.__subclasses__()) == concrete
    for cls in concrete:
        assert not cls.__abstractmethods__ and getattr(cls, "__final__", False)
        assert not cls.__subclasses__() and cls.z is qj.AbstractRoad.z
    for road in ROADS.values():
        assert isinstance(road, qj.Road)
        assert float(road.z(0.37)) == float(road(jnp.asarray(0.37))[0])


def test_sine_table_against_the_sum():
    """`ISO8608.for_span` (the form `simulate` integrates): z, z', z'' of the table against
    the direct sum of the 1000 sinusoids of a class D road at 20 m/s, at 4000 random times
    in a 20 s span and at knots, as fractions of each channel's largest value: measured
    z 7e-14 (rounding), z' 3.5e-11, z'' 5e-9 (docs of `_sine_table`), so the bounds 1e-12,
    2e-10, 3e-8 leave a margin of 6-14; at the knots the table is the sum itself (a matrix
    product of exact phasors) up to the rounding of the phases w t + phi, ~7000 rad x 1.1e-16
    at 20 s: 2e-12."""
    road = qj.ISO8608.make("D", 20.0, 5)
    table = road.for_span(0.0, 20.0)
    assert isinstance(table, qj.SineTable) and float(table.h) == pytest.approx(
        0.07 / (2 * np.pi * float(road.n[-1]) * 20.0), rel=1e-12
    )
    ts = jnp.asarray(np.random.default_rng(0).uniform(0.0, 20.0, 4000))
    knots = float(table.h) * jnp.arange(0, table.values.shape[1], 389)
    for t, tols in ((ts, (1e-12, 2e-10, 3e-8)), (knots, (2e-12,) * 3)):
        ref = jax.vmap(road)(t)
        got = jax.vmap(table)(t)
        for r, g, tol in zip(ref, got, tols, strict=True):
            scale = float(jnp.max(jnp.abs(r)))
            assert float(jnp.max(jnp.abs(g - r))) < tol * scale
    # traced road numbers (jit in the road): the road itself, so derivatives stay exact
    assert jax.jit(lambda r: r.for_span(0.0, 1.0).n.shape[0])(road) == 1000


@pytest.mark.slow
def test_simulate_on_tabulated_road_equals_direct_sum():
    """`simulate` tabulates an ISO 8608 road (`Road.for_span`); under jit in the road it
    integrates the direct sum instead. At rtol 1e-10 the two histories agree to 1e-10 m
    in x1 (measured 5e-12 on 20 s of class D, the table's error ~1e-12 m times the
    tire's gain), i.e. the table changes nothing above the solver's tolerance."""
    car = qj.QuarterCar.preset("passenger")
    road = qj.ISO8608.make("D", 20.0, 2, components=200)
    kw = dict(dt=2e-3, rtol=1e-10, atol=1e-13, max_steps=2**18)
    fast = qj.simulate(car, road, 3.0, **kw)
    direct = jax.jit(lambda r: qj.simulate(car, r, 3.0, **kw))(road)
    assert float(jnp.max(jnp.abs(fast.x1 - direct.x1))) < 1e-10
    assert float(jnp.max(jnp.abs(fast.z - direct.z))) < 1e-11


def test_chirp_instantaneous_frequency():
    road = ROADS["chirp"]
    # phase derivative / 2 pi = f0 (f1/f0)^(t/T)
    phase = lambda t: jnp.arcsin(road(t)[0] / 0.005)
    t = jnp.asarray(0.0)
    f_inst = float(jax.grad(phase)(t)) / (2 * np.pi)
    assert f_inst == pytest.approx(0.5, rel=1e-12)


def test_bump_shape():
    road = ROADS["bump"]
    zs = jax.vmap(road)(jnp.array([0.5, 1.0, 1.05, 1.1, 1.15, 1.2, 1.3]))[0]
    np.testing.assert_allclose(zs, [0, 0, 0.025, 0.05, 0.025, 0, 0], atol=1e-15)


def test_iso8608_classes_and_psd():
    assert qj.iso8608_gd0("A") == pytest.approx(16e-6)
    assert qj.iso8608_gd0("c") == pytest.approx(256e-6)
    assert qj.iso8608_gd0("H") == pytest.approx(16e-6 * 4**7)
    with pytest.raises(qj.QcarInputError, match="road class"):
        qj.iso8608_gd0("Z")
    road = qj.ISO8608.make("B", 25.0, 3, components=2000)
    # the realisation's variance equals the PSD integrated over the band (analytically)
    var_band = 64e-6 * 0.1**2 * (1 / 0.011 - 1 / 2.83)
    var_real = float(0.5 * jnp.sum(road.amplitude**2))
    assert var_real == pytest.approx(var_band, rel=1e-12)
    # and the temporal PSD is the spatial one over the speed
    f = 3.0
    assert float(road.psd_displacement(f)) == pytest.approx(64e-6 * (f / 25 / 0.1) ** -2 / 25)


def test_sampled_spline_interpolates_smooth_profile():
    rng = np.random.default_rng(1)
    t = np.sort(np.concatenate([[0.0, 2.0], rng.uniform(0, 2, 400)]))
    z = 0.01 * np.sin(3 * t) + 0.002 * np.cos(7 * t)
    road = qj.Sampled.from_samples(t, z)
    tt = jnp.linspace(0.2, 1.8, 97)
    zz, zd, zdd = jax.vmap(road)(tt)
    tt = np.asarray(tt)
    # cubic-spline error bounds (Hall and Meyer): |error of derivative k| <= c_k h^(4-k) z4,
    # c = 5/384, 1/24, 3/8, h the largest gap, z4 = max |4th derivative| (x2 for the ends)
    h, z4 = np.diff(t).max(), 0.01 * 3**4 + 0.002 * 7**4
    np.testing.assert_allclose(
        zz, 0.01 * np.sin(3 * tt) + 0.002 * np.cos(7 * tt), atol=2 * 5 / 384 * h**4 * z4
    )
    np.testing.assert_allclose(
        zd, 0.03 * np.cos(3 * tt) - 0.014 * np.sin(7 * tt), atol=2 / 24 * h**3 * z4
    )
    np.testing.assert_allclose(
        zdd, -0.09 * np.sin(3 * tt) - 0.098 * np.cos(7 * tt), atol=2 * 3 / 8 * h**2 * z4
    )
    # knots are reproduced exactly, and derivatives are those of the same spline
    np.testing.assert_allclose(jax.vmap(road)(jnp.asarray(t))[0], z, atol=1e-15)
    zd_ad, zdd_ad = derivatives_by_ad(road, jnp.asarray(0.777))
    _, zd1, zdd1 = road(jnp.asarray(0.777))
    assert float(zd1) == pytest.approx(float(zd_ad), rel=1e-10)
    assert float(zdd1) == pytest.approx(float(zdd_ad), rel=1e-10)


@pytest.mark.parametrize(
    "spec, cls, attrs",
    [
        ("harmonic:z0=0.01,omega=30", qj.Harmonic, {"z0": 0.01, "omega": 30.0}),
        ("harmonic:z0=0.01,f=2", qj.Harmonic, {"omega": 4 * np.pi}),
        ("bump:height=0.05,length=1,speed=5,start=1", qj.Bump, {"height": 0.05, "start": 1.0}),
        ("chirp:z0=0.005,f0=0.5,f1=20,duration=20", qj.Chirp, {"f1": 20.0, "length_s": 20.0}),
        ("iso8608:class=C,speed=20,seed=1", qj.ISO8608, {"speed": 20.0, "gd0": 256e-6}),
    ],
)
def test_parse_road(spec, cls, attrs):
    road = qj.parse_road(spec)
    assert isinstance(road, cls)
    for k, v in attrs.items():
        assert float(getattr(road, k)) == pytest.approx(v)


@pytest.mark.parametrize(
    "spec, msg",
    [
        ("harmonic", "malformed road spec"),
        ("wave:z0=1", "unknown road kind 'wave'"),
        ("harmonic:z0=0.01", "exactly one of omega"),
        ("harmonic:z0=0.01,omega=30,f=2", "exactly one of omega"),
        ("harmonic:z0=abc,omega=30", "z0='abc' is not a number"),
        ("harmonic:z0=0.01,omega=nan", "not finite"),
        ("bump:height=0.05,length=1", "missing key.*speed"),
        ("bump:height=0.05,length=0,speed=5", "length=0 must be positive"),
        ("chirp:z0=0.005,f0=1,f1=1,duration=20", "must differ"),
        ("iso8608:class=Q,speed=20", "road class"),
        ("iso8608:class=C,speed=-1", "speed=-1 must be positive"),
        ("iso8608:class=C,speed=20,color=red", "unknown key.*color"),
        ("harmonic:z0=0.01,,omega", "is not key=value"),
        ("file:/nonexistent/road.csv", "does not exist"),
    ],
)
def test_parse_road_errors(spec, msg):
    with pytest.raises(qj.QcarInputError, match=msg):
        qj.parse_road(spec)


def test_file_road(tmp_path):
    t = np.linspace(0, 1, 101)
    p = tmp_path / "road.csv"
    p.write_text("t,z\n" + "\n".join(f"{a},{0.01 * np.sin(5 * a)}" for a in t))
    road = qj.parse_road(f"file:{p}")
    assert float(road(jnp.asarray(0.5))[0]) == pytest.approx(0.01 * np.sin(2.5), abs=1e-8)
    np.savez(tmp_path / "road.npz", t=t, z=0.01 * np.sin(5 * t))
    road2 = qj.parse_road(f"file:{tmp_path / 'road.npz'}")
    assert float(road2(jnp.asarray(0.5))[0]) == pytest.approx(float(road(jnp.asarray(0.5))[0]))
    bad = tmp_path / "bad.csv"
    bad.write_text("t,z\n0,0\n0.1,nan\n0.2,0\n")
    with pytest.raises(qj.QcarInputError, match=r"row 2, column 'z'"):
        qj.parse_road(f"file:{bad}")
    dup = tmp_path / "dup.csv"
    dup.write_text("t,z\n0,0\n0.1,0\n0.1,0\n")
    with pytest.raises(qj.QcarInputError, match="strictly increasing.*duplicate"):
        qj.parse_road(f"file:{dup}")
