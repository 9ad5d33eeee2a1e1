"""Compiled programs kept on disk between processes: the warm start of the `qcar` CLI.

JAX's persistent compilation cache saves XLA's compilation but not the tracing and
lowering that come before it, about 1.2 s for the harmonic-balance sweep program at every
`qcar sweep`. When `enable` is called (the CLI does, beside JAX's cache), `call` keeps each
compiled program as a serialized executable, keyed by the program's key, the shapes,
dtypes and shardings of its arguments, the devices, the versions of jax, jaxlib and
equinox, the CPU, and a digest of every source file of this package (any change of the
code builds it again). A later process loads it and runs it without tracing.

The program's outputs travel as a flat list; their PyTree structure is rebuilt from a
pickled skeleton of the output (the PyTree with placeholder leaves), because pickled
treedefs of Equinox modules do not unflatten. Files are written atomically
(`atomic_write_bytes`); a file that does not load is ignored and rebuilt. Off by default:
the library, the tests and multi-process runs (``jax.distributed``) compile in process
(``jax.jit`` with `options`).
`filter_jit` does the same for functions of PyTrees (the fit's programs).
Trust: a cache file is unpickled, so the directory must be the user's own (as for JAX's
cache).

Prefetch: `enable` with a ``session`` name (the CLI's subcommand) reads the list of the
programs that the last process of that session ran (``session-<name>.txt``, written at
exit, headed by the environment digest: after an upgrade or an edit nothing is loaded)
and loads them in a background thread while the process imports its modules and reads
its inputs: XLA releases the GIL while it deserializes, so the 0.3 s of loading a
fit's nine programs (and 0.1 s of binding the LAPACK kernels) overlap the main thread's
work. `call` takes a prefetched program where there is one.
"""

from __future__ import annotations

import atexit
import functools
import hashlib
import os
import pickle
import platform
import re
import threading
import types
from collections.abc import Callable, Hashable, Sequence
from pathlib import Path

import equinox as eqx
import jax
import jax.numpy as jnp
from jax.experimental.compilation_cache.compilation_cache import reset_cache
from jax.experimental.serialize_executable import deserialize_and_load, serialize

from ._arrays import is_concrete, to_device
from ._io import atomic_write_bytes

try:  # binds the LAPACK kernels (`_prepare_runtime`)
    from jax._src.lax.linalg import initialize_lapack as _initialize_lapack
except ImportError:  # pragma: no cover (a JAX without it: the fallback)
    _initialize_lapack = None

__all__ = [
    "CPU_OPTIONS",
    "QUICK_OPTIONS",
    "call",
    "enable",
    "enabled",
    "filter_jit",
    "jit",
    "name_static",
    "options",
    "quick_compile",
    "set_quick_compile",
]

_STATE: dict = {"dir": None, "quick_rows": 0}
#: XLA options of a program compiled for a short run (`quick_compile`): LLVM at
#: optimisation level 0 (the same arithmetic; rounding may differ in the last bits)
QUICK_OPTIONS = {"xla_backend_optimization_level": 0}
#: XLA options of every top-level program compiled here on a CPU: XLA:CPU's classic fusion
#: emitters instead of its MLIR ones. On 2 cores they compiled the tension-limited tuning
#: solve in 6.2 s against 9.6 s and the exact sweep's program in 3.3 s against 5.1 s, and
#: ran them as fast; results agree to rounding (1e-16 relative; docs/architecture.md).
CPU_OPTIONS = {"xla_cpu_use_fusion_emitters": False}
_LOADED: dict = {}
_PREFETCH: dict = {}  # digest -> [event, result of `_load`] filled by the prefetch thread
_USED: list = []  # digests that `call` ran in this process, in order


@functools.cache
def _on_cpu() -> bool:
    return jax.default_backend() == "cpu"


def options(extra=None) -> dict | None:
    """The XLA compiler options of a top-level program of this package: `CPU_OPTIONS` on a
    CPU backend (none elsewhere), updated with ``extra``; None when there are none."""
    out = dict(CPU_OPTIONS) if _on_cpu() else {}
    out.update(extra or {})
    return out or None


def enable(directory, session: str | None = None) -> None:
    """Keep compiled programs in ``directory`` (created if missing). ``session``: a name
    for the kind of process (the CLI's subcommand): the programs that its last process ran
    are loaded in the background from now on, and this process's are listed at exit (see
    the module)."""
    path = Path(directory)
    path.mkdir(parents=True, exist_ok=True)
    _STATE["dir"] = path
    if session and re.fullmatch(r"[A-Za-z0-9_-]+", session) and "session" not in _STATE:
        _STATE["session"] = _manifest(path, session)
        _start_prefetch(path, _STATE["session"])
        atexit.register(_at_exit)


def _manifest(path: Path, session: str) -> Path:
    return path / f"session-{session}.txt"


