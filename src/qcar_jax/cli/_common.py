"""Shared CLI machinery: the parser class, option groups, output-path checks, error handling,
float64 and the JAX cache. Imports no JAX (JAX is imported by `setup_jax` and the runners)."""

from __future__ import annotations

import argparse
import importlib
import os
import re
import sys
import traceback
from pathlib import Path

from .._errors import QcarInputError

# A negative number in any float notation (-1, -1.5, -.5, -1e6, -1.5E+3, -inf): argparse's own
# matcher knows only -1 and -1.5, so it took `--mu1 -1e6` for an option.
NEGATIVE_NUMBER = re.compile(
    r"^-(?:(?:\d+(?:_\d+)*)?\.?\d+(?:_\d+)*(?:[eE][+-]?\d+)?|\d+\.(?:[eE][+-]?\d+)?"
    r"|inf(?:inity)?|nan)$",
    re.IGNORECASE,
)


DOCS_EPILOG = (
    "Conventions, equations and units: docs/model.md; every option, file format, JSON key "
    "and CSV column: docs/formats.md (in the qcar_jax project). Environment: "
    "QCAR_CACHE_DIR (compiled programs, default ~/.cache/qcar_jax/jax; off: none kept), "
    "QCAR_EXECUTABLE_CACHE=off (JAX's compilation cache only), QCAR_QUICK_COMPILE_ROWS "
    "(sweeps of at most this many points compile at LLVM level 0; default 4096, 0: never), "
    "QCAR_DEBUG=1 (tracebacks of internal errors)."
)


class QcarArgumentParser(argparse.ArgumentParser):
    """argparse with the error behaviour of docs/formats.md (one ``error:`` line, exit 2)
    and negative numbers in any float notation taken as values (`NEGATIVE_NUMBER`), for
    this parser and its subparsers."""

    def __init__(self, *args, **kwargs):
        kwargs.setdefault("epilog", DOCS_EPILOG)
        super().__init__(*args, **kwargs)
        self._negative_number_matcher = NEGATIVE_NUMBER

    def error(self, message):  # noqa: D401
        sys.stderr.write(f"error: {message} (see {self.prog} --help)\n")
        raise SystemExit(2)


def deferred(module: str):
    """``func(args)`` for ``set_defaults``: imports ``qcar_jax.cli.<module>`` and calls its
    ``run(args)`` only when the command runs, so that building the parser (``--help``)
    imports no JAX."""

    def func(args):
        return importlib.import_module(f"{__package__}.{module}").run(args)

    return func


def _switched_off(value: str) -> bool:
    """An environment switch set to off (``off``, ``none``, ``0`` or empty)."""
    return value.lower() in ("off", "none", "0", "")


#: a sweep program run on at most this many points in one `qcar` process is compiled at
#: LLVM optimisation level 0 (`qcar_jax._executables.set_quick_compile`): 1000 points
#: compile about 1.5 s faster and run about 0.07 s slower on 2 cores.
#: ``QCAR_QUICK_COMPILE_ROWS`` overrides it (0: always XLA's full optimisation)
QUICK_COMPILE_ROWS = 4096


def setup_jax(command: str | None = None) -> None:
    """Enable float64 and JAX's persistent compilation cache for the CLI.

    The cache lives in ``$QCAR_CACHE_DIR`` (default ``~/.cache/qcar_jax/jax``);
    set ``QCAR_CACHE_DIR=off`` to disable it. Its ``executables`` folder keeps the
    compiled programs of the sweeps and the fit whole (`qcar_jax._executables`: no
    tracing when warm), and ``command``'s programs of the last run are loaded in the
    background from the start (`qcar_jax._executables.enable`).
    """
    import jax

    from .._executables import enable, set_quick_compile

    jax.config.update("jax_enable_x64", True)
    rows = os.environ.get("QCAR_QUICK_COMPILE_ROWS", "")
    set_quick_compile(int(rows) if rows.strip().isdigit() else QUICK_COMPILE_ROWS)
    cache = os.environ.get("QCAR_CACHE_DIR", str(Path.home() / ".cache" / "qcar_jax" / "jax"))
    if not _switched_off(cache):
        try:
            Path(cache).mkdir(parents=True, exist_ok=True)
            jax.config.update("jax_compilation_cache_dir", cache)
            jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
            jax.config.update("jax_persistent_cache_min_entry_size_bytes", -1)
            if not _switched_off(os.environ.get("QCAR_EXECUTABLE_CACHE", "on")):
                enable(Path(cache) / "executables", session=command)
        except OSError:
            pass


