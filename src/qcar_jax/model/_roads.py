"""Ground inputs z(t) behind one interface, and the ``--road SPEC`` grammar.

Every road is an `equinox.Module` (a PyTree: its numbers are arrays, so new
values do not recompile) with ``road(t) -> (z, zdot, zddot)`` in [m], [m/s],
[m/s^2], consistent with each other (derivatives are exact derivatives of the
same smooth z). ``t`` is a scalar time [s]; use ``jax.vmap`` for arrays.

Equinox's abstract/final pattern: `AbstractRoad` (alias `Road`) declares the
interface (``__call__`` and ``duration`` abstract, ``z`` concrete and never
overridden); `Harmonic`, `Bump`, `Chirp`, `ISO8608` and `Sampled` are final.
A road known only through z(t) gets its derivatives by forward-mode
differentiation with `forward_derivatives`. `RoadSpectrum` describes the ISO
8608 spectrum an `ISO8608` realisation samples (the spectrum itself: _iso8608).
"""

from __future__ import annotations

import abc
import math
from collections.abc import Callable
from typing import final

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .._arrays import as_float_array, is_concrete
from .._errors import QcarInputError
from .._io import read_table
from ._iso8608 import (
    ISO8608_N_MAX,
    ISO8608_N_MIN,
    band_of_lines,
    band_power,
    check_speed_band,
    displacement_psd_spatial,
    displacement_psd_temporal,
    iso8608_gd0,
    sub_band_lines,
    white_velocity_intensity,
)
from ._sine_table import STEP_FACTOR, quintic_hermite, tabulate_sines
from ._spline import evaluate, natural_spline_second_derivatives


def forward_derivatives(z: Callable, t):
    """(z(t), z'(t), z''(t)) of a scalar function ``z`` of time by nested
    forward-mode differentiation (two `jax.jvp`): for roads defined by z alone.
    One compiled program per road type and shape of ``t`` (a road's displacement is
    a bound method of an Equinox module: a PyTree), also when called eagerly."""
    return _forward_derivatives(z, as_float_array(t))


@eqx.filter_jit
def _forward_derivatives(z: Callable, t):
    dz = lambda s: jax.jvp(z, (s,), (jnp.ones_like(s),))
    (z0, zd), (_, zdd) = jax.jvp(dz, (t,), (jnp.ones_like(t),))
    return z0, zd, zdd


class AbstractRoad(eqx.Module):
    """Interface of ground inputs (abstract; the concrete roads are final).

    Subclasses implement ``__call__(t) -> (z, z', z'')`` [m, m/s, m/s^2] at a
    scalar time t [s] (`forward_derivatives` gives the derivatives of a road
    defined by z alone) and ``duration()``.
    """

    @abc.abstractmethod
    def __call__(self, t):
        """(z, z', z'') at time t [s]."""

    @abc.abstractmethod
    def duration(self) -> float | None:
        """Natural end of the input [s] (None: unbounded)."""

    def z(self, t):
        """Ground height z(t) [m]."""
        return self(t)[0]

    def breakpoints(self) -> tuple:
        """Times [s] where the input changes character (a bump's start and end): the
        adaptive integrator ends a step on each, so it can never step over a short event
        from rest. Empty for smooth inputs."""
        return ()

    def for_span(self, t0: float, t1: float) -> AbstractRoad:
        """The same input, in the form fastest to evaluate many times on [t0, t1] [s]
        (`simulate` calls it): the road itself, except for a sum of sinusoids
        (`ISO8608`), which is tabulated (`SineTable`: z to rounding, z' to ~4e-11 of max |z'|)."""
        return self


Road = AbstractRoad
"""The name users know for `AbstractRoad` (``isinstance(road, qcar_jax.Road)``)."""


@final
class Harmonic(AbstractRoad):
    """z = z0 cos(omega t): amplitude ``z0`` [m], angular frequency ``omega`` [rad/s]."""

    z0: jnp.ndarray = eqx.field(converter=as_float_array)
    omega: jnp.ndarray = eqx.field(converter=as_float_array)

    def __call__(self, t):
        t = as_float_array(t)
        c, s = jnp.cos(self.omega * t), jnp.sin(self.omega * t)
        return self.z0 * c, -self.z0 * self.omega * s, -self.z0 * self.omega**2 * c

    def duration(self):
        return None


