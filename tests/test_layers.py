"""The package's shape (docs/architecture.md): every import of a rimbench module,
at the top of a module or inside a function, goes to the same layer or a lower one, and no
modules import each other in a circle. Imports under `if __name__ == "__main__":` are left
out: they run only when the file is the program (`python -m ...`), never on import. And no
library function is over 80 lines."""

import ast
from pathlib import Path

import rimbench

ROOT = Path(rimbench.__file__).parent

# Lowest first. A module belongs to the first entry whose name is it or a package above it.
LAYERS = [
    ("base", ["rimbench.errors", "rimbench.io", "rimbench.resources"]),
    ("sim core", ["rimbench", "rimbench.sim", "rimbench.sim.camera", "rimbench.sim.contact",
                  "rimbench.sim.gl", "rimbench.sim.noise", "rimbench.sim.render"]),
    ("robots and scenes", ["rimbench.robots", "rimbench.scenes"]),
    ("world and views", ["rimbench.sim.world", "rimbench.sim.views"]),
    ("tasks", ["rimbench.tasks"]),
    ("policies", ["rimbench.policies"]),
    ("evaluation", ["rimbench.tasks.evaluation", "rimbench.tasks.runners", "rimbench.tasks.leaderboard",
                    "rimbench.tasks.compare", "rimbench.tasks.distributed", "rimbench.deploy"]),
    ("training", ["rimbench.training"]),
    ("cli", ["rimbench.cli"]),
]


def module_names() -> dict[str, Path]:
    out = {}
    for path in sorted(ROOT.rglob("*.py")):
        parts = ("rimbench",) + path.relative_to(ROOT).with_suffix("").parts
        if parts[-1] == "__init__":
            parts = parts[:-1]
        out[".".join(parts)] = path
    return out


def layer_of(module: str) -> int:
    """The most specific entry wins (rimbench.tasks.evaluation over rimbench.tasks)."""
    best, depth = None, -1
    for level, (_, names) in enumerate(LAYERS):
        for name in names:
            if (module == name or module.startswith(name + ".")) and name.count(".") > depth:
                best, depth = level, name.count(".")
    assert best is not None, f"{module} is in no layer of LAYERS: add it"
    return best


def _is_main_guard(node) -> bool:
    return (isinstance(node, ast.If) and isinstance(node.test, ast.Compare)
            and isinstance(node.test.left, ast.Name) and node.test.left.id == "__name__")


def imports(modules: dict[str, Path]) -> dict[str, set[str]]:
    """module -> the rimbench modules it imports (anywhere in its body)."""
    edges = {}
    for name, path in modules.items():
        found = set()
        tree = ast.parse(path.read_text())
        tree.body = [n for n in tree.body if not _is_main_guard(n)]
        for node in ast.walk(tree):
            if isinstance(node, ast.ImportFrom) and node.level == 0 and node.module \
                    and node.module.split(".")[0] == "rimbench":
                found.add(node.module)
                found.update(f"{node.module}.{a.name}" for a in node.names)
            elif isinstance(node, ast.Import):
                found.update(a.name for a in node.names if a.name.split(".")[0] == "rimbench")
        edges[name] = {m for m in found if m in modules and m != name}
    return edges


def test_every_import_goes_down_the_layers():
    modules = module_names()
    wrong = [f"{a} ({LAYERS[layer_of(a)][0]}) imports {b} ({LAYERS[layer_of(b)][0]})"
             for a, targets in imports(modules).items() for b in sorted(targets)
             if layer_of(b) > layer_of(a)]
    assert not wrong, "\n".join(wrong)


def test_no_import_circles():
    edges = imports(module_names())
    seen, on_path, circles = set(), [], []

    def visit(node):
        if node in on_path:
            circles.append(on_path[on_path.index(node):] + [node])
            return
        if node in seen:
            return
        seen.add(node)
        on_path.append(node)
        for nxt in sorted(edges[node]):
            visit(nxt)
        on_path.pop()

    for node in sorted(edges):
        visit(node)
    assert not circles, "\n".join(" -> ".join(c) for c in circles)


def test_the_checks_see_a_violation():
    """The checks are not vacuous: they see today's real imports and would flag one upward."""
    edges = imports(module_names())
    assert "rimbench.errors" in edges["rimbench.io"]
    assert layer_of("rimbench.cli") > layer_of("rimbench.training.trainer") > layer_of("rimbench.errors")


MAX_FUNCTION_LINES = 80


def test_no_library_function_is_over_80_lines():
    """docs/architecture.md: functions read top to bottom on one screen or two."""
    long = []
    for name, path in module_names().items():
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                lines = node.end_lineno - node.lineno + 1
                if lines > MAX_FUNCTION_LINES:
                    long.append(f"{path.relative_to(ROOT.parent)}:{node.lineno} {node.name} ({lines} lines)")
    assert not long, "\n".join(long)
