"""`qcar fit LOG [LOG ...]`: identify k1, k2, c2, mu1 from measured logs, to JSON.

The work; the options are in `_cmd_fit`."""

from __future__ import annotations

import math
import time

from .._errors import QcarInputError
from .._io import write_json
from .._progress import Progress
from ..identify import _fit as fit_module
from ..identify._channels import CHANNELS
from ..identify._fleet import fit_fleet
from ..identify._logs import read_log
from ..identify._problem import FIT_NAMES, parse_fit_names
from ..identify._stepped_sine import fit_stepped_sine, read_stepped_sine
from ..report import fit_document, fleet_document, plot_fit
from ._common import warn
from ._inputs import road_from_args, vehicle_from_args
from ._outputs import check_output_path


def parse_assignments(text: str | None, what: str) -> dict[str, float]:
    """'a=1,b=2' -> {'a': 1.0, 'b': 2.0} (QcarInputError naming the bad item)."""
    out: dict[str, float] = {}
    if not text:
        return out
    for item in filter(None, (s.strip() for s in text.split(","))):
        k, eq, v = item.partition("=")
        k = k.strip()
        if not eq or not k:
            raise QcarInputError(f"{what} {text!r}: {item!r} is not name=value")
        try:
            x = float(v)
        except ValueError:
            raise QcarInputError(f"{what} {text!r}: {k}={v.strip()!r} is not a number") from None
        if not math.isfinite(x):
            raise QcarInputError(f"{what} {text!r}: {k}={v.strip()} is not finite")
        if k in out:
            raise QcarInputError(f"{what} {text!r}: {k} given twice")
        out[k] = x
    return out


def run(args) -> None:
    t0 = time.perf_counter()
    _check_run_args(args)
    fit_names = parse_fit_names(args.fit)
    init = _init_from_args(args.init, fit_names)
    car = vehicle_from_args(args)
    noise = parse_assignments(args.noise, "--noise")
    for k, v in noise.items():
        if v < 0:
            raise QcarInputError(f"--noise {k}={v:g} must be >= 0")
    if args.stepped_sine:
        write_json(args.out, _run_stepped_sine(args, car, fit_names, init, noise, t0))
        return
    logs = _read_logs(args, noise)
    road = road_from_args(args, required=False)
    if args.fleet:
        doc = _run_fleet(args, car, logs, fit_names, init, road)
        doc["seconds"] = time.perf_counter() - t0
        write_json(args.out, doc)
        return
    _run_fit(args, car, logs, fit_names, init, road, t0)


def _check_run_args(args) -> None:
    """The output paths and the counts, before any work."""
    check_output_path(args.out)
    check_output_path(args.plot, "--plot")
    check_output_path(args.checkpoint, "--checkpoint")
    parse_columns(args.columns)
    if args.resume and not args.checkpoint:
        raise QcarInputError("--resume needs --checkpoint FILE")
    if args.steps is not None and args.steps < 1:
        raise QcarInputError(f"--steps {args.steps} must be >= 1")
    if args.substeps is not None and args.substeps < 1:
        raise QcarInputError(f"--substeps {args.substeps} must be >= 1")


def _init_from_args(text: str | None, fit_names) -> dict[str, float]:
    """--init as {name: start value}, each name among the fitted ones."""
    init = parse_assignments(text, "--init")
    bad = [k for k in init if k not in fit_names]
    if bad:
        extra = [k for k in bad if k not in FIT_NAMES]
        raise QcarInputError(
            f"--init {', '.join(bad)}: "
            + (
                f"not a fittable parameter (fittable: {', '.join(FIT_NAMES)})"
                if extra
                else f"not in --fit {','.join(fit_names)} (set known values with --{bad[0]})"
            )
        )
    return init


def _run_stepped_sine(args, car, fit_names, init, noise, t0) -> dict:
    """The fit of stepped-sine files; prints its warnings, returns its JSON document."""
    data = [read_stepped_sine(p, sigma=noise or None) for p in args.logs]
    res = fit_stepped_sine(
        car, data, fit=fit_names, init=init, method=args.method, steps=args.steps or 100
    )
    doc = fit_document(res, time.perf_counter() - t0)
    for w in res.warnings:
        warn(w)
    return doc


