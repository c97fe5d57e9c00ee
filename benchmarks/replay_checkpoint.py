"""Seconds and bytes written per checkpoint for the HER replay: the old scheme (the whole replay in one
replay.pt every epoch) beside the chunked one (replay/: only the episodes collected since the last
checkpoint), in the same run, on the same data.

A replay of the cpu preset's shape (cam-active-abstr: 20 steps, 7-d observation, 2-d goal, 4-d action,
the 20-d privileged state, the 'detected' info field, 64x64 RGB images) is filled with random episodes,
the cpu preset's episodes per epoch (cycles_per_epoch x episodes_per_cycle = 200) at a time, and
checkpointed after each simulated epoch both ways, for 27 epochs (the cpu preset's replay fills at 25,
then wraps). The default keeps the cpu preset's 5000 episodes but scales the images down to 16x16 (about
80 MB per old-style checkpoint, under a minute); ``--full`` is the cpu preset's 64x64 (about 1.3 GB per
old-style checkpoint: mind the disk and the time). The agent's part of checkpoint.pt is the same in
both schemes and left out; the chunked scheme's index (inside checkpoint.pt) is counted.

    python benchmarks/replay_checkpoint.py [--epochs 27] [--capacity 5000] [--image 16] [--full] [--dir DIR]
"""

from __future__ import annotations

import argparse
import pickle
import shutil
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

from control.agents import Episode, EpisodeReplay, HERConfig
from control.agents import replay_store
from data.io import save_torch

OBS, GOAL, ACTION, PRIVILEGED, STEPS = 7, 2, 4, 20, 20


def cpu_preset_episodes_per_epoch() -> tuple[int, int]:
    """(episodes per epoch, replay capacity in episodes) of the cpu preset's image stages."""
    from control.experiments.presets import PRESET_CONFIGS

    p = PRESET_CONFIGS["cpu"]
    return p.loop.cycles_per_epoch * p.loop.episodes_per_cycle, p.her.capacity_transitions // STEPS


def random_episodes(n: int, image: int, rng: np.random.Generator) -> list[Episode]:
    return [Episode(obs=rng.normal(size=(STEPS + 1, OBS)).astype(np.float32),
                    achieved_goal=rng.normal(size=(STEPS + 1, GOAL)).astype(np.float32),
                    desired_goal=rng.normal(size=(STEPS, GOAL)).astype(np.float32),
                    action=rng.uniform(-1, 1, (STEPS, ACTION)).astype(np.float32),
                    info={"detected": rng.integers(0, 2, STEPS).astype(np.float32)},
                    image=rng.integers(0, 256, (STEPS + 1, image, image, 3), dtype=np.uint8),
                    privileged=rng.normal(size=(STEPS + 1, PRIVILEGED)).astype(np.float32)) for _ in range(n)]


def old_checkpoint(run: Path, replay: EpisodeReplay, epoch: int) -> int:
    """What Trainer.save wrote before the chunked replay: the whole replay, every epoch."""
    rs = {k: torch.from_numpy(np.ascontiguousarray(v)) for k, v in replay.state().items()}
    save_torch(run / "replay.pt", {"epoch": epoch, "replay": rs})
    return (run / "replay.pt").stat().st_size


def new_checkpoint(run: Path, replay: EpisodeReplay, epoch: int, base: dict | None, keep: dict | None) -> tuple[dict, int]:
    folder = run / "replay"
    before = set(folder.iterdir()) if folder.exists() else set()
    index = replay_store.save_increment(folder, replay, epoch, base)
    written = sum(p.stat().st_size for p in set(folder.iterdir()) - before) if folder.exists() else 0
    replay_store.collect_garbage(folder, [index, keep])
    return index, written + len(pickle.dumps(index))


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    per_epoch, cpu_capacity = cpu_preset_episodes_per_epoch()
    p.add_argument("--epochs", type=int, default=27, help="27: the cpu preset's replay fills at 25 and wraps")
    p.add_argument("--capacity", type=int, default=cpu_capacity, help=f"replay capacity in episodes (cpu preset: {cpu_capacity})")
    p.add_argument("--image", type=int, default=16, help="image side in pixels (cpu preset: 64)")
    p.add_argument("--episodes-per-epoch", type=int, default=per_epoch)
    p.add_argument("--full", action="store_true", help="the cpu preset's shape: --capacity 5000 --image 64 (~1.3 GB per old checkpoint)")
    p.add_argument("--dir", type=Path, default=None, help="where to write (default: a temporary folder, deleted)")
    args = p.parse_args()
    if args.full:
        args.capacity, args.image = cpu_capacity, 64
    torch.set_num_threads(1)
    replay = EpisodeReplay(HERConfig(capacity_transitions=args.capacity * STEPS, info_keys=("detected",)), STEPS, OBS,
                           GOAL, ACTION, (args.image, args.image, 3), batch_size=1, privileged_dim=PRIVILEGED)
    print(replay.describe())
    print(f"{args.episodes_per_epoch} new episodes per epoch, {args.epochs} epochs")
    root = Path(tempfile.mkdtemp(prefix="replay_ckpt_", dir=args.dir))
    old_dir, new_dir = root / "old", root / "new"
    old_dir.mkdir(), new_dir.mkdir()
    rng = np.random.default_rng(0)
    pool = random_episodes(min(args.episodes_per_epoch, 50), args.image, rng)
    rows = []
    base = None
    try:
        print(f"{'epoch':>5} {'stored':>6} | {'old s':>7} {'old MB':>8} | {'new s':>7} {'new MB':>8} | {'bytes old/new':>13}")
        for epoch in range(1, args.epochs + 1):
            for i in range(args.episodes_per_epoch):
                replay.add(pool[i % len(pool)])
            t = time.perf_counter()
            old_bytes = old_checkpoint(old_dir, replay, epoch)
            old_s = time.perf_counter() - t
            t = time.perf_counter()
            index, new_bytes = new_checkpoint(new_dir, replay, epoch, base, base)
            new_s = time.perf_counter() - t
            base = index
            rows.append((old_s, old_bytes, new_s, new_bytes))
            print(f"{epoch:>5} {replay.n_episodes:>6} | {old_s:>7.3f} {old_bytes / 1e6:>8.1f} | {new_s:>7.3f} "
                  f"{new_bytes / 1e6:>8.1f} | {old_bytes / new_bytes:>13.1f}")
        # the chunked replay loads back exactly
        check = EpisodeReplay(replay.cfg, STEPS, OBS, GOAL, ACTION, (args.image, args.image, 3), 1, PRIVILEGED)
        replay_store.load(new_dir / "replay", check, base)
        assert all(np.array_equal(a, b) for a, b in zip(replay.state().values(), check.state().values()))
    finally:
        shutil.rmtree(root, ignore_errors=True)
    old_s, old_b, new_s, new_b = (np.mean(c) for c in zip(*rows))
    print(f"mean per checkpoint: old {old_s:.3f} s, {old_b / 1e6:.1f} MB; new {new_s:.3f} s, {new_b / 1e6:.1f} MB; "
          f"old/new: {old_s / new_s:.1f}x the time, {old_b / new_b:.1f}x the bytes (round trip exact)")


if __name__ == "__main__":
    main()
