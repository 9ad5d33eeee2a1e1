"""The package's architecture, checked on the source (docs/architecture.md).

Every module imports; the module-level imports inside qcar_jax form no circle;
no module uses another module's private ``_name``; no imports hidden in
functions beyond an allow-list of heavy optional dependencies; no function over
80 lines; and the layers import downwards only:

    infrastructure (qcar_jax._*) < model < transient, steady < identify, ride
    < report < the public face (qcar_jax/__init__) < cli

with identify and ride independent of each other. All but the first test read
the source with `ast` only (no JAX needed). Each failure names the file, the
line and what is wrong.
"""

from __future__ import annotations

import ast
import functools
import importlib
import importlib.util
import pkgutil
import subprocess
import sys
from dataclasses import dataclass, field
from pathlib import Path

PACKAGE = "qcar_jax"
MAX_FUNCTION_LINES = 80

# Functions allowed over MAX_FUNCTION_LINES, as "path/relative/to/src.py:qualified.name",
# each with the reason. Empty: none is.
LONG_FUNCTIONS_ALLOWED: dict[str, str] = {}

# Imports allowed inside functions: heavy optional dependencies, loaded only when used.
# Diffrax, and the transient layer that imports it with Optimistix, are imported where an
# integration runs: together 0.75 s of every `qcar` command that integrates nothing (a
# harmonic-balance sweep: 4.0 -> 3.3 s warm, docs/sweeps.md). Optimistix alone where its
# least-squares solvers run (the fit's `optimizer=` of that kind, `qcar fit --optimizer
# gn`): 0.2 s of every other fit (docs/fitting.md).
LAZY_IMPORTS_ANYWHERE = (
    "matplotlib",
    "scipy",
    "importlib.metadata",
    "diffrax",
    "optimistix",
    # optax in the fit's optimizer runners only: the default Levenberg-Marquardt fit runs
    # without it (77 ms of every `qcar fit`); tuning imports it at module level
    "optax",
    "qcar_jax.transient._simulate",
)
# In the CLI also JAX itself, in `setup_jax`, with the on-disk executable cache it switches
# on: the option modules (cli/_cmd_*.py) import no JAX, so `qcar --help` answers at once;
# the runners (cli/_run_*.py) import at module level.
LAZY_IMPORTS_IN_CLI = ("jax", "qcar_jax._executables")

# Layer of each top-level part of the package (a lower layer never imports a higher one).
LAYERS = {
    "infrastructure": 0,
    "model": 1,
    "transient": 2,
    "steady": 2,
    "identify": 3,
    "ride": 3,
    "report": 4,
    "<public face>": 5,
    "cli": 6,
}
INDEPENDENT = {frozenset({"identify", "ride"})}


def _src_root() -> Path:
    spec = importlib.util.find_spec(PACKAGE)  # locates without importing
    assert spec is not None and spec.submodule_search_locations, f"{PACKAGE} not found"
    return Path(next(iter(spec.submodule_search_locations))).parent


@dataclass
class Import:
    """One import statement's binding of a qcar_jax module or name."""

    line: int
    target: str  # the qcar_jax module imported (resolved, dotted)
    text: str  # the statement, for messages
    module_level: bool
    type_checking: bool = False


@dataclass
class Module:
    name: str
    path: Path
    rel: str  # path relative to src/, for messages
    tree: ast.Module
    is_package: bool
    imports: list[Import] = field(default_factory=list)

    @property
    def package(self) -> str:
        return self.name if self.is_package else self.name.rpartition(".")[0]

    @property
    def part(self) -> str:
        """The top-level part of the package this module belongs to (its layer)."""
        parts = self.name.split(".")
        if len(parts) == 1:
            return "<public face>"
        if parts[1].startswith("_"):
            return "infrastructure"
        return parts[1]


def _module_name(root: Path, path: Path) -> tuple[str, bool]:
    rel = path.relative_to(root).with_suffix("")
    parts = list(rel.parts)
    is_package = parts[-1] == "__init__"
    if is_package:
        parts = parts[:-1]
    return ".".join(parts), is_package


