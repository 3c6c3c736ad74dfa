"""Imports run one way, without cycles, and at the top of the module.

    protocol  <-  engine (kernels, hazards, models, online, offline, calibration, evaluation)  <-  stream  <-  daemon
    client library -> protocol (and, for the local replay only, the stream pipeline and the engine)

The command line and the demo (`client/cli/`, `client/demo/`) sit on top and may import anything; their commands
import what they run when they run, so that `actseg --help` answers at once. Elsewhere an import inside a
function is allowed only for an optional dependency (the `plot` and `lsl` extras) or where listed below with
its reason. The rules are read from the source (ast), so the test needs nothing installed beyond the repo.
"""
from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
TOPS = ("protocol", "service", "client")
OPTIONAL = {"matplotlib", "pylsl"}          # pyproject's optional extras
APPS = ("actseg.client.cli", "actseg.client.demo")
LAZY_ALLOWED = {
    # numba reads its cache directory when it is first imported: configure() sets it first
    ("actseg.service.jit_cache", "numba"),
    # the figures need matplotlib (the optional `plot` extra): the package imports them when one is drawn
    ("actseg.client.plotting", "actseg.client.plotting.segmentation"),
    ("actseg.client.plotting", "actseg.client.plotting.hit_fp"),
    # a missing or broken c3d install fails C3D reading only, with a hint, not every reader
    ("actseg.client.readers.c3dfile", "c3d"),
}
ENGINE = ("kernels", "hazards", "models", "online", "offline", "calibration", "evaluation")


def _modules() -> dict[str, Path]:
    mods = {}
    for top in TOPS:
        for path in (ROOT / top).rglob("*.py"):
            parts = list(path.relative_to(ROOT).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts = parts[:-1]
            mods[".".join(["actseg", *parts])] = path
    return mods


MODULES = _modules()


def _imports(name: str, path: Path):
    """(imported module, line, inside a function) for every import of `name`."""
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    tree = ast.parse(path.read_text(), str(path))
    inside: set[int] = set()
    for node in ast.walk(tree):
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
            inside.update(id(n) for n in ast.walk(node) if n is not node)
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for alias in node.names:
                yield alias.name, node.lineno, id(node) in inside
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                anchor = package.split(".")[:len(package.split(".")) - (node.level - 1)]
                base = ".".join(anchor + ([node.module] if node.module else []))
            for alias in node.names:
                sub = f"{base}.{alias.name}"
                yield (sub if sub in MODULES else base), node.lineno, id(node) in inside


EDGES = [(name, target, line, lazy) for name, path in MODULES.items() for target, line, lazy in _imports(name, path)]


def layer(module: str) -> str:
    parts = module.split(".")
    if parts[1] == "protocol":
        return "protocol"
    if parts[1] == "service":
        sub = parts[2] if len(parts) > 2 else ""
        if sub == "stream":
            return "stream"
        if sub == "daemon":
            return "daemon"
        return "engine"              # the engine's packages and service/__init__, jit_cache
    if module.startswith(APPS):
        return "app"
    if module == "actseg.client.local_replay":
        return "local_replay"
    return "client"


MAY_IMPORT = {
    "protocol": {"protocol"},
    "engine": {"protocol", "engine"},
    "stream": {"protocol", "engine", "stream"},
    "daemon": {"protocol", "engine", "stream", "daemon"},
    "client": {"protocol", "client"},
    "local_replay": {"protocol", "engine", "stream", "client"},
    "app": {"protocol", "engine", "stream", "daemon", "client", "local_replay", "app"},
}


def test_every_import_goes_down_the_layers():
    wrong = [f"{MODULES[a].relative_to(ROOT)}:{line}: {layer(a)} imports {b} ({layer(b)})"
             for a, b, line, _lazy in EDGES if b in MODULES and layer(b) not in MAY_IMPORT[layer(a)]]
    assert not wrong, "\n".join(wrong)


def test_imports_are_at_the_top_of_the_module():
    wrong = []
    for a, b, line, lazy in EDGES:
        if not lazy or a.startswith(APPS) or b.split(".")[0] in OPTIONAL or (a, b) in LAZY_ALLOWED:
            continue
        wrong.append(f"{MODULES[a].relative_to(ROOT)}:{line}: imports {b} inside a function")
    assert not wrong, "\n".join(wrong)


def _cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """Strongly connected components with more than one node (Tarjan)."""
    index, low, stack, on, out, counter = {}, {}, [], set(), [], [0]

    def visit(v):
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on.add(v)
        for w in graph.get(v, ()):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(sorted(comp))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return out


def _package(module: str) -> str:
    path = MODULES[module]
    return module if path.name == "__init__.py" else module.rpartition(".")[0]


def test_no_import_cycles_between_modules():
    graph: dict[str, set[str]] = {}
    for a, b, _line, lazy in EDGES:
        if b in MODULES and not lazy and b != a:
            graph.setdefault(a, set()).add(b)
    assert _cycles(graph) == []


def test_no_import_cycles_between_packages():
    graph: dict[str, set[str]] = {}
    for a, b, _line, lazy in EDGES:
        if b in MODULES and not lazy:
            pa, pb = _package(a), _package(b)
            # a package's __init__ re-exporting its own modules is not a dependency between packages
            if pa != pb and not pb.startswith(pa + ".") and not pa.startswith(pb + "."):
                graph.setdefault(pa, set()).add(pb)
    assert _cycles(graph) == []


def test_the_rules_see_the_code():
    """The walk finds the packages and their imports (an empty walk would pass every rule above)."""
    assert {layer(m) for m in MODULES} == set(MAY_IMPORT)
    assert any(a.startswith("actseg.service.daemon") and b.startswith("actseg.service.stream")
               for a, b, _l, _z in EDGES)
    assert len(EDGES) > 500
