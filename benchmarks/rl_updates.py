"""DDPG update speed at batch 128 with the paper's CNNs in actor and critic (cam-active-abstr),
for implementation choices side by side in one run, the privileged critic (no CNN in the critic) at
the paper's and the cpu preset's sizes beside the symmetric one, then env steps/s during collection
and the split of wall-clock between collection and updates in a short training run.

    python benchmarks/rl_updates.py [--updates 30]
"""

from __future__ import annotations

import argparse
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import torch

from control.agents import AgentConfig, Batch, DDPGAgent, DDPGConfig, ObservationLayout, PrivilegedLayout

#: a privileged vector of the distractor env's shape (3 slots)
PRIV_LAYOUT = PrivilegedLayout(gripper=(0, 2), cube=(2, 4), estimate=(4, 6), camera=(6, 8), distractors=(8, 17),
                               rest=(17, 20))


def batch(n: int, rng) -> Batch:
    priv = rng.uniform(-1, 1, (n, 20)).astype(np.float32)
    return Batch(privileged=priv, next_privileged=priv,
                 obs=rng.uniform(-1, 1, (n, 7)).astype(np.float32), next_obs=rng.uniform(-1, 1, (n, 7)).astype(np.float32),
                 image=rng.integers(0, 255, (n, 64, 64, 3), dtype=np.uint8),
                 next_image=rng.integers(0, 255, (n, 64, 64, 3), dtype=np.uint8),
                 goal=rng.uniform(-1, 1, (n, 2)).astype(np.float32), action=rng.uniform(-1, 1, (n, 4)).astype(np.float32),
                 reward=-np.ones(n, np.float32), terminal=np.zeros(n, np.float32))


class TwoCriticPasses(DDPGAgent):
    """The baseline: the actor loss runs the critic's CNN a second time instead of reusing its embedding."""

    @staticmethod
    def _actor_loss_embedding(critic_embedding):
        return None


class ChannelsLast(DDPGAgent):
    """Images handed to the CNNs in channels-last memory layout."""

    def _image(self, image):
        t = super()._image(image)
        return t if t is None or t.dim() != 4 else t.contiguous(memory_format=torch.channels_last)


def time_updates(agent: DDPGAgent, b: Batch, n: int) -> float:
    for _ in range(3):
        agent.update(b)
    t = time.perf_counter()
    for _ in range(n):
        agent.update(b)
    return n / (time.perf_counter() - t)


def profile_cpu_preset_update(updates: int) -> None:
    """Where an update of the cpu preset's learner (cam-active-abstr, privileged critic) spends its time."""
    from torch.profiler import ProfilerActivity, profile

    from control.experiments.presets import PRESET_CONFIGS

    torch.set_flush_denormal(True)
    p = PRESET_CONFIGS["cpu"]
    agent = DDPGAgent(replace(p.agent, architecture="cam-active-abstr"), p.ddpg, 7, 2, 4, ObservationLayout(),
                      (64, 64, 3), seed=0, privileged_layout=PRIV_LAYOUT, privileged_dim=20)
    b = batch(p.ddpg.batch_size, np.random.default_rng(0))
    rate = time_updates(agent, b, updates)
    print(f"cpu preset update (batch {p.ddpg.batch_size}): {1e3 / rate:.1f} ms")
    with profile(activities=[ProfilerActivity.CPU]) as prof:
        for _ in range(10):
            agent.update(b)
    print(prof.key_averages().table(sort_by="self_cpu_time_total", row_limit=12))
    img = agent._image(b.image)
    agent.actor.train()
    for label, grad in (("actor encoder forward, no gradients", False), ("actor encoder forward + backward", True)):
        t = time.perf_counter()
        for _ in range(10):
            with torch.set_grad_enabled(grad):
                e = agent.actor.encoder(img)
                if grad:
                    e.sum().backward()
        print(f"{label}: {1e3 * (time.perf_counter() - t) / 10:.1f} ms")


def compare_compiled(updates: int) -> None:
    """An update at the cpu preset (cam-static and cam-active-abstr, privileged critic), eager and with
    ``DDPGConfig.compile_updates``, on the same batch, alternating twice; the first compiled updates
    (compilation) are timed apart."""
    from control.experiments.presets import PRESET_CONFIGS

    p = PRESET_CONFIGS["cpu"]
    b = batch(p.ddpg.batch_size, np.random.default_rng(0))
    for arch in ("cam-static", "cam-active-abstr"):
        def make(compiled: bool) -> DDPGAgent:
            return DDPGAgent(replace(p.agent, architecture=arch), replace(p.ddpg, compile_updates=compiled),
                             7, 2, 4, ObservationLayout(), (64, 64, 3), seed=0,
                             privileged_layout=PRIV_LAYOUT, privileged_dim=20)

        eager, compiled = make(False), make(True)
        t = time.perf_counter()
        compiled.update(b)
        compiled.update(b)
        print(f"{arch}: compilation (first two compiled updates): {time.perf_counter() - t:.1f} s")
        rates = {"eager": [], "compiled": []}
        for _ in range(2):
            rates["eager"].append(time_updates(eager, b, updates))
            rates["compiled"].append(time_updates(compiled, b, updates))
        e, c = max(rates["eager"]), max(rates["compiled"])
        print(f"cpu preset update, {arch}, batch {p.ddpg.batch_size}: eager {1e3 / e:.1f} ms, "
              f"compile_updates {1e3 / c:.1f} ms (x{c / e:.2f}; best of 2 x {updates} updates each)")


