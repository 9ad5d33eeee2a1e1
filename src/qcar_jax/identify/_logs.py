"""Measurement logs for `fit`: reading, validation, noise levels, synthetic logs.

A log (docs/formats.md, "Measurement logs for qcar fit") is a table with the
required columns ``t`` [s] (strictly increasing, non-uniform allowed) and ``z``
[m] (measured ground height), and any subset of the measured channels

=============  ==========================================================  =======
``x1``         tire elongation x̄1 - z (paper coordinates)                   m
``x2``         sprung-mass position x̄2 (paper coordinates)                 m
``dx1``        x1 - x1s (from static equilibrium: a sensor zeroed at rest)  m
``dx2``        x2 - x2s                                                     m
``s``          suspension deflection x̄2 - x̄1 - (x2s - x1s)                 m
               (column ``suspension_deflection`` of ``qcar simulate`` is ``s``)
``a1``         x̄1'' absolute wheel acceleration, without gravity           m/s^2
``a2``         x̄2'' body acceleration, without gravity                     m/s^2
``tire_force`` total tire load -(k1 x1 + mu1 x1^2), compression positive    N
``v1``         x1' = x̄1' - z' rate of tire elongation                      m/s
``v2``         x2' body velocity                                           m/s
=============  ==========================================================  =======

so every CSV that ``qcar simulate`` writes is a log as it stands. Columns of
other names are mapped to channels with ``columns`` (`read_log`; ``qcar fit
--columns a1=a1_abs``).

**Which vehicle a log is from.** A CSV log names its vehicle in a comment line
``# vehicle: NAME`` (or ``# vehicle = NAME``) anywhere before the data; an .npz
log in a string array ``vehicle`` (0-d or one element). Logs that name no
vehicle are taken to be from the one vehicle being fitted. Fitting logs that
name different vehicles as one vehicle is an error (`check_same_vehicle`).

**Noise levels.** Each channel's noise standard deviation is estimated from
the data when not given (`estimate_noise`: robust scale of normalised
high-order divided differences, which annihilate the smooth signal and keep
the white measurement noise), and so is that of ``z``.
"""

from __future__ import annotations

import hashlib
import io
from collections.abc import Iterable, Mapping
from pathlib import Path

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .._arrays import to_device
from .._errors import QcarInputError
from .._io import atomic_write_bytes, check_columns, csv_text, read_table
from ..model._equations import output_channels
from ._channels import CHANNELS, COLUMN_ALIASES

MIN_SAMPLES = 20
"""Fewest samples a log may have (the noise estimate and the fit need more)."""


class Log(eqx.Module):
    """One measurement log, ready for fitting (arrays: a PyTree; names: static).

    Fields: ``t`` (N,) sample times [s]; ``z`` (N,) measured ground height [m];
    ``y`` (N, C) measured channels in the order of ``channels`` (SI units, see
    the module docstring); ``weight`` (N,) 1 for real samples, 0 for padding
    (fleets pad logs to one length); ``sigma`` (C,) noise standard deviation of
    each channel; ``sigma_z`` () that of z. Static: ``channels`` (names),
    ``name`` (e.g. the file), ``vehicle`` (the vehicle the log names, or None).
    """

    t: jnp.ndarray
    z: jnp.ndarray
    y: jnp.ndarray
    weight: jnp.ndarray
    sigma: jnp.ndarray
    sigma_z: jnp.ndarray
    channels: tuple[str, ...] = eqx.field(static=True)
    name: str = eqx.field(static=True, default="")
    vehicle: str | None = eqx.field(static=True, default=None)

    @property
    def n_samples(self) -> int:
        return int(self.t.shape[-1])

    def channel(self, name: str):
        """Column ``name`` of ``y`` (or ``t``, ``z``)."""
        if name in ("t", "z"):
            return getattr(self, name)
        return self.y[..., self.channels.index(name)]

    def columns(self) -> dict[str, np.ndarray]:
        """{name: column} for t, z and the channels (host NumPy arrays)."""
        out = {"t": np.asarray(self.t), "z": np.asarray(self.z)}
        for i, c in enumerate(self.channels):
            out[c] = np.asarray(self.y[..., i])
        return out


# ---------------------------------------------------------------------------
# Noise estimation
# ---------------------------------------------------------------------------