@final
class Bump(AbstractRoad):
    """A (1 - cos) bump of ``height`` [m] and ``length`` [m] crossed at ``speed``
    [m/s], reached at time ``start`` [s]: z = h/2 (1 - cos(2 pi v (t - start)/L))
    for 0 <= t - start <= L/v, zero elsewhere (z, z' continuous)."""

    height: jnp.ndarray = eqx.field(converter=as_float_array)
    length: jnp.ndarray = eqx.field(converter=as_float_array)
    speed: jnp.ndarray = eqx.field(converter=as_float_array)
    start: jnp.ndarray = eqx.field(converter=as_float_array, default=0.0)

    def __call__(self, t):
        t = as_float_array(t)
        w = 2 * jnp.pi * self.speed / self.length
        s = t - self.start
        on = (s >= 0) & (s <= self.length / self.speed)
        h2 = 0.5 * self.height
        z = jnp.where(on, h2 * (1 - jnp.cos(w * s)), 0.0)
        zd = jnp.where(on, h2 * w * jnp.sin(w * s), 0.0)
        zdd = jnp.where(on, h2 * w**2 * jnp.cos(w * s), 0.0)
        return z, zd, zdd

    def duration(self):
        return float(self.start + self.length / self.speed)

    def breakpoints(self):
        return (self.start, self.start + self.length / self.speed)


@final
class Chirp(AbstractRoad):
    """Exponential sine sweep z = z0 sin(phi(t)) from ``f0`` to ``f1`` [Hz] over
    ``duration`` [s]: phi = 2 pi f0 T/ln(f1/f0) (exp(t ln(f1/f0)/T) - 1), so the
    instantaneous frequency is f0 (f1/f0)^(t/T). Starts at z = 0 with phase 0."""

    z0: jnp.ndarray = eqx.field(converter=as_float_array)
    f0: jnp.ndarray = eqx.field(converter=as_float_array)
    f1: jnp.ndarray = eqx.field(converter=as_float_array)
    length_s: jnp.ndarray = eqx.field(converter=as_float_array)

    def __call__(self, t):
        return forward_derivatives(self.displacement, t)

    def displacement(self, t):
        """z(t) [m] (the one formula; `__call__` differentiates it)."""
        r = jnp.log(self.f1 / self.f0) / self.length_s
        phi = 2 * jnp.pi * self.f0 * jnp.expm1(r * t) / r
        return self.z0 * jnp.sin(phi)

    def duration(self):
        return float(self.length_s)


@final
class ISO8608(AbstractRoad):
    """Random road of an ISO 8608 class at a vehicle ``speed`` [m/s], realised as a
    sum of sinusoids z(t) = sum_i a_i cos(2 pi n_i v t + phi_i).

    Displacement PSD Gd(n) = Gd(n0) (n/n0)^-2 (one-sided, n in cycles/m, n0 = 0.1).
    The band [n_min, n_max] is cut into ``components`` log-spaced sub-bands; each
    carries one sinusoid at its geometric centre n_i with the sub-band's exact
    power, a_i^2 / 2 = integral of Gd over the sub-band, and a uniform random
    phase from ``seed``. The realisation's variance therefore equals the band's
    variance Gd(n0) n0^2 (1/n_min - 1/n_max) exactly.
    Build with `ISO8608.make`.
    """

    gd0: jnp.ndarray = eqx.field(converter=as_float_array)
    speed: jnp.ndarray = eqx.field(converter=as_float_array)
    n: jnp.ndarray = eqx.field(converter=as_float_array)
    amplitude: jnp.ndarray = eqx.field(converter=as_float_array)
    phase: jnp.ndarray = eqx.field(converter=as_float_array)

    @classmethod
    def make(
        cls,
        road_class: str = "C",
        speed: float = 20.0,
        seed: int = 0,
        *,
        n_min: float = ISO8608_N_MIN,
        n_max: float = ISO8608_N_MAX,
        components: int = 1000,
    ) -> ISO8608:
        """A realisation of class ``road_class`` at ``speed`` [m/s] (ISO 8608
        band 0.011-2.83 cycles/m by default)."""
        gd0 = iso8608_gd0(road_class)
        check_speed_band(speed, n_min, n_max)
        n, edges = sub_band_lines(n_min, n_max, components)
        amp = np.sqrt(2 * band_power(gd0, edges[:-1], edges[1:]))
        phase = np.random.default_rng(seed).uniform(0, 2 * np.pi, components)
        return cls(gd0=gd0, speed=speed, n=n, amplitude=amp, phase=phase)

    def psd_displacement_spatial(self, n):
        """Gd(n) [m^3] (one-sided, cycles/m)."""
        return displacement_psd_spatial(self.gd0, n)

    def psd_displacement(self, f):
        """One-sided temporal displacement PSD Gz(f) = Gd(f/v)/v [m^2/Hz], f in Hz."""
        return displacement_psd_temporal(self.gd0, self.speed, f)

    def white_velocity_intensity(self):
        """Two-sided intensity W = 2 pi^2 Gd(n0) n0^2 v [m^2/s] of the (white) road velocity."""
        return white_velocity_intensity(self.gd0, self.speed)

    def __call__(self, t):
        t = as_float_array(t)
        w = self.angular_frequencies
        arg = w * t + self.phase
        c, s = jnp.cos(arg), jnp.sin(arg)
        a = self.amplitude
        return jnp.sum(a * c), -jnp.sum(a * w * s), -jnp.sum(a * w**2 * c)

    def duration(self):
        return None

    @property
    def angular_frequencies(self):
        """The lines' angular frequencies w_i = 2 pi n_i v [rad/s]."""
        return 2 * jnp.pi * self.n * self.speed

    def for_span(self, t0: float, t1: float) -> AbstractRoad:
        """`SineTable` of this realisation on [t0, t1] [s] (a lookup and a degree-5
        polynomial per evaluation instead of 2 x ``components`` trigonometric calls);
        the road itself where its numbers are traced (under jit, vmap or grad in the
        road), so that derivatives in the road stay exact."""
        if not is_concrete(self):
            return self
        w = np.asarray(self.angular_frequencies)
        return SineTable.of(self.amplitude, w, self.phase, float(t0), float(t1))


