"""`make eval-real-detector`: trained policies with the real detector in the loop (paper Table 1).

    python -m pipelines.eval_real_detector --preset cpu --variants cam-static cam-active-abstr --seeds 0 1

For every (variant, seed) whose last curriculum stage has a checkpoint, runs N deterministic episodes
(default 100) in distractor scenes three times, on the same scenes (episode i uses seed eval_seed + i):
  real        the Faster R-CNN of `make detector` (detected when its top score >= the threshold;
              before the first detection the estimate is the gripper xy, docs/spec.md);
  simulated   the paper's simulated detector p(v), the one the policies trained with;
  calibrated  the simulated detector fitted to the real one (calibration.json of `make detector`).
Writes artifacts/<preset>/eval/<variant>/seed<k>/eval.json (per-episode records and summaries), GIF
videos of the first episodes (the policy's 64x64 view with the detector's box, next to an overview
with the camera's moves as arrows, paper Fig. 4), and the aggregated table over seeds
artifacts/<preset>/eval/table1.{md,json}. A (variant, seed) already evaluated on the same checkpoint,
detector and settings is skipped; the detector is named by its weights (a SHA-256 of its state dict), so a
detector retrained to the same last.pt evaluates every policy again, and the table counts only the
evaluations of one detector and settings (it names those it leaves out). The evaluation itself is
`control.experiments.evaluation`.

``--scenes test`` plays the test scenes (scene seeds 50,000 + i, which nothing is tuned on; control/scenes.py), 300
episodes per policy unless --episodes says otherwise, into artifacts/<preset>/eval-test/; the default, ``validation``,
plays 20,000 + i, where studies compare settings.

``--set eval.camera=random`` (or ``static``) evaluates the same policies with their eye replaced: the env moves the
camera uniformly at random (or holds it) whatever the policy's camera head says, into
artifacts/<preset>/eval[-test]-random-camera/ (``python -m pipelines.compare_evals paired`` then pairs it with eval/ or
eval-test/ scene by scene: does the learned eye beat a random one for the hand it trained with?).

Every number of the evaluation is ``--set eval.FIELD=VALUE`` (`make show-preset` lists them); --scenes, --episodes,
--videos and --score-threshold are short for eval.eval_seed, .episodes, .videos and .score_threshold (the --set ones
apply after them).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from control.agents import AgentConfigError
from control.experiments.evaluation import default_eval_root, evaluate_runs, report
from control.experiments.registry import Flag, preset
from perception.devices import DEVICE_CHOICES
from pipelines.common import PRESETS, add_scenes_argument, add_settings_argument, artifacts_dir, progress, scene_flags


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--preset", choices=PRESETS, default="cpu")
    p.add_argument("--variants", nargs="+", default=["cam-active-abstr"])
    p.add_argument("--seeds", nargs="+", type=int, default=[0])
    p.add_argument("--detector", type=Path, default=None, help="detector checkpoint (default artifacts/<preset>/detector/last.pt)")
    p.add_argument("--score-threshold", type=float, default=None)
    p.add_argument("--episodes", type=int, default=None, help="default: the preset's (smoke 3, cpu/paper 100)")
    p.add_argument("--videos", type=int, default=None)
    add_scenes_argument(p, "validation")
    p.add_argument("--tag", default="", help="evaluate the runs made with `make rl ARGS='--tag TAG'`")
    p.add_argument("--out", type=Path, default=None,
                   help="evaluations and table here (default artifacts/<preset>/eval, eval-test with --scenes test; "
                        "e.g. one folder per --score-threshold)")
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--device", choices=DEVICE_CHOICES, default="auto",
                   help="where the real detector and the policies compute (auto: CUDA when torch sees a GPU)")
    add_settings_argument(p, "eval.FIELD")
    args = p.parse_args(argv)
    import torch

    torch.set_num_threads(args.threads)
    root = artifacts_dir(args.preset)
    try:
        flags = scene_flags(args.preset, args.scenes, args.episodes) + [
            Flag(flag, f"eval.{name}", value) for flag, name, value in (
                ("--videos", "videos", args.videos), ("--score-threshold", "score_threshold", args.score_threshold))
            if value is not None]
        cfg = preset(args.preset, args.settings, flags=flags, stages=("eval",)).eval
        out_root = args.out or default_eval_root(root, cfg)
        evaluate_runs(args.preset, root, args.variants, args.seeds, cfg, detector_path=args.detector,
                      out_root=out_root, tag=args.tag, progress=progress, device=args.device)
    except (ValueError, FileNotFoundError, AgentConfigError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    print(report(out_root))
    return 0


if __name__ == "__main__":
    sys.exit(main())