def _normalised_differences(t: np.ndarray, y: np.ndarray, k: int) -> np.ndarray:
    """k-th divided differences of y over windows of k+1 samples, each divided by
    its standard deviation under unit white noise, so pure noise of standard
    deviation s gives values of standard deviation s, while a polynomial of
    degree < k gives zero (non-uniform sampling allowed)."""
    if len(t) <= k:
        return np.zeros(0)
    w, norm = _difference_weights(t, k)
    yw = np.lib.stride_tricks.sliding_window_view(y, k + 1)
    return np.sum(w * yw, axis=1) / norm


_WEIGHTS: dict = {}


def _difference_weights(t: np.ndarray, k: int):
    """(w, sqrt(sum w^2)) of the k-th divided differences over the windows of ``t``: the
    same for every channel of a log, so kept for the last few grids (the log's channels
    share one)."""
    key = (hashlib.sha1(t.tobytes()).hexdigest(), t.shape, k)
    hit = _WEIGHTS.get(key)
    if hit is None:
        tw = np.lib.stride_tricks.sliding_window_view(t, k + 1)
        # centre and scale each window's times for conditioning
        tc = (tw - tw.mean(axis=1, keepdims=True)) / (tw[:, -1:] - tw[:, :1])
        d = tc[:, :, None] - tc[:, None, :]
        idx = np.arange(k + 1)
        d[:, idx, idx] = 1.0
        w = 1.0 / np.prod(d, axis=2)
        hit = _WEIGHTS[key] = (w, np.sqrt(np.sum(w * w, axis=1)))
        while len(_WEIGHTS) > 6:
            del _WEIGHTS[next(iter(_WEIGHTS))]
    return hit


def estimate_noise(t, y, *, orders: Iterable[int] = (4, 6, 8)) -> float:
    """Noise standard deviation of samples ``y`` at times ``t`` (same units as y).

    High-order divided differences remove the smooth signal (a polynomial of
    degree < k exactly) and keep white measurement noise; their robust scale
    (1.4826 x median absolute value) estimates the noise standard deviation.
    Any remaining signal only inflates the estimate, so the smallest estimate
    over ``orders`` is returned. Non-uniform sampling is allowed.
    """
    t = np.asarray(t, dtype=float)
    y = np.asarray(y, dtype=float)
    est = []
    for k in orders:
        e = _normalised_differences(t, y, int(k))
        if e.size >= 5:
            est.append(1.4826 * float(np.median(np.abs(e))))
    if not est:
        return 0.0
    return min(est)


def _noise_floor(y: np.ndarray) -> float:
    """Smallest noise level used as a weight (noise-free logs): 1e-6 of the
    channel's spread (below any real sensor's noise, above the model's own
    discretisation error), or 1e-12 of its magnitude, never zero."""
    spread = float(np.std(y))
    mag = float(np.max(np.abs(y))) if y.size else 0.0
    return max(1e-6 * spread, 1e-12 * mag, 1e-300)


# ---------------------------------------------------------------------------
# Building and reading logs
# ---------------------------------------------------------------------------


