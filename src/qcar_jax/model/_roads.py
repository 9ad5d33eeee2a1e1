"""Ground inputs z(t) behind one interface, and the ``--road SPEC`` grammar.

Every road is an `equinox.Module` (a PyTree: its numbers are arrays, so new
values do not recompile) with ``road(t) -> (z, zdot, zddot)`` in [m], [m/s],
[m/s^2], consistent with each other (derivatives are exact derivatives of the
same smooth z). ``t`` is a scalar time [s]; use ``jax.vmap`` for arrays.
"""

from __future__ import annotations

import math

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .._errors import QcarInputError


def _f(x):
    return jnp.asarray(x, dtype=float)


class Road(eqx.Module):
    """Base class of ground inputs. Subclasses implement ``z(t)``; derivatives
    default to forward-mode differentiation of ``z``, and may be overridden."""

    def z(self, t):
        raise NotImplementedError

    def __call__(self, t):
        """(z, z', z'') at time t [s]."""
        t = jnp.asarray(t, dtype=float)
        dz = lambda s: jax.jvp(self.z, (s,), (jnp.ones_like(s),))
        (z, zd), (_, zdd) = jax.jvp(dz, (t,), (jnp.ones_like(t),))
        return z, zd, zdd

    def duration(self) -> float | None:
        """Natural end of the input [s] (None: unbounded)."""
        return None


class Harmonic(Road):
    """z = z0 cos(omega t): amplitude ``z0`` [m], angular frequency ``omega`` [rad/s]."""

    z0: jnp.ndarray = eqx.field(converter=_f)
    omega: jnp.ndarray = eqx.field(converter=_f)

    def z(self, t):
        return self.z0 * jnp.cos(self.omega * t)

    def __call__(self, t):
        t = jnp.asarray(t, dtype=float)
        c, s = jnp.cos(self.omega * t), jnp.sin(self.omega * t)
        return self.z0 * c, -self.z0 * self.omega * s, -self.z0 * self.omega**2 * c


class Bump(Road):
    """A (1 - cos) bump of ``height`` [m] and ``length`` [m] crossed at ``speed``
    [m/s], reached at time ``start`` [s]: z = h/2 (1 - cos(2 pi v (t - start)/L))
    for 0 <= t - start <= L/v, zero elsewhere (z, z' continuous)."""

    height: jnp.ndarray = eqx.field(converter=_f)
    length: jnp.ndarray = eqx.field(converter=_f)
    speed: jnp.ndarray = eqx.field(converter=_f)
    start: jnp.ndarray = eqx.field(converter=_f, default=0.0)

    def __call__(self, t):
        t = jnp.asarray(t, dtype=float)
        w = 2 * jnp.pi * self.speed / self.length
        s = t - self.start
        on = (s >= 0) & (s <= self.length / self.speed)
        h2 = 0.5 * self.height
        z = jnp.where(on, h2 * (1 - jnp.cos(w * s)), 0.0)
        zd = jnp.where(on, h2 * w * jnp.sin(w * s), 0.0)
        zdd = jnp.where(on, h2 * w**2 * jnp.cos(w * s), 0.0)
        return z, zd, zdd

    def z(self, t):
        return self(t)[0]

    def duration(self):
        return float(self.start + self.length / self.speed)


class Chirp(Road):
    """Exponential sine sweep z = z0 sin(phi(t)) from ``f0`` to ``f1`` [Hz] over
    ``duration`` [s]: phi = 2 pi f0 T/ln(f1/f0) (exp(t ln(f1/f0)/T) - 1), so the
    instantaneous frequency is f0 (f1/f0)^(t/T). Starts at z = 0 with phase 0."""

    z0: jnp.ndarray = eqx.field(converter=_f)
    f0: jnp.ndarray = eqx.field(converter=_f)
    f1: jnp.ndarray = eqx.field(converter=_f)
    length_s: jnp.ndarray = eqx.field(converter=_f)

    def z(self, t):
        r = jnp.log(self.f1 / self.f0) / self.length_s
        phi = 2 * jnp.pi * self.f0 * jnp.expm1(r * t) / r
        return self.z0 * jnp.sin(phi)

    def duration(self):
        return float(self.length_s)