def _start_prefetch(path: Path, manifest: Path) -> None:
    try:
        lines = manifest.read_text().split()
    except (OSError, UnicodeDecodeError):
        return
    if not lines:
        return
    env, names = lines[0], [n for n in lines[1:] if re.fullmatch(r"[0-9a-f]{40}", n)]
    slots = {n: [threading.Event(), None] for n in names}
    _PREFETCH.update(slots)

    def work():
        # only executables built by this code, versions and environment (the digest of
        # the list's first line): an older jaxlib's are never deserialized
        same = env == _environment_digest()
        for n, slot in slots.items():
            try:
                f = path / f"{n}.exe"
                slot[1] = _load(f) if same and f.exists() else None
            except BaseException:  # noqa: BLE001 (anything: `call` builds it then)
                slot[1] = None
            slot[0].set()

    thread = threading.Thread(target=work, name="qcar-prefetch", daemon=True)
    _STATE["prefetch"] = thread
    thread.start()


def _at_exit() -> None:
    """Wait for the prefetch thread (no XLA work at interpreter exit) and list the
    programs this process ran for the next process of its session."""
    thread = _STATE.get("prefetch")
    if thread is not None:
        thread.join(timeout=30)
    manifest = _STATE.get("session")
    if manifest is None or not _USED:
        return
    text = "\n".join([_environment_digest(), *_USED]) + "\n"
    try:
        if not manifest.exists() or manifest.read_text() != text:
            atomic_write_bytes(manifest, text.encode())
    except OSError:
        pass


def _prefetched(digest: str):
    slot = _PREFETCH.pop(digest, None)
    if slot is None:
        return None
    slot[0].wait()
    return slot[1]


def set_quick_compile(max_rows: int) -> None:
    """Compile a batched program at `QUICK_OPTIONS` when this process runs it on at most
    ``max_rows`` rows in all (0: never, the library default). The CLI sets it: a sweep of
    1000 points then compiles about 1.5 s faster and runs about 0.07 s slower (2 cores),
    while large sweeps keep XLA's full optimisation."""
    _STATE["quick_rows"] = int(max_rows)


def quick_compile(rows: int) -> bool:
    """Whether a program run on ``rows`` rows in all is compiled at `QUICK_OPTIONS`."""
    return 0 < int(rows) <= _STATE["quick_rows"]


def enabled() -> bool:
    """Whether `call` uses the on-disk cache (enabled, and a single JAX process)."""
    return _STATE["dir"] is not None and jax.process_count() == 1


@functools.cache
def _environment_digest() -> str:
    """Digest of this package's source files and of what the executables depend on."""
    import importlib.metadata as md

    h = hashlib.sha256()
    root = Path(__file__).resolve().parent
    for f in sorted(root.rglob("*.py")):
        h.update(str(f.relative_to(root)).encode())
        h.update(f.read_bytes())
    for dist in ("jax", "jaxlib", "equinox", "numpy"):
        try:
            h.update(f"{dist}={md.version(dist)}".encode())
        except md.PackageNotFoundError:
            h.update(dist.encode())
    h.update(platform.machine().encode())
    try:  # the CPU's instruction-set flags: XLA:CPU compiles for the host
        flags = [ln for ln in Path("/proc/cpuinfo").read_text().splitlines() if "flags" in ln]
        h.update((flags[0] if flags else "").encode())
    except OSError:
        pass
    for var in ("EQX_ON_ERROR", "XLA_FLAGS"):
        h.update(f"{var}={os.environ.get(var, '')}".encode())
    return h.hexdigest()


def _digest(key: Hashable, args: Sequence) -> str:
    sig = tuple((a.shape, str(a.dtype), a.weak_type, repr(a.sharding)) for a in args)
    devices = tuple((d.platform, d.device_kind, d.id) for d in jax.devices())
    x64 = bool(jax.config.jax_enable_x64)
    text = repr((key, sig, devices, x64, _environment_digest()))
    return hashlib.sha256(text.encode()).hexdigest()[:40]


@functools.cache
def _prepare_runtime() -> None:
    """What a loaded executable needs of the process that tracing would have done: the
    LAPACK kernels are bound on the first lowering of a LAPACK call (an executable run
    without it crashes). JAX's own call, as `jax.export` makes it before running a
    deserialized CPU program; else (another JAX version) lower a tiny solve once."""
    if _initialize_lapack is not None:
        _initialize_lapack()
    else:
        jax.jit(jnp.linalg.solve).lower(jnp.eye(2), jnp.ones(2))


def _load(path: Path):
    _prepare_runtime()
    try:
        payload, in_tree, out_tree, skeleton = pickle.loads(path.read_bytes())
        compiled = deserialize_and_load(payload, in_tree, out_tree)
        return compiled, jax.tree.structure(skeleton)
    except Exception:  # noqa: BLE001 (a stale or broken file: build it again)
        return None


