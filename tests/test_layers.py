"""The house plan (DESIGN.md section 3), checked on the source: layers import only downward, no import circle, and no
branch on the representation's name outside the one factory that maps it to a manifold."""

import ast
import re
from pathlib import Path

PACKAGE = Path(__file__).resolve().parents[1] / "workbench"

# Lowest first: a module may import workbench modules of its own layer or of layers before it, never after.
LAYERS = (
    ("errors", "files", "kernels", "blas"),
    ("scene",),
    ("robot",),
    ("spheres", "collision", "clearance"),
    ("geometry",),
    ("resolve", "workspace"),
    ("planning",),
    ("smoothing", "timing"),
    ("motion",),
    ("session",),
    ("hardware", "jobs"),
    ("bench",),
    ("app",),
    ("cli", "__init__", "__main__"),
)


def _module(path: Path) -> str:
    rel = path.relative_to(PACKAGE.parent).with_suffix("")
    parts = list(rel.parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def _imports(path: Path, top_level_only: bool) -> set[str]:
    """The workbench modules `path` imports (relative imports resolved); only module-level ones when asked."""
    tree = ast.parse(path.read_text())
    package = _module(path) if path.name == "__init__.py" else _module(path).rpartition(".")[0]
    nodes = tree.body if top_level_only else list(ast.walk(tree))
    if top_level_only:  # module level, including inside `if`/`try` blocks at module level, not TYPE_CHECKING
        nodes = [n for stmt in tree.body if not (isinstance(stmt, ast.If) and "TYPE_CHECKING" in ast.unparse(stmt.test))
                 for n in ast.walk(stmt) if not isinstance(stmt, ast.FunctionDef | ast.ClassDef | ast.AsyncFunctionDef)]
    out = set()
    for node in nodes:
        if isinstance(node, ast.Import):
            out |= {a.name for a in node.names if a.name.startswith("workbench")}
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")[: len(package.split(".")) - node.level + 1]
                name = ".".join(base + ([node.module] if node.module else []))
            else:
                name = node.module or ""
            if name.startswith("workbench"):
                out.add(name)
                out |= {f"{name}.{a.name}" for a in node.names}
    return out


def _layer(module: str) -> int:
    parts = module.split(".")
    name = parts[1] if len(parts) > 1 else "__init__"
    for k, members in enumerate(LAYERS):
        if name in members:
            return k
    raise AssertionError(f"{module} is in no layer of LAYERS: add it")


def _sources() -> dict[str, Path]:
    return {_module(p): p for p in PACKAGE.rglob("*.py")}


def test_every_import_goes_down_the_layers():
    sources = _sources()
    wrong = []
    for module, path in sources.items():
        if module == "workbench":
            continue  # the public face names modules of every layer (loaded lazily)
        for target in _imports(path, top_level_only=False):
            if target not in sources:
                continue  # a name imported from a module, e.g. workbench.motion.Motion
            if _layer(target) > _layer(module):
                wrong.append(f"{module} imports {target}")
    assert not wrong, "\n".join(sorted(wrong))


def test_kernels_import_nothing_of_the_workbench():
    sources = _sources()
    for module, path in sources.items():
        if module.startswith("workbench.kernels"):
            others = {t for t in _imports(path, top_level_only=False) if not t.startswith("workbench.kernels")}
            assert not others, f"{module} imports {others}"


def test_no_import_circle_at_module_level():
    sources = _sources()
    graph = {m: {t for t in _imports(p, top_level_only=True) if t in sources and t != m} for m, p in sources.items()}
    for module in graph:  # a package imports its submodules' names through its __init__: only real edges count
        graph[module] = {t for t in graph[module] if not module.startswith(t + ".")}
    state: dict[str, int] = {}
    stack: list[str] = []

    def visit(m: str) -> None:
        state[m] = 1
        stack.append(m)
        for t in graph[m]:
            if state.get(t) == 1:
                raise AssertionError("import circle: " + " -> ".join([*stack[stack.index(t):], t]))
            if t not in state:
                visit(t)
        stack.pop()
        state[m] = 2

    for m in sorted(graph):
        if m not in state:
            visit(m)


def test_no_branch_on_the_representations_name_outside_its_factory():
    """`representation == "explicit"`-style tests live only in geometry/names.py (the names) and
    workspace.py (the factory mapping a name to its manifold); everyone else asks the manifold."""
    pattern = re.compile(r"""(==|!=)\s*["'](explicit|implicit)["']|["'](explicit|implicit)["']\s*(==|!=)""")
    allowed = {"workbench.geometry.names", "workbench.workspace"}
    found = [f"{m}:{k + 1}" for m, p in _sources().items() if m not in allowed
             for k, line in enumerate(p.read_text().splitlines()) if pattern.search(line)]
    assert not found, found
