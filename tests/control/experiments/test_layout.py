"""The experiments package's layout (docs/design.md): its modules import no cycle, the layers below it (agents,
envs, sim, the camera vocabulary) never import it, and its __init__ maps every module. Read with `ast`."""

import ast
from pathlib import Path

REPO = Path(__file__).resolve().parents[3]
PACKAGE = REPO / "control" / "experiments"


def _imports(path: Path) -> set[str]:
    """The project modules ``path`` imports, at module level or inside functions (``from pkg import name``
    counts as pkg.name too)."""
    found = set()
    for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
        if isinstance(node, ast.Import):
            found.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module:
            found.add(node.module)
            found.update(f"{node.module}.{a.name}" for a in node.names)
    return {m for m in found if m.startswith("control")}


def _modules() -> set[str]:
    return {p.stem for p in PACKAGE.glob("*.py") if p.stem != "__init__"}


def test_the_experiments_modules_import_no_cycle():
    names = _modules()
    graph = {n: {m.split(".")[2] for m in _imports(PACKAGE / f"{n}.py")
                 if m.startswith("control.experiments.") and m.split(".")[2] in names} - {n} for n in names}
    done, stack = set(), []

    def visit(n):
        if n in stack:
            raise AssertionError(f"import cycle in control.experiments: {' -> '.join(stack[stack.index(n):] + [n])}")
        if n in done:
            return
        stack.append(n)
        for m in sorted(graph[n]):
            visit(m)
        stack.pop()
        done.add(n)

    for n in sorted(names):
        visit(n)


def test_the_layers_below_never_import_the_experiments():
    below = [p for pkg in ("agents", "envs", "sim") for p in sorted((REPO / "control" / pkg).rglob("*.py"))]
    bad = sorted(f"{p.relative_to(REPO)} imports {m}" for p in [*below, REPO / "control" / "camera.py"]
                 for m in _imports(p) if m.startswith("control.experiments"))
    assert below and not bad, bad


def test_the_package_docstring_maps_every_module_and_the_old_flat_modules_are_gone():
    doc = ast.get_docstring(ast.parse((PACKAGE / "__init__.py").read_text()))
    listed = {line.split()[0] for line in doc.splitlines() if line.startswith("    ") and line[4:5].strip()}
    assert listed == _modules(), (f"control/experiments/__init__.py's map lists {sorted(listed)}, the package has "
                                  f"{sorted(_modules())}")
    flat = ("experiments", "paper", "evaluation", "claims", "grid")
    assert not [n for n in flat if (REPO / "control" / f"{n}.py").exists()]
