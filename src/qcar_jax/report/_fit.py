"""Fit results as the docs/formats.md ``qcar fit`` JSON documents."""

from __future__ import annotations

from collections.abc import Sequence

from ..identify._logs import Log
from ..identify._result import FitResult


def fit_document(res: FitResult, seconds: float, logs: Sequence[Log] | None = None) -> dict:
    """The ``qcar fit`` JSON object: `FitResult.to_json` (params, stderr, correlation,
    loss, rms_residual, converged, iterations, warnings, ...) plus ``seconds`` (wall time
    [s]) and, given the ``logs``, ``logs`` (their names) and ``vehicle`` (the one vehicle
    they name, or the sorted list of names; absent when none names one)."""
    doc = res.to_json()
    doc["seconds"] = seconds
    if logs is None:
        return doc
    doc["logs"] = [lg.name for lg in logs]
    vehicles = {lg.vehicle for lg in logs} - {None}
    if vehicles:
        doc["vehicle"] = sorted(vehicles)[0] if len(vehicles) == 1 else sorted(vehicles)
    return doc


def fleet_document(
    names: Sequence[str], results: Sequence[FitResult], logs: Sequence[Sequence[Log]]
) -> dict:
    """The ``qcar fit --fleet`` JSON object ``{"fleet": {name: document}}``: per vehicle
    ``names[i]`` its `FitResult.to_json` with ``logs`` (the names of ``logs[i]``)."""
    fleet = {}
    for n, r, lgs in zip(names, results, logs, strict=True):
        d = r.to_json()
        d["logs"] = [lg.name for lg in lgs]
        fleet[n] = d
    return {"fleet": fleet}
