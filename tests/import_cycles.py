"""What the layout tests share: the project modules a file imports, and the check that the modules of one
package import each other without a cycle. Read with `ast`, nothing is imported."""

import ast
from pathlib import Path


def control_imports(path: Path) -> set[str]:
    """The control.* modules ``path`` imports, at module level or inside functions (``from pkg import name``
    counts as pkg.name too)."""
    found = set()
    for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
        if isinstance(node, ast.Import):
            found.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module:
            found.add(node.module)
            found.update(f"{node.module}.{a.name}" for a in node.names)
    return {m for m in found if m.startswith("control")}


def assert_no_import_cycle(package: Path, dotted: str) -> None:
    """The modules of ``package`` (a folder; ``dotted`` its name, e.g. 'control.agents') import one another
    without a cycle; the error names the cycle."""
    names = {p.stem for p in package.glob("*.py") if p.stem != "__init__"}
    depth = dotted.count(".") + 1
    graph = {n: {m.split(".")[depth] for m in control_imports(package / f"{n}.py")
                 if m.startswith(dotted + ".") and m.split(".")[depth] in names} - {n} for n in names}
    done, stack = set(), []

    def visit(n):
        if n in stack:
            raise AssertionError(f"import cycle in {dotted}: {' -> '.join(stack[stack.index(n):] + [n])}")
        if n in done:
            return
        stack.append(n)
        for m in sorted(graph[n]):
            visit(m)
        stack.pop()
        done.add(n)

    for n in sorted(names):
        visit(n)
