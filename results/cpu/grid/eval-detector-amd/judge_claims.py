"""Claims judged from a second detector's evaluations: `control.claims.judge_claims` on a temporary root whose
eval/ is that detector's evaluation folder and rl/ the export's runs (seeds 0-2).

    python results/cpu/grid/eval-detector-amd/judge_claims.py EVAL_ROOT RL_ROOT OUT_MD
"""
import sys
import tempfile
from pathlib import Path

from control.claims import claims_markdown, judge_claims

eval_root, rl_root, out = Path(sys.argv[1]), Path(sys.argv[2]), Path(sys.argv[3])
with tempfile.TemporaryDirectory() as tmp:
    root = Path(tmp)
    (root / "eval").symlink_to(eval_root.resolve())
    (root / "rl").symlink_to(rl_root.resolve())
    out.write_text(claims_markdown(judge_claims(root, [0, 1, 2])))
print(out.read_text())
