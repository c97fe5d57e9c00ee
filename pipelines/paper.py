"""`make paper`: the paper's experiments — every variant over several seeds through its curriculum,
evaluated with the real detector, aggregated into Table 1 and the two panels of Fig. 2.

    python -m pipelines.paper --preset cpu --variants cam-static cam-active-abstr --seeds 0 1 [--engine ray|local]

The (variant, seed) cells train as Ray tasks (`control.experiments.grid`): on a local Ray that the command starts with
all of this machine's CPUs (--ray-cpus), or on an existing cluster with RAY_ADDRESS=...; each reserves
--cpus-per-cell CPUs (and a GPU with --device cuda). --engine local trains them one after the other.

Finished stages are skipped and interrupted ones resume (control.experiments.curriculum.train_curriculum),
evaluated policies are not evaluated again (control.experiments.evaluation). Writes artifacts/<preset>/paper/:
table1.md/.json, fig2.png (success vs env steps, mean with shaded standard error over seeds),
fig2_curves.csv. Table 1, the claims and the eye figure are measured on the test scenes (scene seeds 50,000 + i,
which nothing is tuned on; 300 episodes per policy at cpu and paper) into artifacts/<preset>/eval-test/; ``--scenes
validation`` measures them on the validation scenes (20,000 + i, 100 episodes) into artifacts/<preset>/eval/, where
studies compare settings. The experiment itself is `control.experiments.paper.run_paper`.

``--set SECTION.FIELD=VALUE`` reaches the two stages it runs: the learner's sections (agent., ddpg., loop., ...;
every cell trains with them, as with `make rl ARGS="--set ..."`) and eval.FIELD; `make show-preset` lists every
field. The dataset's and the detector's sections are refused: `make dataset`, `make detector` (or `make pipeline`)
take them.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from control.experiments.export import export_results
from control.experiments.grid import ENGINES, GridError
from control.experiments.paper import run_paper
from control.experiments.registry import preset, split_settings
from control.experiments.runs import user_errors
from control.experiments.variants import GRID
from perception.devices import DEVICE_CHOICES
from pipelines.common import PRESETS, add_scenes_argument, add_settings_argument, artifacts_dir, progress, scene_flags


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--preset", choices=PRESETS, default="cpu")
    p.add_argument("--variants", nargs="+", default=list(GRID))
    p.add_argument("--seeds", nargs="+", type=int, default=[0, 1, 2, 3, 4])
    p.add_argument("--no-train", action="store_true", help="only evaluate and aggregate the runs that exist")
    p.add_argument("--no-eval", action="store_true", help="skip the real-detector evaluation")
    p.add_argument("--export", type=Path, default=None,
                   help="copy the small results (curves, configs, final policies, evaluations, table, figure, "
                        "videos, grid.json) to this folder, e.g. results/cpu: each cell's after each of its stages, "
                        "the rest at the end; what is already there of a cell (an earlier checkout's finished "
                        "stages) is put back and not trained again")
    p.add_argument("--tag", default="", help="the runs of `make rl ARGS='--tag TAG'` (rl/<variant>+<tag>/)")
    p.add_argument("--device", choices=DEVICE_CHOICES, default="auto",
                   help="where updates, the real detector and the policies compute (auto: CUDA when torch sees a GPU)")
    p.add_argument("--sim-detector", default=None, metavar="paper|calibrated|auto|FILE",
                   help="the simulated detector in training (default: the preset's; see `make rl`)")
    p.add_argument("--engine", choices=ENGINES, default="ray",
                   help="ray: the (variant, seed) cells as Ray tasks, on a local Ray or on RAY_ADDRESS's cluster; "
                        "local: one after the other in this process")
    p.add_argument("--ray-cpus", type=int, default=None, help="CPUs of the local Ray (default: all of this machine's)")
    p.add_argument("--cpus-per-cell", type=float, default=2,
                   help="CPUs each cell reserves (its 2 env workers and its updates at the cpu preset)")
    p.add_argument("--retries", type=int, default=2, help="tries again of a cell whose worker died or hit an OSError")
    add_scenes_argument(p, "test")
    add_settings_argument(p, "the learner's sections and eval.FIELD")
    args = p.parse_args(argv)
    import torch

    torch.set_num_threads(2)  # the evaluation's (eval-real-detector --threads); training sets its own
    root = artifacts_dir(args.preset)
    try:
        stages = ("rl", "eval")  # what it runs: the learner's settings go to every cell, eval's to the evaluation
        cfg = preset(args.preset, args.settings, flags=scene_flags(args.preset, args.scenes), stages=stages)
        rl_settings = split_settings(args.settings, stages)["rl"]
        run_paper(args.preset, root, args.variants, args.seeds, train=not args.no_train, evaluate=not args.no_eval, progress=progress,
                  eval_cfg=cfg.eval, settings=rl_settings, tag=args.tag, device=args.device,
                  sim_detector=args.sim_detector, engine=args.engine,
                  ray_cpus=args.ray_cpus, cpus_per_cell=args.cpus_per_cell, retries=args.retries, export=args.export)
    except user_errors() as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    except (GridError, ImportError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 1
    if args.export:
        written = export_results(root, args.variants, args.seeds, args.export, args.tag)
        print(f"exported {len(written)} files to {args.export}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
