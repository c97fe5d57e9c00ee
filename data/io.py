"""The one home of file I/O that every layer shares: atomic writes and how a run describes itself.

Every artifact is written to a temporary file beside its destination and renamed over it, so a kill at
any moment leaves either the old file or the new one, never half of one (docs/design.md, conventions).
"""

from __future__ import annotations

import importlib.metadata
import json
import os
import platform
import subprocess
import tempfile
from pathlib import Path
from typing import Callable

REPO = Path(__file__).resolve().parents[1]


def replace_atomically(path: str | Path, write: Callable[[str], None], keep_previous: str | Path | None = None) -> None:
    """``write(tmp)`` into a temporary file beside ``path`` (hidden, ending in ``.tmp``), then rename it
    over ``path``. Parent folders are created. ``keep_previous``: once the new file is complete, the old
    ``path`` (if any) is first renamed to it, so a later-damaged ``path`` still has its predecessor (a kill
    between the two renames leaves ``keep_previous`` and no ``path``)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix="." + path.name + ".", suffix=".tmp")
    os.close(fd)
    try:
        write(tmp)
        if keep_previous is not None and path.exists():
            os.replace(path, keep_previous)
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.remove(tmp)


def write_bytes(path: str | Path, data: bytes) -> None:
    replace_atomically(path, lambda tmp: Path(tmp).write_bytes(data))


def write_text(path: str | Path, text: str) -> None:
    replace_atomically(path, lambda tmp: Path(tmp).write_text(text))


def write_json(path: str | Path, obj, indent: int | None = 2, **kwargs) -> None:
    write_text(path, json.dumps(obj, indent=indent, **kwargs))


def save_torch(path: str | Path, obj, keep_previous: str | Path | None = None) -> None:
    """``obj`` as a torch file, atomically. Saved through a file object, so the archive inside is named
    'archive' rather than after the temporary file: the same tensors give the same bytes."""
    import torch

    def write(tmp: str) -> None:
        with open(tmp, "wb") as f:
            torch.save(obj, f)

    replace_atomically(path, write, keep_previous)


def link_or_copy(src: str | Path, dst: str | Path) -> None:
    """``dst`` becomes what ``src`` holds now, atomically: a hard link where the file system has them (no
    bytes written; ``src`` must only ever be replaced by rename, as every write here does), else a copy."""
    import shutil

    def write(tmp: str) -> None:
        os.remove(tmp)
        try:
            os.link(src, tmp)
        except OSError:
            shutil.copyfile(src, tmp)

    replace_atomically(dst, write)


def repo_relative(path: str | Path) -> str:
    """``path`` relative to the repository when it lies inside it (what result files record, so that
    they read the same on every machine), also where a folder of the repository is a link to other storage
    (artifacts/ on a scratch disk); otherwise the absolute path."""
    p = Path(os.path.abspath(path))
    for candidate in (p, p.resolve()):
        try:
            return str(candidate.relative_to(REPO))
        except ValueError:
            pass
    return str(p.resolve())


def git_sha() -> str:
    """HEAD's commit, ``-dirty`` when a tracked file outside ``results/`` differs from it (a grid exporting into
    ``results/`` of its own checkout, `make paper --export`, changes no code), ``unknown`` outside a git checkout."""
    try:
        out = subprocess.run(["git", "rev-parse", "HEAD"], cwd=REPO, capture_output=True, text=True, check=True).stdout.strip()
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no", "--", ".", ":(exclude)results"],
                               cwd=REPO, capture_output=True, text=True).stdout.strip()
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
    """Self-description stored with every artifact: git sha (`git_sha`: ``-dirty`` when tracked code differs) and the
    versions of the packages the numbers depend on."""
    return {"git_sha": git_sha(), "versions": versions(), **extra}