@final
class SineTable(AbstractRoad):
    """A sum of sinusoids sum_i a_i cos(w_i t + phi_i) tabulated on [t0, t0 + (n-1) h]:
    z, z', z'' at the knots exact to rounding, quintic Hermite between them (`_sine_table`:
    knot spacing h = 0.07 / max w_i; z to rounding, z' to ~4e-11 and z'' to ~5e-9 of their
    largest values). Outside the span the end intervals' polynomials are extrapolated
    (inaccurate: keep t inside). Built by `ISO8608.for_span`, which `simulate` calls."""

    t0: jnp.ndarray = eqx.field(converter=as_float_array)
    h: jnp.ndarray = eqx.field(converter=as_float_array)
    values: jnp.ndarray = eqx.field(converter=as_float_array)  # (3, n): z, z', z''

    @classmethod
    def of(cls, amplitude, omega, phase, t0: float, t1: float) -> SineTable:
        """The table of sum_i a_i cos(w_i t + phi_i) over [t0, t1] [s]."""
        w_max = float(np.max(np.abs(np.asarray(omega))))
        h = STEP_FACTOR / max(w_max, 1e-300)
        n = max(2, int(np.ceil((t1 - t0) / h)) + 1)
        return cls(t0=t0, h=h, values=tabulate_sines(amplitude, omega, phase, t0, h, n))

    def __call__(self, t):
        return quintic_hermite(self.values, self.t0, self.h, as_float_array(t))

    def duration(self):
        return None


@final
class Sampled(AbstractRoad):
    """A measured profile: samples ``(t_k, z_k)`` joined by a natural cubic spline,
    so z, z' and z'' are continuous and consistent (z'' piecewise linear).
    Outside [t_0, t_end] the spline's end cubic is extrapolated. Times must be
    strictly increasing (non-uniform spacing allowed). Build with
    `Sampled.from_samples` (jittable in z: the spline solve is a JAX
    tridiagonal solve, so z may be traced, e.g. in errors-in-variables fits).
    """

    t: jnp.ndarray
    zk: jnp.ndarray
    m: jnp.ndarray  # second derivatives at the knots

    @classmethod
    def from_samples(cls, t, z) -> Sampled:
        t = as_float_array(t)
        z = as_float_array(z)
        return cls(t=t, zk=z, m=natural_spline_second_derivatives(t, z))

    def __call__(self, t):
        return evaluate(self.t, self.zk, self.m, as_float_array(t))

    def duration(self):
        return float(self.t[-1])


