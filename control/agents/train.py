"""The training loop: epochs of cycles (collect episodes on workers that run whole episodes with a
copy of the actor, control.agents.collect -> store them in HER replay -> gradient steps), a
deterministic evaluation each epoch, CSV + TensorBoard logs against env steps and wall-clock, and an atomic checkpoint each
epoch from which a killed run resumes.

A run folder holds checkpoint.pt (the latest epoch), checkpoint.prev.pt (the one before, the fallback
when checkpoint.pt is unreadable) and replay/ (chunk files: each checkpoint writes only the episodes
collected since the previous one; see control.agents.replay_store). Each checkpoint stores the index of
its replay, so either checkpoint resumes to exactly the replay it was saved with.

Works on any gymnasium goal env with Box observations: the env is given as a factory, and its
``compute_reward`` / ``compute_terminated`` as callables.
"""

from __future__ import annotations

import csv
import io
import json
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import gymnasium as gym
import numpy as np
import torch

from control.agents.config import AgentConfigError
from control.agents.ddpg import DDPGAgent
from control.agents import replay_store
from control.agents.collect import Collector, EpisodeResult, EpisodeTask, exploration_seed
from control.agents.replay import Episode, EpisodeReplay, her_goal_index
from control.scenes import PER_EPOCH_EVAL, TRAINING, check_scenes
from data.io import link_or_copy, save_torch, write_text
from perception.devices import keep_freed_host_memory

CHECKPOINT_VERSION = 1


def training_episode_seed(seed: int, episode: int) -> int:
    """The scene seed of training episode ``episode`` (0, 1, ...) of a run with ``seed``: a function of
    the two alone, so evaluation never shifts the training scenes, different seeds see different
    scenes, and a resumed run collects exactly the scenes the uninterrupted one would."""
    h = int(np.random.SeedSequence([int(seed), int(episode)]).generate_state(1, np.uint32)[0])
    # kept clear of the evaluation scenes (control.scenes): a hash below TRAINING's start moves up by it
    return h if h >= TRAINING.start else h + TRAINING.start


@dataclass(frozen=True)
class LoopConfig:
    epochs: int = 50
    cycles_per_epoch: int = 20
    episodes_per_cycle: int = 40
    """Collected with the weights of the cycle's start (original: 800 env steps = 40 x 20)."""
    updates_per_cycle: int = 40
    n_envs: int = 2
    """Collection workers, each with its own env running whole episodes (control.agents.collect)."""
    vectorization: str = "async"
    """'async' (one process per worker: both cores collect) or 'sync' (in this process, one after another;
    the same episodes)."""
    eval_episodes: int = 20
    eval_seed: int = 10_000
    """Evaluation episodes use seeds eval_seed + i every epoch: the same scenes, comparable numbers."""
    curve_eval_episodes: int | None = None
    """Episodes of the per-epoch evaluation on every epoch but the stage's last, where it is only the curve: the
    first ``curve_eval_episodes`` of the eval_episodes scenes (None: all of them). The last epoch, which the
    stage's record and the first-stage claims read, always evaluates eval_episodes."""
    warmup_episodes: int = 0
    """Uniformly random episodes before the first update."""
    torch_threads: int = 2
    checkpoint_replay: bool = True
    """Save the replay with each checkpoint so a resumed run continues with its data."""

    def __post_init__(self) -> None:
        for name in ("epochs", "cycles_per_epoch", "episodes_per_cycle", "n_envs", "eval_episodes", "torch_threads"):
            if getattr(self, name) < 1:
                raise AgentConfigError(f"LoopConfig.{name} must be >= 1")
        if self.curve_eval_episodes is not None and not 1 <= self.curve_eval_episodes <= self.eval_episodes:
            raise AgentConfigError(f"LoopConfig.curve_eval_episodes must be in [1, eval_episodes={self.eval_episodes}] "
                                   f"or null, got {self.curve_eval_episodes}")
        if self.vectorization not in ("async", "sync"):
            raise AgentConfigError("vectorization must be 'async' or 'sync'")
        try:
            check_scenes(self.eval_seed, self.eval_episodes, PER_EPOCH_EVAL, "loop.eval_seed / loop.eval_episodes")
        except ValueError as e:
            raise AgentConfigError(str(e)) from None


