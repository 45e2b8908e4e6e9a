"""The house's rules, checked on the source: no import cycle among slfcl's modules (imports inside
functions count: they hide a cycle, they do not remove it), no module above 550 lines."""
import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1] / "slfcl"
MAX_LINES = 550


def _modules() -> dict:
    """{dotted name: path} of every module of the package (a package is its __init__)."""
    out = {}
    for p in ROOT.rglob("*.py"):
        parts = list(p.relative_to(ROOT.parent).with_suffix("").parts)
        if parts[-1] == "__init__":
            parts = parts[:-1]
        out[".".join(parts)] = p
    return out


def _imports(name: str, path: Path, modules: dict) -> set:
    """The slfcl modules ``name`` imports anywhere in its source."""
    is_pkg = path.name == "__init__.py"
    here = name.split(".") if is_pkg else name.split(".")[:-1]
    found = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            targets = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = here[:len(here) - node.level + 1] if node.level else []
            mod = ".".join(base + ([node.module] if node.module else []))
            # "from . import x" names module mod.x where one exists, else a name of mod
            targets = [f"{mod}.{a.name}" if f"{mod}.{a.name}" in modules else mod for a in node.names]
        else:
            continue
        for t in targets:
            while t and t not in modules:      # "import slfcl.eob.rd as x" -> slfcl.eob.rd
                t = t.rpartition(".")[0]
            if t and t != name:
                found.add(t)
    return found


def _cycles(graph: dict) -> list:
    """Strongly connected components of more than one module (Tarjan)."""
    index, low, stack, on, out = {}, {}, [], set(), []

    def visit(v):
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in graph[v]:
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


def test_the_import_graph_has_no_cycle():
    modules = _modules()
    # A package's __init__ imports its own modules to export them: those edges point down.
    down = {v: {w for w in _imports(v, path, modules) if not (w.startswith(v + ".") and path.name == "__init__.py")}
            for v, path in modules.items()}
    assert _cycles(down) == []


def test_the_cycle_check_sees_an_import_inside_a_function():
    # the checker itself: a function-local import back is a cycle
    graph = {"a": {"b"}, "b": set()}
    assert _cycles(graph) == []
    graph["b"].add("a")
    assert _cycles(graph) == [["a", "b"]]
    modules = {"slfcl": None, "slfcl.x": None, "slfcl.y": None}
    src = Path(ROOT.parent / "tests" / "_house_probe.py")
    try:
        src.write_text("def f():\n    from . import y\n")
        assert _imports("slfcl.x", src, modules) == {"slfcl.y"}
    finally:
        src.unlink()


def test_no_module_is_longer_than_the_house_allows():
    long = {str(p.relative_to(ROOT.parent)): n for p in ROOT.rglob("*.py")
            if (n := len(p.read_text().splitlines())) > MAX_LINES}
    assert long == {}
