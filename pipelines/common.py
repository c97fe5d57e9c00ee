"""What every stage shares: where artifacts go, how a run describes itself, progress bars."""

from __future__ import annotations

import importlib.metadata
import platform
import subprocess
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
PRESETS = ("smoke", "cpu", "paper")


def artifacts_dir(preset: str) -> Path:
    """Default home of a preset's artifacts: artifacts/<preset>/{dataset,detector,...}."""
    return REPO / "artifacts" / preset


def git_sha() -> str:
    try:
        out = subprocess.run(["git", "rev-parse", "HEAD"], cwd=REPO, capture_output=True, text=True, check=True).stdout.strip()
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], cwd=REPO, capture_output=True,
                               text=True).stdout.strip()
        return out + ("-dirty" if dirty else "")
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


def versions() -> dict:
    out = {"python": platform.python_version()}
    for pkg in ("numpy", "mujoco", "gymnasium", "gymnasium-robotics", "torch", "torchvision", "pycocotools", "opencv-python-headless"):
        try:
            out[pkg] = importlib.metadata.version(pkg)
        except importlib.metadata.PackageNotFoundError:
            pass
    return out


def run_info(**extra) -> dict:
    """Self-description stored with every artifact (docs/design.md, convention 10)."""
    return {"git_sha": git_sha(), "versions": versions(), **extra}


def progress(total: int, desc: str, initial: int = 0):
    from tqdm import tqdm

    return tqdm(total=total, initial=initial, desc=desc, unit="img", dynamic_ncols=True, mininterval=1.0)