def parse_columns(text: str) -> dict[str, str]:
    """--columns 'a1=a1_abs,s=defl' as {channel: column} (QcarInputError naming the
    bad entry: not CH=COL, an unknown channel, a channel or column given twice)."""
    out: dict[str, str] = {}
    for item in filter(None, (s.strip() for s in text.split(","))):
        ch, eq, col = (x.strip() for x in item.partition("="))
        if not eq or not ch or not col:
            raise QcarInputError(f"--columns {item!r} is not CHANNEL=COLUMN (e.g. a1=a1_abs)")
        if ch not in ("t", "z") + CHANNELS:
            raise QcarInputError(
                f"--columns {item}: unknown channel {ch!r} (channels: t, z, {', '.join(CHANNELS)})"
            )
        if ch in out:
            raise QcarInputError(f"--columns {item}: channel {ch} given twice")
        if col in out.values():
            raise QcarInputError(f"--columns {item}: column {col} given twice")
        out[ch] = col
    return out


def _read_logs(args, noise: dict[str, float]) -> list:
    """The logs of the command line, each with the --noise levels of its channels."""
    ignore = [c.strip() for c in args.ignore.split(",") if c.strip()]
    columns = parse_columns(args.columns)
    bad_noise = sorted(set(noise) - {"z", *CHANNELS})
    if bad_noise:
        raise QcarInputError(f"--noise: unknown channel(s) {', '.join(bad_noise)}")
    logs = []
    for path in args.logs:
        lg0 = read_log(path, ignore=ignore, columns=columns)
        sig = {k: v for k, v in noise.items() if k == "z" or k in lg0.channels}
        logs.append(read_log(path, ignore=ignore, sigma=sig, columns=columns) if sig else lg0)
    return logs


def _run_fit(args, car, logs, fit_names, init, road, t0) -> None:
    """One vehicle's fit with progress; writes the JSON document and the plot."""
    optimizer = args.optimizer
    if optimizer == "gn":
        import optimistix as optx  # here, not at import: only this optimizer needs it

        optimizer = optx.GaussNewton(rtol=1e-10, atol=1e-12)
    steps = args.steps
    total = steps or (2000 if args.optimizer == "adam" else 100)
    with Progress(total, "fit", quiet=args.quiet) as prog:

        def cb(it, loss):
            prog.update(max(it - prog.n, 0), info=f"loss {loss:.6g}")

        res = fit_module.fit(  # looked up when called (tests replace it)
            car,
            logs,
            fit=fit_names,
            init=init,
            optimizer=optimizer,
            steps=steps,
            roads=[road] * len(logs) if road is not None else None,
            fit_initial_state=args.fit_initial_state,
            fit_offsets=args.fit_offsets,
            substeps=args.substeps,
            integrator=args.integrator,
            z_noise=not args.no_z_noise,
            estimator=getattr(args, "estimator", "eiv"),
            same_vehicle=args.same_vehicle,
            callback=cb,
            checkpoint=args.checkpoint,
            resume=args.resume,
        )
    doc = fit_document(res, time.perf_counter() - t0, logs)
    for w in res.warnings:
        if not args.quiet:
            warn(w)
    write_json(args.out, doc)
    if args.plot:
        plot_fit(res, logs, args.plot)


def _run_fleet(args, car, logs, fit_names, init, road) -> dict:
    """Each named vehicle's logs fitted separately in one batched call; prints the
    warnings (prefixed by the vehicle), returns the JSON document."""
    if args.optimizer != "lm":
        raise QcarInputError("--fleet uses the Levenberg-Marquardt optimizer (--optimizer lm)")
    if args.checkpoint or args.resume:
        raise QcarInputError("--fleet does not support --checkpoint/--resume")
    groups: dict[str, list] = {}
    for lg in logs:
        if lg.vehicle is None:
            raise QcarInputError(
                f"--fleet: log {lg.name!r} names no vehicle (add a '# vehicle: NAME' comment "
                "line, or a 'vehicle' string in an .npz)"
            )
        groups.setdefault(lg.vehicle, []).append(lg)
    names = list(groups)
    results = fit_fleet(
        car,
        [groups[n] for n in names],
        fit=fit_names,
        init=init,
        steps=args.steps or 100,
        roads=[[road] * len(groups[n]) for n in names] if road is not None else None,
        fit_initial_state=args.fit_initial_state == "yes",
        fit_offsets=args.fit_offsets,
        substeps=args.substeps,
        z_noise=not args.no_z_noise,
        names=names,
    )
    for n, r in zip(names, results, strict=True):
        for w in r.warnings:
            if not args.quiet:
                warn(f"{n}: {w}")
    return fleet_document(names, results, [groups[n] for n in names])
