"""--device auto|cpu|cuda: what each name resolves to, and a clear refusal of a device that is not there; no
"No CUDA runtime is found" message from torch on a machine without a GPU; the host allocator setting that
training processes make (`keep_freed_host_memory`)."""

import os
import platform
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from perception.devices import MALLOC_ENV, NO_CUDA_RUNTIME, DeviceError, resolve_device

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


_IMPORT_CPP_EXTENSION = """
import sys
if sys.argv[1] == "resolved":
    from perception.devices import resolve_device
    resolve_device(sys.argv[2])
import torch.utils.cpp_extension  # what torch.compile's inductor imports; the message is logged on this import
"""


@pytest.mark.skipif(torch.cuda.is_available(), reason="torch logs the message only where it sees no CUDA device")
def test_a_process_that_resolved_its_device_without_a_gpu_prints_no_cuda_runtime_message(tmp_path):
    def stderr(*args):
        env = {**os.environ, "CUDA_HOME": str(tmp_path)}  # a CUDA toolkit "installed": torch's condition for the message
        return subprocess.run([sys.executable, "-c", _IMPORT_CPP_EXTENSION, *args], capture_output=True, text=True,
                              check=True, cwd=REPO, env=env).stderr

    assert NO_CUDA_RUNTIME in stderr("plain")  # what every CPU run printed before (the check can see it)
    for device in ("auto", "cpu"):
        err = stderr("resolved", device)
        assert NO_CUDA_RUNTIME not in err, err


def test_the_no_cuda_runtime_filter_drops_only_that_message(tmp_path, caplog):
    import logging

    resolve_device("auto")
    logger = logging.getLogger("torch.utils.cpp_extension")
    with caplog.at_level(logging.WARNING, logger=logger.name):
        logger.warning("No CUDA runtime is found, using CUDA_HOME='%s'", tmp_path)
        logger.warning("Error building extension 'x'")
    if torch.cuda.is_available():  # no filter where there is a GPU: nothing is hidden
        assert len(caplog.records) == 2
    else:
        assert [r.getMessage() for r in caplog.records] == ["Error building extension 'x'"]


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


def test_no_code_moves_tensors_to_cuda_but_through_the_configured_device():
    """The GPU path is the configured device, resolved in perception.devices: no `.cuda()` call and no
    `torch.device("cuda")` / `device="cuda"` literal anywhere else in the library or the entry points, so a run
    given --device cpu never touches a GPU and one given --device cuda puts everything where the device says."""
    import ast

    repo = Path(__file__).resolve().parents[2]
    found = []
    for path in sorted(p for pkg in ("control", "perception", "data", "pipelines") for p in (repo / pkg).rglob("*.py")):
        if path == repo / "perception" / "devices.py":
            continue
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Call):
                f = node.func
                if isinstance(f, ast.Attribute) and f.attr == "cuda":
                    found.append(f"{path.relative_to(repo)}:{node.lineno} .cuda()")
                if isinstance(f, ast.Attribute) and f.attr == "device" and any(
                        isinstance(a, ast.Constant) and str(a.value).startswith("cuda") for a in node.args):
                    found.append(f"{path.relative_to(repo)}:{node.lineno} torch.device('cuda')")
                for kw in node.keywords:
                    if kw.arg == "device" and isinstance(kw.value, ast.Constant) and str(kw.value.value).startswith("cuda"):
                        found.append(f"{path.relative_to(repo)}:{node.lineno} device='cuda'")
    assert found == []


def test_an_agent_builds_every_tensor_on_its_configured_device(monkeypatch):
    """With the device resolved to another one than the CPU (here the meta device, which every machine has, in
    place of a GPU), every parameter and buffer of a DDPG agent and every batch tensor it makes lands there:
    nothing is built on a hard-coded device."""
    import numpy as np

    import control.agents.ddpg as ddpg
    from control.agents import AgentConfig, DDPGAgent, DDPGConfig, ObservationLayout

    monkeypatch.setattr(ddpg, "resolve_device", lambda name: torch.device("meta"))
    agent = DDPGAgent(AgentConfig(architecture="cam-active-abstr"), DDPGConfig(), 7, 2, 4, ObservationLayout(),
                      (64, 64, 3), seed=0, device="cuda")
    nets = [agent.actor, agent.critic, agent.actor_target, agent.critic_target]
    devices_seen = {t.device.type for n in nets for t in (*n.parameters(), *n.buffers())}
    assert devices_seen == {"meta"}
    assert agent._tensor(np.zeros(3)).device.type == "meta"