ISO8608_CLASSES = "ABCDEFGH"
ISO8608_N0 = 0.1  # reference spatial frequency [cycles/m]


def iso8608_gd0(road_class: str) -> float:
    """Geometric-mean displacement PSD Gd(n0) [m^3] of an ISO 8608 class A..H:
    16e-6 * 4^k for the k-th class (A: 16e-6, B: 64e-6, C: 256e-6, ...)."""
    c = str(road_class).upper()
    if len(c) != 1 or c not in ISO8608_CLASSES:
        raise QcarInputError(f"unknown ISO 8608 road class {road_class!r}; use one of A-H")
    return 16e-6 * 4 ** ISO8608_CLASSES.index(c)


class ISO8608(Road):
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

    gd0: jnp.ndarray = eqx.field(converter=_f)
    speed: jnp.ndarray = eqx.field(converter=_f)
    n: jnp.ndarray = eqx.field(converter=_f)
    amplitude: jnp.ndarray = eqx.field(converter=_f)
    phase: jnp.ndarray = eqx.field(converter=_f)

    @classmethod
    def make(
        cls,
        road_class: str = "C",
        speed: float = 20.0,
        seed: int = 0,
        *,
        n_min: float = 0.011,
        n_max: float = 2.83,
        components: int = 1000,
    ) -> ISO8608:
        """A realisation of class ``road_class`` at ``speed`` [m/s] (ISO 8608
        band 0.011-2.83 cycles/m by default)."""
        gd0 = iso8608_gd0(road_class)
        if not (speed > 0 and math.isfinite(speed)):
            raise QcarInputError(f"road speed = {speed!r} must be positive and finite")
        if not (0 < n_min < n_max):
            raise QcarInputError(f"need 0 < n_min < n_max, got {n_min}, {n_max}")
        edges = np.geomspace(n_min, n_max, components + 1)
        n = np.sqrt(edges[:-1] * edges[1:])
        power = gd0 * ISO8608_N0**2 * (1 / edges[:-1] - 1 / edges[1:])
        amp = np.sqrt(2 * power)
        phase = np.random.default_rng(seed).uniform(0, 2 * np.pi, components)
        return cls(gd0=gd0, speed=speed, n=n, amplitude=amp, phase=phase)

    def psd_displacement_spatial(self, n):
        """Gd(n) [m^3] (one-sided, cycles/m)."""
        return self.gd0 * (n / ISO8608_N0) ** -2

    def psd_displacement(self, f):
        """One-sided temporal displacement PSD Gz(f) = Gd(f/v)/v [m^2/Hz], f in Hz."""
        return self.psd_displacement_spatial(f / self.speed) / self.speed

    def white_velocity_intensity(self):
        """Two-sided intensity W = 2 pi^2 Gd(n0) n0^2 v [m^2/s] of the (white) road velocity."""
        return 2 * jnp.pi**2 * self.gd0 * ISO8608_N0**2 * self.speed

    def __call__(self, t):
        t = jnp.asarray(t, dtype=float)
        w = 2 * jnp.pi * self.n * self.speed
        arg = w * t + self.phase
        c, s = jnp.cos(arg), jnp.sin(arg)
        a = self.amplitude
        return jnp.sum(a * c), -jnp.sum(a * w * s), -jnp.sum(a * w**2 * c)

    def z(self, t):
        return self(t)[0]


