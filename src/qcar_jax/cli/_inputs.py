"""Vehicle and road from the parsed options (imports the model layer, hence JAX)."""

from __future__ import annotations

from .._errors import QcarInputError
from ..model._car import QuarterCar, validate
from ..model._roads import parse_road


def vehicle_from_args(args):
    """The validated `QuarterCar` described by the vehicle options (``--contact`` overrides
    a params file's ``contact``)."""
    if args.preset is not None and args.params is not None:
        raise QcarInputError("give either --preset or --params, not both")
    if args.params is not None:
        car = QuarterCar.from_json(args.params)
    else:
        car = QuarterCar.preset(args.preset or "passenger")
    over = {
        k: getattr(args, k)
        for k in ("m1", "m2", "k1", "k2", "c2", "mu1", "g")
        if getattr(args, k, None) is not None
    }
    contact = getattr(args, "contact", None)
    if contact is not None:
        over["contact"] = contact
    if over:
        car = car.replace(**over)
    return validate(car)


def road_from_args(args, *, required: bool = True):
    spec = getattr(args, "road", None)
    if spec is None:
        if required:
            raise QcarInputError("--road SPEC is required (e.g. harmonic:z0=0.01,omega=30)")
        return None
    return parse_road(spec)
