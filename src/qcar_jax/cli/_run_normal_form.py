"""`qcar normal-form`: the modal form of the vehicle as JSON.

The work; the options are in `_cmd_normal_form`."""

from __future__ import annotations

from .._io import write_json
from ..report import normal_form_dict
from ._inputs import vehicle_from_args


def run(args) -> None:
    car = vehicle_from_args(args)
    write_json(args.out, normal_form_dict(car, args.about))
