"""Which torch device a stage computes on: ``--device auto|cpu|cuda`` of `make rl`, `make detector` and
`make eval-real-detector`. ``auto`` takes CUDA when torch sees a GPU, else the CPU. Checkpoints are always
read onto the CPU first (``map_location="cpu"``) and then moved, so a file written on either loads on
either."""

from __future__ import annotations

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
