"""`make rl`: DDPG + HER for one variant of the paper through its curriculum, with the simulated
detector in the loop.

    python -m pipelines.rl --variant cam-active-abstr --preset cpu --seed 0 [--stage NAME] [--resume RUN_DIR]
                           [--sim-detector paper|calibrated|auto|FILE]

Each stage trains in its own folder artifacts/<preset>/rl/<variant>/seed<k>/<stage>/ (checkpoint.pt,
checkpoint.prev.pt, replay/, progress.csv, tb/, config.json); a stage starts from the previous stage's checkpoint
(weights + normaliser; replay and optimiser fresh). Rerunning the command skips finished stages and
resumes an interrupted one from its last epoch. The loop itself is
`control.experiments.curriculum.train_curriculum`.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from control.agents import AgentConfigError
from control.agents.ddpg import NonFiniteLossError
from control.experiments.curriculum import train_curriculum
from control.experiments.registry import preset
from control.experiments.runs import ExperimentError, read_stage_record
from control.experiments.variants import VARIANTS
from perception.devices import DEVICE_CHOICES, DeviceError
from pipelines.common import PRESETS, artifacts_dir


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
                   help="override one number of the learner's preset, e.g. --set agent.critic=privileged --set "
                        "ddpg.batch_size=256 (recorded in config.json); repeatable; `make show-preset` lists every field")
    p.add_argument("--device", choices=DEVICE_CHOICES, default="auto",
                   help="where the updates run (auto: CUDA when torch sees a GPU); collection acts on the CPU")
    p.add_argument("--tag", default="", help="run folder <variant>+<tag> (keeps an ablation apart from the preset's run)")
    p.add_argument("--sim-detector", default=None, metavar="paper|calibrated|auto|FILE",
                   help="the simulated detector in the loop: the paper's p(v), the calibration.json of `make detector`, "
                        "calibrated where it exists, or a calibration JSON (default: the preset's; recorded in config.json)")
    args = p.parse_args(argv)
    overrides = {k: v for k, v in (("epochs", args.epochs), ("n_envs", args.n_envs)) if v is not None}
    try:
        if args.resume:  # the stage folder says which run it belongs to
            rec = read_stage_record(args.resume)
            args.variant, args.seed = rec["variant"], rec["seed"]
            args.settings = args.settings or rec.get("settings", [])
            args.tag = args.tag or rec.get("tag", "")  # its simulated detector: train_curriculum reads its record
        preset(args.preset, args.settings, stages=("rl",))  # a section of another stage is refused, naming its command
        train_curriculum(args.variant, args.preset, args.seed, artifacts_dir(args.preset), overrides=overrides,
                         settings=args.settings, tag=args.tag, resume=args.resume, stage=args.stage, init=args.init,
                         device=args.device, sim_detector=args.sim_detector)
    except (ExperimentError, AgentConfigError, FileNotFoundError, NonFiniteLossError, DeviceError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
