import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[3]


def test_agents_import_nothing_from_envs_or_sim():
    code = ("import sys, control.agents; bad = [m for m in sys.modules if m.startswith(('control.envs', 'control.sim', "
            "'mujoco'))]; assert not bad, bad")
    subprocess.run([sys.executable, "-c", code], cwd=REPO, check=True)


def _imports(path: Path) -> set[str]:
    """The project modules ``path`` imports, at module level or inside functions (read with ast)."""
    import ast

    found = set()
    for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
        if isinstance(node, ast.Import):
            found.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module:
            found.add(node.module)
            found.update(f"{node.module}.{a.name}" for a in node.names)
    return {m for m in found if m.startswith("control")}


def test_config_and_networks_do_not_import_each_other_and_the_architectures_are_plain_data():
    agents = REPO / "control" / "agents"
    config, networks, architectures = (_imports(agents / f"{m}.py") for m in ("config", "networks", "architectures"))
    assert not {m for m in config if m.startswith("control.agents.networks")}, config
    assert not {m for m in config if m.startswith(("control.agents.ddpg", "control.agents.train"))}, config
    assert not {m for m in architectures if m.startswith("control.agents")}, architectures
    assert {"control.agents.config", "control.agents.architectures"} <= networks
    # the camera vocabulary is a leaf that envs and agents share
    assert not _imports(REPO / "control" / "camera.py")


def test_the_agents_modules_import_no_cycle():
    agents = REPO / "control" / "agents"
    names = {p.stem for p in agents.glob("*.py") if p.stem != "__init__"}
    graph = {n: {m.split(".")[2] for m in _imports(agents / f"{n}.py")
                 if m.startswith("control.agents.") and m.split(".")[2] in names} - {n} for n in names}
    done, stack = set(), []

    def visit(n):
        if n in stack:
            raise AssertionError(f"import cycle in control.agents: {' -> '.join(stack[stack.index(n):] + [n])}")
        if n in done:
            return
        stack.append(n)
        for m in sorted(graph[n]):
            visit(m)
        stack.pop()
        done.add(n)

    for n in sorted(names):
        visit(n)
