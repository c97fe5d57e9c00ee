"""Copy one `make rl` stage's small results into the repository: progress.csv, config.json and its final
policy as policy.pt (the actor and its normaliser, what evaluation reads; with --full every weight and
normaliser a stage that starts from it needs, without optimiser state; `control.experiments.curriculum.load_policy`
loads both).

    python -m pipelines.export_run artifacts/cpu/rl/cam-static+x/seed0/static-nodistr results/cpu/learner/cam-static+x/seed0

For a single stage trained with `make rl ARGS="--stage ..."`; whole curricula, with their evaluations,
Table 1 and Fig. 2, are exported by `make paper ARGS="--no-train --export DEST"`.

    python -m pipelines.export_run --compact results/.../policy.pt [...]

rewrites full exported policies (every weight) in place as actor-only ones, which act the same: for committed
policies that only evaluation reads (results/README.md, "Budget"); never one that a stage trains on from.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from control.experiments.export import export_stage


def compact(policies: list[Path]) -> int:
    """Each full policy.pt rewritten (atomically) as its actor-only form; an actor-only one is left as it is."""
    import torch

    from control.experiments.export import ACTOR_ONLY, export_policy

    for path in policies:
        if not path.is_file():
            print(f"error: {path}: no such policy file", file=sys.stderr)
            return 2
        before = path.stat().st_size
        if torch.load(path, map_location="cpu", weights_only=True).get("format") == ACTOR_ONLY:
            print(f"{path}: already actor-only ({before / 1e6:.2f} MB)")
            continue
        export_policy(path, path, actor_only=True)
        print(f"{path}: {before / 1e6:.2f} -> {path.stat().st_size / 1e6:.2f} MB, actor-only")
    return 0


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    if argv[:1] == ["--compact"]:
        if len(argv) < 2:
            print("error: --compact takes the policy.pt files to rewrite", file=sys.stderr)
            return 2
        return compact([Path(a) for a in argv[1:]])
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