@functools.cache
def _modules() -> dict[str, Module]:
    root = _src_root()
    mods = {}
    for path in sorted((root / PACKAGE).rglob("*.py")):
        name, is_package = _module_name(root, path)
        tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
        rel = str(path.relative_to(root))
        mods[name] = Module(name, path, rel, tree, is_package)
    for mod in mods.values():
        mod.imports = list(_collect_imports(mod, mods))
    return mods


def _resolve_from(mod: Module, node: ast.ImportFrom) -> str:
    if node.level == 0:
        return node.module or ""
    base = mod.package.split(".")
    if node.level > 1:
        base = base[: len(base) - (node.level - 1)]
    return ".".join(base + ([node.module] if node.module else []))


def _statement(node: ast.AST) -> str:
    return ast.unparse(node).splitlines()[0]


def _walk_with_context(tree: ast.Module):
    """(node, in_function, in_type_checking) for every node of the tree."""

    def visit(node, in_function, in_tc):
        for child in ast.iter_child_nodes(node):
            f = in_function or isinstance(child, (ast.FunctionDef, ast.AsyncFunctionDef))
            tc = in_tc or (
                isinstance(child, ast.If)
                and "TYPE_CHECKING" in ast.unparse(child.test)
                and not in_function
            )
            yield child, in_function, in_tc
            yield from visit(child, f, tc)

    yield from visit(tree, False, False)


def _collect_imports(mod: Module, mods: dict[str, Module]):
    for node, in_function, in_tc in _walk_with_context(mod.tree):
        if isinstance(node, ast.Import):
            for alias in node.names:
                if alias.name == PACKAGE or alias.name.startswith(PACKAGE + "."):
                    yield Import(node.lineno, alias.name, _statement(node), not in_function, in_tc)
        elif isinstance(node, ast.ImportFrom):
            target = _resolve_from(mod, node)
            if target != PACKAGE and not target.startswith(PACKAGE + "."):
                continue
            for alias in node.names:
                sub = f"{target}.{alias.name}"
                name = sub if sub in mods else target
                yield Import(node.lineno, name, _statement(node), not in_function, in_tc)


def _lines(problems: list[str]) -> str:
    return "\n" + "\n".join(sorted(set(problems)))


# ---------------------------------------------------------------------------
# (a) every module imports
# ---------------------------------------------------------------------------


def test_every_module_imports():
    """Every module imports (a ``__main__`` runs its program when imported: it is
    only parsed, by `_modules`)."""
    package = importlib.import_module(PACKAGE)
    problems, seen = [], {PACKAGE}

    def on_error(name):
        problems.append(f"{name}: package import fails while walking the package")

    for info in pkgutil.walk_packages(package.__path__, PACKAGE + ".", onerror=on_error):
        seen.add(info.name)
        if info.name.rpartition(".")[2] == "__main__":
            continue
        try:
            importlib.import_module(info.name)
        except Exception as e:  # noqa: BLE001 - report every failing module
            problems.append(f"{info.name}: import fails: {type(e).__name__}: {e}")
    missed = sorted(set(_modules()) - seen)
    assert not missed, f"walk_packages missed {missed} (a folder without __init__.py?)"
    assert not problems, _lines(problems)


# ---------------------------------------------------------------------------
# (b) no import circles
# ---------------------------------------------------------------------------


def _import_graph() -> dict[str, dict[str, Import]]:
    """Module -> {imported qcar_jax module: first module-level import of it}."""
    mods = _modules()
    graph: dict[str, dict[str, Import]] = {name: {} for name in mods}
    for mod in mods.values():
        for imp in mod.imports:
            if imp.module_level and not imp.type_checking and imp.target in mods:
                if imp.target != mod.name:
                    graph[mod.name].setdefault(imp.target, imp)
    return graph


