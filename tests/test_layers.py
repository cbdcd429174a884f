"""The house plan holds: every module of twin/ has a floor (twin.LAYERS), no import reaches a higher
floor, and no modules import each other in a circle. Imports at any depth count (also the lazy ones
inside functions)."""

import ast
from pathlib import Path

import twin

ROOT = Path(twin.__file__).resolve().parent


def modules() -> dict:
    out = {}
    for f in ROOT.rglob("*.py"):
        parts = ("twin",) + f.relative_to(ROOT).with_suffix("").parts
        name = ".".join(parts[:-1] if parts[-1] == "__init__" else parts)
        out[name] = f
    return out


def floor_of(name: str) -> int:
    best, floor = -1, None
    for i, (_, prefixes) in enumerate(twin.LAYERS):
        for p in prefixes:
            if (name == p or name.startswith(p + ".")) and len(p) > best:
                best, floor = len(p), i
    return floor


def imports(mods: dict) -> dict:
    """{module: {imported twin module}} for every import statement of every module."""
    edges = {m: set() for m in mods}
    for m, f in mods.items():
        is_pkg = f.name == "__init__.py"
        for node in ast.walk(ast.parse(f.read_text())):
            targets = []
            if isinstance(node, ast.Import):
                targets = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                base = node.module or ""
                if node.level:
                    up = m.split(".")[: len(m.split(".")) - node.level + (1 if is_pkg else 0)]
                    base = ".".join(up + ([base] if base else []))
                targets = [base] + [f"{base}.{a.name}" for a in node.names]
            for t in targets:
                while t and t not in mods:
                    t = t.rpartition(".")[0]
                if t and t != m and t != "twin" and not m.startswith(t + "."):
                    edges[m].add(t)
    return edges


def test_every_module_has_a_floor():
    assert [m for m in modules() if m != "twin" and floor_of(m) is None] == []


def test_no_import_reaches_a_higher_floor():
    mods = modules()
    names = [n for n, _ in twin.LAYERS]
    upward = sorted(f"{m} ({names[floor_of(m)]}) imports {t} ({names[floor_of(t)]})"
                    for m, ts in imports(mods).items() if m != "twin" for t in ts if floor_of(t) > floor_of(m))
    assert upward == []


def test_no_import_circle():
    edges = imports(modules())
    index, low, stack, on, cycles, counter = {}, {}, [], set(), [], [0]

    def strong(v):
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on.add(v)
        for w in edges[v]:
            if w not in index:
                strong(w)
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
                cycles.append(sorted(comp))

    for v in edges:
        if v not in index:
            strong(v)
    assert cycles == []


def test_the_checks_see_a_planted_upward_import_and_circle(tmp_path, monkeypatch):
    """The walker is not vacuous: an upward import and a circle in a copy of two modules are found."""
    mods = {"twin.geometry": tmp_path / "geometry.py", "twin.cli": tmp_path / "cli.py"}
    mods["twin.geometry"].write_text("def f():\n    from twin.cli import main\n")
    mods["twin.cli"].write_text("import twin.geometry\n")
    edges = imports(mods)
    assert edges == {"twin.geometry": {"twin.cli"}, "twin.cli": {"twin.geometry"}}
    assert floor_of("twin.cli") > floor_of("twin.geometry")