def make_log(
    t,
    z,
    channels: Mapping[str, object],
    *,
    sigma: Mapping[str, float] | None = None,
    name: str = "",
    vehicle: str | None = None,
    min_samples: int = MIN_SAMPLES,
) -> Log:
    """A validated `Log` from arrays.

    Args:
        t: sample times [s], strictly increasing.
        z: measured ground height [m] at those times.
        channels: {name: samples} for any subset of `CHANNELS` (at least one).
        sigma: noise standard deviations {channel or "z": value}; any not given
            is estimated with `estimate_noise`.
        name: label used in messages (e.g. the file name).
        vehicle: the vehicle the log is from (None: unnamed).
    """
    what = f"log {name!r}" if name else "log"
    t = np.asarray(t, dtype=float).ravel()
    z = np.asarray(z, dtype=float).ravel()
    if len(t) != len(z):
        raise QcarInputError(f"{what}: t has {len(t)} samples but z has {len(z)}")
    cols = {"t": t, "z": z}
    for c, v in channels.items():
        if c not in CHANNELS:
            raise QcarInputError(
                f"{what}: unknown channel {c!r}; measured channels are {', '.join(CHANNELS)}"
            )
        v = np.asarray(v, dtype=float).ravel()
        if len(v) != len(t):
            raise QcarInputError(f"{what}: channel {c!r} has {len(v)} samples, t has {len(t)}")
        cols[c] = v
    _check_columns(cols, what, min_samples=min_samples, row_offset=1)
    order = tuple(c for c in CHANNELS if c in channels)
    if not order:
        raise QcarInputError(
            f"{what}: no measured channel; give at least one of {', '.join(CHANNELS)}"
        )
    sigma = dict(sigma or {})
    bad = sorted(set(sigma) - set(order) - {"z"})
    if bad:
        raise QcarInputError(
            f"{what}: noise level given for {', '.join(bad)}, which the log does not have"
        )
    sig = []
    for c in ("z",) + order:
        if c in sigma:
            s = float(sigma[c])
            if not (np.isfinite(s) and s >= 0):
                raise QcarInputError(f"{what}: noise level of {c} = {s} must be >= 0")
        else:
            s = estimate_noise(t, cols[c])
        sig.append(max(s, _noise_floor(cols[c])) if (c != "z" or s > 0) else 0.0)
    y = np.column_stack([cols[c] for c in order])
    return Log(
        t=to_device(np.asarray(t, dtype=float)),
        z=to_device(np.asarray(z, dtype=float)),
        y=to_device(np.asarray(y, dtype=float)),
        weight=to_device(np.ones(len(t))),
        sigma=to_device(np.asarray(sig[1:], dtype=float)),
        sigma_z=to_device(float(sig[0])),
        channels=order,
        name=name,
        vehicle=vehicle,
    )


def _check_columns(cols: dict, what: str, *, min_samples: int, row_offset: int) -> None:
    """Finite values (naming row and column), enough samples, increasing t."""
    check_columns(cols, what, row_offset=row_offset)
    n = len(cols["t"])
    if n < min_samples:
        raise QcarInputError(f"{what}: too few samples ({n}); a fit needs at least {min_samples}")


def _csv_vehicle(path: Path) -> str | None:
    """The ``# vehicle: NAME`` (or ``# vehicle = NAME``) comment of a CSV log."""
    try:
        with path.open() as f:
            for line in f:
                s = line.strip()
                if not s:
                    continue
                if not s.startswith("#"):
                    if not any(ch.isalpha() for ch in s):  # first data row: stop
                        break
                    continue
                body = s.lstrip("#").strip()
                for sep in (":", "="):
                    key, eq, val = body.partition(sep)
                    if eq and key.strip().lower() == "vehicle":
                        return val.strip() or None
    except (OSError, UnicodeDecodeError):
        return None
    return None


def _read_npz_log(p: Path, what: str, ignore: set) -> tuple[dict, str | None]:
    """({column: float array}, vehicle) of an .npz log, ``ignore`` columns dropped."""
    try:
        with np.load(p, allow_pickle=False) as f:
            raw = {k: np.asarray(f[k]) for k in f.files}
    except Exception as e:  # noqa: BLE001 - any unreadable npz is a user error
        raise QcarInputError(f"{what} is not a readable .npz: {e}") from e
    vehicle = None
    if "vehicle" in raw:
        v = raw.pop("vehicle")
        if v.dtype.kind not in "US" or v.size != 1:
            raise QcarInputError(
                f"{what}: 'vehicle' must be one string, got a {v.dtype} array of shape {v.shape}"
            )
        vehicle = str(v.ravel()[0])
    raw = {k: v for k, v in raw.items() if k not in ignore}
    for k, v in raw.items():
        if v.ndim != 1:
            raise QcarInputError(f"{what}: array {k!r} must be 1-D")
        if v.dtype.kind not in "biuf":
            raise QcarInputError(f"{what}: array {k!r} is not numeric")
    if len({len(v) for v in raw.values()}) > 1:
        raise QcarInputError(f"{what}: arrays have different lengths")
    return {k: v.astype(float) for k, v in raw.items()}, vehicle