def _strongly_connected(graph) -> list[list[str]]:
    index, low, stack, on_stack, out = {}, {}, [], set(), []

    def connect(v):
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in graph[v]:
            if w not in index:
                connect(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                comp.append(w)
                if w == v:
                    break
            out.append(sorted(comp))

    for v in sorted(graph):
        if v not in index:
            connect(v)
    return [c for c in out if len(c) > 1]


def _shortest_cycle(graph, comp: list[str]) -> list[str]:
    """A shortest circle through the first module of a strongly connected set."""
    start, members = comp[0], set(comp)
    prev, frontier = {start: None}, [start]
    while frontier:
        nxt = []
        for v in frontier:
            for w in sorted(graph[v]):
                if w == start:
                    path = [v]
                    while prev[path[-1]] is not None:
                        path.append(prev[path[-1]])
                    return [start] + path[::-1][1:] + [start]
                if w in members and w not in prev:
                    prev[w] = v
                    nxt.append(w)
        frontier = nxt
    raise AssertionError("not strongly connected")


def test_no_import_circles():
    graph, mods = _import_graph(), _modules()
    problems = []
    for comp in _strongly_connected(graph):
        cycle = _shortest_cycle(graph, comp)
        steps = [
            f"    {mods[a].rel}:{graph[a][b].line}: {graph[a][b].text}"
            for a, b in zip(cycle[:-1], cycle[1:], strict=True)
        ]
        problems.append(
            "import circle "
            + " -> ".join(cycle)
            + f" (strongly connected: {', '.join(comp)})\n"
            + "\n".join(steps)
        )
    assert not problems, _lines(problems)


# ---------------------------------------------------------------------------
# (c) no module uses another module's private names
# ---------------------------------------------------------------------------


def _private(name: str) -> bool:
    return name.startswith("_") and not (name.startswith("__") and name.endswith("__"))


def test_no_private_names_across_modules():
    mods = _modules()
    problems = []
    for mod in mods.values():
        aliases: dict[str, str] = {}  # local name -> qcar_jax module it is bound to
        for node, _, _ in _walk_with_context(mod.tree):
            if isinstance(node, ast.ImportFrom):
                target = _resolve_from(mod, node)
                for alias in node.names:
                    sub = f"{target}.{alias.name}"
                    if sub in mods:  # a (private) module: modules are private already
                        aliases[alias.asname or alias.name] = sub
                    elif _private(alias.name):
                        problems.append(
                            f"{mod.rel}:{node.lineno}: imports private name {alias.name!r} "
                            f"from {target} ({_statement(node)})"
                        )
            elif isinstance(node, ast.Import):
                for alias in node.names:
                    if alias.name in mods:
                        if alias.asname:
                            aliases[alias.asname] = alias.name
                        else:
                            aliases[alias.name.split(".")[0]] = alias.name.split(".")[0]
        for node, _, _ in _walk_with_context(mod.tree):
            if not (isinstance(node, ast.Attribute) and _private(node.attr)):
                continue
            dotted = ast.unparse(node.value)
            head, _, rest = dotted.partition(".")
            if head not in aliases:
                continue
            owner = aliases[head] + ("." + rest if rest else "")
            if owner in mods and f"{owner}.{node.attr}" not in mods and owner != mod.name:
                problems.append(
                    f"{mod.rel}:{node.lineno}: uses private name {node.attr!r} of module "
                    f"{owner} ({dotted}.{node.attr})"
                )
    assert not problems, _lines(problems)


# ---------------------------------------------------------------------------
# (d) no imports inside functions, except heavy optional dependencies
# ---------------------------------------------------------------------------


def _allowed_lazy(name: str, in_cli: bool) -> bool:
    allowed = LAZY_IMPORTS_ANYWHERE + (LAZY_IMPORTS_IN_CLI if in_cli else ())
    return any(name == a or name.startswith(a + ".") for a in allowed)


def test_no_imports_inside_functions():
    problems = []
    for mod in _modules().values():
        in_cli = mod.part == "cli"
        for node, in_function, _ in _walk_with_context(mod.tree):
            if not in_function or not isinstance(node, (ast.Import, ast.ImportFrom)):
                continue
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            else:
                names = [_resolve_from(mod, node)]
            bad = [n for n in names if not _allowed_lazy(n, in_cli)]
            if bad:
                problems.append(
                    f"{mod.rel}:{node.lineno}: import inside a function of {', '.join(bad)} "
                    f"({_statement(node)}); move it to the top of the module"
                )
    assert not problems, _lines(problems)


# ---------------------------------------------------------------------------
# (e) no function over 80 lines
# ---------------------------------------------------------------------------


def _functions(tree: ast.Module):
    """(qualified name, node) of every function and method, nested ones included."""

    def visit(node, prefix):
        for child in ast.iter_child_nodes(node):
            if isinstance(child, (ast.FunctionDef, ast.AsyncFunctionDef)):
                name = prefix + child.name
                yield name, child
                yield from visit(child, name + ".")
            elif isinstance(child, ast.ClassDef):
                yield from visit(child, prefix + child.name + ".")
            else:
                yield from visit(child, prefix)

    yield from visit(tree, "")


def test_no_function_over_80_lines():
    root = _src_root()
    problems, used = [], set()
    for path in sorted(root.rglob("*.py")):
        rel = str(path.relative_to(root))
        tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
        for name, node in _functions(tree):
            first = min([node.lineno] + [d.lineno for d in node.decorator_list])
            length = node.end_lineno - first + 1
            key = f"{rel}:{name}"
            if length > MAX_FUNCTION_LINES:
                if key in LONG_FUNCTIONS_ALLOWED:
                    used.add(key)
                    continue
                problems.append(
                    f"{rel}:{first}: function {name} is {length} lines "
                    f"(> {MAX_FUNCTION_LINES}); split it"
                )
    stale = sorted(set(LONG_FUNCTIONS_ALLOWED) - used)
    problems += [f"{k}: in LONG_FUNCTIONS_ALLOWED but no longer over the limit" for k in stale]
    assert not problems, _lines(problems)


# ---------------------------------------------------------------------------
# (f) layers import downwards only
# ---------------------------------------------------------------------------


def test_layers_import_downwards_only():
    mods = _modules()
    problems = []
    for mod in mods.values():
        for imp in mod.imports:
            if imp.target not in mods:
                continue
            to = mods[imp.target].part
            here = mod.part
            if LAYERS[to] > LAYERS[here]:
                problems.append(
                    f"{mod.rel}:{imp.line}: {here} (layer {LAYERS[here]}) imports {imp.target}, "
                    f"of the higher layer {to} (layer {LAYERS[to]}) ({imp.text})"
                )
            elif frozenset({here, to}) in INDEPENDENT and here != to:
                problems.append(
                    f"{mod.rel}:{imp.line}: {here} imports {imp.target} of {to}: they share "
                    f"only the layers below ({imp.text})"
                )
    assert not problems, _lines(problems)


def test_architecture_checks_see_the_package():
    """The AST checks above read the real package (guards against vacuous passes)."""
    mods = _modules()
    assert {"qcar_jax", "qcar_jax.model._roads", "qcar_jax.cli"} <= set(mods)
    assert all(m.part in LAYERS for m in mods.values()), sorted(
        {m.part for m in mods.values()} - set(LAYERS)
    )
    assert sum(len(m.imports) for m in mods.values()) > 50


def test_circle_finder_on_a_toy_graph():
    """The circle search itself: finds a -> b -> c -> a, ignores the acyclic rest."""
    graph = {"a": {"b": 0}, "b": {"c": 0, "d": 0}, "c": {"a": 0}, "d": {}, "e": {"d": 0}}
    assert _strongly_connected(graph) == [["a", "b", "c"]]
    assert _shortest_cycle(graph, ["a", "b", "c"]) == ["a", "b", "c", "a"]


def test_cli_parser_imports_no_jax():
    """`qcar --help` and `qcar presets` must answer without importing JAX (a fresh
    interpreter builds the whole parser and runs `presets`)."""
    import subprocess
    import sys

    code = (
        "import sys\n"
        "import qcar_jax.cli as c\n"
        "c.build_parser()\n"
        "assert c.main(['presets']) == 0\n"
        "heavy = [m for m in ('jax', 'equinox', 'diffrax', 'optax') if m in sys.modules]\n"
        "assert not heavy, heavy\n"
    )
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    assert "passenger" in r.stdout


def test_sweep_command_loads_without_diffrax():
    """Importing the package and the sweep and normal-form runners loads neither Diffrax
    nor Optimistix (0.75 s of every such command; they load where an integration runs)."""
    code = (
        "import sys, qcar_jax, qcar_jax.cli._run_sweep, qcar_jax.cli._run_normal_form; "
        "print(sorted(m for m in ('diffrax', 'optimistix') if m in sys.modules))"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, check=True, timeout=120
    )
    assert out.stdout.strip() == "[]", out.stdout + out.stderr
