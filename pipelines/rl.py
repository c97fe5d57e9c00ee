"""`make rl`: DDPG + HER for one variant of the paper through its curriculum, with the simulated
detector in the loop.

    python -m pipelines.rl --variant cam-active-abstr --preset cpu --seed 0 [--stage NAME] [--resume RUN_DIR]

Each stage trains in its own folder artifacts/<preset>/rl/<variant>/seed<k>/<stage>/ (checkpoint.pt,
checkpoint.prev.pt, replay/, progress.csv, tb/, config.json); a stage starts from the previous stage's checkpoint
(weights + normaliser; replay and optimiser fresh). Rerunning the command skips finished stages and
resumes an interrupted one from its last epoch.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from control.agents import AgentConfigError
from control.agents.ddpg import NonFiniteLossError
from control.experiments import PRESET_CONFIGS, VARIANTS, apply_settings, build_stage
from data.io import repo_relative, run_info, write_json
from pipelines.common import PRESETS, artifacts_dir


def _cycle_progress():
    """A progress bar over each epoch's cycles on a terminal; none in a log, where the trainer's one line
    per epoch says enough."""
    import sys

    from tqdm import tqdm

    if not sys.stderr.isatty():
        return None

    state = {"bar": None}

    def update(cycle: int, cycles: int, epoch: int) -> None:
        if state["bar"] is None or cycle == 1:
            if state["bar"] is not None:
                state["bar"].close()
            state["bar"] = tqdm(total=cycles, desc=f"epoch {epoch + 1} cycles", unit="cycle", leave=False,
                                dynamic_ncols=True)
        state["bar"].update(1)
        if cycle == cycles:
            state["bar"].close()
            state["bar"] = None

    return update


def stage_dir(preset: str, variant: str, seed: int, stage: str, tag: str = "") -> Path:
    """artifacts/<preset>/rl/<variant>[+<tag>]/seed<k>/<stage>: a tag keeps an ablation's runs apart."""
    return artifacts_dir(preset) / "rl" / (f"{variant}+{tag}" if tag else variant) / f"seed{seed}" / stage


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--variant", default="cam-active-abstr", help=f"one of {sorted(VARIANTS)}")
    p.add_argument("--preset", choices=PRESETS, default="cpu")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--stage", default=None, help="run only this stage of the curriculum")
    p.add_argument("--resume", type=Path, default=None, help="a stage folder to continue (default: automatic)")
    p.add_argument("--init", type=Path, default=None, help="start the first stage from this checkpoint.pt")
    p.add_argument("--epochs", type=int, default=None, help="override the preset's epochs per stage")
    p.add_argument("--n-envs", type=int, default=None)
    p.add_argument("--set", dest="settings", action="append", default=[], metavar="SECTION.FIELD=VALUE",
                   help="override one number of the preset, e.g. --set agent.critic=privileged --set ddpg.batch_size=256 "
                        "(recorded in config.json); repeatable")
    p.add_argument("--tag", default="", help="run folder <variant>+<tag> (keeps an ablation apart from the preset's run)")
    args = p.parse_args(argv)
    resume_stage = None
    if args.resume:
        cfg_path = args.resume / "config.json"
        if not cfg_path.exists():
            print(f"error: {args.resume} is not a stage folder of `make rl` (no config.json)", file=sys.stderr)
            return 2
        rec = json.loads(cfg_path.read_text())
        args.variant, args.seed, resume_stage = rec["variant"], rec["seed"], rec["stage"]["name"]
        args.settings = args.settings or rec.get("settings", [])
        args.tag = args.tag or rec.get("tag", "")
    if args.variant not in VARIANTS:
        print(f"error: unknown variant {args.variant!r}; choose one of {sorted(VARIANTS)}", file=sys.stderr)
        return 2
    try:
        preset = apply_settings(PRESET_CONFIGS[args.preset], args.settings)
    except AgentConfigError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    overrides = {k: v for k, v in (("epochs", args.epochs), ("n_envs", args.n_envs)) if v is not None}
    _, stages = VARIANTS[args.variant]
    if args.stage:
        names = [s.name for s in stages]
        if args.stage not in names:
            print(f"error: variant {args.variant} has stages {names}, not {args.stage!r}", file=sys.stderr)
            return 2
    previous: Path | None = args.init
    summary = []
    names = [s.name for s in stages]
    for i, stage in enumerate(stages):
        run_dir = args.resume if stage.name == resume_stage else stage_dir(args.preset, args.variant, args.seed, stage.name, args.tag)
        skip = (args.stage and stage.name != args.stage) or (resume_stage and i < names.index(resume_stage))
        if skip:
            previous = run_dir / "checkpoint.pt"
            continue
        try:
            trainer, record = build_stage(args.variant, stage, preset, args.seed, run_dir, overrides, run_info())
            record["settings"], record["tag"] = list(args.settings), args.tag
            write_json(run_dir / "config.json", record, default=str)
            print(f"== {args.variant} / {stage.name} (seed {args.seed}) -> {run_dir}")
            print(trainer.replay.describe())
            resumed = trainer.resume()
            if trainer.epoch >= trainer.loop.epochs:
                print(f"stage {stage.name} already finished ({trainer.epoch} epochs); skipping")
            else:
                if not resumed and previous is not None:
                    trainer.init_from(previous)
                trainer.train(progress=_cycle_progress())
        except (AgentConfigError, FileNotFoundError, NonFiniteLossError) as e:
            print(f"error: {e}", file=sys.stderr)
            return 2
        summary.append({"stage": stage.name, "epochs": trainer.epoch, "env_steps": trainer.env_steps,
                        "wall_s": round(trainer.wall_s, 1), "dir": repo_relative(run_dir)})
        previous = run_dir / "checkpoint.pt"
    print(json.dumps(summary, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
