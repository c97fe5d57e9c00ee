"""The shared I/O home: atomic writes keep the old file on failure, result files hold repo-relative paths."""

import json
import re
from pathlib import Path

import pytest

from data import io as io_module
from data.io import REPO, repo_relative, replace_atomically, save_torch, write_bytes, write_json, write_text


def test_a_failing_write_leaves_the_old_file_and_no_temporary(tmp_path):
    target = tmp_path / "a.json"
    write_json(target, {"x": 1})

    def broken(tmp):
        Path(tmp).write_text("{half")
        raise RuntimeError("killed mid-write")

    with pytest.raises(RuntimeError):
        replace_atomically(target, broken)
    assert json.loads(target.read_text()) == {"x": 1}
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.json"]


def test_writers_create_folders_and_round_trip(tmp_path):
    import torch

    write_bytes(tmp_path / "d" / "b.bin", b"\x00\x01")
    write_text(tmp_path / "d" / "t.txt", "hello")
    save_torch(tmp_path / "e" / "w.pt", {"w": torch.arange(3)})
    assert (tmp_path / "d" / "b.bin").read_bytes() == b"\x00\x01"
    assert (tmp_path / "d" / "t.txt").read_text() == "hello"
    assert torch.load(tmp_path / "e" / "w.pt", weights_only=True)["w"].tolist() == [0, 1, 2]


def test_saving_the_same_tensors_twice_gives_the_same_bytes(tmp_path):
    """A saved checkpoint or policy holds no trace of its temporary name, so a policy exported again from the same
    weights is the same file (git sees no change in results/)."""
    import torch

    obj = {"w": torch.arange(6.0).reshape(2, 3), "epoch": 3}
    save_torch(tmp_path / "a.pt", obj)
    save_torch(tmp_path / "b" / "policy.pt", obj)
    save_torch(tmp_path / "a.pt", obj, keep_previous=tmp_path / "a.prev.pt")
    assert (tmp_path / "a.pt").read_bytes() == (tmp_path / "b" / "policy.pt").read_bytes()
    assert (tmp_path / "a.pt").read_bytes() == (tmp_path / "a.prev.pt").read_bytes()
    assert torch.equal(torch.load(tmp_path / "b" / "policy.pt", weights_only=True)["w"], obj["w"])


def test_repo_relative_paths():
    assert repo_relative(REPO / "artifacts" / "cpu" / "detector" / "last.pt") == "artifacts/cpu/detector/last.pt"
    assert repo_relative("/definitely/elsewhere/x.pt") == "/definitely/elsewhere/x.pt"


def test_a_repo_folder_linked_to_other_storage_is_still_recorded_relative_to_the_repo(tmp_path, monkeypatch):
    repo, scratch = tmp_path / "repo", tmp_path / "scratch"
    (scratch / "cpu" / "rl").mkdir(parents=True)
    repo.mkdir()
    (repo / "artifacts").symlink_to(scratch)  # artifacts/ on a bigger disk
    monkeypatch.setattr(io_module, "REPO", repo.resolve())
    assert io_module.repo_relative(repo / "artifacts" / "cpu" / "rl") == "artifacts/cpu/rl"


def test_committed_results_hold_no_absolute_paths_of_the_machine_that_made_them():
    offenders = []
    for path in (REPO / "results").rglob("*"):
        if path.suffix in (".json", ".md", ".csv", ".txt") and path.is_file():
            if re.search(r'"/(work|home|tmp|root|Users)/', path.read_text(errors="replace")):
                offenders.append(str(path.relative_to(REPO)))
    assert not offenders, f"absolute paths in {offenders}; write them with data.io.repo_relative"


def test_progress_in_a_log_prints_one_line_per_tenth(capsys, monkeypatch):
    import sys

    from pipelines.common import progress

    monkeypatch.setattr(sys.stderr, "isatty", lambda: False, raising=False)
    with progress(100, "rendering") as bar:
        for _ in range(100):
            bar.update(1)
    lines = [ln for ln in capsys.readouterr().err.splitlines() if ln.strip()]
    assert len(lines) == 10, lines
    assert lines[-1].startswith("rendering: 100/100 img (100 %")
    assert "\r" not in "".join(lines)


def test_keep_previous_holds_the_replaced_file_and_a_failed_write_touches_neither(tmp_path):
    target, prev = tmp_path / "last.txt", tmp_path / "last.prev.txt"
    write_text(target, "one")
    replace_atomically(target, lambda tmp: Path(tmp).write_text("two"), keep_previous=prev)
    assert (target.read_text(), prev.read_text()) == ("two", "one")

    def broken(tmp):
        raise RuntimeError("killed mid-write")

    with pytest.raises(RuntimeError):
        replace_atomically(target, broken, keep_previous=prev)
    assert (target.read_text(), prev.read_text()) == ("two", "one")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["last.prev.txt", "last.txt"]


def test_the_commit_is_dirty_when_code_differs_and_not_when_only_results_do(tmp_path, monkeypatch):
    """A grid exporting into results/ of its own checkout still names the clean commit that trains it."""
    import subprocess

    from data import io

    def git(*args):
        subprocess.run(["git", "-c", "user.name=t", "-c", "user.email=t@t", *args], cwd=tmp_path, check=True,
                       capture_output=True)

    (tmp_path / "results").mkdir()
    (tmp_path / "results" / "table1.md").write_text("a\n")
    (tmp_path / "code.py").write_text("x = 1\n")
    git("init", "-q")
    git("add", ".")
    git("commit", "-qm", "first")
    monkeypatch.setattr(io, "REPO", tmp_path)
    head = subprocess.run(["git", "rev-parse", "HEAD"], cwd=tmp_path, capture_output=True, text=True).stdout.strip()
    assert io.git_sha() == head
    (tmp_path / "results" / "table1.md").write_text("b\n")
    assert io.git_sha() == head
    (tmp_path / "code.py").write_text("x = 2\n")
    assert io.git_sha() == head + "-dirty"
