"""Which torch device a stage computes on: ``--device auto|cpu|cuda`` of `make rl`, `make detector` and
`make eval-real-detector`. ``auto`` takes CUDA when torch sees a GPU, else the CPU. Checkpoints are always
read onto the CPU first (``map_location="cpu"``) and then moved, so a file written on either loads on
either."""

from __future__ import annotations

import ctypes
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
    (README, "Measured here"); acting and detector inference, which allocate little, do not (they do
    not call it). The process keeps its peak memory. The same numbers come out: only where the memory
    comes from changes.

    Returns whether it applied: False off glibc (nothing to do there) and where the user set one of
    ``MALLOC_ENV`` (theirs is kept). Safe to call more than once."""
    if platform.system() != "Linux" or platform.libc_ver()[0] != "glibc" or any(k in os.environ for k in MALLOC_ENV):
        return False
    libc = ctypes.CDLL(None)
    return bool(libc.mallopt(_M_MMAP_THRESHOLD, _MMAP_THRESHOLD_MAX) and libc.mallopt(_M_TRIM_THRESHOLD, 1 << 30))
