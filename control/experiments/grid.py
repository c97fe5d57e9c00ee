"""A grid of (variant, seed) cells, each trained through its curriculum: one after the other in this process
(``engine='local'``) or as Ray tasks (``engine='ray'``) on a local Ray that this module starts
(``ray.init(num_cpus=...)``) or on the cluster that ``RAY_ADDRESS`` names; and the grid's record of what its
cells cost (grid.json, `record_cell`) with the hours it would take on N cores (`grid_time_markdown`).

Each cell is one call of ``train_cell(variant, seed)`` (`control.experiments.paper.run_paper` passes its
`train_cell`, `train_curriculum` bound to the preset and the artifacts folder), so a cell resumes its stages from
their checkpoints wherever it runs, and writes to the run folders that the evaluation and the figures read. On a cluster every node needs the project installed (`make setup`) and that folder on storage
that the driver and the nodes share. A Ray task reserves ``cpus_per_cell`` CPUs (and ``gpus_per_cell``
GPUs), so Ray runs as many cells at once as the CPUs allow. A cell that fails with what retrying can mend
(a crashed or killed worker, an OSError such as a full disk or a lost file share) is tried again up to
``retries`` times, resuming from its last checkpoint; a cell that still fails, or fails with what a retry
would repeat (a bad setting, a diverged loss), is named in the GridError raised after every other cell has finished.
"""

from __future__ import annotations

import json
import os
import platform
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Sequence

from data.io import write_json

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


#: the vector extensions `machine` records (Linux's /proc/cpuinfo flags), widest first, with the name the grid-time
#: table gives the widest one a machine has: it decides which kernels torch runs
#: and whether ``precision=auto`` trains in bf16 (AVX-512 BF16, AMX) or fp32, so two VMs of one model name and cache
#: but another extension are other machines there
SIMD_NAMES = (("amx_bf16", "AMX"), ("avx512_bf16", "AVX-512 BF16"), ("avx512f", "AVX-512"), ("avx2", "AVX2"))