class Sampled(Road):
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
        t = jnp.asarray(t, dtype=float)
        z = jnp.asarray(z, dtype=float)
        return cls(t=t, zk=z, m=natural_spline_second_derivatives(t, z))

    def __call__(self, t):
        t = jnp.asarray(t, dtype=float)
        i = jnp.clip(jnp.searchsorted(self.t, t, side="right") - 1, 0, self.t.shape[0] - 2)
        t0, t1 = self.t[i], self.t[i + 1]
        h = t1 - t0
        a, b = (t1 - t) / h, (t - t0) / h
        z0, z1, m0, m1 = self.zk[i], self.zk[i + 1], self.m[i], self.m[i + 1]
        z = a * z0 + b * z1 + ((a**3 - a) * m0 + (b**3 - b) * m1) * h**2 / 6
        zd = (z1 - z0) / h + ((1 - 3 * a**2) * m0 + (3 * b**2 - 1) * m1) * h / 6
        zdd = a * m0 + b * m1
        return z, zd, zdd

    def z(self, t):
        return self(t)[0]

    def duration(self):
        return float(self.t[-1])


def natural_spline_second_derivatives(t, z):
    """Second derivatives at the knots of the natural cubic spline through (t, z)."""
    h = jnp.diff(t)
    n = t.shape[0]
    if n < 3:
        return jnp.zeros_like(z)
    rhs = 6 * (jnp.diff(z)[1:] / h[1:] - jnp.diff(z)[:-1] / h[:-1])
    d = 2 * (h[:-1] + h[1:])
    dl = jnp.concatenate([jnp.zeros(1, h.dtype), h[1:-1]])
    du = jnp.concatenate([h[1:-1], jnp.zeros(1, h.dtype)])
    inner = jax.lax.linalg.tridiagonal_solve(dl, d, du, rhs[:, None])[:, 0]
    zero = jnp.zeros(1, z.dtype)
    return jnp.concatenate([zero, inner, zero])


# --------------------------------------------------------------------------
# The --road SPEC grammar
# --------------------------------------------------------------------------

_ROAD_KEYS = {
    "harmonic": ({"z0"}, {"omega", "f"}),
    "bump": ({"height", "length", "speed"}, {"start"}),
    "chirp": ({"z0", "f0", "f1", "duration"}, set()),
    "iso8608": ({"class", "speed"}, {"seed", "n_min", "n_max", "components"}),
}


def parse_road(spec: str) -> Road:
    """Parse a ``--road`` spec (see FORMATS.md) into a `Road`.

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
        from .._io import read_table

        cols = read_table(rest, required=("t", "z"), allow_other=True, what="road file")
        return Sampled.from_samples(cols["t"], cols["z"])
    if kind not in _ROAD_KEYS:
        raise QcarInputError(
            f"unknown road kind {kind!r} in {spec!r}; use one of "
            f"{', '.join(list(_ROAD_KEYS) + ['file'])}"
        )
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

    def num(k, positive=False, nonneg=False):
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

    if kind == "harmonic":
        omega = num("omega", nonneg=True) if "omega" in kv else 2 * math.pi * num("f", nonneg=True)
        return Harmonic(z0=num("z0"), omega=omega)
    if kind == "bump":
        start = num("start", nonneg=True) if "start" in kv else 0.0
        return Bump(
            height=num("height"),
            length=num("length", positive=True),
            speed=num("speed", positive=True),
            start=start,
        )
    if kind == "chirp":
        f0, f1 = num("f0", positive=True), num("f1", positive=True)
        if f0 == f1:
            raise QcarInputError(f"road spec {spec!r}: f0 and f1 must differ")
        return Chirp(z0=num("z0"), f0=f0, f1=f1, length_s=num("duration", positive=True))
    # iso8608
    seed = kv.get("seed", "0")
    try:
        seed_i = int(seed)
    except ValueError:
        raise QcarInputError(f"road spec {spec!r}: seed={seed!r} is not an integer") from None
    extra = {}
    for k in ("n_min", "n_max"):
        if k in kv:
            extra[k] = num(k, positive=True)
    if "components" in kv:
        try:
            extra["components"] = int(kv["components"])
        except ValueError:
            raise QcarInputError(f"road spec {spec!r}: components must be an integer") from None
        if extra["components"] < 1:
            raise QcarInputError(f"road spec {spec!r}: components must be >= 1")
    speed = num("speed")
    if speed <= 0:
        raise QcarInputError(f"road spec {spec!r}: speed={kv['speed']} must be positive")
    return ISO8608.make(kv["class"], speed, seed_i, **extra)