@dataclass
class EpisodeStats:
    success: list
    returns: list
    lengths: list
    visible: list
    detected: list

    def summary(self) -> dict:
        return {
            "success_rate": float(np.mean(self.success)) if self.success else 0.0,
            "return": float(np.mean(self.returns)) if self.returns else 0.0,
            "episode_length": float(np.mean(self.lengths)) if self.lengths else 0.0,
            "visible_fraction": float(np.mean(self.visible)) if self.visible else float("nan"),
            "detection_rate": float(np.mean(self.detected)) if self.detected else float("nan"),
        }


class Trainer:
    """Owns the agent, the replay, the envs and the run folder of one training stage."""

    def __init__(self, make_env: Callable[[], gym.Env], reward_fns: tuple[Callable, Callable], agent: DDPGAgent,
                 replay: EpisodeReplay, loop: LoopConfig, run_dir: Path, config_record: dict, seed: int = 0,
                 log: Callable[[str], None] = print, on_event: Callable[[str, int], None] | None = None):
        """``on_event(name, epoch)`` is called at 'epoch_end' (evaluated, nothing written yet),
        'replay_saved' (the replay's new chunks written, no checkpoint names them yet),
        'checkpoint_rotated' (the last checkpoint kept as checkpoint.prev.pt, the new one not yet written),
        'checkpoint_saved' (checkpoint written, progress.csv not yet) and 'row_logged'."""
        self.make_env, (self.compute_reward, self.compute_terminated) = make_env, reward_fns
        self.agent, self.replay, self.loop, self.run_dir = agent, replay, loop, Path(run_dir)
        self.config_record, self.seed, self.log = config_record, seed, log
        self.rng = np.random.default_rng(seed)
        self.epoch, self.env_steps, self.wall_s = 0, 0, 0.0
        self.eval_wall_s = 0.0
        """Of wall_s, the part spent evaluating (train_wall_s = wall_s - eval_wall_s: what training cost)."""
        self.history: list[dict] = []
        """progress.csv's rows; saved in the checkpoint, so the CSV always matches it."""
        self.on_event = on_event or (lambda name, epoch: None)
        self.run_dir.mkdir(parents=True, exist_ok=True)
        # What the last good checkpoint this trainer wrote or resumed from left on disk:
        self._good: str | None = None
        """'current' (checkpoint.pt), 'prev' (checkpoint.prev.pt: checkpoint.pt is unreadable) or None."""
        self._replay_keep: dict | None = None
        """Its replay index: the chunks it names stay on disk while it is checkpoint.prev.pt."""
        self._replay_base: dict | None = None
        """The index the in-memory replay extends (None: the next checkpoint writes the whole replay)."""
        self._legacy_replay = False
        """Its replay is an old-style replay.pt (kept until no checkpoint on disk needs it)."""

    # ------------------------------------------------------------------ checkpoints
    @property
    def checkpoint_path(self) -> Path:
        return self.run_dir / "checkpoint.pt"

    @property
    def prev_checkpoint_path(self) -> Path:
        return self.run_dir / "checkpoint.prev.pt"

    @property
    def replay_dir(self) -> Path:
        return self.run_dir / "replay"

    def save(self) -> None:
        """Chunks of the new episodes, then the previous checkpoint kept as checkpoint.prev.pt, then the
        new checkpoint.pt with its replay index; a kill anywhere leaves a checkpoint.pt that resumes
        exactly (to the same replay). Then the files no checkpoint on disk names any more go."""
        index = None
        if self.loop.checkpoint_replay:
            index = replay_store.save_increment(self.replay_dir, self.replay, self.epoch, self._replay_base)
        self.on_event("replay_saved", self.epoch)
        if self._good == "current":
            link_or_copy(self.checkpoint_path, self.prev_checkpoint_path)  # checkpoint.pt stays in place
        elif self._good is None:
            self.prev_checkpoint_path.unlink(missing_ok=True)  # not this run's: no fallback
        # 'prev': checkpoint.pt is the unreadable one; checkpoint.prev.pt stays the previous good checkpoint
        self.on_event("checkpoint_rotated", self.epoch)
        save_torch(self.checkpoint_path, {
            "version": CHECKPOINT_VERSION, "epoch": self.epoch, "env_steps": self.env_steps, "wall_s": self.wall_s,
            "eval_wall_s": self.eval_wall_s, "agent": self.agent.state_dict(), "rng": self.rng.bit_generator.state,
            "agent_rng": self.agent.rng.bit_generator.state, "torch_rng": torch.get_rng_state(),
            "config": json.loads(json.dumps(self.config_record, default=str)), "history": self.history,
            "replay_index": index,
        })
        replay_store.collect_garbage(self.replay_dir, [index, self._replay_keep])  # what the two checkpoints name
        if not self._legacy_replay:
            (self.run_dir / "replay.pt").unlink(missing_ok=True)  # neither checkpoint reads it
        self._good, self._replay_keep, self._replay_base, self._legacy_replay = "current", index, index, False

    def _load_latest_checkpoint(self) -> tuple[dict, str]:
        """checkpoint.pt, or checkpoint.prev.pt (with a one-line warning on stderr) when checkpoint.pt is
        unreadable or missing; the error about checkpoint.pt when neither loads."""
        try:
            return load_checkpoint(self.checkpoint_path), "current"
        except (AgentConfigError, FileNotFoundError) as e:
            if not self.prev_checkpoint_path.exists():
                raise
            try:
                ck = load_checkpoint(self.prev_checkpoint_path)
            except AgentConfigError:
                raise e from None
            what = "is missing" if isinstance(e, FileNotFoundError) else "is not a readable RL checkpoint"
            print(f"warning: {self.checkpoint_path} {what}; resuming from the previous one, {self.prev_checkpoint_path}",
                  file=sys.stderr, flush=True)
            return ck, "prev"

    def resume(self) -> bool:
        """Continue from this run folder's checkpoint if there is one."""
        if not (self.checkpoint_path.exists() or self.prev_checkpoint_path.exists()):
            return False
        ck, self._good = self._load_latest_checkpoint()
        path = self.checkpoint_path if self._good == "current" else self.prev_checkpoint_path
        try:
            self.agent.load_state_dict(ck["agent"], optimizers=True)
        except AgentConfigError as e:
            raise AgentConfigError(f"{path}: {e}") from None
        self.epoch, self.env_steps, self.wall_s = ck["epoch"], ck["env_steps"], ck["wall_s"]
        self.eval_wall_s = ck.get("eval_wall_s", 0.0)
        self.history = list(ck.get("history", []))
        self._write_progress()  # drops a row logged after the checkpoint it belongs to was lost
        self.rng.bit_generator.state = ck["rng"]
        self.agent.rng.bit_generator.state = ck["agent_rng"]
        torch.set_rng_state(ck["torch_rng"])
        if "replay_index" in ck:
            self._load_replay(ck["replay_index"])
        else:
            self._load_legacy_replay()
        self.log(f"resumed {path}: epoch {self.epoch}, {self.env_steps} env steps")
        return True

    def _load_replay(self, index: dict | None) -> None:
        self._replay_keep, self._replay_base, self._legacy_replay = index, None, False
        if index is None:
            return  # saved without its replay (checkpoint_replay=False)
        try:
            replay_store.load(self.replay_dir, self.replay, index)
            self._replay_base = index
        except Exception as e:  # a missing, unreadable or foreign chunk; a malformed index
            self.replay.clear()
            msg = (str(e).splitlines()[0][:300] if isinstance(e, replay_store.ReplayStoreError)
                   else f"the replay index in the checkpoint is malformed ({type(e).__name__})")
            self.log(f"{msg}: continuing with an empty replay")

    def _load_legacy_replay(self) -> None:
        """A checkpoint saved before the chunked replay: the whole replay in replay.pt."""
        self._replay_keep, self._replay_base, self._legacy_replay = None, None, True
        rp = self.run_dir / "replay.pt"
        if rp.exists():
            try:
                r = torch.load(rp, map_location="cpu", weights_only=True)
            except Exception as e:
                self.log(f"replay.pt is unreadable ({type(e).__name__}): continuing with an empty replay")
                r = {"epoch": None}
            if r["epoch"] == self.epoch:
                self.replay.load_state({k: v.numpy() for k, v in r["replay"].items()})
            elif r["epoch"] is not None:
                self.log(f"replay.pt is from epoch {r['epoch']}, checkpoint from {self.epoch}: starting with an empty replay")

    def init_from(self, path: Path) -> None:
        """Start from another run's weights and normaliser (curriculum): replay and optimiser fresh."""
        ck = load_checkpoint(path)
        try:  # an actor-only policy (a final policy's compact export) has no critic to go on training
            self.agent.load_state_dict(ck["agent"], optimizers=False)
        except AgentConfigError as e:
            raise AgentConfigError(f"{path}: {e}") from None
        self.log(f"initialised from {path} (weights + normaliser; fresh replay and optimiser)")

    # ------------------------------------------------------------------ loop
    def _update_normalizer(self, episodes: list[Episode]) -> None:
        """The statistics of the inputs the updates will see: each step with its goal relabelled
        the way the replay relabels (same strategy and fraction)."""
        her = self.replay.cfg
        for ep in episodes:
            n = ep.length
            goals = ep.desired_goal.copy()
            if her.relabel_fraction > 0:
                relabel = self.rng.uniform(size=n) < her.relabel_fraction
                future = her_goal_index(np.arange(n), n, her.strategy, self.rng)
                goals[relabel] = ep.achieved_goal[future[relabel]]
            self.agent.update_normalizers(ep.obs[:n], goals, None if ep.privileged is None else ep.privileged[:n])

    def evaluate(self, collector: Collector, episodes: int | None = None) -> dict:
        """``episodes`` (default ``loop.eval_episodes``) deterministic episodes on the scenes eval_seed + i (the
        same every epoch). Every episode, training or evaluation, starts from its own seeds, so evaluating
        changes no training episode (tested)."""
        tasks = [EpisodeTask(self.loop.eval_seed + i, self.loop.eval_seed + i, explore=False)
                 for i in range(self.loop.eval_episodes if episodes is None else episodes)]
        return _stats(collector.run(tasks)).summary()

    def _collect_tasks(self, n: int) -> list[EpisodeTask]:
        first = self.replay.total_episodes
        return [EpisodeTask(training_episode_seed(self.seed, j), exploration_seed(self.seed, j), explore=True,
                            random_actions=j < self.loop.warmup_episodes) for j in range(first, first + n)]

    def train(self, progress: Callable | None = None) -> list[dict]:
        torch.set_num_threads(self.loop.torch_threads)
        torch.set_flush_denormal(True)  # denormals slow CPU kernels as weights train
        keep_freed_host_memory()  # every update's activations without page faults (perception.devices)
        loop, history = self.loop, []
        collector = Collector(self.make_env, self.agent, loop.n_envs, loop.vectorization, self.replay.cfg.info_keys)
        from torch.utils.tensorboard import SummaryWriter

        writer = SummaryWriter(str(self.run_dir / "tb"))
        try:
            while self.epoch < loop.epochs:
                t0, cpu0 = time.perf_counter(), cpu_counters()
                collect_s = update_s = 0.0
                steps_before, updates_before = self.env_steps, self.agent.updates
                train_results: list[EpisodeResult] = []
                for cycle in range(loop.cycles_per_epoch):
                    tc = time.perf_counter()
                    results = collector.run(self._collect_tasks(loop.episodes_per_cycle))
                    for r in results:
                        self.replay.add(r.episode)
                        self.env_steps += r.length
                    self._update_normalizer([r.episode for r in results])
                    train_results += results
                    collect_s += time.perf_counter() - tc
                    tu = time.perf_counter()
                    losses = []
                    if self.replay.n_transitions >= self.agent.ddpg.batch_size:
                        for _ in range(loop.updates_per_cycle):
                            d = self.agent.ddpg
                            batch = self.replay.sample(d.batch_size, self.rng, self.compute_reward,
                                                       self.compute_terminated, n_step=d.n_step, gamma=d.gamma)
                            losses.append(self.agent.update(batch))
                    update_s += time.perf_counter() - tu
                    if progress:
                        progress(cycle + 1, loop.cycles_per_epoch, self.epoch)
                te = time.perf_counter()
                last = self.epoch + 1 == loop.epochs
                evaluation = self.evaluate(collector, None if last else loop.curve_eval_episodes)
                eval_s = time.perf_counter() - te
                train_stats = _stats(train_results)
                steps_per_s = (self.env_steps - steps_before) / max(collect_s, 1e-9)
                updates_per_s = (self.agent.updates - updates_before) / max(update_s, 1e-9)
                self.epoch += 1
                self.wall_s += time.perf_counter() - t0
                self.eval_wall_s += eval_s
                row = {"epoch": self.epoch, "env_steps": self.env_steps, "wall_s": round(self.wall_s, 1),
                       **{f"eval_{k}": round(v, 4) for k, v in evaluation.items()},
                       "eval_episodes": loop.eval_episodes if last else (loop.curve_eval_episodes or loop.eval_episodes),
                       "train_success_rate": round(float(np.mean(train_stats.success)), 4),
                       "updates": self.agent.updates, "collect_s": round(collect_s, 1), "update_s": round(update_s, 1),
                       "eval_s": round(eval_s, 1), "train_wall_s": round(self.wall_s - self.eval_wall_s, 1),
                       "collect_steps_per_s": round(steps_per_s, 1), "updates_per_s": round(updates_per_s, 2),
                       "cpu_steal": steal_fraction(cpu0, cpu_counters())}
                for k in ("critic_loss", "actor_loss", "q_mean"):  # same columns every epoch
                    vals = [l[k] for l in losses if k in l]  # actor_loss: the updates that stepped the actor
                    row[k] = round(float(np.mean(vals)), 5) if vals else float("nan")
                self.history.append(row)
                history.append(row)
                self.on_event("epoch_end", self.epoch)
                self.save()  # the checkpoint holds the rows: a resumed run rewrites progress.csv from it
                self.on_event("checkpoint_saved", self.epoch)
                self._log_row(row, writer)
                self.on_event("row_logged", self.epoch)
                self.log(f"epoch {self.epoch}/{loop.epochs}: success {evaluation['success_rate']:.2f} "
                         f"(train {row['train_success_rate']:.2f}), env steps {self.env_steps}, {self.wall_s / 60:.1f} min; "
                         f"collecting {steps_per_s:.0f} env steps/s, {updates_per_s:.1f} updates/s"
                         + (f" (CPU steal {row['cpu_steal']:.0%}: timings not comparable)" if row["cpu_steal"] > 0.05 else ""))
        finally:
            collector.close()
            writer.close()
        return history

    def _write_progress(self) -> None:
        """progress.csv = the checkpoint's rows, written atomically (never a duplicated or lost row)."""
        if not self.history:
            (self.run_dir / "progress.csv").unlink(missing_ok=True)
            return
        buf = io.StringIO()
        w = csv.DictWriter(buf, fieldnames=list(self.history[0]), extrasaction="ignore", lineterminator="\n")
        w.writeheader()
        w.writerows(self.history)
        write_text(self.run_dir / "progress.csv", buf.getvalue())

    def _log_row(self, row: dict, writer) -> None:
        self._write_progress()
        for k, v in row.items():
            if k.startswith("eval_") or k.endswith("_loss") or k == "q_mean":
                writer.add_scalar(f"{k}/env_steps", v, row["env_steps"])
                writer.add_scalar(f"{k}/wall_s", v, int(row["wall_s"]))


