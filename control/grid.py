"""A grid of (variant, seed) cells, each trained through its curriculum: one after the other in this process
(``engine='local'``) or as Ray tasks (``engine='ray'``) on a local Ray that this module starts
(``ray.init(num_cpus=...)``) or on the cluster that ``RAY_ADDRESS`` names.

Each cell is one call of ``train_cell(variant, seed)`` (`control.paper.run_paper` passes
`control.experiments.train_curriculum` bound to the preset and the artifacts folder), so a cell resumes its
stages from their checkpoints wherever it runs, and writes to the run folders that the evaluation and the
figures read. On a cluster every node needs the project installed (`make setup`) and that folder on storage
that the driver and the nodes share. A Ray task reserves ``cpus_per_cell`` CPUs (and ``gpus_per_cell``
GPUs), so Ray runs as many cells at once as the CPUs allow. A cell that fails with what retrying can mend
(a crashed or killed worker, an OSError such as a full disk or a lost file share) is tried again up to
``retries`` times, resuming from its last checkpoint; a cell that still fails, or fails with what a retry
would repeat (a bad setting, a diverged loss), is named in the GridError raised after every other cell has finished.
"""

from __future__ import annotations

import os
import platform
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Sequence

ENGINES = ("ray", "local")


@dataclass(frozen=True)
class Cell:
    variant: str
    seed: int

    def __str__(self) -> str:
        return f"{self.variant}/seed{self.seed}"


class GridError(RuntimeError):
    """Cells that failed after their retries: ``failed`` maps each to the last error's one-line text."""

    def __init__(self, failed: dict[Cell, str], done: int):
        self.failed = failed
        names = "; ".join(f"{c}: {msg}" for c, msg in failed.items())
        super().__init__(f"{len(failed)} of {len(failed) + done} cells failed ({names}); rerun the same command "
                         f"to retry them from their checkpoints (finished cells are skipped)")


#: what a retry can mend (with Ray also a worker that died: a killed process, a lost node); anything else
#: fails the cell at once: a user's error (ValueError and its kin) or a diverged loss would come back the same
RETRIABLE = (OSError, EOFError, MemoryError)


def machine() -> dict:
    """What a cell's minutes were measured on, read where it ran: the CPU model and its cache as Linux's
    /proc/cpuinfo gives them (VMs of one model name differ 2x in speed, their caches tell them apart), the
    logical CPUs, and the GPU torch sees (None without one)."""
    info = {"cpu": platform.processor() or platform.machine(), "cache": None, "cpus": os.cpu_count(), "gpu": None}
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            key, _, value = line.partition(":")
            if key.strip() == "model name":
                info["cpu"] = value.strip()
            elif key.strip() == "cache size":
                info["cache"] = value.strip()
                break
    except OSError:  # not Linux
        pass
    try:
        import torch

        if torch.cuda.is_available():
            info["gpu"] = torch.cuda.get_device_name(0)
    except ImportError:
        pass
    return info


def makespan(durations: Sequence[float], slots: int) -> float:
    """How long ``durations`` (one per cell) take on ``slots`` cells at once, each cell starting on the first
    free slot, longest first (the schedule a cluster would run given the cells' measured times)."""
    if slots < 1:
        raise ValueError(f"slots must be >= 1, got {slots}")
    free = [0.0] * min(slots, max(len(durations), 1))
    for d in sorted(durations, reverse=True):
        free[free.index(min(free))] += d
    return max(free)


def _one_line(e: BaseException) -> str:
    text = str(e).strip().splitlines()
    return f"{type(e).__name__}: {text[-1][:300] if text else ''}"


def run_cells(cells: Sequence[Cell], train_cell: Callable[[str, int], object], *, engine: str = "ray",
              num_cpus: int | None = None, cpus_per_cell: float = 2, gpus_per_cell: float = 0, retries: int = 2,
              log: Callable[[str], None] = print,
              on_done: Callable[[Cell, dict], None] | None = None) -> dict[Cell, dict]:
    """Train every cell with ``train_cell(variant, seed)``; returns {cell: {"result", "wall_s", "tries"}} of
    the cells that finished, logging each as it lands and handing it to ``on_done(cell, entry)`` there and
    then (in this process, whichever engine ran it: `control.paper.run_paper` exports the cell's results
    with it, so a grid that is stopped keeps what finished). Raises GridError naming the cells that failed."""
    if engine not in ENGINES:
        raise ValueError(f"engine must be one of {ENGINES}, got {engine!r}")
    if retries < 0:
        raise ValueError(f"retries must be >= 0, got {retries}")
    cells = list(dict.fromkeys(cells))
    if engine == "local":
        return _run_local(cells, train_cell, retries, log, on_done)
    return _run_ray(cells, train_cell, num_cpus, cpus_per_cell, gpus_per_cell, retries, log, on_done)


