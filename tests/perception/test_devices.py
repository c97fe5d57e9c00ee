"""--device auto|cpu|cuda: what each name resolves to, and a clear refusal of a device that is not there; the host
allocator setting that training processes make (`keep_freed_host_memory`)."""

import os
import platform
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from perception.devices import MALLOC_ENV, DeviceError, resolve_device

REPO = Path(__file__).resolve().parents[2]


def test_auto_takes_cuda_only_where_torch_sees_it(monkeypatch):
    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)
    assert resolve_device("auto") == torch.device("cpu") and resolve_device(None) == torch.device("cpu")
    monkeypatch.setattr(torch.cuda, "is_available", lambda: True)
    assert resolve_device("auto") == torch.device("cuda")
    assert resolve_device("cpu") == torch.device("cpu")


def test_cuda_without_a_gpu_is_refused_with_the_fix(monkeypatch):
    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)
    with pytest.raises(DeviceError, match="--device cpu"):
        resolve_device("cuda")
    with pytest.raises(DeviceError, match="choose one of auto, cpu, cuda"):
        resolve_device("tpu")


_FAULTS = """
import resource, sys, torch
from perception.devices import keep_freed_host_memory
applied = keep_freed_host_memory() if sys.argv[1] == "keep" else None

def step(k):  # a training step's pattern: several activations alive at once, all freed at its end
    tensors = [torch.empty((4 << 20) + k * (16 << 10)).fill_(1.0) for _ in range(4)]  # 4 x 16 MiB + k x 64 KiB, touched
    del tensors

faults = []
for k in range(10):  # each step's tensors a little larger than the last one's (above glibc's dynamic threshold)
    before = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
    step(k)
    faults.append(resource.getrusage(resource.RUSAGE_SELF).ru_minflt - before)
print(applied, sum(faults[5:]))  # after a warm-up
"""


@pytest.mark.skipif(platform.system() != "Linux" or platform.libc_ver()[0] != "glibc", reason="glibc's allocator")
def test_kept_memory_serves_the_next_steps_activations_without_page_faults():
    def run(mode, **env):
        proc = subprocess.run([sys.executable, "-c", _FAULTS, mode], capture_output=True, text=True, check=True,
                              cwd=REPO, env={**{k: v for k, v in os.environ.items() if k not in MALLOC_ENV}, **env})
        applied, faults = proc.stdout.split()
        return applied, int(faults)

    pages = 5 * 4 * (16 << 20) // 4096  # the five steps counted
    applied, kept = run("keep")
    assert applied == "True"
    assert kept < 0.01 * pages, f"{kept} page faults in 5 steps that reuse {pages} pages of freed memory"
    _, default = run("default")
    assert default > 0.9 * pages  # glibc's defaults fault them in again every step (why this exists)
    applied, _ = run("keep", MALLOC_TRIM_THRESHOLD_="131072")
    assert applied == "False"  # a user's own malloc settings are kept