def compare_precision(updates: int, rounds: int = 3) -> None:
    """An update at the cpu preset (cam-static, cam-active-abstr; compiled as the preset runs it), with
    ``DDPGConfig.precision`` fp32 and bf16, on the same batch and the same initial weights, alternating
    ``rounds`` times; the first updates (compilation) are not timed."""
    from control.experiments.presets import PRESET_CONFIGS
    from perception.devices import keep_freed_host_memory, native_bf16

    keep_freed_host_memory()
    torch.set_flush_denormal(True)
    p = PRESET_CONFIGS["cpu"]
    b = batch(p.ddpg.batch_size, np.random.default_rng(0))
    print(f"native bf16 on this CPU: {native_bf16(torch.device('cpu'))}")
    for arch in ("cam-static", "cam-active-abstr"):
        agents = {prec: DDPGAgent(replace(p.agent, architecture=arch), replace(p.ddpg, precision=prec),
                                  7, 2, 4, ObservationLayout(), (64, 64, 3), seed=0,
                                  privileged_layout=PRIV_LAYOUT, privileged_dim=20) for prec in ("fp32", "bf16")}
        for a in agents.values():
            a.update(b)
            a.update(b)
        ms = {prec: [] for prec in agents}
        for _ in range(rounds):
            for prec, a in agents.items():
                ms[prec].append(1e3 / time_updates(a, b, updates))
        f, h = np.median(ms["fp32"]), np.median(ms["bf16"])
        print(f"cpu preset update, {arch}, batch {p.ddpg.batch_size}, compiled={p.ddpg.compile_updates}: "
              f"fp32 {' / '.join(f'{m:.1f}' for m in ms['fp32'])} ms, bf16 {' / '.join(f'{m:.1f}' for m in ms['bf16'])} ms; "
              f"bf16 x{f / h:.2f} faster (medians of {rounds} x {updates} updates)")


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--updates", type=int, default=30)
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--skip-training", action="store_true")
    p.add_argument("--compile", action="store_true",
                   help="only time an update at the cpu preset (cam-static, cam-active-abstr), eager vs ddpg.compile_updates, and exit")
    p.add_argument("--precision", action="store_true",
                   help="only time an update at the cpu preset, ddpg.precision fp32 vs bf16 side by side, and exit")
    p.add_argument("--profile", action="store_true",
                   help="only profile an update at the cpu preset (torch.profiler, operators by CPU time) and exit")
    args = p.parse_args()
    torch.set_num_threads(args.threads)
    if args.profile:
        profile_cpu_preset_update(args.updates)
        return
    if args.compile:
        compare_compiled(args.updates)
        return
    if args.precision:
        compare_precision(args.updates)
        return
    b = batch(128, np.random.default_rng(0))
    variants = {
        "baseline: eager, critic CNN run twice per update": TwoCriticPasses,
        "reuse the critic's image embedding (DDPGAgent)": DDPGAgent,
        "reuse + channels-last images": ChannelsLast,
    }
    rates = {}
    for name, cls in variants.items():
        agent = cls(AgentConfig(architecture="cam-active-abstr"), DDPGConfig(), 7, 2, 4, ObservationLayout(),
                    (64, 64, 3), seed=0)
        rates[name] = time_updates(agent, b, args.updates)
    critics = {  # (critic, hidden, batch)
        "symmetric critic, 64 wide, batch 128 (paper)": ("symmetric", 64, 128),
        "privileged critic, 64 wide, batch 128": ("privileged", 64, 128),
        "symmetric critic, 256 wide, batch 256": ("symmetric", 256, 256),
        "privileged critic, 256 wide, batch 256 (cpu preset)": ("privileged", 256, 256),
    }
    for name, (critic, hidden, size) in critics.items():
        agent = DDPGAgent(AgentConfig(architecture="cam-active-abstr", critic=critic, hidden=hidden),
                          DDPGConfig(batch_size=size), 7, 2, 4, ObservationLayout(), (64, 64, 3), seed=0,
                          privileged_layout=PRIV_LAYOUT, privileged_dim=20)
        rates[name] = time_updates(agent, batch(size, np.random.default_rng(0)), args.updates)
    base = rates[next(iter(rates))]
    for name, r in rates.items():
        print(f"{name:52s} {r:6.2f} updates/s  ({1e3 / r:6.1f} ms)  x{r / base:.2f}")

    if args.skip_training:
        return
    from control.experiments.curriculum import build_stage
    from control.experiments.presets import PRESET_CONFIGS
    from control.experiments.variants import VARIANTS

    preset = PRESET_CONFIGS["cpu"]
    preset = replace(preset, loop=replace(preset.loop, epochs=1, cycles_per_epoch=2, eval_episodes=2))
    stage = VARIANTS["cam-active-abstr"][1][1]  # active camera, no distractors
    with tempfile.TemporaryDirectory() as d:
        trainer, _ = build_stage("cam-active-abstr", stage, preset, 0, Path(d), {})
        row = trainer.train()[0]
    collected = row["env_steps"]
    print(f"collection: {collected} env steps in {row['collect_s']:.1f} s = {collected / row['collect_s']:.0f} env steps/s "
          f"({preset.loop.n_envs} {preset.loop.vectorization} envs, exploration included)")
    total = row["collect_s"] + row["update_s"]
    print(f"wall-clock split: collection {100 * row['collect_s'] / total:.0f} %, updates {100 * row['update_s'] / total:.0f} % "
          f"({row['updates']} updates in {row['update_s']:.1f} s)")


if __name__ == "__main__":
    main()