def _run_local(cells, train_cell, retries, log, on_done=None) -> dict[Cell, dict]:
    done, failed = {}, {}
    for i, cell in enumerate(cells):
        t0 = time.time()
        for attempt in range(1, retries + 2):
            try:
                result = train_cell(cell.variant, cell.seed)
            except RETRIABLE as e:
                failed[cell] = _one_line(e)
                log(f"cell {cell}: try {attempt} failed ({failed[cell]})"
                    + ("; retrying from its checkpoint" if attempt <= retries else ""))
                continue
            except Exception as e:  # a user's error: retrying gives the same
                failed[cell] = _one_line(e)
                log(f"cell {cell} failed: {failed[cell]}")
                break
            failed.pop(cell, None)
            done[cell] = {"result": result, "wall_s": round(time.time() - t0, 1), "tries": attempt, "machine": machine()}
            log(f"cell {cell} done in {done[cell]['wall_s'] / 60:.1f} min ({i + 1}/{len(cells)})")
            if on_done is not None:
                on_done(cell, done[cell])
            break
    if failed:
        raise GridError(failed, len(done))
    return done


def _ray_cell(train_cell, variant: str, seed: int) -> tuple[object, float, dict]:
    t0 = time.time()
    return train_cell(variant, seed), time.time() - t0, machine()  # the node's machine, not the driver's


def start_ray(num_cpus: int | None = None, log: Callable[[str], None] = print):
    """Connect to ``RAY_ADDRESS`` where it is set, else start a local Ray with ``num_cpus`` (default all)."""
    try:
        import ray
    except ImportError:
        raise ImportError("the Ray engine needs the ray package (a dependency of this project: `make setup`), "
                          "or run the grid one cell after the other with --engine local") from None
    if ray.is_initialized():
        return ray
    address = os.environ.get("RAY_ADDRESS")
    if address:
        ray.init(address=address, log_to_driver=True)
        log(f"ray: connected to {address}, {ray.cluster_resources().get('CPU', 0):.0f} CPUs")
    else:
        ray.init(num_cpus=num_cpus or os.cpu_count(), include_dashboard=False, log_to_driver=True)
        log(f"ray: local, {ray.cluster_resources().get('CPU', 0):.0f} CPUs")
    return ray


def _run_ray(cells, train_cell, num_cpus, cpus_per_cell, gpus_per_cell, retries, log, on_done=None) -> dict[Cell, dict]:
    ray = start_ray(num_cpus, log)
    total = ray.cluster_resources().get("CPU", 0)
    if cpus_per_cell > total:
        raise ValueError(f"a cell reserves {cpus_per_cell} CPUs but the Ray cluster has {total:.0f}: "
                         f"lower --cpus-per-cell or start Ray with more CPUs")
    task = ray.remote(num_cpus=cpus_per_cell, num_gpus=gpus_per_cell, max_retries=retries,
                      retry_exceptions=list(RETRIABLE))(_ray_cell)
    fn = ray.put(train_cell)
    pending = {task.remote(fn, c.variant, c.seed): c for c in cells}
    log(f"ray: {len(cells)} cells, {cpus_per_cell} CPUs each ({int(total // cpus_per_cell)} at once), "
        f"up to {retries} retries each")
    done, failed = {}, {}
    while pending:
        ready, _ = ray.wait(list(pending), num_returns=1)
        for ref in ready:
            cell = pending.pop(ref)
            try:
                result, wall, where = ray.get(ref)
            except Exception as e:  # RayTaskError wraps the cell's own error; a lost worker is its own error
                cause = getattr(e, "cause", None) or e
                failed[cell] = _one_line(cause)
                log(f"cell {cell} failed: {failed[cell]}")
                continue
            done[cell] = {"result": result, "wall_s": round(wall, 1), "machine": where}
            log(f"cell {cell} done in {wall / 60:.1f} min ({len(done) + len(failed)}/{len(cells)})")
            if on_done is not None:
                on_done(cell, done[cell])
    if failed:
        raise GridError(failed, len(done))
    return done