@final
class RoadSpectrum(eqx.Module):
    """ISO 8608-type road spectrum: Gd(n) = gd0 (n/n0)^-2 [m^3] for n in
    [n_min, n_max] cycles/m (n0 = 0.1), driven over at ``speed`` [m/s].

    ``method="white"`` evaluations ignore the band (unbounded white road
    velocity of two-sided intensity `white_velocity_intensity`).
    """

    gd0: jnp.ndarray = eqx.field(converter=as_float_array)
    speed: jnp.ndarray = eqx.field(converter=as_float_array)
    n_min: jnp.ndarray = eqx.field(converter=as_float_array, default=ISO8608_N_MIN)
    n_max: jnp.ndarray = eqx.field(converter=as_float_array, default=ISO8608_N_MAX)

    @classmethod
    def iso8608(
        cls,
        road_class: str,
        speed: float,
        *,
        n_min: float = ISO8608_N_MIN,
        n_max: float = ISO8608_N_MAX,
    ) -> RoadSpectrum:
        """Class ``A``..``H`` at ``speed`` [m/s] on the band [n_min, n_max] cycles/m."""
        gd0 = iso8608_gd0(road_class)
        check_speed_band(speed, n_min, n_max)
        return cls(gd0=gd0, speed=speed, n_min=n_min, n_max=n_max)

    @classmethod
    def from_road(cls, road: ISO8608) -> RoadSpectrum:
        """The spectrum a sum-of-sinusoids `ISO8608` realisation samples (same
        class, speed and band edges)."""
        lo, hi = band_of_lines(road.n)
        return cls(gd0=road.gd0, speed=road.speed, n_min=lo, n_max=hi)

    def white_velocity_intensity(self):
        """W = 2 pi^2 Gd(n0) n0^2 v [m^2/s]: two-sided PSD of the road velocity."""
        return white_velocity_intensity(self.gd0, self.speed)

    def band_hz(self):
        """Temporal band (n_min v, n_max v) [Hz]."""
        return self.n_min * self.speed, self.n_max * self.speed

    def psd_displacement(self, f):
        """One-sided displacement PSD Gz(f) = Gd(f/v)/v [m^2/Hz] inside the band, 0 outside."""
        f = as_float_array(f)
        fa, fb = self.band_hz()
        inside = (f >= fa) & (f <= fb)
        fs = jnp.where(inside, f, 1.0)
        return jnp.where(inside, displacement_psd_temporal(self.gd0, self.speed, fs), 0.0)

    def psd_velocity(self, f):
        """One-sided road-velocity PSD (2 pi f)^2 Gz(f) [m^2/s^2/Hz]: 2 W inside the band."""
        f = as_float_array(f)
        fa, fb = self.band_hz()
        return jnp.where((f >= fa) & (f <= fb), 2 * self.white_velocity_intensity(), 0.0)


# --------------------------------------------------------------------------
# The --road SPEC grammar
# --------------------------------------------------------------------------

_ROAD_KEYS = {
    "harmonic": ({"z0"}, {"omega", "f"}),
    "bump": ({"height", "length", "speed"}, {"start"}),
    "chirp": ({"z0", "f0", "f1", "duration"}, set()),
    "iso8608": ({"class", "speed"}, {"seed", "n_min", "n_max", "components"}),
}


def parse_road(spec: str) -> AbstractRoad:
    """Parse a ``--road`` spec (see docs/formats.md) into a road.

    ``harmonic:z0=0.01,omega=30`` (or ``f=`` in Hz), ``bump:height=0.05,length=1,
    speed=5,start=1``, ``chirp:z0=0.005,f0=0.5,f1=20,duration=20``,
    ``iso8608:class=C,speed=20,seed=1``, ``file:PATH`` (CSV or .npz with columns
    t, z). Raises `QcarInputError` naming what is wrong.
    """
    if not isinstance(spec, str) or ":" not in spec:
        raise QcarInputError(
            f"malformed road spec {spec!r}: expected KIND:key=value,... with KIND one of "
            f"{', '.join(list(_ROAD_KEYS) + ['file'])}"
        )
    kind, _, rest = spec.partition(":")
    kind = kind.strip().lower()
    if kind == "file":
        if not rest:
            raise QcarInputError("malformed road spec 'file:': missing path")
        cols = read_table(rest, required=("t", "z"), allow_other=True, what="road file")
        return Sampled.from_samples(cols["t"], cols["z"])
    if kind not in _ROAD_KEYS:
        raise QcarInputError(
            f"unknown road kind {kind!r} in {spec!r}; use one of "
            f"{', '.join(list(_ROAD_KEYS) + ['file'])}"
        )
    kv = _SpecValues(spec, road_spec_keys(spec, kind, rest))
    return _ROAD_BUILDERS[kind](kv)


