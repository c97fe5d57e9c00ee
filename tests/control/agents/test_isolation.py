import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[3]


def test_agents_import_nothing_from_envs_or_sim():
    code = ("import sys, control.agents; bad = [m for m in sys.modules if m.startswith(('control.envs', 'control.sim', "
            "'mujoco'))]; assert not bad, bad")
    subprocess.run([sys.executable, "-c", code], cwd=REPO, check=True)
