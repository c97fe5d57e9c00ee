"""Real-detector evaluations compared: two evaluation folders of the same policies episode by episode, two runs
with one detector, or the paper's claims judged with another detector's evaluations.

    python -m pipelines.compare_evals paired BASE_EVAL_ROOT OTHER_EVAL_ROOT [--labels BASE OTHER] [--out FILE] [--figure PNG]
    python -m pipelines.compare_evals runs LABEL=RUN_DIR LABEL=RUN_DIR [--out FILE]
    python -m pipelines.compare_evals claims EVAL_ROOT --runs ROOT --seeds 0 1 2 [--out claims.md] [--json claims.json]

paired: every policy (run, seed) OTHER_EVAL_ROOT evaluated, against BASE_EVAL_ROOT's evaluation of it, on the same
scenes: per policy, per run, over Table 1's variants and over all, the difference other - base with its 95 %
paired bootstrap interval over episodes (`control.experiments.compare.paired_report`); --figure draws each policy's
success under the two and, per run, the eye's metrics on all and on the hidden-start scenes
(`control.experiments.figures.eye_swap_figure`).
runs: two runs' folders (<eval_root>/<run>, each seed<k>/eval.json): per seed, the Welch interval over seeds and
the episode-paired difference of the seeds both have, the second run minus the first (`runs_report`).
claims: `control.experiments.claims.judge_claims` on the runs under ROOT/rl with the real-detector evaluations of
EVAL_ROOT (another detector's), as the claims table of `make paper`.

Evaluations of other scenes are refused (exit 2). The text goes to stdout and, with --out, to FILE.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from control.experiments.claims import claims_markdown, judge_claims
from control.experiments.compare import compare_eval_roots, compare_runs, paired_report, runs_report
from control.experiments.figures import eye_swap_figure
from control.experiments.runs import user_errors
from data.io import write_json, write_text


def _label_and_dir(item: str) -> tuple[str, Path]:
    label, sep, path = item.partition("=")
    if not sep or not label or not path:
        raise argparse.ArgumentTypeError(f"expected LABEL=RUN_DIR, e.g. 'calibrated=artifacts/cpu/eval/cam-active-abstr', "
                                         f"got {item!r}")
    return label, Path(path)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = p.add_subparsers(dest="command", required=True)
    paired = sub.add_parser("paired", help="two evaluation folders of the same policies, episode by episode")
    paired.add_argument("base", type=Path, help="the evaluation folder compared against (<run>/seed<k>/eval.json)")
    paired.add_argument("other", type=Path, help="the evaluation folder whose every policy is compared")
    paired.add_argument("--labels", nargs=2, metavar=("BASE", "OTHER"), default=("final", "snapshot"),
                        help="what the lines call the two (default: final snapshot)")
    paired.add_argument("--figure", type=Path, default=None,
                        help="also draw the two side by side (PNG): each policy's success, the eye's metrics per run")
    runs = sub.add_parser("runs", help="two runs' evaluations with one detector: over seeds and episode by episode")
    runs.add_argument("runs", nargs=2, type=_label_and_dir, metavar="LABEL=RUN_DIR",
                      help="a run's evaluation folder (holds seed<k>/eval.json); the second is compared to the first")
    claims = sub.add_parser("claims", help="the paper's claims judged with another detector's evaluations")
    claims.add_argument("eval_root", type=Path, help="the evaluations (<run>/seed<k>/eval.json, table1.json)")
    claims.add_argument("--runs", type=Path, required=True, help="the folder whose rl/ holds the runs (first-stage claims)")
    claims.add_argument("--seeds", nargs="+", type=int, required=True, help="the seeds of the first-stage claims")
    claims.add_argument("--json", type=Path, default=None, help="also write the claims' records here")
    for command in (paired, runs, claims):
        command.add_argument("--out", type=Path, default=None, help="also write the text here")
    args = p.parse_args(argv)
    try:
        if args.command == "paired":
            study = compare_eval_roots(args.base, args.other)
            text = paired_report(study, *args.labels)
            if args.figure:
                eye_swap_figure(study, tuple(args.labels), args.figure)
        elif args.command == "runs":
            text = runs_report(compare_runs(dict(args.runs)))
        else:
            rows = judge_claims(args.runs, args.seeds, eval_root=args.eval_root)
            text = claims_markdown(rows)
            if args.json:
                write_json(args.json, rows)
    except user_errors() as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    if args.out:
        write_text(args.out, text)
    print(text, end="")
    return 0


if __name__ == "__main__":
    sys.exit(main())
