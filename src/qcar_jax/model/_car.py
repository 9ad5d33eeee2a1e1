"""Vehicle parameters (`QuarterCar`), presets and derived static quantities.

Conventions (see docs/model.md): SI units, up positive, positions measured from the
configuration in which both springs are unstretched; x1 = tire elongation
(negative = compression), x2 = absolute sprung-mass position. Tire force on the
wheel: -(k1 x1 + mu1 x1^2).
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from pathlib import Path
from types import SimpleNamespace

import equinox as eqx
import jax.numpy as jnp
import numpy as np

from .._arrays import as_float_array
from .._errors import QcarInputError
from ._equations import CONTACTS, linear_matrices, require_equilibrium
from ._linear import check_about, modal_eigen
from ._presets import DEFAULT_G, PARAM_NAMES, PRESETS


class QuarterCar(eqx.Module):
    """Nonlinear quarter car: a PyTree whose seven fields are JAX arrays.

    Fields (SI): ``m1`` unsprung mass [kg], ``m2`` sprung mass [kg], ``k1`` linear
    tire stiffness [N/m], ``k2`` suspension stiffness [N/m], ``c2`` suspension
    damping [N s/m], ``mu1`` quadratic tire coefficient [N/m^2] (tire force
    ``-(k1 x1 + mu1 x1^2)``; mu1 > 0 softens the tire in compression), ``g``
    gravity [m/s^2].

    ``contact`` (static, a string, not a parameter): ``"bilateral"`` (default, the paper's
    model: the tire law acts for every elongation, so the tire may pull the wheel down) or
    ``"unilateral"`` (a real tire: it pushes but cannot pull; the tire force is zero while
    the wheel is airborne, x1 > 0). Every solver reads the tire law through
    `model._equations`, so the option reaches all of them. Changing it recompiles.

    Every field is converted to an array, so new values never recompile a jitted
    function, and ``jax.grad``/``jax.vmap`` act on the fields directly. A batch
    of vehicles is a QuarterCar whose fields have a leading axis.
    """

    m1: jnp.ndarray = eqx.field(converter=as_float_array)
    m2: jnp.ndarray = eqx.field(converter=as_float_array)
    k1: jnp.ndarray = eqx.field(converter=as_float_array)
    k2: jnp.ndarray = eqx.field(converter=as_float_array)
    c2: jnp.ndarray = eqx.field(converter=as_float_array)
    mu1: jnp.ndarray = eqx.field(converter=as_float_array)
    g: jnp.ndarray = eqx.field(converter=as_float_array, default=DEFAULT_G)
    contact: str = eqx.field(static=True, default="bilateral")

    def __check_init__(self):
        if self.contact not in CONTACTS:
            raise QcarInputError(
                f"unknown contact model {self.contact!r}; choose one of {', '.join(CONTACTS)}"
            )

    # -- construction -----------------------------------------------------
    @classmethod
    def preset(cls, name: str, *, contact: str = "bilateral") -> QuarterCar:
        """One of `PRESETS` by name (``passenger``, ``truck``, ``nonlinear-tire``)."""
        if name not in PRESETS:
            raise QcarInputError(
                f"unknown preset {name!r}; known presets: {', '.join(sorted(PRESETS))}"
            )
        return cls(**PRESETS[name]["values"], contact=contact)

    @classmethod
    def from_dict(cls, d: Mapping[str, float], *, base: QuarterCar | None = None) -> QuarterCar:
        """Build from a mapping with keys among `PARAM_NAMES` (unknown keys are an error).

        Missing keys are taken from ``base`` if given; otherwise m1..mu1 are
        required and g defaults to 9.81. An optional ``contact`` key (a string, see the
        class) sets the contact model; otherwise it is ``base``'s, or bilateral.
        """
        d = dict(d)
        contact = d.pop("contact", "bilateral" if base is None else base.contact)
        if contact not in CONTACTS:
            raise QcarInputError(
                f"unknown contact model {contact!r}; choose one of {', '.join(CONTACTS)}"
            )
        unknown = sorted(set(d) - set(PARAM_NAMES))
        if unknown:
            raise QcarInputError(
                f"unknown parameter key(s) {', '.join(map(repr, unknown))}; "
                f"allowed: {', '.join(PARAM_NAMES)}"
            )
        vals = {} if base is None else base.to_dict()
        for k, v in d.items():
            if isinstance(v, bool) or not isinstance(v, (int, float)):
                raise QcarInputError(f"parameter {k} = {v!r} is not a number")
            vals[k] = float(v)
        missing = [k for k in PARAM_NAMES[:-1] if k not in vals]
        if missing:
            raise QcarInputError(f"missing parameter key(s): {', '.join(missing)}")
        return cls(**vals, contact=contact)

    @classmethod
    def from_json(cls, path: str | Path, *, base: QuarterCar | None = None) -> QuarterCar:
        """Load from a JSON object with keys ``m1 m2 k1 k2 c2 mu1`` (optional ``g``), or
        from a document that holds such an object under ``params`` (a ``qcar fit`` or
        ``qcar normal-form`` result, docs/formats.md), so a fitted vehicle is used as is."""
        try:
            text = Path(path).read_text()
        except OSError as e:
            raise QcarInputError(f"cannot read parameter file {str(path)!r}: {e.strerror}") from e
        try:
            d = json.loads(text)
        except json.JSONDecodeError as e:
            raise QcarInputError(
                f"parameter file {str(path)!r} is not valid JSON: {e.msg} "
                f"(line {e.lineno}, column {e.colno})"
            ) from e
        if not isinstance(d, dict):
            raise QcarInputError(f"parameter file {str(path)!r} must hold a JSON object")
        if "fleet" in d and isinstance(d["fleet"], dict) and "params" not in d:
            raise QcarInputError(
                f"parameter file {str(path)!r} is a fleet fit (vehicles "
                f"{', '.join(map(str, d['fleet']))}); give one vehicle's parameters"
            )
        if isinstance(d.get("params"), dict) and not set(d) & set(PARAM_NAMES):
            doc, d = d, dict(d["params"])  # a result document (qcar fit, normal-form)
            if "contact" in doc and "contact" not in d:
                d["contact"] = doc["contact"]
        return cls.from_dict(d, base=base)

    def to_dict(self) -> dict[str, float]:
        """The seven parameters as Python floats (unbatched vehicles only)."""
        return {k: float(np.asarray(getattr(self, k))) for k in PARAM_NAMES}

    def replace(self, **kw) -> QuarterCar:
        """A copy with some fields replaced (``contact`` too); the contact model is kept."""
        d = {k: getattr(self, k) for k in PARAM_NAMES}
        d["contact"] = self.contact
        d.update(kw)
        return QuarterCar(**d)

    def with_contact(self, contact: str) -> QuarterCar:
        """The same vehicle with another contact model (``"bilateral"``, ``"unilateral"``)."""
        return self.replace(contact=contact)

    # -- derived quantities (pure functions of the fields) ----------------
    @property
    def weight(self):
        """Total static load W = (m1 + m2) g [N]."""
        return _weight(self)

    def equilibrium_discriminant(self):
        """k1^2 - 4 mu1 W [N^2/m^2]; a static equilibrium exists iff it is >= 0."""
        return _discriminant(self)

    def equilibrium_exists(self):
        """True where a static equilibrium exists: k1^2 >= 4 mu1 W, i.e. mu1 <= `mu1_limit`."""
        return self.equilibrium_discriminant() >= 0

    def mu1_limit(self):
        """The largest mu1 with a static equilibrium, k1^2 / (4 W) [N/m^2]."""
        return _mu1_limit(self)

    def static_equilibrium(self):
        """Exact static equilibrium ``(x1s, x2s, kappa)``; pure (no check, no callback).

        x1s = -2W / (k1 + kappa) is the static tire elongation [m] (negative:
        compressed), x2s = x1s - m2 g / k2 the sprung-mass position [m], kappa =
        sqrt(k1^2 - 4 mu1 W) = k1 + 2 mu1 x1s the tangent tire stiffness [N/m].
        Cancellation-free for any mu1. Where no equilibrium exists
        (`equilibrium_exists` False) all three are NaN, with finite (zero) gradients.
        The public entry points check it (`validate` on the host, or
        `require_equilibrium` under jit).
        """
        disc = self.equilibrium_discriminant()
        ok = disc >= 0
        kap = jnp.sqrt(jnp.where(ok, disc, self.k1**2))
        x1s = -2.0 * self.weight / (self.k1 + kap)
        x2s = x1s - self.m2 * self.g / self.k2
        nan = jnp.nan
        return jnp.where(ok, x1s, nan), jnp.where(ok, x2s, nan), jnp.where(ok, kap, nan)

    def kappa(self):
        """Tangent tire stiffness at the static equilibrium, sqrt(k1^2 - 4 mu1 W) [N/m]
        (the third item of `static_equilibrium`; NaN where none exists)."""
        return self.static_equilibrium()[2]

    def static_equilibrium_unchecked(self):
        """Deprecated alias: ``(*static_equilibrium(), equilibrium_exists())``.

        `static_equilibrium` itself is now callback-free (NaN where no equilibrium exists).
        """
        return (*self.static_equilibrium(), self.equilibrium_exists())

    def escape(self, static=None):
        """The cubic tire potential's saddle and well depth ``(saddle_x1, well_depth)``.

        saddle_x1 = x1s - kappa/mu1 [m]: the other root of mu1 x^2 + k1 x + W = 0,
        where the tire force has fallen back to the static load W after peaking
        (compression side for mu1 > 0, tension side for mu1 < 0); beyond it the
        tire cannot push the wheel back. well_depth = kappa^3 / (6 mu1^2) [J],
        the potential barrier of V(xi) = kappa xi^2/2 + mu1 xi^3/3. Infinite
        (saddle at -inf) for mu1 = 0. ``static``: `static_equilibrium` if already computed.
        """
        x1s, _, kap = self.static_equilibrium() if static is None else static
        safe_mu = jnp.where(self.mu1 == 0, 1.0, self.mu1)
        saddle = jnp.where(self.mu1 == 0, -jnp.inf, x1s - kap / safe_mu)
        depth = jnp.where(self.mu1 == 0, jnp.inf, kap**3 / (6.0 * safe_mu**2))
        return saddle, depth

    def linear_frequencies(self, about: str = "equilibrium"):
        """Undamped linear natural frequencies (omega1, omega2) [rad/s], ascending.

        ``about="equilibrium"`` uses the tangent tire stiffness kappa (the true
        small-oscillation frequencies); ``about="origin"`` uses k1 (the paper's
        expansion about x = 0).
        """
        check_about(about)
        kt = self.k1 if about == "origin" else require_equilibrium(self)[2]
        M, _, K = linear_matrices(self, kt)
        lam, _ = modal_eigen(M, K)
        return jnp.sqrt(lam[0]), jnp.sqrt(lam[1])


# the static-load formulas once, for the fields of a `QuarterCar` (JAX) and for the NumPy
# values that `validate` checks on the host (no JAX dispatch: nothing to compile)
def _weight(p):
    return (p.m1 + p.m2) * p.g


def _discriminant(p):
    return p.k1**2 - 4.0 * p.mu1 * _weight(p)


def _mu1_limit(p):
    return p.k1**2 / (4.0 * _weight(p))


def _host_values(car: QuarterCar) -> SimpleNamespace:
    """The parameters of a concrete car as NumPy float arrays, for the formulas above."""
    return SimpleNamespace(**{k: np.asarray(getattr(car, k), dtype=float) for k in PARAM_NAMES})


def host_mu1_limit(car: QuarterCar) -> float:
    """`QuarterCar.mu1_limit` of a concrete, unbatched car as a Python float, computed on
    the host (no JAX dispatch)."""
    return float(_mu1_limit(_host_values(car)))


def validate(car: QuarterCar) -> QuarterCar:
    """Check concrete (host) parameter values; raise `QcarInputError` naming the bad one.

    Masses, stiffnesses and g must be positive, c2 non-negative, all finite,
    and a static equilibrium must exist (k1^2 >= 4 mu1 (m1+m2) g).
    """
    host = _host_values(car)
    d = vars(host)
    for k in PARAM_NAMES:
        if not np.all(np.isfinite(d[k])):
            raise QcarInputError(f"parameter {k} = {d[k].tolist()} is not finite")
    for k in ("m1", "m2", "k1", "k2", "g"):
        if np.any(d[k] <= 0):
            raise QcarInputError(f"parameter {k} = {_fmt(d[k])} must be positive")
    if np.any(d["c2"] < 0):
        raise QcarInputError(f"parameter c2 = {_fmt(d['c2'])} must be non-negative")
    if not np.all(_discriminant(host) >= 0):
        lim = _mu1_limit(host)
        raise QcarInputError(
            f"no static equilibrium: k1^2 < 4 mu1 (m1+m2) g for mu1 = {_fmt(d['mu1'])}; "
            f"the tire cannot carry the weight. mu1 must be <= k1^2/(4 (m1+m2) g) = {_fmt(lim)}"
        )
    return car


def _fmt(a) -> str:
    a = np.asarray(a)
    if a.ndim == 0:
        return f"{float(a):.6g}"
    return (
        "["
        + ", ".join(f"{float(v):.6g}" for v in a.ravel()[:5])
        + (", ...]" if a.size > 5 else "]")
    )
