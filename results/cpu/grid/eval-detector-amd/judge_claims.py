"""Claims judged from a second detector's evaluations: a root whose eval/ is that detector's and rl/ the export's."""
import sys, os
from pathlib import Path
from control.claims import judge_claims, claims_markdown
eval_root, rl_root, out = Path(sys.argv[1]), Path(sys.argv[2]), Path(sys.argv[3])
root = Path("/tmp/claimsB"); root.mkdir(exist_ok=True)
for name, target in (("eval", eval_root), ("rl", rl_root)):
    link = root / name
    if link.is_symlink(): link.unlink()
    link.symlink_to(target.resolve())
out.write_text(claims_markdown(judge_claims(root, [0, 1, 2])))
print(out.read_text())
