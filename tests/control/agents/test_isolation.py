import subprocess
import sys
from pathlib import Path

from tests.import_cycles import assert_no_import_cycle, control_imports

REPO = Path(__file__).resolve().parents[3]


def test_agents_import_nothing_from_envs_or_sim():
    code = ("import sys, control.agents; bad = [m for m in sys.modules if m.startswith(('control.envs', 'control.sim', "
            "'mujoco'))]; assert not bad, bad")
    subprocess.run([sys.executable, "-c", code], cwd=REPO, check=True)


_imports = control_imports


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
    assert_no_import_cycle(REPO / "control" / "agents", "control.agents")