#: progress.csv columns that measure time or the machine, not what was learned (they differ between two
#: runs of the same seed)
TIMING_COLUMNS = ("wall_s", "collect_s", "update_s", "eval_s", "train_wall_s", "collect_steps_per_s", "updates_per_s",
                  "cpu_steal")


def cpu_counters(stat: str = "/proc/stat") -> tuple[int, int] | None:
    """(steal, total) jiffies of all CPUs since boot from Linux's /proc/stat; None where there is none."""
    try:
        with open(stat) as f:
            fields = [int(x) for x in f.readline().split()[1:]]
    except (OSError, ValueError):
        return None
    # user nice system idle iowait irq softirq steal [guest guest_nice: already counted in user and nice]
    return (fields[7] if len(fields) > 7 else 0), sum(fields[:8])


def steal_fraction(before: tuple[int, int] | None, after: tuple[int, int] | None) -> float:
    """The share of CPU time the hypervisor gave to other guests between two `cpu_counters` readings
    (a virtual machine's 'st'): at 0.4 this machine's timings are ~2x slower. NaN where not measured."""
    if before is None or after is None or after[1] <= before[1]:
        return float("nan")
    return round((after[0] - before[0]) / (after[1] - before[1]), 3)


def _stats(results: list[EpisodeResult]) -> EpisodeStats:
    return EpisodeStats([r.success for r in results], [r.ret for r in results], [r.length for r in results],
                        [v for r in results for v in r.visible], [d for r in results for d in r.detected])


def load_checkpoint(path: Path) -> dict:
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"no RL checkpoint at {path}; run `make rl` for that stage first")
    try:
        ck = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as e:  # truncated, garbage or not a torch file: unpickling raises many kinds
        raise AgentConfigError(
            f"{path} is not a readable RL checkpoint ({type(e).__name__}: {str(e).splitlines()[0][:120] if str(e) else ''}); "
            f"give another file, or delete it to train that stage from its start") from None
    if not isinstance(ck, dict) or ck.get("version") != CHECKPOINT_VERSION or "agent" not in ck:
        raise AgentConfigError(f"{path} is not an RL checkpoint of this version")
    return ck