def rename_columns(cols: dict, what: str, columns: Mapping[str, str] | None) -> dict:
    """``cols`` with the columns named in ``columns`` ({channel, t or z: column name})
    renamed to their channels, then `COLUMN_ALIASES` applied. Errors name the entry: an
    unknown channel, a column the log lacks, or two columns for one channel."""
    cols = dict(cols)
    renamed = {}
    for ch, col in (columns or {}).items():
        entry = f"columns entry {ch}={col}"
        if ch not in ("t", "z") + CHANNELS:
            raise QcarInputError(
                f"{entry}: unknown channel {ch!r} (channels: t, z, {', '.join(CHANNELS)})"
            )
        if col not in cols:
            raise QcarInputError(f"{what} has no column {col!r} ({entry})")
        renamed[ch] = cols.pop(col)
    for ch in renamed:
        if ch in cols:
            raise QcarInputError(
                f"{what}: channel {ch!r} given twice (column {ch!r} and --columns)"
            )
    cols.update(renamed)
    for alias, ch in COLUMN_ALIASES.items():
        if alias in cols:
            if ch in cols:
                raise QcarInputError(
                    f"{what}: columns {ch!r} and {alias!r} are the same channel; give one"
                )
            cols[ch] = cols.pop(alias)
    return cols


#: the column of the contact state in `qcar simulate` CSVs, accepted and not fitted
CONTACT_LOG_COLUMN = "contact"


def _check_names(cols: dict, what: str) -> None:
    """Required t and z present; no column other than t, z and `CHANNELS`."""
    missing = [k for k in ("t", "z") if k not in cols]
    if missing:
        raise QcarInputError(f"{what}: missing required column(s) {', '.join(missing)}")
    other = sorted(set(cols) - {"t", "z"} - set(CHANNELS))
    if other:
        raise QcarInputError(
            f"{what}: unknown column(s) {', '.join(other)} (allowed: t, z, "
            f"{', '.join(CHANNELS)}, suspension_deflection; use --ignore to skip columns, "
            "--columns CHANNEL=COLUMN to rename them)"
        )


def read_log(
    path: str | Path,
    *,
    ignore: Iterable[str] = (),
    sigma: Mapping[str, float] | None = None,
    min_samples: int = MIN_SAMPLES,
    columns: Mapping[str, str] | None = None,
) -> Log:
    """Read a measurement log (CSV with a header, or .npz) into a `Log`.

    Required columns ``t`` and ``z``; measured channels any subset of
    `CHANNELS`, at least one (``suspension_deflection`` is read as ``s``).
    ``columns`` maps channel names (or t, z) to the log's own column names, e.g.
    ``{"a1": "a1_abs"}``. A ``contact`` column (the contact state of a unilateral
    ``qcar simulate`` CSV) is accepted and not fitted. Other columns are an error unless
    named in ``ignore``
    (names as in the file). Errors (`QcarInputError`, naming file, row and
    column): missing t or z, non-increasing or duplicate times, NaN or infinite
    values, too few samples, unknown columns, no measured channel. The vehicle is
    read from a ``# vehicle: NAME`` comment (CSV) or a string array ``vehicle``
    (.npz).
    """
    p = Path(path)
    what = f"log {str(path)!r}"
    ignore = set(ignore)
    if p.suffix.lower() == ".npz" and p.is_file():
        cols, vehicle = _read_npz_log(p, what, ignore)
        row_offset = 0
    else:
        cols = read_table(p, ignore=ignore, allow_other=True, what="log", min_rows=1)
        vehicle, row_offset = _csv_vehicle(p), 1
    cols = rename_columns(cols, what, columns)
    # the contact state written by `qcar simulate --contact unilateral` (1 on the road,
    # 0 airborne) is not a measured channel: the fit finds flights from its own model
    cols.pop(CONTACT_LOG_COLUMN, None)
    _check_names(cols, what)
    _check_columns(cols, what, min_samples=min_samples, row_offset=row_offset)
    chans = {c: cols[c] for c in CHANNELS if c in cols}
    if not chans:
        raise QcarInputError(
            f"{what}: no measured channel; give at least one of {', '.join(CHANNELS)}"
        )
    return make_log(
        cols["t"],
        cols["z"],
        chans,
        sigma=sigma,
        name=str(path),
        vehicle=vehicle,
        min_samples=min_samples,
    )


def check_same_vehicle(logs: Iterable[Log]) -> str | None:
    """The one vehicle that ``logs`` name (None if none names one).

    Raises `QcarInputError` when logs name different vehicles, or some name one
    and others do not: fitting them as one vehicle must be asked for
    explicitly (``same_vehicle=True`` in `fit`, ``--same-vehicle`` or
    ``--fleet`` in the CLI).
    """
    logs = list(logs)
    names = {lg.vehicle for lg in logs}
    if len(names) <= 1:
        return next(iter(names))
    desc = ", ".join(
        f"{lg.name or '#' + str(i)}: {lg.vehicle or 'unnamed'}" for i, lg in enumerate(logs)
    )
    raise QcarInputError(
        f"the logs are from different vehicles ({desc}); fit one vehicle's logs at a time, "
        "pass --fleet to fit each vehicle separately in one batched call, or --same-vehicle "
        "if they really are one vehicle"
    )


