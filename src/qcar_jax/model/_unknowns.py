"""The unknowns-to-parameters transform shared by fitting and tuning.

Optimizers (the fit, the stepped-sine fit, the fleet fit, ride tuning) work on
an unconstrained, dimensionless vector ``u``, one entry per optimised
parameter, zero at a reference vehicle:

- k1, k2, c2 (positive, scale-free): ``p = p_ref exp(u)``, ``u = log(p / p_ref)``;
- mu1 (either sign; bounded above by the equilibrium limit):
  ``mu1 = mu1_ref + s u``, ``u = (mu1 - mu1_ref) / s`` with the unit
  ``s = mu1_limit(reference) = k1_ref^2 / (4 W)`` [N/m^2] (`QuarterCar.mu1_limit`).

So one unit of u is a factor e in a stiffness or damping and one
equilibrium-limit in mu1. The transform is a PyTree (``names`` static; ``ref``
and ``mu_scale`` arrays), so a batch of vehicles is a transform with a leading
axis on both, and jitted code never recompiles for new reference values. Pure:
no checks beyond the names at construction.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import equinox as eqx
import jax.numpy as jnp

from .._arrays import to_device
from .._errors import QcarInputError
from ._car import QuarterCar, host_mu1_limit

LOG_PARAMS = ("k1", "k2", "c2")
"""Parameters optimised as log(p / p_ref)."""
SHIFT_PARAMS = ("mu1",)
"""Parameters optimised as (p - p_ref) / mu1_limit(reference)."""
TRANSFORMABLE = LOG_PARAMS + SHIFT_PARAMS


class ParameterTransform(eqx.Module):
    """Map between unknowns u (dimensionless, 0 at the reference) and parameter values.

    ``names``: the optimised parameters, each in `TRANSFORMABLE`, in the order of u;
    ``ref``: their reference values (u = 0) in SI units, shape (P,);
    ``mu_scale``: the unit of mu1's unknown, mu1_limit of the reference [N/m^2].
    Build it with `ParameterTransform.at`.
    """

    ref: jnp.ndarray
    mu_scale: jnp.ndarray
    names: tuple[str, ...] = eqx.field(static=True)

    @classmethod
    def at(cls, car: QuarterCar, names: Sequence[str]) -> ParameterTransform:
        """The transform with u = 0 at ``car`` (concrete, unbatched) for ``names``;
        mu1's unit is ``car.mu1_limit()``. Names outside `TRANSFORMABLE` raise
        `QcarInputError`."""
        names = tuple(names)
        bad = [n for n in names if n not in TRANSFORMABLE]
        if bad:
            raise QcarInputError(
                f"no unknowns transform for {', '.join(map(repr, bad))}; "
                f"transformable parameters: {', '.join(TRANSFORMABLE)}"
            )
        return cls(
            ref=to_device([float(getattr(car, n)) for n in names], float),
            mu_scale=to_device(host_mu1_limit(car)),
            names=names,
        )

    def value(self, j: int, uj):
        """Parameter ``names[j]`` [SI] for its unknown ``uj``."""
        if self.names[j] in SHIFT_PARAMS:
            return self.ref[j] + self.mu_scale * uj
        return self.ref[j] * jnp.exp(uj)

    def unknown(self, j: int, value):
        """The unknown of parameter ``names[j]`` at ``value`` [SI] (inverse of `value`)."""
        if self.names[j] in SHIFT_PARAMS:
            return (value - self.ref[j]) / self.mu_scale
        return jnp.log(value / self.ref[j])

    def from_unknowns(self, u) -> dict:
        """{name: value [SI]} for the unknowns ``u`` (shape (P,), or longer: extra
        entries beyond the P parameters are ignored)."""
        return {n: self.value(j, u[j]) for j, n in enumerate(self.names)}

    def to_unknowns(self, values) -> jnp.ndarray:
        """Unknowns (P,) for parameter ``values``: a `QuarterCar`, a mapping by name,
        or a sequence in the order of ``names``."""
        vals = self._in_order(values)
        return jnp.stack([self.unknown(j, v) for j, v in enumerate(vals)])

    def car(self, base: QuarterCar, u) -> QuarterCar:
        """``base`` with the optimised parameters set from the unknowns ``u``."""
        return base.replace(**self.from_unknowns(u))

    def scales(self, values) -> jnp.ndarray:
        """dp/du (P,) at parameter ``values`` (as for `to_unknowns`): p for the
        log-parameters, ``mu_scale`` for mu1 (the chain rule for covariances)."""
        vals = self._in_order(values)
        return jnp.stack(
            [
                jnp.asarray(self.mu_scale if n in SHIFT_PARAMS else v)
                for n, v in zip(self.names, vals, strict=True)
            ]
        )

    def _in_order(self, values) -> list:
        if isinstance(values, QuarterCar):
            return [getattr(values, n) for n in self.names]
        if isinstance(values, Mapping):
            return [values[n] for n in self.names]
        return [values[j] for j in range(len(self.names))]
