"""The import structure of our own code: no cycles, no ImportError fallbacks around our modules,
and tests that import their helpers as package modules (no ``sys.path`` edits)."""
from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
OURS = ("laa_core", "app")


def _modules() -> dict[str, Path]:
    out = {}
    for pkg in OURS:
        for p in (ROOT / pkg).rglob("*.py"):
            parts = p.relative_to(ROOT).with_suffix("").parts
            out[".".join(parts[:-1] if parts[-1] == "__init__" else parts)] = p
    return out


def _imported(mods, current: str, node) -> list[str]:
    """Our modules that an Import / ImportFrom node names (the deepest one that exists)."""
    if isinstance(node, ast.Import):
        names = [a.name for a in node.names]
    else:
        base = node.module or ""
        if node.level:
            pkg = current.split(".") if mods[current].name == "__init__.py" else current.split(".")[:-1]
            pkg = pkg[:len(pkg) - node.level + 1]
            base = ".".join(pkg + ([base] if base else []))
        names = [f"{base}.{a.name}" if f"{base}.{a.name}" in mods else base for a in node.names]
    out = []
    for m in names:
        while m and m not in mods:
            m = m.rpartition(".")[0]
        if m:
            out.append(m)
    return out


def import_graph() -> dict[str, set[str]]:
    """``{module: modules it imports}`` over every import statement, function-level ones included;
    a package importing its own submodules (and back) is not an edge."""
    mods = _modules()
    graph = {m: set() for m in mods}
    for m, path in mods.items():
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            if isinstance(node, (ast.Import, ast.ImportFrom)):
                for t in _imported(mods, m, node):
                    if t != m and not m.startswith(t + ".") and not t.startswith(m + "."):
                        graph[m].add(t)
    return graph


def cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """Strongly connected components with more than one module (Tarjan)."""
    index, low, stack, on, found, counter = {}, {}, [], set(), [], [0]

    def visit(v):
        index[v] = low[v] = counter[0]
        counter[0] += 1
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
                found.append(sorted(comp))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return found


def test_cycle_finder_finds_a_cycle():
    assert cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]
    assert cycles({"a": {"b"}, "b": set()}) == []


def test_no_import_cycle_in_our_code():
    assert cycles(import_graph()) == []


def _imports_ours(node) -> bool:
    if isinstance(node, ast.Import):
        return any(a.name.split(".")[0] in OURS for a in node.names)
    if isinstance(node, ast.ImportFrom):
        return node.level > 0 or (node.module or "").split(".")[0] in OURS
    return False


def test_no_import_error_fallback_around_our_modules():
    bad = []
    for path in _modules().values():
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            if not isinstance(node, ast.Try):
                continue
            caught = " ".join(ast.unparse(h.type) for h in node.handlers if h.type is not None)
            catches = "ImportError" in caught or "ModuleNotFoundError" in caught
            if catches and any(_imports_ours(n) for stmt in node.body for n in ast.walk(stmt)):
                bad.append(f"{path.relative_to(ROOT)}:{node.lineno}")
    assert bad == []


def test_tests_do_not_edit_sys_path():
    edits = []
    for folder in ("tests",):
        for path in (ROOT / folder).rglob("*.py"):
            for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
                if isinstance(node, ast.Call) and ast.unparse(node.func).startswith("sys.path."):
                    edits.append(f"{path.relative_to(ROOT)}:{node.lineno}")
    assert edits == []
