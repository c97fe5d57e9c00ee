"""The HER replay on disk as chunk files, so that a checkpoint writes only what changed since the last one.

    RUN_DIR/replay/chunk_e<EPOCH>_s<START>-<STOP>.pt

A chunk holds ring-buffer slots START..STOP-1 of every slot-indexed array of the replay (observations,
goals, actions, lengths, info fields, images, privileged states) as torch tensors, written atomically
(``data.io.save_torch``) by the checkpoint of epoch EPOCH. A checkpoint writes one chunk for the slots
filled since the previous checkpoint (two when the ring buffer wraps in between); a slot range written
again later supersedes that part of the older chunk.

The index says which chunks make up the replay, in the order they were written, the part of each that
no later chunk has overwritten (its live slot ranges), and the replay's counters (episodes stored,
ring-buffer position, episodes added ever). It is a dict of plain numbers and names stored inside
checkpoint.pt itself (key ``replay_index``), so that a checkpoint and the replay that goes with it are
one atomic write: the chunks are written first, then the checkpoint that names them. A kill in between
leaves chunk files no checkpoint names; they are never loaded and the next checkpoint deletes them.
checkpoint.prev.pt keeps its own index, and the chunks it names stay on disk as long as it does.

Loading fills a fresh replay from the live ranges of the listed chunks, so the arrays come back exactly
(slots no chunk covers are the zeros of an unfilled replay, as in the run that saved them).
"""

from __future__ import annotations

import copy
import re
from pathlib import Path

import numpy as np
import torch

from control.agents.replay import EpisodeReplay
from data.io import save_torch

FORMAT = 1
FULL_BLOCK = 256
"""Episodes per chunk when the whole replay is written at once (first checkpoint after resuming from an
old-style replay.pt or from an unreadable replay): blocks, so that the ring buffer retires them one by one."""

CHUNK = re.compile(r"chunk_e\d+_s\d+-\d+\.pt")


class ReplayStoreError(ValueError):
    """A replay index or chunk that does not fit the replay it should load into."""


def chunk_name(epoch: int, start: int, stop: int) -> str:
    return f"chunk_e{epoch:05d}_s{start:07d}-{stop:07d}.pt"


def _subtract(ranges: list[list[int]], a: int, b: int) -> list[list[int]]:
    """``ranges`` (disjoint [lo, hi) slot ranges) without [a, b)."""
    out = []
    for lo, hi in ranges:
        if hi <= a or lo >= b:
            out.append([lo, hi])
            continue
        if lo < a:
            out.append([lo, a])
        if hi > b:
            out.append([b, hi])
    return out


def _changed_ranges(replay: EpisodeReplay, base: dict | None) -> tuple[list[tuple[int, int]], list[dict]]:
    """The slot ranges to write and the chunks of ``base`` they are laid over: the slots filled since the
    checkpoint whose index is ``base``, or all stored slots (in blocks) when there is no usable base."""
    E = replay.capacity
    n_eps, nxt, total = replay.counters
    new = None if base is None else total - int(base["counters"][2])
    if base is None or base.get("format") != FORMAT or base.get("capacity") != E or not 0 <= new <= E:
        return [(a, min(a + FULL_BLOCK, n_eps)) for a in range(0, n_eps, FULL_BLOCK)], []
    start = (nxt - new) % E
    ranges = [(start, start + new)] if start + new <= E else [(start, E), (0, nxt)]
    return [(a, b) for a, b in ranges if b > a], copy.deepcopy(base["chunks"])


def save_increment(folder: Path, replay: EpisodeReplay, epoch: int, base: dict | None) -> dict:
    """Write the chunks of the slots changed since the checkpoint whose replay index is ``base`` (None:
    the whole replay) and return the index of the replay as it is now."""
    folder = Path(folder)
    ranges, chunks = _changed_ranges(replay, base)
    arrays = replay.slot_arrays()
    for a, b in ranges:
        name = chunk_name(epoch, a, b)
        save_torch(folder / name, {"format": FORMAT, "start": a, "stop": b,
                                   "arrays": {k: torch.from_numpy(v[a:b].copy()) for k, v in arrays.items()}})
        for c in chunks:
            c["live"] = _subtract(c["live"], a, b)
        chunks = [c for c in chunks if c["live"]]  # wholly overwritten: no longer part of the replay
        chunks.append({"file": name, "start": a, "stop": b, "live": [[a, b]]})
    return {"format": FORMAT, "capacity": replay.capacity, "counters": list(replay.counters), "chunks": chunks}


def load(folder: Path, replay: EpisodeReplay, index: dict) -> None:
    """Fill ``replay`` from the chunks ``index`` names. Raises ReplayStoreError (one line) when a chunk is
    missing, unreadable or of another shape; ``replay`` is then partly filled and the caller clears it."""
    folder = Path(folder)
    if not isinstance(index, dict) or index.get("format") != FORMAT:
        raise ReplayStoreError("replay index of an unknown format")
    E = replay.capacity
    if index["capacity"] != E:
        raise ReplayStoreError(f"replay index of capacity {index['capacity']} episodes, expected {E}: "
                               "saved by another configuration")
    replay.clear()
    arrays = replay.slot_arrays()
    covered = np.zeros(E, bool)
    for c in index["chunks"]:
        path = folder / c["file"]
        try:
            d = torch.load(path, map_location="cpu", weights_only=True)
        except Exception as e:  # missing, truncated, garbage: unpickling raises many kinds
            raise ReplayStoreError(f"replay chunk {path} is unreadable ({type(e).__name__})") from e
        a, b = c["start"], c["stop"]
        if not isinstance(d, dict) or d.get("start") != a or d.get("stop") != b or set(d.get("arrays", ())) != set(arrays):
            raise ReplayStoreError(f"replay chunk {path} does not hold slots {a}..{b - 1} of this replay's arrays")
        for k, dst in arrays.items():
            src = d["arrays"][k]
            if tuple(src.shape) != (b - a, *dst.shape[1:]):
                raise ReplayStoreError(f"replay chunk {path} has {k} of shape {tuple(src.shape)}, expected {(b - a, *dst.shape[1:])}")
            src = src.numpy()
            for lo, hi in c["live"]:
                dst[lo:hi] = src[lo - a:hi - a]
        for lo, hi in c["live"]:
            covered[lo:hi] = True
    n_eps, nxt, total = (int(x) for x in index["counters"])
    if not (0 <= n_eps <= E and 0 <= nxt < E and covered[:n_eps].all()):
        raise ReplayStoreError(f"replay index leaves stored slots of {n_eps} episodes without a chunk")
    replay.n_episodes, replay.next, replay.total_episodes = n_eps, nxt, total


def collect_garbage(folder: Path, keep: list[dict | None]) -> None:
    """Delete the chunk files none of the indexes in ``keep`` names (superseded ones, and those a killed
    checkpoint wrote but never named), and temporary files a killed write left."""
    folder = Path(folder)
    if not folder.is_dir():
        return
    names = {c["file"] for index in keep if index for c in index["chunks"]}
    for p in folder.iterdir():
        if (CHUNK.fullmatch(p.name) and p.name not in names) or (p.name.startswith(".chunk_") and p.name.endswith(".tmp")):
            p.unlink(missing_ok=True)