def _build(fn: Callable, args: Sequence, path: Path, options):
    trees = []

    def flat(*a):
        leaves, tree = jax.tree.flatten(fn(*a))
        trees.append(tree)
        return leaves

    lowered = jax.jit(flat).lower(*args)
    # compiled afresh: an XLA:CPU executable that JAX's persistent cache loaded serializes
    # without its kernels (loading it elsewhere fails: "Function ... not found"). JAX
    # decides once per process whether its cache is used, so switching the option off is
    # not enough after the first compilation: the cache's state is reset around it too.
    previous = jax.config.jax_enable_compilation_cache
    reset_cache()
    jax.config.update("jax_enable_compilation_cache", False)
    try:
        compiled = lowered.compile(options)
    finally:
        jax.config.update("jax_enable_compilation_cache", previous)
        reset_cache()
    tree = trees[0]
    try:
        payload, in_tree, out_tree = serialize(compiled)
        skeleton = jax.tree.unflatten(tree, [0] * tree.num_leaves)
        atomic_write_bytes(path, pickle.dumps((payload, in_tree, out_tree, skeleton)))
    except Exception:  # noqa: BLE001 (not serializable or not writable: run it anyway)
        pass
    return compiled, tree


#: static leaves named by `name_static` (id -> (name, the object itself, kept alive))
_NAMED: dict = {}


def name_static(tree, name: str):
    """Give the functions in ``tree`` (e.g. the closures of a shared Optax transformation)
    a name that keys `filter_jit`'s programs in every process; returns ``tree``. Only for
    objects made the same way under that name in every process."""
    for i, leaf in enumerate(jax.tree.leaves(tree)):
        _NAMED[id(leaf)] = (f"{name}[{i}]", leaf)
    return tree


def _stable_text(x) -> str:
    """A static argument leaf as text that is the same in every process: a module-level
    function by its qualified name (its repr holds its address), a leaf named by
    `name_static` by that name, anything else by repr."""
    named = _NAMED.get(id(x))
    if named is not None and named[1] is x:
        return named[0]
    if isinstance(x, types.FunctionType | types.BuiltinFunctionType):
        name = getattr(x, "__qualname__", "")
        if "<" not in name:  # not a lambda or a local function (no unique name)
            return f"{x.__module__}.{name}"
    return repr(x)


def filter_jit(fn: Callable) -> Callable:
    """``eqx.filter_jit(fn)`` compiled with `options`, through the on-disk cache when
    `enabled` (the CLI).

    The arguments' arrays are the program's inputs; everything else (Python numbers,
    strings, static fields, module-level functions by name) keys it, as in
    ``eqx.filter_jit``. Inside a trace it is plain ``eqx.filter_jit`` (JAX takes compiler
    options only at the top level). An argument whose static part has no stable text (an
    object printed with its address: a lambda, a local function) skips the disk cache.
    Outputs must be arrays (a PyTree of them)."""
    nested = eqx.filter_jit(fn)
    top: list = []
    name = f"{fn.__module__}.{fn.__qualname__}"

    @functools.wraps(fn)
    def wrapper(*args, **kwargs):
        if not is_concrete((args, kwargs)):
            return nested(*args, **kwargs)
        if not top:
            top.append(eqx.filter_jit(fn, compiler_options=options()))
        if not enabled():
            return top[0](*args, **kwargs)
        dynamic, static = eqx.partition((args, kwargs), eqx.is_array)
        leaves, treedef = jax.tree.flatten(dynamic)
        text = repr((treedef, [_stable_text(x) for x in jax.tree.leaves(static)]))
        if " at 0x" in text:  # no key that is the same in every process
            return top[0](*args, **kwargs)
        leaves = [to_device(x) for x in leaves]

        def flat(*xs):
            a, k = eqx.combine(jax.tree.unflatten(treedef, xs), static)
            return fn(*a, **k)

        return call(("filter_jit", name, text), flat, leaves)

    return wrapper


def jit(fn: Callable) -> Callable:
    """``jax.jit(fn)`` (every leaf of the arguments an input, Python numbers too) compiled
    with `options`, through the on-disk cache when `enabled` (as `filter_jit`)."""
    nested, cached = jax.jit(fn), filter_jit(fn)
    top: list = []

    @functools.wraps(fn)
    def wrapper(*args):
        if not is_concrete(args):
            return nested(*args)
        if enabled():
            return cached(*jax.tree.map(to_device, args))
        if not top:
            top.append(jax.jit(fn, compiler_options=options()))
        return top[0](*args)

    return wrapper


def call(key: Hashable, fn: Callable, args: Sequence, compiler_options=None):
    """``fn(*args)`` (``fn`` a pure function of JAX arrays, not jitted), compiled once per
    key, argument signature and XLA ``compiler_options`` (with `options`): loaded from the
    cache directory when it holds the program, else traced, compiled and stored there (see
    the module)."""
    opts = options(compiler_options) or {}
    digest = _digest((key, sorted(opts.items())), args)
    hit = _LOADED.get(digest)
    if digest not in _USED:
        _USED.append(digest)
    if hit is None:
        path = _STATE["dir"] / f"{digest}.exe"
        hit = _prefetched(digest)
        if hit is None and path.exists():
            hit = _load(path)
        if hit is None:
            hit = _build(fn, args, path, opts or None)
        _LOADED[digest] = hit
    compiled, tree = hit
    return jax.tree.unflatten(tree, compiled(*args))