def road_spec_keys(spec: str, kind: str, rest: str) -> dict[str, str]:
    """The ``key=value`` pairs of a road spec of ``kind`` (after the colon),
    checked: well formed, none twice, all known, none required missing."""
    kv: dict[str, str] = {}
    for item in filter(None, (s.strip() for s in rest.split(","))):
        k, eq, v = item.partition("=")
        if not eq or not k.strip() or not v.strip():
            raise QcarInputError(f"malformed road spec {spec!r}: {item!r} is not key=value")
        k = k.strip().lower()
        if k in kv:
            raise QcarInputError(f"malformed road spec {spec!r}: {k!r} given twice")
        kv[k] = v.strip()
    need, opt = _ROAD_KEYS[kind]
    if kind == "harmonic":
        if ("omega" in kv) == ("f" in kv):
            raise QcarInputError(
                f"road spec {spec!r}: give exactly one of omega= (rad/s) or f= (Hz)"
            )
    unknown = sorted(set(kv) - need - opt)
    if unknown:
        raise QcarInputError(
            f"road spec {spec!r}: unknown key(s) {', '.join(unknown)}; "
            f"{kind} takes {', '.join(sorted(need | opt))}"
        )
    missing = sorted(need - set(kv))
    if missing:
        raise QcarInputError(f"road spec {spec!r}: missing key(s) {', '.join(missing)}")
    return kv


class _SpecValues:
    """The checked key=value pairs of one road spec, read as numbers."""

    def __init__(self, spec: str, kv: dict[str, str]):
        self.spec, self.kv = spec, kv

    def __contains__(self, k: str) -> bool:
        return k in self.kv

    def num(self, k, positive=False, nonneg=False) -> float:
        spec, kv = self.spec, self.kv
        try:
            x = float(kv[k])
        except ValueError:
            raise QcarInputError(f"road spec {spec!r}: {k}={kv[k]!r} is not a number") from None
        if not math.isfinite(x):
            raise QcarInputError(f"road spec {spec!r}: {k}={kv[k]} is not finite")
        if positive and x <= 0:
            raise QcarInputError(f"road spec {spec!r}: {k}={kv[k]} must be positive")
        if nonneg and x < 0:
            raise QcarInputError(f"road spec {spec!r}: {k}={kv[k]} must be non-negative")
        return x

    def integer(self, k: str, default: str, what: str) -> int:
        try:
            return int(self.kv.get(k, default))
        except ValueError:
            raise QcarInputError(f"road spec {self.spec!r}: {what}") from None


def _harmonic_from_spec(kv: _SpecValues) -> Harmonic:
    if "omega" in kv:
        omega = kv.num("omega", nonneg=True)
    else:
        omega = 2 * math.pi * kv.num("f", nonneg=True)
    return Harmonic(z0=kv.num("z0"), omega=omega)


def _bump_from_spec(kv: _SpecValues) -> Bump:
    start = kv.num("start", nonneg=True) if "start" in kv else 0.0
    return Bump(
        height=kv.num("height"),
        length=kv.num("length", positive=True),
        speed=kv.num("speed", positive=True),
        start=start,
    )


def _chirp_from_spec(kv: _SpecValues) -> Chirp:
    f0, f1 = kv.num("f0", positive=True), kv.num("f1", positive=True)
    if f0 == f1:
        raise QcarInputError(f"road spec {kv.spec!r}: f0 and f1 must differ")
    return Chirp(z0=kv.num("z0"), f0=f0, f1=f1, length_s=kv.num("duration", positive=True))


def _iso8608_from_spec(kv: _SpecValues) -> ISO8608:
    seed = kv.kv.get("seed", "0")
    seed_i = kv.integer("seed", "0", f"seed={seed!r} is not an integer")
    extra = {}
    for k in ("n_min", "n_max"):
        if k in kv:
            extra[k] = kv.num(k, positive=True)
    if "components" in kv:
        extra["components"] = kv.integer("components", "", "components must be an integer")
        if extra["components"] < 1:
            raise QcarInputError(f"road spec {kv.spec!r}: components must be >= 1")
    speed = kv.num("speed")
    if speed <= 0:
        raise QcarInputError(f"road spec {kv.spec!r}: speed={kv.kv['speed']} must be positive")
    return ISO8608.make(kv.kv["class"], speed, seed_i, **extra)


_ROAD_BUILDERS = {
    "harmonic": _harmonic_from_spec,
    "bump": _bump_from_spec,
    "chirp": _chirp_from_spec,
    "iso8608": _iso8608_from_spec,
}
