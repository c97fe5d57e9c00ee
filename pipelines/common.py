"""What every stage shares: where artifacts go, the presets, progress bars. File I/O and run
descriptions live in `data.io`."""

from __future__ import annotations

import sys
from pathlib import Path

from data.io import REPO

PRESETS = ("smoke", "cpu", "paper")


def artifacts_dir(preset: str) -> Path:
    """Default home of a preset's artifacts: artifacts/<preset>/{dataset,detector,...}."""
    return REPO / "artifacts" / preset


def progress(total: int, desc: str, initial: int = 0, unit: str = "img"):
    """A tqdm bar on a terminal; in a log (stderr not a terminal) one line per 10 % instead of
    thousands of carriage-return updates."""
    from tqdm import tqdm

    if sys.stderr.isatty():
        return tqdm(total=total, initial=initial, desc=desc, unit=unit, dynamic_ncols=True, mininterval=1.0)
    return _LogProgress(total, desc, initial, unit)


class _LogProgress:
    """tqdm's update/close/set_postfix surface, printing a plain line at every 10 % of ``total``."""

    def __init__(self, total: int, desc: str, initial: int, unit: str):
        import time

        self.total, self.desc, self.n, self.unit = max(int(total), 1), desc, int(initial), unit
        self._t0, self._clock, self._postfix = time.monotonic(), time.monotonic, ""
        self._next = (self.n * 10 // self.total + 1) * self.total / 10

    def update(self, k: int = 1) -> None:
        self.n += k
        if self.n >= self._next or self.n >= self.total:
            self._print()
            self._next = (self.n * 10 // self.total + 1) * self.total / 10

    def set_postfix(self, ordered_dict=None, refresh=True, **kwargs) -> None:
        items = dict(ordered_dict or {}, **kwargs)
        self._postfix = ", ".join(f"{k}={v}" for k, v in items.items())

    def _print(self) -> None:
        dt = self._clock() - self._t0
        tail = f" [{self._postfix}]" if self._postfix else ""
        print(f"{self.desc}: {self.n}/{self.total} {self.unit} ({100 * self.n / self.total:.0f} %, {dt:.0f} s){tail}",
              file=sys.stderr, flush=True)

    def close(self) -> None:
        pass

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.close()
