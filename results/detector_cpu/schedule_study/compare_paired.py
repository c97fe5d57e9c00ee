"""Paired comparison of two real-detector evaluations of the same policies on the same scenes (every variant and
seed OTHER_EVAL_ROOT has, where BASE_EVAL_ROOT has it too): episode by episode, the detector of BASE_EVAL_ROOT against the one of OTHER_EVAL_ROOT.
The rows call them BASE_LABEL and OTHER_LABEL (default: final, snapshot); a row names its variant where OTHER_EVAL_ROOT
has more than cam-active-abstr, and each such variant gets its own line for all its episodes (and the
variants of Table 1 one together, where there are others).

    python results/detector_cpu/schedule_study/compare_paired.py results/cpu/grid/eval \
        results/detector_cpu/schedule_study/policies_iter500 > .../paired_vs_iter1500.txt
    python results/detector_cpu/schedule_study/compare_paired.py BASE_EVAL_ROOT OTHER_EVAL_ROOT BASE_LABEL OTHER_LABEL
"""
import json, sys
from pathlib import Path
import numpy as np
from control.evaluation import PAPER_TABLE1
base_root, snap_root = sys.argv[1], sys.argv[2]
base_name, other_name = (sys.argv[3], sys.argv[4]) if len(sys.argv) > 4 else ("final", "snapshot")


def paired(bs, ss, what):
    d = ss - bs
    rng = np.random.default_rng(0)
    boot = [d[rng.integers(0, len(d), len(d))].mean() for _ in range(10000)]
    print(f"{what} {len(d)} episodes: {base_name} {bs.mean():.3f} {other_name} {ss.mean():.3f}; paired difference {d.mean():+.3f} "
          f"[{np.percentile(boot, 2.5):+.3f}, {np.percentile(boot, 97.5):+.3f}] (95 % paired bootstrap over episodes); "
          f"won/lost {int((d>0).sum())}/{int((d<0).sum())}")


variants = sorted(d.name for d in Path(snap_root).iterdir() if d.is_dir() and any(d.glob("seed*/eval.json")))
named = variants != ["cam-active-abstr"]
rows, table1 = [], []
for variant in variants:
    mine = []
    for seed in sorted(int(d.name[4:]) for d in Path(snap_root, variant).glob("seed*")):
        if not Path(f"{base_root}/{variant}/seed{seed}/eval.json").exists():
            print(f"{variant} seed {seed}: not in {base_root}, left out of the pairs")
            continue
        b = json.load(open(f"{base_root}/{variant}/seed{seed}/eval.json"))["results"]["real"]
        s = json.load(open(f"{snap_root}/{variant}/seed{seed}/eval.json"))["results"]["real"]
        be, se = b["episodes"], s["episodes"]
        assert [e["seed"] for e in be] == [e["seed"] for e in se]
        bs, ss = np.array([e["success"] for e in be], float), np.array([e["success"] for e in se], float)
        print(f"{variant + ' ' if named else ''}seed {seed}: success {base_name} {bs.mean():.2f} {other_name} {ss.mean():.2f}; detection rate {b['summary']['detection_rate']:.3f} vs {s['summary']['detection_rate']:.3f}; "
              f"estimate error {100*b['summary']['estimate_error_m']:.2f} vs {100*s['summary']['estimate_error_m']:.2f} cm; "
              f"episodes won/lost by the {other_name} {int(((ss==1)&(bs==0)).sum())}/{int(((ss==0)&(bs==1)).sum())}")
        mine.append((bs, ss))
    if named:
        paired(np.concatenate([r[0] for r in mine]), np.concatenate([r[1] for r in mine]), f"{variant}, all")
    rows += mine
    table1 += mine if variant in PAPER_TABLE1 else []
if named and 0 < len(table1) < len(rows):  # the Table-1 variants alone (not the extra runs such as from-scratch)
    paired(np.concatenate([r[0] for r in table1]), np.concatenate([r[1] for r in table1]), "Table-1 variants, all")
paired(np.concatenate([r[0] for r in rows]), np.concatenate([r[1] for r in rows]), "all")
