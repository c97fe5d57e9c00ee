"""The experiments package's layout (docs/design.md): its modules import no cycle, the layers below it (agents,
envs, sim, the camera vocabulary) never import it, and its __init__ maps every module. Read with `ast`."""

import ast
from pathlib import Path

from tests.import_cycles import assert_no_import_cycle, control_imports

REPO = Path(__file__).resolve().parents[3]
PACKAGE = REPO / "control" / "experiments"


_imports = control_imports


def _modules() -> set[str]:
    return {p.stem for p in PACKAGE.glob("*.py") if p.stem != "__init__"}


def test_the_experiments_modules_import_no_cycle():
    assert_no_import_cycle(PACKAGE, "control.experiments")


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
