"""The library's folders are its layers: a module imports only from its own folder and
from the folders below it (README, "Map"). Checked on every import statement, lazy ones
inside functions included."""

import ast
from pathlib import Path

import pfnn_jax

# lowest first; folders on one level may not import each other
LAYERS = [("base",), ("geometry",), ("body",), ("runtime",), ("models",), ("solvers",),
          ("io", "controller"), ("scene",)]
LEVEL = {pkg: i for i, level in enumerate(LAYERS) for pkg in level}
ROOT = Path(pfnn_jax.__file__).parent


def imported_packages(path: Path):
    """(line, top folder under pfnn_jax) of every pfnn_jax import in ``path``."""
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom) and node.module and node.module.startswith("pfnn_jax"):
            parts = node.module.split(".")
            if len(parts) > 1:
                yield node.lineno, parts[1]
            else:  # from pfnn_jax import <folder>
                for a in node.names:
                    yield node.lineno, a.name
        elif isinstance(node, ast.Import):
            for a in node.names:
                parts = a.name.split(".")
                if parts[0] == "pfnn_jax":
                    yield node.lineno, parts[1] if len(parts) > 1 else None


def test_every_module_of_the_library_lives_in_a_layer_folder():
    loose = sorted(p.name for p in ROOT.glob("*.py") if p.name != "__init__.py")
    assert loose == [], f"modules outside the layer folders: {loose}"
    folders = sorted(p.name for p in ROOT.iterdir() if p.is_dir() and (p / "__init__.py").exists())
    assert folders == sorted(LEVEL), folders


def test_no_import_points_up_or_sideways():
    wrong = []
    for path in sorted(ROOT.rglob("*.py")):
        rel = path.relative_to(ROOT)
        if len(rel.parts) == 1:  # pfnn_jax/__init__.py: the package's front door
            continue
        own = rel.parts[0]
        for line, pkg in imported_packages(path):
            if pkg is None:  # `import pfnn_jax` (the version, the package's folder)
                continue
            if pkg != own and LEVEL[pkg] >= LEVEL[own]:
                wrong.append(f"{rel}:{line} ({own}) imports {pkg}")
    assert wrong == [], "\n".join(wrong)


def test_the_check_sees_an_upward_import(tmp_path):
    bad = tmp_path / "m.py"
    bad.write_text("def f():\n    from pfnn_jax.scene import step\n")
    assert list(imported_packages(bad)) == [(2, "scene")]


REPO = ROOT.parent
PACKAGES = ("pfnn_jax", "data_tools", "experiments")


def _modules():
    mods = {}
    for pkg in PACKAGES:
        for p in (REPO / pkg).rglob("*.py"):
            name = ".".join(p.relative_to(REPO).with_suffix("").parts)
            mods[name.removesuffix(".__init__")] = p
    return mods


def _import_graph(mods):
    """module -> the project's modules it imports (lazy imports included)."""
    graph = {}
    for name, path in mods.items():
        out = set()
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.ImportFrom) and node.module and not node.level:
                for a in node.names:
                    full = f"{node.module}.{a.name}"
                    out.add(full if full in mods else node.module)
            elif isinstance(node, ast.Import):
                out.update(a.name for a in node.names)
        graph[name] = {m for m in out if m in mods and m != name}
    return graph


def _cycles(graph):
    """The strongly connected components of more than one module (Tarjan)."""
    index, low, stack, on, found = {}, {}, [], set(), []

    def visit(v):
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in sorted(graph[v]):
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


def test_no_import_cycle_in_the_project():
    assert _cycles(_import_graph(_modules())) == []


def test_the_cycle_check_finds_a_cycle():
    assert _cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]
