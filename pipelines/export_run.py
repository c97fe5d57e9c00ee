"""Copy one `make rl` stage's small results into the repository: progress.csv, config.json and its final
policy as policy.pt (the actor and its normaliser, what evaluation reads; with --full every weight and
normaliser a stage that starts from it needs, without optimiser state; `control.experiments.curriculum.load_policy`
loads both).

    python -m pipelines.export_run artifacts/cpu/rl/cam-static+x/seed0/static-nodistr results/cpu/learner/cam-static+x/seed0

For a single stage trained with `make rl ARGS="--stage ..."`; whole curricula, with their evaluations,
Table 1 and Fig. 2, are exported by `make paper ARGS="--no-train --export DEST"`.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from control.experiments.export import export_stage


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("stage", type=Path, help="a stage folder of `make rl` (holds progress.csv, checkpoint.pt)")
    p.add_argument("dest", type=Path, help="the folder to write progress.csv, config.json and policy.pt into")
    p.add_argument("--full", action="store_true",
                   help="keep the critic and the target networks too (for a run that starts from it, --init); "
                        "default: the actor alone, ~1/4 of the size, what evaluation reads")
    args = p.parse_args(argv)
    if not (args.stage / "progress.csv").exists():
        print(f"error: {args.stage} has no progress.csv: give a stage folder of `make rl`, e.g. "
              "artifacts/cpu/rl/cam-static/seed0/static-nodistr", file=sys.stderr)
        return 2
    written = export_stage(args.stage, args.dest, actor_only=not args.full)
    for path in written:
        print(path)
    if not any(path.name == "policy.pt" for path in written):
        print(f"warning: {args.stage} has no checkpoint.pt: no policy exported", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
