"""Pipelines are wiring: each module under pipelines/ parses a command line, resolves paths and prints,
calling library code (control, perception, data) and the shared pipelines.common, never another
pipeline's internals; and the library never imports a pipeline. Read with `ast`, nothing is imported."""

import ast
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]
PROJECT = ("control", "perception", "data", "pipelines", "benchmarks", "scripts", "tests")
LIBRARY = ("control", "perception", "data")
SHARED = ("pipelines.common",)

#: (importer, imported) -> why it is still allowed. Each entry must still be needed (see
#: test_every_exemption_is_still_needed), so remove it with the code that needed it.
EXEMPTIONS: dict[tuple[str, str], str] = {}


def module_name(path: Path) -> str:
    rel = path.relative_to(REPO).with_suffix("")
    parts = rel.parts[:-1] if rel.name == "__init__" else rel.parts
    return ".".join(parts)


def imported_modules(path: Path, importer: str | None = None) -> set[str]:
    """Every project module ``path`` (the module ``importer``, default its name in the repository) imports,
    at module level or inside functions. ``from pkg import name`` counts as pkg.name where that is a
    module of the repository, else as pkg."""
    importer = importer or module_name(path)
    package = importer if path.name == "__init__.py" else importer.rpartition(".")[0]
    found = set()
    for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
        if isinstance(node, ast.Import):
            found.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:  # relative: from . import x, from .x import y
                base = package.split(".")[: len(package.split(".")) - node.level + 1]
                mod = ".".join(base + ([node.module] if node.module else []))
            else:
                mod = node.module
            for alias in node.names:
                sub = f"{mod}.{alias.name}"
                as_file = REPO / Path(*sub.split("."))
                found.add(sub if as_file.with_suffix(".py").exists() or (as_file / "__init__.py").exists() else mod)
    return {m for m in found if m.split(".")[0] in PROJECT}


def pipeline_violations(modules: dict[str, Path] | None = None) -> dict[tuple[str, str], int]:
    """(pipeline module, project module it may not import) for every offending import of ``modules``
    (name -> file; default every module under pipelines/)."""
    if modules is None:
        modules = {module_name(p): p for p in sorted((REPO / "pipelines").rglob("*.py"))}
    out = {}
    for importer, path in modules.items():
        for mod in imported_modules(path, importer):
            allowed = mod.split(".")[0] in LIBRARY or mod in SHARED or mod == "pipelines" or mod == importer
            if not allowed:
                out[(importer, mod)] = out.get((importer, mod), 0) + 1
    return out


def test_pipelines_import_only_library_modules_and_pipelines_common():
    offending = {edge for edge in pipeline_violations() if edge not in EXEMPTIONS}
    assert not offending, (
        "a pipeline imports another pipeline (move what it needs into control/, perception/ or data/, or into "
        f"pipelines.common if it is command-line plumbing): {sorted(offending)}")


def test_every_exemption_is_still_needed():
    stale = set(EXEMPTIONS) - set(pipeline_violations())
    assert not stale, f"these imports are gone: remove their exemptions from EXEMPTIONS: {sorted(stale)}"


@pytest.mark.parametrize("package", LIBRARY)
def test_the_library_never_imports_a_pipeline(package):
    bad = sorted((module_name(p), m) for p in (REPO / package).rglob("*.py") for m in imported_modules(p)
                 if m.split(".")[0] in ("pipelines", "benchmarks", "scripts", "tests"))
    assert not bad, bad


def test_the_check_sees_imports_inside_functions_and_from_package_imports(tmp_path):
    """The parser itself: `from pipelines import rl` inside a function, `import pipelines.dataset`,
    `from pipelines.paper import x` and `from . import eval_real_detector` are found; `from pipelines
    import common`, `from pipelines.common import x` and library imports are fine."""
    probe = tmp_path / "probe.py"
    probe.write_text("import json\nfrom control.experiments.variants import VARIANTS\nfrom pipelines.common import PRESETS\n"
                     "import pipelines.dataset\nfrom . import eval_real_detector\n"
                     "def f():\n    from pipelines import rl, common\n    from pipelines.paper import GRID\n")
    found = pipeline_violations({"pipelines.probe": probe})
    assert set(found) == {("pipelines.probe", m) for m in
                          ("pipelines.rl", "pipelines.paper", "pipelines.dataset", "pipelines.eval_real_detector")}


def test_perception_imports_nothing_of_control_and_of_data_only_data_io():
    """docs/design.md: perception sees, so it never imports control/; every file write goes through data.io."""
    bad = sorted((module_name(p), m) for p in (REPO / "perception").rglob("*.py") for m in imported_modules(p)
                 if m.split(".")[0] == "control" or (m.split(".")[0] == "data" and m != "data.io"))
    assert not bad, bad