def write_log(path: str | Path, log: Log) -> None:
    """Write a `Log` as a CSV (with a ``# vehicle:`` comment if it names one) or
    an .npz (with a ``vehicle`` string), atomically."""
    cols = log.columns()
    p = Path(path)
    if p.suffix.lower() == ".npz":
        buf = io.BytesIO()
        extra = {"vehicle": np.array(log.vehicle)} if log.vehicle else {}
        np.savez(buf, **cols, **extra)
        atomic_write_bytes(p, buf.getvalue())
        return
    text = csv_text(list(cols), cols)
    if log.vehicle:
        text = f"# vehicle: {log.vehicle}\n" + text
    atomic_write_bytes(p, text.encode())


# ---------------------------------------------------------------------------
# Model channels and synthetic logs
# ---------------------------------------------------------------------------


def model_channels(car, xb1, x2, vb1, v2, z, channels: Iterable[str], *, zdot=None):
    """Model values of ``channels`` from the absolute state (xb1, x2, vb1, v2)
    and the ground height z (arrays of one shape); stacked on a last axis (see
    `output_channels`; NaN where the car has no static equilibrium). ``zdot``, the
    ground velocity [m/s], is needed for ``v1`` only."""
    channels = tuple(channels)
    out = output_channels(car, xb1, x2, vb1, v2, z, channels, zdot=zdot)
    return jnp.stack([out[c] for c in channels], axis=-1)


def synthetic_log(
    car,
    road,
    t,
    *,
    channels: Iterable[str] = ("x1", "x2", "a1", "a2"),
    noise: float | Mapping[str, float] = 0.0,
    seed: int = 0,
    y0=None,
    give_sigma: bool = False,
    name: str = "synthetic",
    vehicle: str | None = None,
    rtol: float = 1e-11,
    atol: float = 1e-13,
):
    """A synthetic log: an accurate simulation of ``car`` on ``road`` sampled at
    ``t`` (adaptive Tsit5 at ``rtol``), plus white Gaussian noise.

    ``noise`` is relative: each channel (and z) gets noise of standard deviation
    ``noise x std(channel)`` (a dict {channel or "z": relative level} sets them
    one by one). ``give_sigma=True`` stores the true noise levels in the log
    instead of estimating them. Returns ``(log, truth)`` with ``truth`` the
    noise-free {t, z, channel: samples}.
    """
    t = np.asarray(t, dtype=float)
    channels = tuple(channels)
    from ..transient._simulate import simulate  # Diffrax, loaded on first use

    sim = simulate(
        car,
        road,
        float(t[-1]),
        ts=t,
        t0=float(t[0]),
        y0=y0,
        rtol=rtol,
        atol=atol,
        max_steps=max(2**16, 8 * len(t)),
    )
    if bool(sim.escaped):
        raise QcarInputError("the synthetic log's simulation escaped the tire's potential well")
    z = np.asarray(sim.z)
    xb1 = np.asarray(sim.x1) + z
    _, zd, _ = jax.vmap(road)(jnp.asarray(t))
    vb1 = np.asarray(sim.v1) + np.asarray(zd)
    y = np.asarray(
        model_channels(
            car,
            jnp.asarray(xb1),
            sim.x2,
            jnp.asarray(vb1),
            sim.v2,
            jnp.asarray(z),
            channels,
            zdot=zd,
        )
    )
    truth = {"t": t, "z": z} | {c: y[:, i] for i, c in enumerate(channels)}
    rel = noise if isinstance(noise, Mapping) else {c: float(noise) for c in ("z",) + channels}
    rng = np.random.default_rng(seed)
    noisy, sig = {}, {}
    for c in ("z",) + channels:
        s = float(rel.get(c, 0.0)) * float(np.std(truth[c]))
        sig[c] = s
        noisy[c] = truth[c] + s * rng.standard_normal(len(t))
    log = make_log(
        t,
        noisy["z"],
        {c: noisy[c] for c in channels},
        sigma=sig if give_sigma else None,
        name=name,
        vehicle=vehicle,
    )
    return log, truth
