"""`control` is also python-control's import name and `data` is generic: make sure each
top-level package of this project is the one inside this repository."""

import importlib
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]


@pytest.mark.parametrize("name", ["perception", "control", "data", "pipelines"])
def test_top_level_package_resolves_inside_repository(name):
    module = importlib.import_module(name)
    assert Path(module.__file__).resolve().parent == REPO / name


def test_perception_imports_no_mujoco():
    import subprocess
    import sys

    code = "import sys, perception.camera, perception.boxes, perception.detector; assert 'mujoco' not in sys.modules"
    subprocess.run([sys.executable, "-c", code], check=True, cwd=REPO)
