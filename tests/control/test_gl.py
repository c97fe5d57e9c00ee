import os
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]


def _run(code, **env):
    base = {k: v for k, v in os.environ.items() if k not in ("MUJOCO_GL", "PYOPENGL_PLATFORM")}
    return subprocess.run([sys.executable, "-c", code], cwd=REPO, env={**base, **env}, capture_output=True, text=True)


def test_backend_is_chosen_automatically_when_the_world_is_first_used():
    out = _run("import os\nfrom control.sim import PushWorld\nprint(os.environ['MUJOCO_GL'])")
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() in ("egl", "osmesa")


def test_user_choice_of_backend_is_obeyed():
    out = _run("import os\nfrom control.sim import PushWorld\nprint(os.environ['MUJOCO_GL'])", MUJOCO_GL="osmesa")
    assert out.stdout.strip() == "osmesa"


def test_importing_the_packages_starts_no_probe_and_no_mujoco():
    """`import control.sim` / `control.envs` / `control.agents` / the experiments package (its paper and
    compare modules import all the others) start no GL probe subprocess (a process that imports mujoco): the
    backend is chosen when a world is first built."""
    code = (
        "import os, subprocess, sys\n"
        "calls = []\n"
        "real = subprocess.Popen.__init__\n"
        "def spy(self, *a, **k):\n    args = a[0] if a else k.get('args')\n"
        "    if 'mujoco' in ' '.join(map(str, args)):\n        calls.append(args)\n"
        "    return real(self, *a, **k)\n"
        "subprocess.Popen.__init__ = spy\n"
        "import control.sim, control.envs, control.agents, control.experiments.paper, control.experiments.compare\n"
        "print(len(calls), 'mujoco' in sys.modules, os.environ.get('MUJOCO_GL'))\n"
    )
    out = _run(code)
    assert out.returncode == 0, out.stderr
    assert out.stdout.split() == ["0", "False", "None"], out.stdout


def test_no_working_backend_gives_the_install_hint():
    # load gl.py on its own: importing control.sim would already have chosen a backend
    code = (
        "import importlib.util\n"
        "spec = importlib.util.spec_from_file_location('gl', 'control/sim/gl.py')\n"
        "g = importlib.util.module_from_spec(spec); spec.loader.exec_module(g)\n"
        "g.CANDIDATES = ('nosuchgl',)\n"
        "try:\n    g.select_backend()\nexcept g.RenderingUnavailableError as e:\n    print(e)\n"
    )
    out = _run(code)
    assert "No headless OpenGL backend works" in out.stdout
    assert "apt-get install -y" in out.stdout and "libegl1" in out.stdout
