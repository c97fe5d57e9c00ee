"""Which torch device a stage computes on: ``--device auto|cpu|cuda`` of `make rl`, `make detector` and
`make eval-real-detector`. ``auto`` takes CUDA when torch sees a GPU, else the CPU. Checkpoints are always
read onto the CPU first (``map_location="cpu"``) and then moved, so a file written on either loads on
either.

On a machine without a GPU, `resolve_device` also silences the one torch message that every compiled update
there would print: torch.utils.cpp_extension's "No CUDA runtime is found, using CUDA_HOME=..." on import
(torch.compile's inductor imports it), which it logs wherever a CUDA toolkit is installed (``nvcc`` on the path,
``CUDA_HOME``) but torch sees no GPU, i.e. on every CPU run of this project's CUDA build of torch."""

from __future__ import annotations

import ctypes
import logging
import os
import platform

import torch

DEVICE_CHOICES = ("auto", "cpu", "cuda")


class DeviceError(ValueError):
    """A device that this machine does not have (``--device cuda`` without a visible GPU)."""


def resolve_device(name: str | torch.device | None = "auto") -> torch.device:
    """The torch.device for ``name`` ('auto', 'cpu', 'cuda' or 'cuda:N'; None means 'auto')."""
    if isinstance(name, torch.device):
        name = str(name)
    name = (name or "auto").strip().lower()
    quiet_no_cuda_runtime_warning()
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if name == "cpu":
        return torch.device("cpu")
    if name == "cuda" or name.startswith("cuda:"):
        if not torch.cuda.is_available():
            raise DeviceError(f"--device {name}: torch sees no CUDA device on this machine; use --device cpu "
                              f"(or auto, which picks CUDA only where there is one)")
        return torch.device(name)
    raise DeviceError(f"--device {name!r}: choose one of {', '.join(DEVICE_CHOICES)} (or cuda:N)")


#: The logger and the message that torch.utils.cpp_extension logs on import where a CUDA toolkit is found but
#: torch sees no CUDA device (torch/utils/cpp_extension.py, ``_find_cuda_home``).
CPP_EXTENSION_LOGGER, NO_CUDA_RUNTIME = "torch.utils.cpp_extension", "No CUDA runtime is found"


class _NoCudaRuntimeFilter(logging.Filter):
    """Drops that one message; every other record of the logger (a failed build, a compiler warning) passes."""

    def filter(self, record: logging.LogRecord) -> bool:
        return not str(record.msg).startswith(NO_CUDA_RUNTIME)


def quiet_no_cuda_runtime_warning() -> bool:
    """Keep torch.utils.cpp_extension from logging "No CUDA runtime is found, using CUDA_HOME=..." in this
    process, where torch sees no CUDA device: on the CPU that message says only that the CUDA toolkit on the
    path goes unused, and torch.compile prints it on every run. Returns whether the filter is in place (False
    where torch sees a GPU: there the message cannot occur and nothing is changed). A filter on the module's
    own logger, which logging keeps from before the module's import (where the message is logged) on; calling
    it again adds nothing."""
    if torch.cuda.is_available():
        return False
    logger = logging.getLogger(CPP_EXTENSION_LOGGER)
    if not any(isinstance(f, _NoCudaRuntimeFilter) for f in logger.filters):
        logger.addFilter(_NoCudaRuntimeFilter())
    return True


#: glibc's mallopt parameters (malloc.h) and the largest mmap threshold it accepts on 64-bit (HEAP_MAX_SIZE / 2)
_M_TRIM_THRESHOLD, _M_MMAP_THRESHOLD, _MMAP_THRESHOLD_MAX = -1, -3, 32 << 20
#: environment variables by which a user sets these themselves (obeyed: nothing is changed then)
MALLOC_ENV = ("MALLOC_MMAP_THRESHOLD_", "MALLOC_TRIM_THRESHOLD_", "MALLOC_TOP_PAD_")


def keep_freed_host_memory() -> bool:
    """Make this process reuse the CPU memory that tensors free instead of handing it back to the OS.

    With glibc's defaults a block over the mmap threshold (128 KiB, raised as blocks are freed, at most
    32 MiB) is a fresh mmap, and free memory at the top of the heap beyond the trim threshold goes back
    to the OS, so every training step page-faults its activations in again (a step of four 16 MiB
    tensors: all 16,384 pages each step; with this, under 1 % after a few steps of warm-up;
    tests/perception/test_devices.py).
    Here: blocks up to 32 MiB come from the heap and freed memory stays in it. Side by side
    (benchmarks/allocator.py) an RL update and a detector training step of the cpu preset run faster
    (docs/experiments.md, "Measured on 2 cores"); acting and detector inference, which allocate little, do not (they do
    not call it). The process keeps its peak memory. The same numbers come out: only where the memory
    comes from changes.

    Returns whether it applied: False off glibc (nothing to do there) and where the user set one of
    ``MALLOC_ENV`` (theirs is kept). Safe to call more than once."""
    if platform.system() != "Linux" or platform.libc_ver()[0] != "glibc" or any(k in os.environ for k in MALLOC_ENV):
        return False
    libc = ctypes.CDLL(None)
    return bool(libc.mallopt(_M_MMAP_THRESHOLD, _MMAP_THRESHOLD_MAX) and libc.mallopt(_M_TRIM_THRESHOLD, 1 << 30))


#: ``--precision``: the dtype the networks compute in during training (`resolve_precision`).
PRECISION_CHOICES = ("auto", "fp32", "bf16")


def native_bf16(device: torch.device) -> bool:
    """Whether ``device`` computes bf16 natively: a CUDA GPU that supports it, or a CPU with AVX-512 BF16 or
    AMX (Linux's /proc/cpuinfo flags ``avx512_bf16``, ``amx_bf16``). Elsewhere bf16 is emulated and slower
    than fp32."""
    if device.type == "cuda":
        return bool(torch.cuda.is_bf16_supported())
    if device.type != "cpu":
        return False
    try:
        flags = open("/proc/cpuinfo").read()
    except OSError:
        return False
    return any(f" {flag}" in flags for flag in ("avx512_bf16", "amx_bf16"))


def resolve_precision(name: str, device: torch.device) -> str:
    """'fp32' or 'bf16' for ``name`` ('auto': bf16 where ``device`` has it natively, else fp32)."""
    name = (name or "auto").strip().lower()
    if name not in PRECISION_CHOICES:
        raise DeviceError(f"precision {name!r}: choose one of {', '.join(PRECISION_CHOICES)}")
    if name == "auto":
        return "bf16" if native_bf16(device) else "fp32"
    return name


def autocast(device: torch.device, precision: str):
    """The context a training forward pass runs in: torch.autocast to bf16 for ``precision='bf16'`` (matrix
    products and convolutions in bf16, reductions and losses as torch's autocast lists them), nothing for
    'fp32'."""
    import contextlib

    if precision == "fp32":
        return contextlib.nullcontext()
    if precision != "bf16":
        raise DeviceError(f"precision {precision!r}: resolve it first (resolve_precision)")
    return torch.autocast(device.type, dtype=torch.bfloat16)