def run_command(build_parser, argv) -> int:
    """Parse ``argv``, run the chosen subcommand, map failures to exit codes.

    QcarInputError (and argparse errors) -> ``error: ...``, exit 2;
    KeyboardInterrupt -> exit 130; anything else -> ``internal error: ...``,
    exit 1 (full traceback only with QCAR_DEBUG=1). No traceback otherwise.
    """
    try:
        parser = build_parser()
        args = parser.parse_args(argv)
        if getattr(args, "uses_jax", True):  # `qcar presets` answers without JAX
            setup_jax(getattr(args, "command", None))
        rc = args.func(args)
        return 0 if rc is None else int(rc)
    except SystemExit as e:
        return e.code if isinstance(e.code, int) else (0 if e.code is None else 2)
    except QcarInputError as e:
        sys.stderr.write(f"error: {e}\n")
        return 2
    except KeyboardInterrupt:
        sys.stderr.write("interrupted: no output written\n")
        return 130
    except BrokenPipeError:
        return 1
    except Exception as e:  # noqa: BLE001
        if os.environ.get("QCAR_DEBUG"):
            traceback.print_exc()
        msg = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
        sys.stderr.write(f"internal error: {type(e).__name__}: {msg}\n")
        return 1


# ---------------------------------------------------------------------------
# Vehicle options, common to every subcommand
# ---------------------------------------------------------------------------


def finite_float(text: str) -> float:
    try:
        x = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if x != x or x in (float("inf"), float("-inf")):
        raise argparse.ArgumentTypeError(f"{text!r} is not finite")
    return x


#: the values of ``--contact`` (= `qcar_jax.model._equations.CONTACTS`, spelled out here
#: because this module imports no JAX)
CONTACT_CHOICES = ("bilateral", "unilateral")


def add_vehicle_args(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group(
        "vehicle",
        "--preset or --params, then per-parameter overrides (SI units: kg, N/m, N s/m, "
        "N/m^2, m/s^2)",
    )
    g.add_argument(
        "--preset", default=None, help="preset name (default: passenger; see `qcar presets`)"
    )
    g.add_argument(
        "--params",
        metavar="FILE.json",
        default=None,
        help="JSON object with keys m1 m2 k1 k2 c2 mu1 (optional g), or a `qcar fit` "
        "result (its params are used)",
    )
    for name, desc in (
        ("m1", "unsprung mass [kg]"),
        ("m2", "sprung mass [kg]"),
        ("k1", "linear tire stiffness [N/m]"),
        ("k2", "suspension stiffness [N/m]"),
        ("c2", "suspension damping [N s/m]"),
        ("mu1", "quadratic tire coefficient [N/m^2]; tire force -(k1 x1 + mu1 x1^2)"),
        ("g", "gravity [m/s^2] (default 9.81)"),
    ):
        g.add_argument(f"--{name}", type=finite_float, default=None, help=desc)
    g.add_argument(
        "--contact",
        choices=CONTACT_CHOICES,
        default=None,
        help="tire contact model: bilateral (the paper's; the tire law acts for every "
        "elongation, so the tire may pull the wheel to the road) or unilateral (a real "
        "tire: it pushes but cannot pull, zero force while the wheel is airborne, x1 > 0). "
        'Default: the --params file\'s "contact" if it has one, else bilateral',
    )


def add_output_args(p: argparse.ArgumentParser, default_out: str = "-") -> None:
    p.add_argument(
        "--out",
        default=default_out,
        help=f"output file, written atomically ('-' = stdout; default {default_out})",
    )
    p.add_argument("--quiet", action="store_true", help="no progress output on stderr")


def warn(msg: str) -> None:
    sys.stderr.write(f"warning: {msg}\n")