def machine() -> dict:
    """What a cell's minutes were measured on, read where it ran: the CPU model and its cache as Linux's
    /proc/cpuinfo gives them (VMs of one model name differ 2x in speed, their caches tell them apart), the
    logical CPUs, the vector extensions that change the kernels torch runs (AVX-512, its BF16, AMX; None where
    unknown), and the GPU torch sees (None without one)."""
    info = {"cpu": platform.processor() or platform.machine(), "cache": None, "cpus": os.cpu_count(), "gpu": None,
            "simd": None}
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            key, _, value = line.partition(":")
            if key.strip() == "model name":
                info["cpu"] = value.strip()
            elif key.strip() == "cache size":
                info["cache"] = value.strip()
            elif key.strip() == "flags":
                flags = set(value.split())
                info["simd"] = [f for f, _ in reversed(SIMD_NAMES) if f in flags]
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
    then (in this process, whichever engine ran it: `control.experiments.paper.run_paper` exports the cell's results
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


def cell_key(entry: dict) -> tuple[str, str, int]:
    """A grid.json entry's cell: variant, tag (`make rl ARGS='--tag T'`; an entry without one is untagged) and seed,
    so that a study's tagged run of a variant and seed keeps its own entry beside the untagged one's."""
    return entry["variant"], entry.get("tag", ""), entry["seed"]


def merge_cells(grid_json: Path, new: list[dict], replace: bool = True) -> None:
    """``grid_json``'s record with the cell entries ``new``, sorted by (variant, tag, seed): an entry of a cell
    (`cell_key`) the record has replaces it (``replace``) or is dropped."""
    record = json.loads(grid_json.read_text()) if grid_json.exists() else {"cells": []}
    have, incoming = {cell_key(c) for c in record.get("cells", [])}, {cell_key(c) for c in new}
    kept = [c for c in record.get("cells", []) if not (replace and cell_key(c) in incoming)]
    added = [c for c in new if replace or cell_key(c) not in have]
    if added:
        record["cells"] = sorted(kept + added, key=cell_key)
        write_json(grid_json, record)


def record_cell(grid_json: Path, cell: Cell, entry: dict, engine: str, cpus_per_cell: float, tag: str = "") -> None:
    """Add (or replace) one finished cell's times in ``grid_json``, so the record grows cell by cell and a
    grid resumed in another run keeps the cells of the earlier ones. ``wall_s``: this run's time on the cell
    (near 0 where its stages had finished before); ``stages_wall_s``: its stages' own clocks, which carry
    over resumes, i.e. what the cell cost in all (less the stages it took from another variant). A cell whose
    stages were all put back from an export or had finished before this run (none trained here) keeps the entry
    the record has, with the time and date of the run that trained it; it is added only where the record lacks it."""
    # train_cell's stage summaries; a stage another variant trained (export.borrow_stages) is that variant's time
    stages_wall = round(sum(st["wall_s"] for st in entry["result"] if "trained_by" not in st), 1)
    put_back = bool(entry["result"]) and all(st.get("restored") or st.get("finished_before") for st in entry["result"])
    merge_cells(Path(grid_json), replace=not put_back, new=[{
        "variant": cell.variant, **({"tag": tag} if tag else {}), "seed": cell.seed, "wall_s": entry["wall_s"],
        "stages_wall_s": stages_wall,
        "engine": engine, "cpus_per_cell": cpus_per_cell, "finished": time.strftime("%Y-%m-%dT%H:%M:%S"),
        "machine": entry.get("machine"), "stages": entry["result"]}])


def _machine_name(m: dict | None) -> str:
    if not m:
        return "not recorded (an entry from before grid.json named machines)"
    simd = next((name for flag, name in SIMD_NAMES if flag in (m.get("simd") or ())), None)
    return ", ".join([m["cpu"]] + ([f"cache {m['cache']}"] if m.get("cache") else []) + ([simd] if simd else [])
                     + [f"{m['cpus']} CPUs"] + ([m["gpu"]] if m.get("gpu") else []))


def grid_time_markdown(record: dict, cpus_per_cell: float = 2, cores: Sequence[int] = (2, 8, 16, 32, 64)) -> str:
    """What the grid of ``record`` (grid.json) cost, from its cells' measured training times: the cell-hours
    on each machine they ran on, one cell at a time (the time on a 2-core machine), and the hours it would take
    on N cores with ``cpus_per_cell`` CPUs per cell (`makespan`: N // cpus_per_cell cells at once,
    longest first). On N cores a cell that takes its first stages from another variant
    (`control.experiments.export.borrow_stages`) may start beside its lender and train them itself, so there it
    counts them; one at a time it does not. The real-detector evaluation after training is not in grid.json and
    not counted."""
    cells = record.get("cells", [])
    if not cells:
        return "# What the grid cost\n\nNo cell recorded yet.\n"
    own = [c["stages_wall_s"] for c in cells]
    alone = [sum(st["wall_s"] for st in c["stages"]) for c in cells]  # with the stages it borrowed
    by_machine: dict[str, list[dict]] = {}
    for c in cells:
        by_machine.setdefault(_machine_name(c.get("machine")), []).append(c)
    lines = ["# What the grid cost", "",
             f"{len(cells)} cells of grid.json, their stages' own clocks (training only; the real-detector evaluation "
             f"is not counted). Made by `control.experiments.grid.grid_time_markdown`.", "",
             "| machine | cells | training hours |", "|---|---|---|"]
    for name, group in sorted(by_machine.items()):
        lines.append(f"| {name} | {len(group)} | {sum(c['stages_wall_s'] for c in group) / 3600:.1f} |")
    lines += [f"| all | {len(cells)} | {sum(own) / 3600:.1f} |", "",
              f"On N cores, {cpus_per_cell:g} CPUs per cell, longest cell first, each cell at its measured time "
              f"(on whichever machine above measured it), a cell that borrows stages training them itself:", "",
              "| cores | cells at once | hours |", "|---|---|---|"]
    for n in cores:
        slots = max(int(n // cpus_per_cell), 1)
        hours = (sum(own) if slots == 1 else makespan(alone, slots)) / 3600
        lines.append(f"| {n} | {slots} | {hours:.1f} |")
    return "\n".join(lines) + "\n"

