"""What a cam-active-abstr cell costs through its curriculum, the cpu preset against the preset before its
cheaper-cell levers, side by side in one run: each curriculum stage of each side in a fresh process.

    python benchmarks/cell_time.py [--cycles 2] [--sides before preset] [--stages static-nodistr ...]

A child builds the stage's trainer as `make rl` does (`control.experiments.curriculum.build_stage`, seed 0,
from fresh weights), trains 2 epochs of ``--cycles`` cycles and reports the second epoch's collection and
updates (the first holds the processes' start, compilation and the replay's first fill) and both epochs'
evaluations (the first at the curve's episode count, the second, the stage's last, at the full one). The
cell's minutes are then the stage's epochs of the preset at that rate: per stage,
(epochs - 1) x (training epoch + curve evaluation) + (training epoch + full evaluation), with a training epoch
of the preset's cycles. Fresh weights play every episode to its time limit, so collection and evaluation weigh
more here than in a trained run (whose episodes end at success); the ratio is what to read.

Sides (each the cpu preset with these `--set` settings):
- ``before``: the levers off: the actor's encoder runs in the static stage, fp32 updates, every per-epoch
  evaluation at the full count;
- ``idle-encoder``, ``bf16``, ``curve-eval``: ``before`` with one lever on;
- ``preset``: the cpu preset as it is.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
BEFORE = ["agent.skip_idle_encoder=false", "ddpg.precision=fp32", "loop.curve_eval_episodes=null"]
SIDES = {
    "before": BEFORE,
    "idle-encoder": [*BEFORE, "agent.skip_idle_encoder=true"],
    "bf16": [*BEFORE, "ddpg.precision=auto"],
    "curve-eval": [*BEFORE, "loop.curve_eval_episodes=50"],
    "preset": [],
}
STAGES = ("static-nodistr", "active-nodistr", "distractors")


def child(side: str, stage_name: str, cycles: int) -> None:
    from control.experiments.curriculum import build_stage, use_compile_cache
    from control.experiments.presets import PRESET_CONFIGS, apply_settings, stage_loop_config
    from control.experiments.variants import VARIANTS

    preset = apply_settings(PRESET_CONFIGS["cpu"], SIDES[side])
    stage = next(s for s in VARIANTS["cam-active-abstr"][1] if s.name == stage_name)
    loop = stage_loop_config(preset, stage)
    use_compile_cache(REPO / "artifacts" / "cpu")
    with tempfile.TemporaryDirectory() as d:
        trainer, record = build_stage("cam-active-abstr", stage, preset, 0, Path(d),
                                      {"epochs": 2, "cycles_per_epoch": cycles})
        trainer.log = lambda line: None
        first, second = trainer.train()
    print(json.dumps({"train_s": second["collect_s"] + second["update_s"], "collect_s": second["collect_s"],
                      "update_s": second["update_s"], "cycles": cycles, "curve_eval_s": first["eval_s"],
                      "curve_episodes": first["eval_episodes"], "full_eval_s": second["eval_s"],
                      "full_episodes": second["eval_episodes"], "epochs": loop.epochs,
                      "cycles_per_epoch": loop.cycles_per_epoch, "precision": record["precision_resolved"]}))


def stage_minutes(r: dict) -> float:
    epoch = r["train_s"] * r["cycles_per_epoch"] / r["cycles"]
    return ((r["epochs"] - 1) * (epoch + r["curve_eval_s"]) + epoch + r["full_eval_s"]) / 60


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--cycles", type=int, default=2, help="cycles per timed epoch")
    p.add_argument("--sides", nargs="+", default=["before", "preset"], choices=list(SIDES))
    p.add_argument("--stages", nargs="+", default=list(STAGES), choices=list(STAGES))
    p.add_argument("--child", nargs=2, help=argparse.SUPPRESS)
    args = p.parse_args()
    if args.child:
        child(*args.child, args.cycles)
        return
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(filter(None, [str(REPO), os.environ.get("PYTHONPATH")]))}
    rows: dict[str, dict[str, dict]] = {s: {} for s in args.sides}
    for stage in args.stages:  # the sides of a stage one after another, so that they meet the same machine state
        for side in args.sides:
            out = subprocess.run([sys.executable, __file__, "--child", side, stage, "--cycles", str(args.cycles)],
                                 env=env, capture_output=True, text=True)
            if out.returncode:
                raise SystemExit(f"{side} / {stage} failed:\n{out.stderr[-3000:]}")
            rows[side][stage] = json.loads(out.stdout.strip().splitlines()[-1])
    print(f"a cam-active-abstr cell at the cpu preset, estimated from {args.cycles} timed cycles per stage "
          f"(fresh weights, seed 0):")
    total = {}
    for side, stages in rows.items():
        total[side] = sum(stage_minutes(r) for r in stages.values())
        parts = "; ".join(
            f"{st}: {stage_minutes(r):.1f} min ({r['epochs']} epochs; per cycle collect {r['collect_s'] / r['cycles']:.1f} s"
            f" + updates {r['update_s'] / r['cycles']:.1f} s; eval {r['curve_episodes']} ep {r['curve_eval_s']:.1f} s,"
            f" {r['full_episodes']} ep {r['full_eval_s']:.1f} s; {r['precision']})"
            for st, r in stages.items())
        print(f"  {side:13s} {total[side]:6.1f} min  [{parts}]")
    base = args.sides[0]
    for side in args.sides[1:]:
        print(f"  {side} / {base}: x{total[side] / total[base]:.2f} of the time (target <= x0.50 for the preset)")


if __name__ == "__main__":
    main()
